import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.data import csv_io, store
from graspstate.data.camera import write_mp4
from graspstate.data.csv_io import SIGNAL_COLUMNS, export_trial, import_csv
from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation, trials_equal


def snapshot(root: Path) -> dict[str, bytes]:
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".lock"}


@pytest.fixture
def src(tmp_path, make_trial):
    """An interchange folder with two trials of one object, one with a camera video."""
    out = tmp_path / "src"
    t1 = make_trial(trial_id="trial_01", seed=1)
    frames = [np.full((48, 64, 3), i, np.uint8) for i in range(5)]
    t1.camera_path = write_mp4(tmp_path / "cam.mp4", frames, [0.0, 0.5, 1.0, 1.5, 2.0])
    export_trial(t1, out)
    export_trial(make_trial(trial_id="trial_02", seed=2, annotate=False), out)
    return out


def test_import_export_import_is_identical(tmp_path, src):
    import_csv(src, tmp_path / "a")
    assert main(["export", "csv", str(tmp_path / "a"), str(tmp_path / "exp"), "-q"]) == 0
    import_csv(tmp_path / "exp", tmp_path / "b")
    a, b = Dataset(tmp_path / "a"), Dataset(tmp_path / "b")
    assert a.trial_ids("rice_ball") == b.trial_ids("rice_ball") == ["trial_01", "trial_02"]
    for tid in a.trial_ids("rice_ball"):
        assert trials_equal(a.load("rice_ball", tid), b.load("rice_ball", tid))
    assert a.load("rice_ball", "trial_01").camera_path is not None
    assert a.load("rice_ball", "trial_01").human_annotation is not None
    assert a.load("rice_ball", "trial_02").annotations == []


def _signals(src: Path, tid: str = "trial_01") -> Path:
    return src / "rice_ball" / tid / "signals.csv"


def _meta(src: Path, tid: str = "trial_01") -> Path:
    return src / "rice_ball" / tid / "trial.json"


def _edit_csv(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _edit_meta(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _cell(lines, row, col, value):
    cells = lines[row].split(",")
    cells[SIGNAL_COLUMNS.index(col)] = value
    lines[row] = ",".join(cells)
    return lines


def _drop_col(lines, col):
    i = SIGNAL_COLUMNS.index(col)
    return [",".join(c for j, c in enumerate(line.split(",")) if j != i) for line in lines]


def _add_col(lines):
    return [lines[0] + ",extra_col"] + [line + ",1.0" for line in lines[1:]]


def _wrong_taxels(lines):
    # rename the 16th taxel's columns into a 17th taxel: count is off
    return [lines[0].replace("left_txl16_", "left_txl17_"), *lines[1:]]


def _swap_times(lines):
    lines[3], lines[4] = lines[4], lines[3]
    return lines


def _step_skip(lines):
    # steps 0, 0, ..., 3, 5, 5, ...: step 4 is skipped
    return [lines[0]] + [line if i <= 20 else _bump_step(_bump_step(line)) for i, line in
                         enumerate(lines[1:], 1) if i <= 40]


def _bump_step(line):
    cells = line.split(",")
    cells[2] = str(int(cells[2]) + 1)
    return ",".join(cells)



def _times_ms(line):
    cells = line.split(",")
    cells[0] = repr(float(cells[0]) * 1000.0)
    return ",".join(cells)


BAD_SIGNALS = [
    ("missing column", lambda ls: _drop_col(ls, "right_txl3_y"), "right_txl3_y",
     "missing column"),
    ("extra column", _add_col, "extra_col", "unexpected column"),
    ("NaN", lambda ls: _cell(ls, 5, "left_txl7_z", "nan"), "left_txl7_z", "non-finite"),
    ("inf", lambda ls: _cell(ls, 6, "force_N", "inf"), "force_N", "non-finite"),
    ("not a number", lambda ls: _cell(ls, 2, "time_s", "abc"), "time_s", "not a number"),
    ("wrong taxel count", _wrong_taxels, "left_txl16_x", "missing column"),
    ("non-monotonic time", _swap_times, "time_s", "strictly increasing"),
    ("steps out of order", _step_skip, "step", "0..K-1 in order"),
    ("step not starting at 0", lambda ls: [ls[0]] + [_bump_step(x) for x in ls[1:]], "step",
     "start at 0"),
    ("short row", lambda ls: [*ls[:4], ls[4].rsplit(",", 1)[0], *ls[5:]], "row", "values"),
    ("time in milliseconds", lambda ls: [ls[0]] + [_times_ms(x) for x in ls[1:]], "time_s",
     "expected seconds"),
    ("empty file", lambda ls: [""], None, "empty"),
    ("header only", lambda ls: ls[:1], None, "no data rows"),
]


@pytest.mark.parametrize(("name", "edit", "field", "message"), BAD_SIGNALS,
                         ids=[b[0] for b in BAD_SIGNALS])
def test_bad_signals_fail_with_named_field_and_leave_dataset_unchanged(
        tmp_path, src, make_trial, capsys, name, edit, field, message):
    ds_path = tmp_path / "ds"
    Dataset.create(ds_path).add_trials([make_trial(object_name="sandwich")])
    before = snapshot(ds_path)
    _edit_csv(_signals(src), edit)
    code = main(["import", "csv", str(src), "--dataset", str(ds_path), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 0
    assert "signals.csv" in err and message in err
    if field is not None:
        assert field in err
    assert snapshot(ds_path) == before


BAD_META = [
    ("t_deform before t_grasp", lambda d: d["annotation"].update(t_deform_s=0.5, t_grasp_s=1.0),
     "annotation.t_deform_s", "before t_grasp_s"),
    ("t_grasp outside trial", lambda d: d["annotation"].update(t_grasp_s=-1.0),
     "annotation.t_grasp_s", "outside the trial"),
    ("t_deform outside trial", lambda d: d["annotation"].update(t_deform_s=1e4),
     "annotation.t_deform_s", "outside the trial"),
    ("unknown tactile units", lambda d: d.update(tactile_units="volts"), "tactile_units",
     "must be one of"),
    ("missing object", lambda d: d.pop("object"), "object", "missing field"),
    ("unknown field", lambda d: d.update(colour="red"), "colour", "unknown field"),
    ("bad trial id", lambda d: d.update(trial_id="../evil"), "trial_id", "must be"),
    ("annotation time not a number", lambda d: d["annotation"].update(t_grasp_s="1.0"),
     "annotation.t_grasp_s", "finite number"),
    # types the store reads back: accepted here, they made the dataset unreadable
    ("extra not an object", lambda d: d.update(extra=[1, 2]), "extra", "JSON object"),
    ("notes not a string", lambda d: d.update(notes=5), "notes", "must be a string"),
    ("sensor_model null", lambda d: d.update(sensor_model=None), "sensor_model",
     "must be a string"),
    ("reasoning not a string", lambda d: d["annotation"].update(reasoning=5),
     "annotation.reasoning", "must be a string"),
    ("created_at not a time", lambda d: d["annotation"].update(created_at="yesterday"),
     "annotation.created_at", "ISO 8601"),
    ("created_at without offset", lambda d: d["annotation"].update(
        created_at="2026-03-01T21:00:00"), "annotation.created_at", "UTC offset"),
]


@pytest.mark.parametrize(("name", "edit", "field", "message"), BAD_META,
                         ids=[b[0] for b in BAD_META])
def test_bad_metadata_fails_with_named_field_and_leaves_dataset_unchanged(
        tmp_path, src, make_trial, capsys, name, edit, field, message):
    ds_path = tmp_path / "ds"
    Dataset.create(ds_path).add_trials([make_trial(object_name="sandwich")])
    before = snapshot(ds_path)
    _edit_meta(_meta(src), edit)
    code = main(["import", "csv", str(src), "--dataset", str(ds_path), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert "trial.json" in err and field in err and message in err
    assert snapshot(ds_path) == before


def test_empty_trial_json_is_named(tmp_path, src, capsys):
    _meta(src).write_text("")
    assert main(["import", "csv", str(src), "--dataset", str(tmp_path / "ds"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "trial.json" in err and "empty" in err
    assert not (tmp_path / "ds").exists()


def test_existing_trial_id_is_refused_and_nothing_is_written(tmp_path, src, capsys):
    ds_path = tmp_path / "ds"
    assert main(["import", "csv", str(src), "--dataset", str(ds_path), "-q"]) == 0
    before = snapshot(ds_path)
    more = tmp_path / "more"
    shutil.copytree(src, more)
    shutil.copytree(more / "rice_ball" / "trial_02", more / "rice_ball" / "trial_03")
    _edit_meta(_meta(more, "trial_03"), lambda d: d.update(trial_id="trial_03"))
    code = main(["import", "csv", str(more), "--dataset", str(ds_path), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "trial_id='trial_01'" in err and "already exists" in err
    assert snapshot(ds_path) == before  # trial_03 was valid but did not land either


def test_failed_import_into_a_new_dataset_leaves_no_folder(tmp_path, src):
    _edit_csv(_signals(src, "trial_02"), lambda ls: _cell(ls, 3, "force_N", "nan"))
    assert main(["import", "csv", str(src), "--dataset", str(tmp_path / "new"), "-q"]) == 2
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("name", ["signals.csv", "trial.json"])
def test_non_utf8_file_names_the_file_and_byte_offset(tmp_path, src, capsys, name):
    path = src / "rice_ball" / "trial_01" / name
    data = path.read_bytes()
    at = data.index(b"1")  # a digit in the header row or in a JSON value
    path.write_bytes(data[:at] + b"\xb0" + data[at + 1:])  # Latin-1 degree sign
    code = main(["import", "csv", str(src), "--dataset", str(tmp_path / "ds"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert err == (f"error: {path}: byte_offset={at}: not UTF-8 text (byte 0xb0: invalid "
                   "start byte); save the file as UTF-8")
    assert not (tmp_path / "ds").exists()


def test_files_with_a_byte_order_mark_import(tmp_path, src):
    for name in ("signals.csv", "trial.json"):
        path = src / "rice_ball" / "trial_01" / name
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    trials = import_csv(src, tmp_path / "ds")
    assert [t.trial_id for t in trials] == ["trial_01", "trial_02"]


def test_failed_import_keeps_a_folder_of_dot_files(tmp_path, src, monkeypatch):
    """A failure while adding the trials never deletes a folder that was there (``.git``)."""
    ds = tmp_path / "ds"
    (ds / ".git").mkdir(parents=True)
    (ds / ".git" / "HEAD").write_text("ref: refs/heads/main\n")

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store, "_write_trial_files", disk_full)
    with pytest.raises(OSError):
        import_csv(src, ds)
    assert [p.name for p in ds.iterdir()] == [".git"]
    assert (ds / ".git" / "HEAD").read_text() == "ref: refs/heads/main\n"
    with pytest.raises(OSError):
        import_csv(src, tmp_path / "new")
    assert not (tmp_path / "new").exists()


def test_created_at_in_another_time_zone_is_stored_in_utc(tmp_path, src):
    """Annotations are ordered by created_at: an imported 21:00+09:00 (12:00 UTC) label must
    not stay active over a correction made at 13:00 UTC."""
    _edit_meta(_meta(src), lambda d: d["annotation"].update(
        created_at="2026-03-01T21:00:00+09:00"))
    import_csv(src, tmp_path / "ds")
    ds = Dataset(tmp_path / "ds")
    imported = ds.load("rice_ball", "trial_01").human_annotation
    assert imported is not None
    assert imported.created_at == "2026-03-01T12:00:00.000000+00:00"
    ds.add_annotation("rice_ball", "trial_01", Annotation(
        0.5, 1.0, "human", "corrector", created_at="2026-03-01T13:00:00.000000+00:00"))
    assert ds.load("rice_ball", "trial_01").active_annotation.author == "corrector"


def test_export_into_a_folder_holding_one_of_the_trials_writes_nothing(tmp_path, make_trial,
                                                                       capsys):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(object_name="apple", trial_id="t1"),
                   make_trial(object_name="cup", trial_id="t1")])
    out = tmp_path / "out"
    (out / "cup" / "t1").mkdir(parents=True)  # exported before
    assert main(["export", "csv", str(ds.root), str(out), "-q"]) == 2
    assert "cup/t1: already exists" in capsys.readouterr().err
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == ["cup", "cup/t1"]


def test_failed_export_removes_the_trials_it_wrote(tmp_path, make_trial, monkeypatch):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(trial_id="t1"), make_trial(trial_id="t2")])
    real = csv_io.signals_csv_bytes

    def disk_full_on_t2(trial):
        if trial.trial_id == "t2":
            raise OSError(28, "No space left on device")
        return real(trial)

    monkeypatch.setattr(csv_io, "signals_csv_bytes", disk_full_on_t2)
    (tmp_path / "out").mkdir()
    with pytest.raises(OSError):
        csv_io.export_csv(ds.root, tmp_path / "out")
    assert list((tmp_path / "out").iterdir()) == []
    with pytest.raises(OSError):
        csv_io.export_csv(ds.root, tmp_path / "new" / "out")
    assert not (tmp_path / "new" / "out").exists()
    monkeypatch.setattr(csv_io, "signals_csv_bytes", real)
    assert csv_io.export_csv(ds.root, tmp_path / "out") == 2


def test_hidden_folders_of_an_export_are_not_trials(tmp_path, src):
    """A staging folder left by an export killed mid-rename is not imported."""
    shutil.copytree(src / "rice_ball" / "trial_01", src / "rice_ball" / ".stage-trial_01-x")
    trials = import_csv(src, tmp_path / "ds")
    assert [t.trial_id for t in trials] == ["trial_01", "trial_02"]
