import json
from pathlib import Path

import numpy as np
import pytest

from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation, trials_equal
from graspstate.errors import FormatVersionError, InputError


def test_trial_round_trips_through_the_store(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    trial = make_trial()
    ds.add_trials([trial])
    loaded = ds.load("rice_ball", "trial_01")
    assert trials_equal(trial, loaded)
    assert ds.objects() == ["rice_ball"]
    assert ds.trial_ids("rice_ball") == ["trial_01"]


def test_machine_labels_never_replace_a_human_annotation(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    human = ds.load("rice_ball", "trial_01").active_annotation
    machine = Annotation(1.0, 2.0, "supervisor:heuristic:frames-v1", "graspstate",
                         created_at="2999-01-01T00:00:00+00:00")
    ds.add_annotation("rice_ball", "trial_01", machine)
    trial = ds.load("rice_ball", "trial_01")
    assert trial.active_annotation == human
    assert len(trial.annotations) == 2 and trial.annotations[0] == human


def test_active_label_is_newest_supervisor_without_a_human(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(annotate=False)])
    old = Annotation(1.0, 2.0, "supervisor:gemini:m", "g", created_at="2026-01-01T00:00:00+00:00")
    new = Annotation(1.5, 2.5, "supervisor:openai:m", "o", created_at="2026-02-01T00:00:00+00:00")
    ds.add_annotation("rice_ball", "trial_01", new)
    ds.add_annotation("rice_ball", "trial_01", old)
    assert ds.load("rice_ball", "trial_01").active_annotation == new


def test_add_annotation_rejects_times_outside_the_trial(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    before = (ds.trial_dir("rice_ball", "trial_01") / "annotations.json").read_bytes()
    with pytest.raises(InputError, match="t_deform_s"):
        ds.add_annotation("rice_ball", "trial_01",
                          Annotation(1.0, 999.0, "supervisor:x:y", "z"))
    assert (ds.trial_dir("rice_ball", "trial_01") / "annotations.json").read_bytes() == before


def test_a_batch_lands_all_or_nothing(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(trial_id="trial_01")])
    bad = make_trial(trial_id="trial_03")
    bad.time_s[5] = bad.time_s[4]
    with pytest.raises(InputError, match="strictly increasing"):
        ds.add_trials([make_trial(trial_id="trial_02"), bad])
    assert ds.trial_ids("rice_ball") == ["trial_01"]
    with pytest.raises(InputError, match="already exists"):
        ds.add_trials([make_trial(trial_id="trial_04"), make_trial(trial_id="trial_01")])
    assert ds.trial_ids("rice_ball") == ["trial_01"]
    assert not [p for p in (tmp_path / "ds" / "rice_ball").iterdir() if p.name.startswith(".")]


def test_samples_are_stored_without_pickle(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    with np.load(ds.trial_dir("rice_ball", "trial_01") / "samples.npz",
                 allow_pickle=False) as npz:
        assert sorted(npz.files) == ["force_N", "step", "tactile", "time_s"]
        assert npz["tactile"].shape[1:] == (2, 16, 3)


def test_unknown_format_version_fails_clearly(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    meta = ds.trial_dir("rice_ball", "trial_01") / "trial.json"
    doc = json.loads(meta.read_text())
    doc["format_version"] = 99
    meta.write_text(json.dumps(doc))
    with pytest.raises(FormatVersionError, match="format_version=99"):
        ds.load("rice_ball", "trial_01")


def test_create_refuses_a_non_empty_foreign_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file.txt").write_text("hi")
    with pytest.raises(InputError, match="not empty"):
        Dataset.create(tmp_path / "x")
    with pytest.raises(InputError, match=r"no dataset\.json"):
        Dataset(tmp_path / "x")


def test_create_refuses_a_regular_file_naming_it(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a dataset")
    with pytest.raises(InputError, match="not a folder") as err:
        Dataset.create(afile)
    assert err.value.file == str(afile)
    assert afile.read_text() == "not a dataset"


def test_duplicate_trial_without_a_source_names_the_trial_folder(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    with pytest.raises(InputError, match="already exists") as err:
        ds.add_trials([make_trial()])
    assert err.value.file == str(ds.trial_dir("rice_ball", "trial_01"))
    with pytest.raises(InputError, match="appears twice") as err:
        ds.add_trials([make_trial(trial_id="trial_02"), make_trial(trial_id="trial_02")])
    assert err.value.file == str(ds.trial_dir("rice_ball", "trial_02"))
    # a named source still wins
    with pytest.raises(InputError, match="already exists") as err:
        ds.add_trials([make_trial()], sources=["src.csv"])
    assert err.value.file == "src.csv"


def test_written_files_get_ordinary_permissions(tmp_path, make_trial):
    import os
    import stat

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    mask = os.umask(0o022)
    os.umask(mask)
    for p in (tmp_path / "ds").rglob("*"):
        if p.is_file() and not p.name.startswith("."):
            assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask, p
        elif p.is_dir():
            assert stat.S_IMODE(p.stat().st_mode) == 0o777 & ~mask, p


def test_renames_are_made_durable_by_syncing_their_folders(tmp_path, make_trial, monkeypatch):
    """A rename is only on disk once its folder is synced: without that a power cut soon
    after a save could bring back the old file, or no trial folder, though its data was."""
    import os

    from graspstate.data.atomic import atomic_write_text

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc to name the synced descriptors")
    synced: list[Path] = []
    real_fsync = os.fsync

    def recording_fsync(fd):
        synced.append(Path(os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    atomic_write_text(tmp_path / "note.txt", "x")
    assert tmp_path in synced  # the folder, after the file itself
    assert synced.index(tmp_path) > max(i for i, p in enumerate(synced)
                                        if p.name.startswith(".note.txt."))
    synced.clear()
    ds = Dataset.create(tmp_path / "ds")
    trial = make_trial()
    ds.add_trials([trial])
    folder = tmp_path / "ds" / trial.object
    assert folder in synced  # the trial folder's rename into place
    assert synced.index(folder) > max(i for i, p in enumerate(synced)
                                      if p.name == "trial.json" or p.name.startswith(".trial"))


def test_copied_trial_folder_is_refused_not_loaded_under_the_wrong_id(tmp_path, make_trial):
    import shutil

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(trial_id="trial_01", annotate=False)])
    shutil.copytree(ds.trial_dir("rice_ball", "trial_01"), ds.trial_dir("rice_ball", "trial_02"))
    meta = ds.trial_dir("rice_ball", "trial_02") / "trial.json"
    with pytest.raises(InputError, match="does not match the folder name 'trial_02'") as exc:
        ds.load("rice_ball", "trial_02")
    assert exc.value.file == str(meta)
    assert exc.value.field == "trial_id" and exc.value.value == "trial_01"
    with pytest.raises(InputError, match="trial_id='trial_01'"):
        ds.add_annotation("rice_ball", "trial_02", Annotation(1.0, 2.0, "supervisor:x:y", "m"))
    assert ds.annotations("rice_ball", "trial_01") == []
    # The object folder is checked too.
    shutil.copytree(ds.root / "rice_ball", ds.root / "sushi")
    with pytest.raises(InputError, match="object='rice_ball': does not match the folder name"):
        ds.load("sushi", "trial_01")


def _drop_key(key):
    def edit(folder):
        meta = folder / "trial.json"
        doc = json.loads(meta.read_text())
        del doc[key]
        meta.write_text(json.dumps(doc))
    return edit


def _write(name, data):
    return lambda folder: (folder / name).write_bytes(data)


def _truncate_npz(folder):
    path = folder / "samples.npz"
    path.write_bytes(path.read_bytes()[:200])


def _resave(**edits):
    """Rewrite samples.npz with some arrays changed, as another tool might write it."""
    def edit(folder):
        with np.load(folder / "samples.npz") as npz:
            arrays = {k: npz[k] for k in npz.files}
        for key, fn in edits.items():
            arrays[key] = fn(arrays[key])
        np.savez(folder / "samples.npz", **arrays)
    return edit


def _npy_not_npz(folder):
    np.save(folder / "x.npy", np.zeros(3))
    (folder / "x.npy").replace(folder / "samples.npz")


BROKEN_TRIALS = [
    ("missing tactile_units", _drop_key("tactile_units"), "trial.json",
     "tactile_units: missing field"),
    ("missing force_steps_N", _drop_key("force_steps_N"), "trial.json",
     "force_steps_N: missing field"),
    ("missing samples.npz", lambda f: (f / "samples.npz").unlink(), "samples.npz",
     "missing file"),
    ("garbage samples.npz", _write("samples.npz", b"not a zip file at all"), "samples.npz",
     "not a readable .npz archive"),
    ("truncated samples.npz", _truncate_npz, "samples.npz", "not a readable .npz archive"),
    ("zip without npy inside", _write("samples.npz", b"PK\x05\x06" + b"\0" * 18),
     "samples.npz", "missing array"),
    ("single .npy as samples.npz", _npy_not_npz, "samples.npz",
     r"not a readable .npz archive \(a single .npy array\)"),
    ("non-UTF-8 trial.json", _write("trial.json", b'{"object": "r\xe9"}'), "trial.json",
     "byte_offset=13: not UTF-8"),
    ("fractional step", _resave(step=lambda a: a + 0.5), "samples.npz",
     r"step=0\.5: must be whole numbers \(sample 0\)"),
    ("text time_s", _resave(time_s=lambda a: a.astype(str)), "samples.npz",
     "time_s='<U.*must hold real numbers"),
    ("annotations not a list", _write("annotations.json",
                                      b'{"format_version": 1, "annotations": 5}'),
     "annotations.json", "annotations=5: must be a JSON list"),
    # json keeps the last of repeated keys: a hand edit that added a second t_grasp_s
    # would silently have become the label
    ("repeated key in annotations.json",
     _write("annotations.json", b'{"format": "graspstate-annotations", "format_version": 1, '
            b'"annotations": [{"t_grasp_s": 3.2, "t_deform_s": 8.1, "t_grasp_s": 4.0, '
            b'"source": "human"}]}'),
     "annotations.json", r"t_grasp_s: given twice in one JSON object \(3.2 and 4.0\)"),
    ("repeated key in trial.json", _write("trial.json", b'{"object": "rice_ball", '
                                                         b'"object": "sandwich"}'),
     "trial.json", r'object: given twice in one JSON object \("rice_ball" and "sandwich"\)'),
]


@pytest.mark.parametrize(("name", "edit", "file", "message"), BROKEN_TRIALS,
                         ids=[b[0] for b in BROKEN_TRIALS])
def test_broken_trial_files_give_one_named_error_line(tmp_path, make_trial, capsys, name,
                                                      edit, file, message):
    from graspstate.cli import main

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    folder = ds.trial_dir("rice_ball", "trial_01")
    edit(folder)
    with pytest.raises(InputError, match=message) as exc:
        ds.load("rice_ball", "trial_01")
    assert exc.value.file == str(folder / file)
    assert main(["dataset", "info", str(ds.root)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and err.count("\n") == 0 and file in err


# ------------------------------------------------- Dataset.writing: cleanup on failure
class _Boom(Exception):
    pass


def test_writing_removes_a_brand_new_dataset_folder_when_the_block_fails(tmp_path):
    root = tmp_path / "new" / "ds"
    with pytest.raises(_Boom), Dataset.writing(root) as ds:
        assert (ds.root / "dataset.json").is_file()
        raise _Boom
    assert not root.exists() and (tmp_path / "new").is_dir()


def test_writing_keeps_a_folder_that_held_only_dot_files(tmp_path):
    root = tmp_path / "ds"
    (root / ".git").mkdir(parents=True)
    (root / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (root / ".gitattributes").write_text("*.npz filter=lfs\n")
    with pytest.raises(_Boom), Dataset.writing(root):
        raise _Boom
    assert sorted(p.name for p in root.iterdir()) == [".git", ".gitattributes"]
    assert (root / ".git" / "HEAD").read_text() == "ref: refs/heads/main\n"


def test_writing_never_removes_trials_saved_before_the_failure(tmp_path, make_trial):
    root = tmp_path / "runs"
    with pytest.raises(KeyboardInterrupt), Dataset.writing(root) as ds:
        ds.add_trials([make_trial(trial_id="trial_01")])
        raise KeyboardInterrupt  # e.g. Ctrl-C while the figure is drawn
    assert Dataset(root).trial_ids("rice_ball") == ["trial_01"]


def test_writing_keeps_trials_another_writer_added_meanwhile(tmp_path, make_trial):
    root = tmp_path / "runs"
    with pytest.raises(_Boom), Dataset.writing(root):
        Dataset(root).add_trials([make_trial(trial_id="theirs")])  # another process's trial
        raise _Boom
    assert Dataset(root).trial_ids("rice_ball") == ["theirs"]


def test_writing_waits_for_a_writer_holding_the_dataset_lock(tmp_path, make_trial):
    import threading
    import time

    from graspstate.data.atomic import file_lock

    root = tmp_path / "runs"
    locked, done = threading.Event(), threading.Event()

    def other_writer() -> None:  # an add_trials of another process, mid-way
        with file_lock(root / ".lock"):
            locked.set()
            time.sleep(0.3)
            trial = root / "rice_ball" / "theirs"
            trial.mkdir(parents=True)
            (trial / "trial.json").write_text("{}")
        done.set()

    with pytest.raises(_Boom), Dataset.writing(root):
        thread = threading.Thread(target=other_writer)
        thread.start()
        assert locked.wait(5)
        raise _Boom
    thread.join()
    assert done.is_set()
    assert (root / "dataset.json").is_file() and (root / "rice_ball" / "theirs").is_dir()


def test_writing_leaves_an_existing_dataset_alone(tmp_path, make_trial):
    root = tmp_path / "ds"
    Dataset.create(root)
    with pytest.raises(_Boom), Dataset.writing(root):
        raise _Boom
    assert (root / "dataset.json").is_file()
    with Dataset.writing(root) as ds:
        ds.add_trials([make_trial()])
    assert Dataset(root).trial_ids("rice_ball") == ["trial_01"]


def test_writing_never_deletes_other_files_of_a_new_folder(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(_Boom), Dataset.writing(root):
        (root / ".notes").write_text("someone else's")
        raise _Boom
    assert [p.name for p in root.iterdir()] == [".notes"]


# ------------------------------------------- two processes, one dataset (review 2026-12)
def test_a_failed_import_does_not_unmake_a_dataset_another_import_is_filling(tmp_path,
                                                                             make_trial):
    """Two imports started together into a new dataset: the first made dataset.json, the
    second opened it; the first failed and removed dataset.json while the second was still
    reading its logs. The second's trials then landed in a folder that was no longer a
    dataset, which neither Dataset() nor another import would open again."""
    root = tmp_path / "ds"
    with pytest.raises(_Boom), Dataset.writing(root):      # import 1: creates, then fails
        with Dataset.writing(root) as theirs:              # import 2, still reading its logs
            pass
        raise _Boom
    theirs.add_trials([make_trial()])                      # import 2 adds its trial
    assert Dataset(root).trial_ids("rice_ball") == ["trial_01"]


def test_two_imports_creating_one_dataset_at_once_both_open_it(tmp_path, monkeypatch):
    """The other process writes dataset.json between this one's two looks at the folder:
    that is the dataset being made, not 'a folder that is not empty and not a dataset'."""
    root = tmp_path / "ds"
    meta = root / "dataset.json"
    real_exists = Path.exists
    raced = []

    def exists(self, *args, **kwargs):
        if self == meta and not raced:
            raced.append(True)
            Dataset.create(root)  # the other import, just now
            return False
        return real_exists(self, *args, **kwargs)

    monkeypatch.setattr(Path, "exists", exists)
    assert Dataset.create(root).root == root and raced


def test_a_folder_in_the_way_of_a_new_trial_is_named(tmp_path, make_trial):
    """DS/<object>/<trial_id>/ exists without trial.json (a trial folder whose trial.json was
    deleted, a copy cut short): one named error, not an OSError traceback."""
    ds = Dataset.create(tmp_path / "ds")
    folder = ds.trial_dir("rice_ball", "trial_01")
    folder.mkdir(parents=True)
    (folder / "camera.mp4").write_bytes(b"someone's video")
    with pytest.raises(InputError, match="not a trial") as exc:
        ds.add_trials([make_trial()])
    assert exc.value.file == str(folder) and exc.value.field == "trial_id"
    assert sorted(p.name for p in folder.iterdir()) == ["camera.mp4"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".stage")]


def test_the_newest_human_annotation_is_newest_in_time_not_in_spelling(tmp_path, make_trial):
    """Annotations were ordered by their created_at strings: a correction made at 12:30 UTC
    lost to an earlier one written as 21:00+09:00 (12:00 UTC) by a script using the API."""
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(annotate=False)])
    ds.add_annotation("rice_ball", "trial_01", Annotation(
        1.0, 2.0, "human", "tokyo", created_at="2026-03-01T21:00:00+09:00"))
    ds.add_annotation("rice_ball", "trial_01", Annotation(
        3.0, 4.0, "human", "corrector", created_at="2026-03-01T12:30:00Z"))
    assert ds.load("rice_ball", "trial_01").active_annotation.author == "corrector"


@pytest.mark.parametrize("when", ["yesterday", "2026-03-01T21:00:00", ""])
def test_add_annotation_refuses_a_created_at_that_cannot_be_ordered(tmp_path, make_trial,
                                                                     when):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    path = ds.trial_dir("rice_ball", "trial_01") / "annotations.json"
    before = path.read_bytes()
    with pytest.raises(InputError, match="UTC offset") as exc:
        ds.add_annotation("rice_ball", "trial_01",
                          Annotation(1.0, 2.0, "human", "me", created_at=when))
    assert (exc.value.file, exc.value.field) == (str(path), "annotation.created_at")
    assert path.read_bytes() == before


def test_a_process_killed_mid_write_leaves_the_old_annotations(tmp_path, make_trial):
    """The new annotations.json is complete on disk but the process dies before the rename:
    the human annotation already there is what every reader still sees."""
    import subprocess
    import sys

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    path = ds.trial_dir("rice_ball", "trial_01") / "annotations.json"
    before = path.read_bytes()
    script = (
        "import os, sys\n"
        "from graspstate.data import atomic\n"
        "from graspstate.data.store import Dataset\n"
        "from graspstate.data.trial import Annotation\n"
        "atomic.os.replace = lambda *a: os._exit(9)  # killed between write and rename\n"
        "Dataset(sys.argv[1]).add_annotation('rice_ball', 'trial_01',\n"
        "    Annotation(1.0, 2.0, 'supervisor:x:y', 'm'))\n")
    proc = subprocess.run([sys.executable, "-c", script, str(ds.root)], timeout=60)
    assert proc.returncode == 9
    assert path.read_bytes() == before
    trial = Dataset(ds.root).load("rice_ball", "trial_01")
    assert [a.source for a in trial.annotations] == ["human"]
    leftovers = [p.name for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    assert len(leftovers) == 1 and leftovers[0].startswith(".annotations.json.")
    ds.add_annotation("rice_ball", "trial_01", Annotation(1.0, 2.0, "supervisor:x:y", "m"))
    assert len(Dataset(ds.root).annotations("rice_ball", "trial_01")) == 2


@pytest.mark.parametrize("source", ["robot-person", "Human", "supervisor:gemini", 3])
def test_an_annotation_that_could_not_be_read_back_is_never_written(tmp_path, make_trial,
                                                                     source):
    # it was written, and every later load of the trial (and of its object) then failed
    from dataclasses import replace

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    path = ds.trial_dir("rice_ball", "trial_01") / "annotations.json"
    before = path.read_bytes()
    with pytest.raises(InputError, match=r"annotation\.source.*must be 'human' or"):
        ds.add_annotation("rice_ball", "trial_01", Annotation(1.0, 2.0, source, "me"))
    assert path.read_bytes() == before
    bad = make_trial(trial_id="trial_02")
    bad = replace(bad, annotations=[replace(bad.annotations[0], source=source)])
    with pytest.raises(InputError, match=r"trial_02.*annotation\.source"):
        ds.add_trials([bad])
    assert ds.trial_ids("rice_ball") == ["trial_01"]
    with pytest.raises(InputError, match=r"annotation\.meta"):
        ds.add_annotation("rice_ball", "trial_01",
                          Annotation(1.0, 2.0, "human", "me", meta=[1]))  # type: ignore[arg-type]
    assert len(list(ds.trials("rice_ball"))) == 1


def test_numpy_values_in_extra_are_stored_as_numbers_and_others_are_named(tmp_path,
                                                                          make_trial):
    ds = Dataset.create(tmp_path / "ds")
    trial = make_trial()
    trial.extra = {"temperature_C": np.float32(22.5), "run": np.int64(3),
                   "offsets": np.array([1.0, 2.0])}
    ds.add_trials([trial])  # was a bare TypeError from json
    assert ds.load("rice_ball", "trial_01").extra == {"temperature_C": 22.5, "run": 3,
                                                      "offsets": [1.0, 2.0]}
    bad = make_trial(trial_id="trial_02")
    bad.extra = {"where": Path("/tmp")}
    with pytest.raises(InputError, match=r"rice_ball/trial_02: extra: cannot be written as "
                                         r"JSON \(PosixPath is not JSON"):
        ds.add_trials([bad])
    assert ds.trial_ids("rice_ball") == ["trial_01"]


def test_an_annotation_meta_that_cannot_be_json_is_named(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial()])
    with pytest.raises(InputError, match=r"annotation\.meta: cannot be written as JSON"):
        ds.add_annotation("rice_ball", "trial_01",
                          Annotation(1.0, 2.0, "human", "me", meta={"refs": {"a"}}))
    assert len(ds.load("rice_ball", "trial_01").annotations) == 1
