"""``graspstate simulate`` and ``graspstate contact-sheet`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from graspstate.cli import main
from graspstate.data.store import Dataset
from graspstate.data.trial import trials_equal


def test_simulate_writes_a_dataset_that_loads(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "DS"
    code = main(["simulate", "--out", str(out), "--objects", "sandwich,tofu_pack",
                 "--trials", "2", "--seed", "3", "--no-video", "--json", "-q"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["objects"] == ["sandwich", "tofu_pack"] and len(payload["trials"]) == 4
    ds = Dataset(out)
    assert ds.objects() == ["sandwich", "tofu_pack"]
    assert ds.trial_ids("sandwich") == ["trial_01", "trial_02"]
    for trial in ds.trials():
        trial.validate()
        assert trial.n_steps == 14 and trial.camera_path is None
        assert trial.human_annotation is not None
        assert trial.human_annotation.author == "simulator"
        row = next(r for r in payload["trials"]
                   if (r["object"], r["trial_id"]) == (trial.object, trial.trial_id))
        assert row["grasp_step"] == trial.ground_truth["grasp_step"]
    # extending the dataset gives the trial a larger dataset would have had
    assert main(["simulate", "--out", str(out), "--objects", "sandwich", "--trials", "1",
                 "--first-trial", "3", "--seed", "3", "--no-video", "-q"]) == 0
    bigger = tmp_path / "DS3"
    assert main(["simulate", "--out", str(bigger), "--objects", "sandwich", "--trials", "3",
                 "--seed", "3", "--no-video", "-q"]) == 0
    assert trials_equal(Dataset(out).load("sandwich", "trial_03"),
                        Dataset(bigger).load("sandwich", "trial_03"), compare_created_at=False)
    capsys.readouterr()
    # the same trials again are refused (append-only store), with exit code 2
    assert main(["simulate", "--out", str(out), "--objects", "sandwich", "--trials", "1",
                 "--no-video", "-q"]) == 2
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("argv, field", [
    (["--objects", "rice_ball,banana"], "--objects"),
    (["--objects", "sandwich,sandwich"], "--objects"),
    (["--trials", "0"], "--trials"),
    (["--first-trial", "0"], "--first-trial"),
    (["--seed", "-1"], "--seed"),
])
def test_simulate_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       argv: list[str], field: str) -> None:
    assert main(["simulate", "--out", str(tmp_path / "DS"), "--no-video", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and field in err and err.count("\n") == 1
    assert not (tmp_path / "DS").exists()


def test_contact_sheet_negative_seed_exit_2(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "sheet.png"
    assert main(["contact-sheet", "--out", str(png), "--seed", "-3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--seed=-3" in err
    assert not png.exists()


def test_contact_sheet_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "sheet.png"
    assert main(["contact-sheet", "--out", str(png), "--objects", "sponge_cake", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["png"] == str(png)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def _no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any simulation or sheet drawing fail loudly: the paths are checked before."""
    import graspstate.cli.commands_sim as cmd

    def boom(*_a: object, **_k: object) -> None:
        raise AssertionError("work was done before the output path was checked")

    for name in ("simulate_trial", "simulate_dataset", "write_contact_sheet"):
        monkeypatch.setattr(cmd, name, boom)


@pytest.mark.parametrize("where", ["a folder", "under a file"])
def test_contact_sheet_checks_out_before_any_work(tmp_path: Path, where: str,
                                                  capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """`--out adir` ended, after simulating and drawing, in an IsADirectoryError traceback
    and `--out afile/x.png` in FileExistsError; now exit 2 first, one line naming the path."""
    _no_work(monkeypatch)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("keep")
    out, named = {"a folder": (tmp_path / "adir", tmp_path / "adir"),
                  "under a file": (tmp_path / "afile" / "x.png", tmp_path / "afile")}[where]
    assert main(["contact-sheet", "--out", str(out), "--objects", "rice_ball", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {named}: --out") and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]
    assert not list((tmp_path / "adir").iterdir())
    assert (tmp_path / "afile").read_text() == "keep"


def test_simulate_out_under_a_file_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """`simulate --out afile/DS` ended in a NotADirectoryError traceback."""
    _no_work(monkeypatch)
    (tmp_path / "afile").write_text("keep")
    assert main(["simulate", "--out", str(tmp_path / "afile" / "DS"), "--no-video",
                 "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path / 'afile'}: --out") and err.count("\n") == 1
    assert (tmp_path / "afile").read_text() == "keep"
