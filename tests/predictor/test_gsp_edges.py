"""Predictor, parameter-file and model-file behaviour the other tests left unchecked (found by
a mutation audit)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from graspstate.errors import FormatVersionError, InputError
from graspstate.features import raw_step_features, step_times, trial_states
from graspstate.predictor.gsp import GraspStatePredictor, step_duration_s
from graspstate.predictor.params import check_params, load_params
from graspstate.predictor.ridge import decode_scores

SMALL = {"n_units": 100}


@pytest.fixture
def trials(make_trial):
    return [make_trial("cup", f"t{i}", seed=i, grasp_step=3 + i % 2, deform_step=9 - i % 3)
            for i in range(4)]


# ---------------------------------------------------------------- parameter file
def _write(tmp_path, obj):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(obj))
    return path


def test_a_file_of_another_format_is_not_read_as_parameters(tmp_path):
    path = _write(tmp_path, {"format": "graspstate-gsp-model", "format_version": 1,
                             **load_params(None)})
    with pytest.raises(InputError, match="not a GSP parameter file") as exc:
        load_params(path)
    assert exc.value.field == "format"


def test_a_parameter_file_without_format_version_is_refused(tmp_path):
    path = _write(tmp_path, dict(load_params(None)))
    with pytest.raises(FormatVersionError, match="format_version=None"):
        load_params(path)


@pytest.mark.parametrize(("change", "message"), [
    ({"n_units": 0}, r"n_units=0: must be >= 1"),
    ({"seed": -1}, r"seed=-1: must be >= 0"),
    # read as a connectivity, 1.5 would otherwise pass here and fail later in the ESN
    ({"sparsity": 1.5, "sparsity_meaning": "connectivity"}, r"sparsity=1\.5: must be in "
                                                             r"\[0\.0, 1\.0\]"),
    # 100 % of W zero
    ({"sparsity": 1.0, "sparsity_meaning": "fraction_zero"}, r"sparsity=1\.0: leaves W "
                                                              r"without connections"),
])
def test_out_of_range_parameters_are_refused_by_check_params(change, message):
    with pytest.raises(InputError, match=message):
        check_params({**load_params(None), **change})


def test_the_documented_closed_bounds_are_accepted():
    p = check_params({**load_params(None), "input_scaling": 0.0, "spectral_radius": 0.0,
                      "ridge": 0.0, "leak_rate": 1.0, "seed": 0, "n_units": 1,
                      "sparsity": 0.0, "input_connectivity": 1.0, "bias_scaling": 0.0})
    assert (p["input_scaling"], p["spectral_radius"], p["ridge"], p["leak_rate"]) == \
        (0.0, 0.0, 0.0, 1.0)


# ---------------------------------------------------------------- predictor
def test_a_one_step_trial_is_refused_for_training(trials, make_trial):
    one = make_trial("cup", "one", seed=3, n_steps=1, grasp_step=0, deform_step=0)
    with pytest.raises(InputError, match="needs at least 2 force steps"):
        GraspStatePredictor(**SMALL).fit("cup", [one])
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    coef = gsp.readout("cup").coef_.copy()
    with pytest.raises(InputError, match="needs at least 2 force steps"):
        gsp.partial_fit("cup", one)
    assert gsp.trial_ids("cup") == ["t0", "t1"]
    np.testing.assert_array_equal(gsp.readout("cup").coef_, coef)


def test_fit_features_refuses_short_or_mismatched_sequences(trials):
    raw, states = raw_step_features(trials[0]), trial_states(trials[0])
    gsp = GraspStatePredictor(**SMALL)
    for r, s in ((raw[:1], states[:1]), (raw, states[:-1])):
        with pytest.raises(ValueError, match=r"features \(K, 3\) with K >= 2 and K states"):
            gsp.fit_features("cup", [r], [s])


@pytest.mark.parametrize("shift", [-6.0, 6.0])
def test_streaming_ordinal_states_are_rounded_and_clipped_like_predict(trials, shift):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:3])
    gsp.readout("cup").intercept_ += shift  # outputs far below 0 or above 2
    gsp.use("cup")
    u = gsp.scaler("cup").transform(raw_step_features(trials[3]))
    states, scores = zip(*(gsp.step(u_t) for u_t in u), strict=True)
    np.testing.assert_array_equal(states, decode_scores(np.array(scores), "ordinal"))
    assert set(states) == ({0} if shift < 0 else {2})
    np.testing.assert_array_equal(states, gsp.predict(trials[3]))


def test_a_failed_partial_fit_leaves_the_object_as_it_was(trials, make_trial, monkeypatch):
    """Everything partial_fit added (trial, states, ladder, duration, refitted scaler) is
    taken back when solving fails, e.g. on Ctrl-C in the middle of the reservoir run."""
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    wide = make_trial("cup", "wide", seed=9, grasp_step=0, deform_step=5, dt=0.4)
    low, high = gsp.scaler("cup").low_.copy(), gsp.scaler("cup").high_.copy()
    coef = gsp.readout("cup").coef_.copy()
    before = (gsp.trial_ids("cup"), gsp.training_step_durations("cup"),
              gsp.training_ladder("cup"), len(gsp._entries()["cup"].raw),
              len(gsp._entries()["cup"].states))

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(gsp.esn_, "run_pair", interrupted)
    monkeypatch.setattr(gsp.esn_, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        gsp.partial_fit("cup", wide, refit_scaler=True)
    np.testing.assert_array_equal(gsp.scaler("cup").low_, low)
    np.testing.assert_array_equal(gsp.scaler("cup").high_, high)
    np.testing.assert_array_equal(gsp.readout("cup").coef_, coef)
    assert (gsp.trial_ids("cup"), gsp.training_step_durations("cup"),
            gsp.training_ladder("cup"), len(gsp._entries()["cup"].raw),
            len(gsp._entries()["cup"].states)) == before
    monkeypatch.undo()
    gsp.partial_fit("cup", wide, refit_scaler=True)  # and the trial can be added after all
    ref = GraspStatePredictor(**SMALL).fit("cup", [*trials[:2], wide])
    assert not (np.array_equal(ref.scaler("cup").low_, low)
                and np.array_equal(ref.scaler("cup").high_, high))  # the bounds did move
    np.testing.assert_allclose(gsp.readout("cup").coef_, ref.readout("cup").coef_, atol=1e-9)


def test_first_contact_counts_a_leading_finger_and_its_mirror():
    left_leads = np.column_stack([[0.0, 300.0, 900.0, 1400.0], [0.0, 0.0, 200.0, 1000.0],
                                  [0.1, 0.2, 0.3, 0.4]])
    states = np.array([0, 1, 1, 2])
    plain = GraspStatePredictor(**SMALL, mirror_fingers=False).fit_features(
        "cup", [left_leads], [states])
    assert plain.training_first_contact("cup") == {"left": 1, "right": 0, "both": 0}
    mirror = GraspStatePredictor(**SMALL, mirror_fingers=True).fit_features(
        "cup", [left_leads], [states])
    assert mirror.training_first_contact("cup") == {"left": 1, "right": 1, "both": 0}


def test_a_trial_is_predicted_with_its_own_objects_readout(trials, make_trial):
    """The docstring's order: ``obj``, else the trial's object, else the active one."""
    soft = [make_trial("bun", f"b{i}", seed=10 + i, grasp_step=1, deform_step=4)
            for i in range(3)]
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:3]).fit("bun", soft[:2])
    gsp.use("cup")
    own = gsp.predict_scores(soft[2], "bun")
    assert not np.allclose(own, gsp.predict_scores(soft[2], "cup"))
    np.testing.assert_array_equal(gsp.predict_scores(soft[2]), own)
    unknown = replace(soft[2], object="plate")  # an object without a readout: the active one
    np.testing.assert_array_equal(gsp.predict_scores(unknown), gsp.predict_scores(soft[2], "cup"))


def test_the_step_duration_is_the_median_time_between_steps(make_trial):
    trial = make_trial("cup", "t0", seed=1)  # 14 steps of 1 s
    trial.time_s[trial.step >= 10] += 3.0     # one step held 4 s
    gaps = np.diff(step_times(trial))
    assert sorted(set(np.round(gaps, 9))) == [1.0, 4.0]
    assert step_duration_s(trial) == pytest.approx(np.median(gaps)) == pytest.approx(1.0)


# ---------------------------------------------------------------- model file
def _saved(tmp_path, trials):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:3])
    gsp.save(tmp_path / "m")
    return gsp, tmp_path / "m"


def _edit_json(folder, edit):
    path = folder / "gsp.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))
    return path


def _tamper(folder, **arrays):
    """Replace arrays of a saved model, with a matching checksum in gsp.json."""
    path = folder / "gsp.npz"
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data.update(arrays)
    np.savez(path, **data)
    _edit_json(folder, lambda m: m.update(npz_sha256=hashlib.sha256(
        path.read_bytes()).hexdigest()))
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.mark.parametrize("version", [0, None, "1"])
def test_a_model_of_another_or_no_format_version_is_refused(tmp_path, trials, version):
    _, folder = _saved(tmp_path, trials)
    if version is None:
        _edit_json(folder, lambda m: m.pop("format_version"))
    else:
        _edit_json(folder, lambda m: m.update(format_version=version))
    with pytest.raises(FormatVersionError, match=r"format_version=.*retrain"):
        GraspStatePredictor.load(folder)


def test_a_json_of_another_format_is_not_loaded_as_a_model(tmp_path, trials):
    _, folder = _saved(tmp_path, trials)
    path = _edit_json(folder, lambda m: m.update(format="graspstate-gsp-params"))
    with pytest.raises(InputError, match=r"format='graspstate-gsp-params': not a GSP model "
                                         r"\(expected format") as exc:
        GraspStatePredictor.load(folder)
    assert exc.value.file == str(path)


def _indptr_short_end(a):
    p = a["W_indptr"].copy()
    p[-1] -= 1  # still non-decreasing: W would silently lose its last non-zero
    return p


def _indptr_dip(a):
    p = a["W_indptr"].copy()
    p[50] = p[52]  # starts at 0 and ends at nnz, but falls between rows 50 and 51
    assert p[51] < p[50]
    return p


@pytest.mark.parametrize(("name", "make", "message"), [
    ("W_indptr", _indptr_short_end, r"W_indptr: must rise from 0 to"),
    ("W_indptr", _indptr_dip, r"W_indptr: must rise from 0 to"),
    ("W_in", lambda a: np.where(np.arange(a["W_in"].size).reshape(a["W_in"].shape) == 7,
                                np.nan, a["W_in"]), r"W_in: holds non-finite"),
    ("obj0_lengths", lambda a: np.array([20, -6, 28]), r"obj0_lengths: has shape \(3,\), "
                                                       r"expected per-trial step counts"),
])
def test_more_tampered_model_arrays_are_refused(tmp_path, trials, name, make, message):
    _, folder = _saved(tmp_path, trials)
    with np.load(folder / "gsp.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    _tamper(folder, **{name: make(arrays)})
    with pytest.raises(InputError, match=message) as exc:
        GraspStatePredictor.load(folder)
    assert exc.value.file == str(folder / "gsp.npz")


def test_trial_ids_must_match_the_saved_trial_lengths(tmp_path, trials):
    _, folder = _saved(tmp_path, trials)
    _edit_json(folder, lambda m: m["objects"][0]["trial_ids"].pop())
    with pytest.raises(InputError, match=r"3 trial lengths for 2 trial ids"):
        GraspStatePredictor.load(folder)


@pytest.mark.parametrize(("edit", "field"), [
    (lambda o: o.update(n_samples_seen=-1), "objects[0].n_samples_seen"),
    (lambda o: o.update(force_steps_N=[[0.1, 0.1, 0.2]]), "objects[0].force_steps_N[0]"),
    (lambda o: o.update(step_duration_s=[float("inf")]), "objects[0].step_duration_s"),
])
def test_more_malformed_object_entries_name_the_field(tmp_path, trials, edit, field):
    _, folder = _saved(tmp_path, trials)
    path = _edit_json(folder, lambda m: edit(m["objects"][0]))
    with pytest.raises(InputError) as exc:
        GraspStatePredictor.load(folder)
    assert (exc.value.file, exc.value.field) == (str(path), field)
