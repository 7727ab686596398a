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
from graspstate.errors import InputError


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


def test_a_field_given_twice_in_trial_json_is_named(tmp_path, src, capsys):
    text = _meta(src).read_text()
    _meta(src).write_text(text.replace('"object":', '"object": "paper_cup", "object":', 1))
    assert main(["import", "csv", str(src), "--dataset", str(tmp_path / "ds"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "trial.json: object: given twice in one JSON object" in err
    assert not (tmp_path / "ds").exists()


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


# ------------------------------------------------ files from other tools (review 2026-12)
def _import_error(src: Path, tmp_path: Path, capsys) -> str:
    code = main(["import", "csv", str(src), "--dataset", str(tmp_path / "ds"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 0, err
    assert not (tmp_path / "ds").exists()
    return err


@pytest.mark.parametrize("cut", [1, 4, 9])
def test_a_file_that_ends_mid_row_is_refused(tmp_path, src, capsys, cut):
    """A copy or logger stopped inside the last value left 99 cells: the last sample of the
    top step (the one its feature reads) must not be imported with a cut-off number."""
    path = _signals(src)
    data = path.read_bytes()
    path.write_bytes(data[:-cut])  # cut=1: only the final newline is gone
    rows = data.count(b"\n")  # header is row 1, so the last row is row `rows`
    err = _import_error(src, tmp_path, capsys)
    assert f"{path}: row={rows}: " in err and "ends mid-row" in err


@pytest.mark.parametrize(("sep", "decimal"), [(";", "."), (";", ","), ("\t", ".")],
                         ids=["semicolon", "semicolon-decimal-comma", "tab"])
def test_a_csv_with_another_separator_names_it(tmp_path, src, capsys, sep, decimal):
    """Excel in a locale with decimal commas saves ';'-separated CSV (CRLF, and here a
    trailing empty column); the error says so instead of 'missing column time_s'."""
    path = _signals(src)
    lines = path.read_text().splitlines()
    text = "\r\n".join(line.replace(",", "\0").replace(".", decimal).replace("\0", sep) + sep
                       for line in lines) + "\r\n"
    path.write_text(text, newline="")
    err = _import_error(src, tmp_path, capsys)
    assert f"{path}: separator={sep!r}: " in err and "comma-separated" in err


def test_decimal_commas_in_a_comma_separated_file_are_named(tmp_path, src, capsys):
    path = _signals(src)
    _edit_csv(path, lambda ls: _cell(ls, 3, "force_N", '"0,25"'))  # quoted, as Excel does
    err = _import_error(src, tmp_path, capsys)
    assert "force_N='0,25'" in err and "decimal comma" in err


def _write_signals(folder: Path, time_s: np.ndarray, samples_per_step: int) -> None:
    n = time_s.size
    step = np.arange(n) // samples_per_step
    rows = np.column_stack([time_s, 0.1 * (step + 1), step, np.full((n, 96), 37400.0)])
    np.savetxt(folder / "signals.csv", rows, delimiter=",", header=",".join(SIGNAL_COLUMNS),
               comments="", fmt="%.17g")


def test_a_time_in_milliseconds_at_1_khz_is_refused(tmp_path, src, capsys):
    """At 1 kHz a millisecond column has a median interval of exactly 1, inside the
    0.1 ms - 1 s window: the trial was imported 1000 times too long, so annotations read off
    the video (seconds) all fell into step 0."""
    folder = src / "rice_ball" / "trial_02"
    _write_signals(folder, np.arange(4200) * 1.0, 300)  # 4.2 s at 1 kHz, in ms
    err = _import_error(src, tmp_path, capsys)
    assert "signals.csv: time_s=" in err and "milliseconds" in err


def test_a_step_level_log_with_steps_longer_than_a_second_is_imported(tmp_path, src, capsys):
    """One row per force step, 2 s apart (a logger writing at each step's end) was refused
    as 'a time in milliseconds?'; a millisecond column has many rows per step, and is still
    refused (above, at 1 kHz)."""
    folder = src / "rice_ball" / "trial_02"
    _write_signals(folder, np.arange(14) * 2.0 + 1.9, 1)
    assert main(["import", "csv", str(src), "--dataset", str(tmp_path / "ds"), "-q"]) == 0
    trial = Dataset(tmp_path / "ds").load("rice_ball", "trial_02")
    assert trial.n_steps == 14 and trial.time_s[-1] == pytest.approx(27.9)
    # 10 Hz rows in ms (100 per step) stay refused: 100 rows per step is no step-level log
    _write_signals(folder, np.arange(1400) * 100.0, 100)
    err = _import_error(src, tmp_path / "again", capsys)
    assert "signals.csv: time_s=" in err and "expected seconds" in err


def test_a_unix_time_column_is_refused(tmp_path, src, capsys):
    """time_s counts seconds from the trial's start; wall-clock seconds (ROS, time.time())
    made every annotation check [0, 1.7e9 s] and every step time a date."""
    folder = src / "rice_ball" / "trial_02"
    _write_signals(folder, 1_700_000_000.0 + np.arange(70) * 0.2, 5)
    err = _import_error(src, tmp_path, capsys)
    assert "signals.csv: time_s=1700000000.0: " in err and "from the trial's start" in err


@pytest.mark.parametrize(("edit", "field", "row"), [
    (_step_skip, "step=6", 22),      # steps ..., 3, 6: the first 6 is on line 22
    (_swap_times, "time_s=", 5),     # lines 4 and 5 swapped: line 5 goes back in time
])
def test_errors_in_signals_name_the_row_of_the_file(tmp_path, src, capsys, edit, field, row):
    path = _signals(src)
    _edit_csv(path, edit)
    err = _import_error(src, tmp_path, capsys)
    assert field in err and f"(row {row})" in err and "sample" not in err


def test_a_huge_step_is_shown_as_written(tmp_path, src, capsys):
    path = _signals(src)
    _edit_csv(path, lambda ls: _cell(ls, 9, "step", "1e20"))
    err = _import_error(src, tmp_path, capsys)
    assert "step=1e+20" in err and "(row 10)" in err


@pytest.mark.parametrize("kind", ["not a video", "on another clock"])
def test_a_camera_that_cannot_be_the_trials_video_is_refused(tmp_path, src, capsys, kind):
    """camera.mp4 was copied in unread: a file that is no video, or one whose frames all lie
    after the trial's last sample (stamped with a wall clock), made a trial that every
    video-reading command failed on later."""
    camera = src / "rice_ball" / "trial_01" / "camera.mp4"
    if kind == "not a video":
        camera.write_bytes(b"\x00\x00\x00\x18ftypmp42 truncated by a full disk")
    else:
        frames = [np.full((48, 64, 3), i, np.uint8) for i in range(3)]
        write_mp4(camera, frames, [1000.0, 1000.5, 1001.0])
    err = _import_error(src, tmp_path, capsys)
    assert f"{camera}: " in err


def test_real_xela_trials_survive_export_and_import(tmp_path, xela_sample_dir):
    episodes = sorted(p for p in xela_sample_dir.iterdir() if p.is_dir())
    assert main(["import", "xela", *map(str, episodes), "--object", "box", "--dataset",
                 str(tmp_path / "a"), "--commanded-ramp", "-q"]) == 0
    a = Dataset(tmp_path / "a")
    ds_a = [(tid, a.load("box", tid)) for tid in a.trial_ids("box")]
    a.add_annotation("box", ds_a[0][0], Annotation(1.0, 3.0, "human", "me"))
    assert main(["export", "csv", str(a.root), str(tmp_path / "exp"), "-q"]) == 0
    assert main(["import", "csv", str(tmp_path / "exp"), "--dataset", str(tmp_path / "b"),
                 "-q"]) == 0
    b = Dataset(tmp_path / "b")
    for tid, _ in ds_a:
        assert trials_equal(a.load("box", tid), b.load("box", tid))


@pytest.mark.parametrize(("rename", "field", "value"), [
    (lambda src: (src / "rice_ball").rename(src / "sandwich"), "object", "rice_ball"),
    (lambda src: (src / "rice_ball" / "trial_02").rename(src / "rice_ball" / "trial_07"),
     "trial_id", "trial_02")], ids=["object", "trial_id"])
def test_trial_json_not_matching_its_folder_names_the_field(tmp_path, src, capsys, rename,
                                                            field, value):
    """A renamed object folder was reported as trial_id='sandwich/trial_01'."""
    rename(src)
    ds = tmp_path / "ds"
    assert main(["import", "csv", str(src), "--dataset", str(ds), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"trial.json: {field}={value!r}: does not match its " \
        f"<{field}> folder " in err, err
    assert not ds.exists()


@pytest.mark.parametrize("where", ["file", "under a file"])
def test_export_onto_a_file_is_refused_before_writing(tmp_path, make_trial, capsys, where):
    """export csv DS afile: a NotADirectoryError traceback from mkdir."""
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(trial_id="t1")])
    afile = tmp_path / "afile"
    afile.write_text("keep\n")
    out = afile if where == "file" else afile / "sub"
    assert main(["export", "csv", str(ds.root), str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"error: {afile}: out"), err
    assert "is not a folder" in err and "Traceback" not in err
    assert afile.read_text() == "keep\n"
    before = snapshot(tmp_path)
    with pytest.raises(InputError, match="is not a folder") as exc:
        csv_io.export_csv(ds.root, out)  # the library call too
    assert (exc.value.file, exc.value.field) == (str(afile), "out")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(("scale", "ladder", "hint"), [
    (1000.0, None, "in mN? divide by 1000"),
    (1.0, [round(0.05 * k, 2) for k in range(1, 15)], "another ladder than force_steps_N"),
    (-1.0, None, "negative: a load cell reporting compression below 0? negate force_N"),
])
def test_a_force_not_in_newtons_on_its_ladder_is_refused(tmp_path, make_trial, capsys, scale,
                                                         ladder, hint):
    # mN imported, trained and evaluated as if right (min-max scaling hides the unit); the
    # controller then read a force of 0 at every step and held an excessive grip
    trial = make_trial(trial_id="trial_01")
    trial.force_N = trial.force_N * scale
    if ladder is not None:
        trial.force_steps_N = tuple(ladder)
    out = tmp_path / "src"
    export_trial(trial, out)
    err = _import_error(out, tmp_path, capsys)
    assert "signals.csv: force_N=" in err and "times their commanded force_steps_N" in err
    assert hint in err and "force_N must be in newtons, on this ramp's ladder" in err


def test_a_force_that_reads_0_n_until_a_late_contact_is_in_newtons(tmp_path, make_trial):
    # only the steps in contact are judged: a ramp of 8 steps touching at step 6, 0 N before,
    # was refused as 0.497 times its ladder
    trial = make_trial(trial_id="trial_01", n_steps=8, grasp_step=6, deform_step=7)
    trial.force_N = np.where(trial.step >= 6, trial.force_N, 0.0)
    export_trial(trial, tmp_path / "src")
    (back,) = import_csv(tmp_path / "src", tmp_path / "ds")
    np.testing.assert_array_equal(back.force_N, trial.force_N)
