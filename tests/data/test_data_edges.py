"""Trial, store, CSV and XELA checks that no other test pinned down (found by a mutation
audit: each test fails on a small plausible bug in the code)."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from graspstate.data import store
from graspstate.data.atomic import atomic_write, atomic_write_text
from graspstate.data.camera import write_mp4
from graspstate.data.csv_io import SIGNAL_COLUMNS, export_trial, import_csv, read_trial_folder
from graspstate.data.store import Dataset
from graspstate.data.trial import (
    Annotation,
    Trial,
    check_force_scale,
    check_name,
    trials_equal,
)
from graspstate.data.xela import XELA_COLUMNS, read_xela_log, xela_trial
from graspstate.errors import InputError

MACHINE = "supervisor:heuristic:frames-v4"


# ----------------------------------------------------------------- the trial
def test_an_annotation_with_grasp_and_deformation_at_the_same_time_is_valid(tmp_path,
                                                                           make_trial):
    """0 <= t_grasp <= t_deform: equal times (no appropriate step at all) are allowed."""
    trial = make_trial(annotate=False)
    t = float(trial.time_s[20])
    trial.annotations = [Annotation(t, t, "human", "me")]
    trial.validate()
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([trial])
    ds.add_annotation("rice_ball", "trial_01", Annotation(t, t, MACHINE, "m"))
    assert [(a.t_grasp_s, a.t_deform_s) for a in ds.load("rice_ball", "trial_01").annotations] \
        == [(t, t), (t, t)]


def test_a_step_beyond_the_force_steps_is_refused(make_trial):
    trial = make_trial(n_steps=14)
    trial.force_steps_N = trial.force_steps_N[:13]      # steps 0..13 but 13 forces
    with pytest.raises(InputError, match=r"more steps than force_steps_N \(13\)") as exc:
        trial.validate()
    assert exc.value.field == "step" and exc.value.value == 13
    trial.force_steps_N = (*trial.force_steps_N, 1.4)
    trial.validate()


def test_a_negative_first_time_is_refused(make_trial):
    trial = make_trial()
    trial.time_s = trial.time_s - 0.5                    # first sample at -0.3 s
    with pytest.raises(InputError, match="times start at 0 or later") as exc:
        trial.validate()
    assert exc.value.field == "time_s"


@pytest.mark.parametrize("steps", [(0.1, 0.1, 0.2), (0.1, 0.3, 0.2), (0.0, 0.1), (-0.1, 0.1)],
                         ids=["repeated", "decreasing", "zero", "negative"])
def test_force_steps_must_be_positive_and_strictly_increasing(make_trial, steps):
    trial = make_trial(n_steps=2, annotate=False)
    trial.force_steps_N = steps
    with pytest.raises(InputError, match="positive, finite and strictly increasing") as exc:
        trial.validate()
    assert exc.value.field == "force_steps_N"


@pytest.mark.parametrize("value", [True, False])
def test_an_annotation_time_that_is_a_boolean_is_refused(value):
    doc = {"t_grasp_s": value, "t_deform_s": 2.0, "source": "human", "author": "me",
           "created_at": "2026-01-01T00:00:00+00:00"}
    with pytest.raises(InputError, match="must be a number") as exc:
        Annotation.from_json(doc)
    assert exc.value.field == "annotation.t_grasp_s"


@pytest.mark.parametrize("name", [".hidden", "-rf", "_x", ".stage-trial_01-abc"])
def test_a_name_must_start_with_a_letter_or_digit(name):
    """A trial id like ``.stage-...`` would be hidden by the store (it is a staging folder's
    name); one starting with '-' reads as a command-line option."""
    with pytest.raises(InputError, match="starting with a letter or digit"):
        check_name(name, None, "trial_id")
    check_name("a" + name, None, "trial_id")


# -------------------------------------------------------- force-scale check
def _ladder_trial(ladder: tuple[float, ...], settled: np.ndarray) -> Trial:
    """One sample per step holding the given settled force."""
    k = len(ladder)
    return Trial(object="box", trial_id="t", time_s=np.arange(1, k + 1) * 1.0,
                 force_N=np.asarray(settled, dtype=np.float64), step=np.arange(k),
                 tactile=np.full((k, 2, 16, 3), 37400.0), force_steps_N=ladder)


def test_two_steps_in_contact_are_enough_to_judge_the_force_scale():
    ladder = tuple(round(0.1 * (k + 1), 1) for k in range(14))
    settled = np.zeros(14)
    settled[12:] = 1000.0 * np.asarray(ladder[12:])     # in mN, touching at step 12
    with pytest.raises(InputError, match="in mN"):
        check_force_scale(_ladder_trial(ladder, settled), None)
    settled[12] = 0.0                                   # one step in contact: not judged
    check_force_scale(_ladder_trial(ladder, settled), None)


def test_one_spiking_step_does_not_make_the_force_look_like_other_units():
    """The median of settled over commanded: one step reading 20 times its command (a
    spike at its last sample) leaves the ratio at 1."""
    ladder = tuple(round(0.1 * (k + 1), 1) for k in range(14))
    settled = np.asarray(ladder) * 1.0
    settled[5] *= 20.0
    check_force_scale(_ladder_trial(ladder, settled), None)


@pytest.mark.parametrize("ratio", [0.55, 1.8])
def test_a_force_exactly_at_a_ratio_limit_is_accepted(ratio):
    # on a ladder of powers of two the ratios below are exactly ``ratio``
    ladder = (0.5, 1.0, 2.0, 4.0)
    settled = ratio * np.asarray(ladder)
    assert np.all(settled / np.asarray(ladder) == ratio)
    check_force_scale(_ladder_trial(ladder, settled), None)
    with pytest.raises(InputError, match="times their commanded force_steps_N"):
        check_force_scale(_ladder_trial(ladder, settled * (1.01 if ratio > 1 else 0.99)), None)


# ------------------------------------------------------------------ the store
def test_a_batch_whose_second_rename_fails_leaves_no_trial(tmp_path, make_trial, monkeypatch):
    ds = Dataset.create(tmp_path / "ds")
    real_rename = os.rename

    def rename(src, dst):
        if Path(src).name.startswith(".stage-trial_02-"):
            raise OSError(28, "No space left on device")
        return real_rename(src, dst)

    monkeypatch.setattr(store.os, "rename", rename)
    with pytest.raises(OSError):
        ds.add_trials([make_trial(trial_id="trial_01"), make_trial(trial_id="trial_02")])
    monkeypatch.undo()
    assert ds.trial_ids("rice_ball") == []
    assert not (tmp_path / "ds" / "rice_ball").exists()


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temp_file(tmp_path):
    path = tmp_path / "annotations.json"
    atomic_write_text(path, "old\n")

    def half_then_fail(fh):
        fh.write(b"new, half written")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        atomic_write(path, half_then_fail)
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["annotations.json"]


# ------------------------------------------------------------------------ CSV
def _meta(folder: Path) -> dict:
    return json.loads((folder / "trial.json").read_text())


def test_export_writes_only_the_human_annotation(tmp_path, make_trial):
    """The interchange format has one annotation, imported as human: a machine label
    exported there would come back as a person's."""
    machine = Annotation(1.0, 2.0, MACHINE, "graspstate-sg",
                         created_at="2999-01-01T00:00:00+00:00")
    both = make_trial(trial_id="t1")
    both.annotations = [*both.annotations, machine]
    only_machine = make_trial(trial_id="t2", annotate=False)
    only_machine.annotations = [machine]
    out = tmp_path / "out"
    assert _meta(export_trial(both, out))["annotation"]["author"] == "tester"
    assert "annotation" not in _meta(export_trial(only_machine, out))
    back = {t.trial_id: t for t in import_csv(out, tmp_path / "ds")}
    assert back["t2"].annotations == []
    assert [a.author for a in back["t1"].annotations] == ["tester"]


def test_the_reasoning_of_the_human_annotation_survives_export_and_import(tmp_path,
                                                                          make_trial):
    trial = make_trial()
    trial.annotations = [replace(trial.annotations[0], reasoning="dent at 00:02.1")]
    folder = export_trial(trial, tmp_path / "out")
    assert read_trial_folder(folder).human_annotation.reasoning == "dent at 00:02.1"


def test_export_then_import_gives_the_original_trial_bit_for_bit(tmp_path, make_trial):
    trial = make_trial(seed=4)
    trial.time_s = trial.time_s + 1e-9 * np.arange(trial.n_samples)  # 17 digits matter
    trial.validate()
    back = read_trial_folder(export_trial(trial, tmp_path / "out"))
    assert trials_equal(trial, back, compare_created_at=False)


def test_a_boot_time_clock_is_refused(tmp_path, make_trial):
    trial = make_trial()
    trial.time_s = trial.time_s + 5000.0                 # seconds since the robot booted
    folder = export_trial(trial, tmp_path / "out")
    with pytest.raises(InputError, match="after the trial's start") as exc:
        read_trial_folder(folder)
    assert exc.value.field == "time_s"


def test_a_camera_whose_frames_all_precede_the_samples_is_refused(tmp_path, make_trial):
    trial = make_trial()
    trial.time_s = trial.time_s + 10.0                   # samples 10.2 .. 24 s
    frames = [np.full((48, 64, 3), i, np.uint8) for i in range(3)]
    trial.camera_path = write_mp4(tmp_path / "cam.mp4", frames, [0.0, 0.5, 1.0])
    folder = export_trial(trial, tmp_path / "out")
    with pytest.raises(InputError, match="do not overlap") as exc:
        read_trial_folder(folder)
    assert exc.value.field == "frame_times"


def test_a_fractional_step_in_signals_csv_is_refused(tmp_path, make_trial):
    folder = export_trial(make_trial(), tmp_path / "out")
    path = folder / "signals.csv"
    lines = path.read_text().splitlines()
    cells = lines[7].split(",")                            # sample 5, step 1
    assert cells[SIGNAL_COLUMNS.index("step")] == "1"
    cells[SIGNAL_COLUMNS.index("step")] = "1.5"
    lines[7] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"step must be an integer 0\.\.K-1 \(row 8\)") as exc:
        read_trial_folder(folder)
    assert exc.value.value == 1.5


def test_an_empty_annotation_author_is_refused(tmp_path, make_trial):
    folder = export_trial(make_trial(), tmp_path / "out")
    doc = _meta(folder)
    doc["annotation"]["author"] = ""
    (folder / "trial.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="must be a non-empty string") as exc:
        read_trial_folder(folder)
    assert exc.value.field == "annotation.author"


# ----------------------------------------------------------------------- XELA
T0 = 1_700_000_000.0


def _write_log(path, n=40, time_col=None, seed=0, t0=T0, counts=None, dt=0.025):
    rng = np.random.default_rng(seed)
    data = 37400 + rng.normal(0, 2, (n, 48)) if counts is None else counts
    header = list(XELA_COLUMNS)
    if time_col:
        header = [time_col, *header]
        data = np.column_stack([t0 + np.arange(n) * dt, data])
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="", fmt="%.6f")
    return path


def _write_force(path, t, force, step=None):
    cols, header = [t, force], "time_s,force_N"
    if step is not None:
        cols, header = [*cols, step], header + ",step"
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="",
               fmt="%.17g")
    return path


def test_a_count_above_the_uint16_range_is_refused(tmp_path):
    counts = np.full((40, 48), 37400.0)
    counts[7, XELA_COLUMNS.index("txl2_y")] = 70000.0
    path = _write_log(tmp_path / "l.csv", counts=counts)
    with pytest.raises(InputError, match=r"outside the XELA range 0\.\.65535 \(row 9\)") as exc:
        read_xela_log(path)
    assert exc.value.field == "txl2_y" and exc.value.value == 70000.0


def test_a_taxel_that_drops_out_for_good_is_refused(tmp_path):
    """A fall by more than half the range (a taxel reading 0 from some row on) is refused as
    well as a rise."""
    counts = np.full((40, 48), 37400.0)
    counts[20:, XELA_COLUMNS.index("txl9_z")] = 0.0
    path = _write_log(tmp_path / "l.csv", counts=counts)
    with pytest.raises(InputError, match=r"jumps by -37400 counts from row 21 to row 22") as exc:
        read_xela_log(path)
    assert exc.value.field == "txl9_z"


def test_a_force_exactly_at_a_midpoint_has_not_passed_it(tmp_path):
    """The step is the number of midpoints *below* the running maximum: 0.5 N on the ladder
    0.25, 0.75, 1.25 N (midpoints 0.5, 1.0) is still step 0."""
    left = _write_log(tmp_path / "l.csv", n=120)
    right = _write_log(tmp_path / "r.csv", n=120, seed=1)
    t = np.arange(0, 3.0, 0.01)                          # 100 Hz; tactile rows at 40 Hz
    force = np.select([t < 0.5, t < 1.0, t < 2.0], [0.25, 0.5, 0.75], 1.25)
    log = _write_force(tmp_path / "force.csv", t, force)
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=log,
                       force_steps_N=(0.25, 0.75, 1.25))
    at_midpoint = (trial.time_s > 0.55) & (trial.time_s < 0.95)
    assert at_midpoint.any() and np.all(trial.step[at_midpoint] == 0)
    assert np.all(trial.step[(trial.time_s > 1.05) & (trial.time_s < 1.95)] == 1)


def test_a_rate_more_than_5_percent_off_the_time_column_is_refused(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")   # 40 Hz
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1)
    kw = {"object": "cup", "trial_id": "t", "commanded_ramp": True, "force_steps_N": (0.1, 0.2)}
    with pytest.raises(InputError, match=r"but rate_hz gives 43 Hz, more than 5% off"):
        xela_trial(left, right, rate_hz=43, **kw)        # 7.5 % off
    assert xela_trial(left, right, rate_hz=41.5, **kw).n_samples == 40   # 3.75 % off


def test_logs_more_than_half_a_sample_apart_are_refused(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")   # rows 25 ms apart
    late = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1, t0=T0 + 0.02)
    with pytest.raises(InputError, match=r"0\.02 s away .* paired by position"):
        xela_trial(left, late, object="cup", trial_id="t", commanded_ramp=True,
                   force_steps_N=(0.1, 0.2))


def test_a_little_noise_below_0_n_before_contact_is_no_negated_load_cell(tmp_path):
    """A ramp stopped in its first step whose load cell reads -0.005 N before contact: the
    force goes further above zero than below it, so it is imported (one step)."""
    left = _write_log(tmp_path / "l.csv", n=80)
    right = _write_log(tmp_path / "r.csv", n=80, seed=1)
    t = np.arange(0, 2.1, 0.01)
    force = np.where(t < 0.5, -0.005, 0.1)
    log = _write_force(tmp_path / "force.csv", t, force, step=np.zeros(t.size, int))
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=log,
                       force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert trial.n_steps == 1 and "reaches only 1 of the 4 force steps" in trial.notes


def test_a_step_column_beyond_the_force_steps_names_the_force_log(tmp_path):
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    t = np.asarray([0.0, 2.0, 4.0, 6.0, 8.0, 10.5])
    log = _write_force(tmp_path / "force.csv", t, np.asarray([0.1, 0.2, 0.3, 0.4, 0.5, 0.5]),
                       step=np.asarray([0, 1, 2, 3, 4, 4]))
    with pytest.raises(InputError, match=r"more steps than force_steps_N \(4\) \(row 6\)") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=log,
                   force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert (exc.value.file, exc.value.field) == (str(log), "step")
