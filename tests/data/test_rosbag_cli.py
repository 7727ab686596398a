"""``graspstate import rosbag``: a failed import leaves no new dataset folder behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_rosbag_segments import T0, BagWriter  # tests/data is on sys.path (rootdir mode)

from graspstate.cli import main
from graspstate.data.store import Dataset


def _bag_and_topics(tmp_path: Path) -> tuple[Path, Path]:
    """A one-ramp bag and its topics file."""
    bag = tmp_path / "r.bag"
    w = BagWriter(bag)
    w.idle(w.ramp(T0), 5)
    w.close()
    topics = tmp_path / "topics.json"
    topics.write_text('{"object": "cup", "tactile": "/xServTopic", "force": "/grip_force", '
                      '"steps": "/force_step"}')
    return bag, topics


def test_failed_import_removes_the_dataset_it_created(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    bag, topics = _bag_and_topics(tmp_path)

    def disk_full(self: Dataset, *a: object, **k: object) -> list[Path]:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Dataset, "add_trials", disk_full)
    ds = tmp_path / "new_ds"
    with pytest.raises(OSError):
        main(["import", "rosbag", str(bag), "--dataset", str(ds), "--topics", str(topics)])
    assert not ds.exists()
    # an existing dataset is left alone
    Dataset.create(tmp_path / "old_ds")
    with pytest.raises(OSError):
        main(["import", "rosbag", str(bag), "--dataset", str(tmp_path / "old_ds"),
              "--topics", str(topics)])
    assert (tmp_path / "old_ds" / "dataset.json").is_file()


def test_failed_import_keeps_a_folder_of_dot_files_and_its_contents(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A dataset folder under version control (only ``.git``) survives a failed import."""
    bag, topics = _bag_and_topics(tmp_path)
    ds = tmp_path / "ds"
    (ds / ".git").mkdir(parents=True)
    (ds / ".git" / "config").write_text("[core]\n")
    import graspstate.data.store as store

    def disk_full(*a: object, **k: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store, "_write_trial_files", disk_full)
    with pytest.raises(OSError):
        main(["import", "rosbag", str(bag), "--dataset", str(ds), "--topics", str(topics)])
    assert [p.name for p in ds.iterdir()] == [".git"]
    assert (ds / ".git" / "config").read_text() == "[core]\n"


def test_topics_file_with_a_byte_order_mark_or_latin1_bytes(tmp_path: Path, capsys) -> None:
    """A topics file saved by Windows Notepad (BOM) imports; a non-UTF-8 byte is named."""
    bag, topics = _bag_and_topics(tmp_path)
    text = topics.read_bytes()
    topics.write_bytes(b"\xef\xbb\xbf" + text)
    assert main(["import", "rosbag", str(bag), "--topics", str(topics), "--dataset",
                 str(tmp_path / "ds"), "-q"]) == 0
    assert Dataset(tmp_path / "ds").trial_ids("cup") == ["r"]
    at = text.index(b"cup")
    topics.write_bytes(text[:at] + b"caf\xe9" + text[at + 3:])  # Latin-1 e-acute
    code = main(["import", "rosbag", str(bag), "--topics", str(topics), "--dataset",
                 str(tmp_path / "ds2"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert err.startswith(f"error: {topics}: byte_offset={at + 3}: not UTF-8")
    assert not (tmp_path / "ds2").exists()
