import json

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
