"""GraspStatePredictor: training pairs, partial_fit == fit, streaming, registry, save/load."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspstate.errors import FormatVersionError, InputError
from graspstate.features import FeatureScaler, raw_step_features, trial_states
from graspstate.predictor.gsp import GraspStatePredictor, mirrored, next_step_pairs
from graspstate.predictor.ridge import RidgeReadout

SMALL = {"n_units": 100}                             # mirrored fingers: the default
PLAIN = {"n_units": 100, "mirror_fingers": False}    # the paper's training, recorded trials only


@pytest.fixture
def trials(make_trial):
    return [make_trial("cup", f"t{i}", seed=i, grasp_step=3 + i % 2, deform_step=9 - i % 3)
            for i in range(4)]


@pytest.mark.parametrize("mirror", [False, True])
def test_readout_is_trained_on_next_step_labels(trials, mirror):
    gsp = GraspStatePredictor(n_units=100, mirror_fingers=mirror).fit("cup", trials[:2])
    # rebuild the training set by hand: x_t with the label of step t + 1, t = 0..K-2, for
    # each trial and, with mirrored fingers, for each trial with u_L and u_R swapped
    raws = [raw_step_features(t) for t in trials[:2]]
    labels = [trial_states(t) for t in trials[:2]]
    if mirror:
        raws += [r[:, [1, 0, 2]] for r in raws]
        labels += labels
    scaler = FeatureScaler().fit(raws)
    np.testing.assert_array_equal(gsp.scaler("cup").high_, scaler.high_)
    X = [gsp.esn_.run(scaler.transform(r))[:-1] for r in raws]
    y = [s[1:] for s in labels]
    ref = RidgeReadout(gsp.ridge, gsp.encoding).fit(np.vstack(X), np.concatenate(y))
    np.testing.assert_allclose(gsp.readout("cup").coef_, ref.coef_, atol=1e-12)
    assert gsp.readout("cup").n_samples_seen_ == (4 if mirror else 2) * 13


@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
def test_fits_training_trials_and_predicts_held_out(trials, encoding):
    gsp = GraspStatePredictor(encoding=encoding).fit("cup", trials[:3])
    # the onset step differs between these trials while u before it is identical, so a
    # one-step-ahead readout cannot fit them all exactly
    for t in trials[:3]:
        truth, pred = next_step_pairs(gsp.predict(t), trial_states(t))
        assert np.mean(truth == pred) >= 0.9
    truth, pred = next_step_pairs(gsp.predict(trials[3]), trial_states(trials[3]))
    assert np.mean(truth == pred) >= 0.75


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_partial_fit_keeps_the_scaler_and_equals_fit_with_it(trials, dtype, mirror):
    params = {"n_units": 100, "mirror_fingers": mirror, "dtype": dtype}
    inc = GraspStatePredictor(**params)
    for t in trials:
        inc.partial_fit("cup", t)
    raw0 = raw_step_features(trials[0])
    first = FeatureScaler().fit([raw0, mirrored(raw0)] if mirror else [raw0])
    np.testing.assert_array_equal(inc.scaler("cup").high_, first.high_)
    batch = GraspStatePredictor(**params).fit("cup", trials, scaler=first)
    np.testing.assert_allclose(inc.readout("cup").coef_, batch.readout("cup").coef_, atol=1e-9)
    np.testing.assert_allclose(inc.readout("cup").intercept_, batch.readout("cup").intercept_,
                               atol=1e-9)
    assert inc.readout("cup").n_samples_seen_ == (8 if mirror else 4) * 13


def test_partial_fit_refitting_the_scaler_equals_fit(trials, make_trial):
    # a first trial spanning the widest range, so some later trials keep the scaler bounds
    wide = make_trial("cup", "wide", seed=9, grasp_step=0, deform_step=5)
    seq = [wide, *trials[:3]]
    batch = GraspStatePredictor(**SMALL).fit("cup", seq)
    inc = GraspStatePredictor(**SMALL)
    for t in seq:
        inc.partial_fit("cup", t, refit_scaler=True)
    np.testing.assert_allclose(inc.readout("cup").coef_, batch.readout("cup").coef_, atol=1e-9)
    np.testing.assert_allclose(inc.readout("cup").intercept_, batch.readout("cup").intercept_,
                               atol=1e-9)
    np.testing.assert_array_equal(inc.scaler("cup").low_, batch.scaler("cup").low_)
    assert inc.trial_ids("cup") == ["wide", "t0", "t1", "t2"]


def test_streaming_step_equals_batch_predict(trials):
    gsp = GraspStatePredictor(encoding="onehot").fit("cup", trials[:3])
    gsp.use("cup")
    u = gsp.scaler("cup").transform(raw_step_features(trials[3]))
    streamed = [gsp.step(u_t) for u_t in u]
    np.testing.assert_array_equal([s for s, _ in streamed], gsp.predict(trials[3]))
    np.testing.assert_allclose(np.array([sc for _, sc in streamed]),
                               gsp.predict_scores(trials[3]), atol=1e-12)
    gsp.reset()
    assert gsp.step(u[0])[0] == streamed[0][0]


@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1.5, -0.25, 812.0])
def test_a_step_input_outside_the_scaled_range_is_refused_and_leaves_the_state(
        trials, encoding, dtype, bad):
    # float32 raised ZeroDivisionError from the kernel; float64 put NaN into the state until
    # reset (ordinal: "cannot convert float NaN to integer"; onehot: state 0, NaN scores)
    gsp = GraspStatePredictor(**SMALL, encoding=encoding, dtype=dtype).fit("cup", trials[:3])
    gsp.use("cup")
    u = gsp.scaler("cup").transform(raw_step_features(trials[3]))
    ref = [gsp.step(u_t) for u_t in u[:3]]
    gsp.reset()
    gsp.step(u[0])
    before = gsp.state_
    # (812: a raw reading passed without the scaler)
    with pytest.raises(ValueError, match=r"u_t must be scaled features in \[0, 1\]"):
        gsp.step(np.array([u[1][0], bad, u[1][2]]))
    np.testing.assert_array_equal(gsp.state_, before)
    state, scores = gsp.step(u[1])
    assert state == ref[1][0]
    np.testing.assert_array_equal(scores, ref[1][1])


def test_objects_have_their_own_readouts_and_use_switches(trials, make_trial):
    soft = [make_trial("bun", f"b{i}", seed=10 + i, grasp_step=1, deform_step=4)
            for i in range(3)]
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:3]).fit("bun", soft)
    assert gsp.objects() == ["cup", "bun"]
    assert not np.allclose(gsp.readout("cup").coef_, gsp.readout("bun").coef_)
    u = gsp.scaler("bun").transform(raw_step_features(soft[0]))
    gsp.use("bun")
    bun_states = [gsp.step(x)[0] for x in u]
    assert bun_states == gsp.predict(soft[0]).tolist()
    gsp.use("cup")
    assert gsp.active_object_ == "cup"
    with pytest.raises(InputError, match="no readout"):
        gsp.use("sandwich")


def test_trial_without_annotation_is_an_input_error(make_trial):
    with pytest.raises(InputError, match="annotation"):
        GraspStatePredictor(**SMALL).fit("cup", [make_trial("cup", "t0", annotate=False)])


def test_step_needs_an_active_object():
    with pytest.raises(RuntimeError, match="use"):
        GraspStatePredictor(**SMALL).step(np.zeros(3))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_save_load_round_trip_without_pickle(tmp_path, trials, dtype):
    gsp = GraspStatePredictor(**SMALL, encoding="onehot", dtype=dtype).fit("cup", trials[:3])
    gsp.use("cup")
    gsp.save(tmp_path / "model")
    with np.load(tmp_path / "model" / "gsp.npz", allow_pickle=False) as npz:
        assert "W_data" in npz.files
    meta = json.loads((tmp_path / "model" / "gsp.json").read_text())
    assert meta["format_version"] == 1 and meta["params"]["encoding"] == "onehot"
    back = GraspStatePredictor.load(tmp_path / "model")
    assert back.active_object_ == "cup" and back.objects() == ["cup"]
    np.testing.assert_array_equal(back.esn_.W_.toarray(), gsp.esn_.W_.toarray())
    np.testing.assert_array_equal(back.predict(trials[3]), gsp.predict(trials[3]))
    np.testing.assert_allclose(back.predict_scores(trials[3]), gsp.predict_scores(trials[3]),
                               atol=1e-12)
    # training continues after loading and equals a fresh batch fit
    back.partial_fit("cup", trials[3])
    ref = GraspStatePredictor(**SMALL, encoding="onehot", dtype=dtype).fit(
        "cup", trials, scaler=gsp.scaler("cup"))
    np.testing.assert_allclose(back.readout("cup").coef_, ref.readout("cup").coef_, atol=1e-9)


def test_reservoir_settings_from_a_parameter_file_reach_the_esn_and_survive_saving(
        tmp_path, trials):
    from graspstate.predictor.params import load_params

    params = dict(load_params(None), n_units=200, input_connectivity=0.1, bias_scaling=0.0)
    gsp = GraspStatePredictor.from_params(params).fit("cup", trials[:3])
    w_in = gsp.esn_.W_in_
    assert 0.05 < np.count_nonzero(w_in) / w_in.size < 0.15     # Bernoulli, p = 0.1
    np.testing.assert_allclose(np.abs(w_in[w_in != 0]), 0.671, rtol=1e-6)
    assert not gsp.esn_.bias_.any()
    dense = GraspStatePredictor.from_params(dict(params, input_connectivity=1.0,
                                                 bias_scaling=1.0)).esn_
    assert np.count_nonzero(dense.W_in_) == dense.W_in_.size
    np.testing.assert_array_equal(np.abs(dense.bias_), 1.0)
    gsp.save(tmp_path / "m")
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.params() == gsp.params()
    assert (back.input_connectivity, back.bias_scaling) == (0.1, 0.0)
    np.testing.assert_array_equal(back.esn_.W_in_, w_in)
    np.testing.assert_array_equal(back.predict(trials[3]), gsp.predict(trials[3]))


def test_incompatible_version_fails_clearly(tmp_path, trials):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    meta["format_version"] = 99
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(FormatVersionError, match=r"format_version=99.*retrain"):
        GraspStatePredictor.load(tmp_path / "m")
    with pytest.raises(InputError, match="not a GSP model"):
        GraspStatePredictor.load(tmp_path)
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m2")
    meta_path = tmp_path / "m2" / "gsp.json"
    text = meta_path.read_text()
    meta_path.write_text(text.replace('"format":', '"format": "x", "format":', 1))
    with pytest.raises(InputError, match=r"gsp.json: format: given twice"):
        GraspStatePredictor.load(tmp_path / "m2")


def _tamper(folder, **arrays):
    """Replace arrays of a saved model, its gsp.json's checksum made to match (so the array
    checks, not the checksum, are what refuses the model)."""
    import hashlib

    path = folder / "gsp.npz"
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data.update(arrays)
    np.savez(path, **data)
    meta = json.loads((folder / "gsp.json").read_text())
    meta["npz_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (folder / "gsp.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(("name", "make", "message"), [
    ("obj0_coef", lambda a: a["obj0_coef"][:10], r"obj0_coef: has shape \(10, 1\)"),
    ("obj0_coef", lambda a: np.hstack([a["obj0_coef"]] * 3), r"expected \(100, 1\)"),
    ("obj0_intercept", lambda a: np.zeros(3), r"obj0_intercept: has shape \(3,\)"),
    ("obj0_raw", lambda a: a["obj0_raw"][:, :2], r"obj0_raw: has shape"),
    ("obj0_lengths", lambda a: a["obj0_lengths"] + 1, "obj0_lengths"),
    ("obj0_lengths", lambda a: np.array([10, 18, 14]), "states that go back"),
    ("obj0_states", lambda a: a["obj0_states"] + 3, "obj0_states"),
    ("obj0_coef", lambda a: np.full_like(a["obj0_coef"], np.nan), "non-finite"),
    # the reservoir: the kernels read W's column indices unchecked (an index past n read
    # outside the state vector, a large one crashed the process)
    ("W_indices", lambda a: np.where(np.arange(a["W_indices"].size) == 5, 100,
                                     a["W_indices"]), r"W_indices: column indices must be"),
    ("W_indices", lambda a: np.where(np.arange(a["W_indices"].size) == 5, -3,
                                     a["W_indices"]), r"W_indices: column indices must be"),
    ("W_indptr", lambda a: a["W_indptr"][::-1].copy(), r"W_indptr: must rise from 0"),
    ("W_indptr", lambda a: a["W_indptr"][:-1], r"W_indptr: has shape"),
    ("W_data", lambda a: np.full_like(a["W_data"], np.nan), r"W_data: holds non-finite"),
    ("W_in", lambda a: a["W_in"][:, :2], r"W_in: has shape \(100, 2\)"),
    ("W_in", lambda a: np.hstack([a["W_in"], a["W_in"][:, :1]]), r"W_in: has shape"),
    ("bias", lambda a: np.full_like(a["bias"], np.inf), r"bias: holds non-finite"),
    ("bias", lambda a: a["bias"][:10], r"bias: has shape \(10,\)"),
])
def test_tampered_model_arrays_are_refused_on_load(tmp_path, trials, name, make, message):
    # the streaming kernels do not bounds-check: a short coef read past its end (NaN)
    GraspStatePredictor(**SMALL).fit("cup", trials[:3]).save(tmp_path / "m")
    with np.load(tmp_path / "m" / "gsp.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    _tamper(tmp_path / "m", **{name: make(arrays)})
    with pytest.raises(InputError, match=message) as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(tmp_path / "m" / "gsp.npz")


@pytest.mark.parametrize(("content", "message"), [
    (lambda b: b[: len(b) // 2], "not a readable .npz archive"),
    (lambda b: b"", "not a readable .npz archive"),
    (lambda b: b"not an archive at all", "not a readable .npz archive"),
])
def test_a_truncated_or_foreign_npz_is_an_input_error(tmp_path, trials, content, message):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    npz = tmp_path / "m" / "gsp.npz"
    npz.write_bytes(content(npz.read_bytes()))
    with pytest.raises(InputError, match=message) as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(npz)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: m.update(objects=5), "objects: must be an array"),
    (lambda m: m.update(params=[1]), "params: must be an object"),
    (lambda m: m.update(esn="float32"), "esn: must be an object"),
    (lambda m: m["objects"][0].pop("name"), r"objects\[0\]: must be an object with a"),
    (lambda m: m["objects"][0].update(name=3), r"objects\[0\]: must be an object with a"),
    (lambda m: m["objects"].append(dict(m["objects"][0])), r"objects\[1\]\.name.*twice"),
    (lambda m: m["objects"][0].update(n_samples_seen="x"), r"n_samples_seen='x'"),
    (lambda m: m["objects"][0].update(trial_ids=None), r"objects\[0\]\.trial_ids"),
    (lambda m: m["objects"][0].update(scaler=[0, 1]), r"objects\[0\]\.scaler"),
])
def test_a_malformed_model_json_is_an_input_error(tmp_path, trials, edit, message):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    edit(meta)
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError, match=message) as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(meta_path)
    meta_path.write_bytes(b"\xff\xfe not text")
    with pytest.raises(InputError, match="not UTF-8"):
        GraspStatePredictor.load(tmp_path / "m")


def test_a_bad_scaler_in_the_model_json_is_refused(tmp_path, trials):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    meta["objects"][0]["scaler"]["low"] = [0.0, 0.0]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError, match=r"objects\[0\]\.scaler.*3 values"):
        GraspStatePredictor.load(tmp_path / "m")


def test_a_shared_reservoir_must_match_the_hyperparameters(tmp_path, trials):
    from graspstate.predictor.esn import EchoStateNetwork

    other = EchoStateNetwork(n_units=100, leak_rate=0.3)
    with pytest.raises(ValueError, match=r"leak_rate: predictor 0\.808, reservoir 0\.3"):
        GraspStatePredictor(**SMALL, esn=other)
    with pytest.raises(ValueError, match=r"n_units: predictor 628, reservoir 100"):
        GraspStatePredictor(esn=other)
    same = EchoStateNetwork(n_units=100, dtype=np.float32)
    gsp = GraspStatePredictor(**SMALL, esn=same).fit("cup", trials[:3])
    gsp.save(tmp_path / "m")
    back = GraspStatePredictor.load(tmp_path / "m")
    np.testing.assert_array_equal(back.predict(trials[3]), gsp.predict(trials[3]))


def test_a_model_saved_before_mirror_fingers_existed_loads_unmirrored(tmp_path, trials):
    """Such a model was trained on the recorded trials only; a later partial_fit must do the
    same, so a missing key reads as false (not the new default)."""
    GraspStatePredictor(**PLAIN).fit("cup", trials[:3]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    del meta["params"]["mirror_fingers"]
    meta_path.write_text(json.dumps(meta))
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.mirror_fingers is False
    back.partial_fit("cup", trials[3])
    ref = GraspStatePredictor(**PLAIN).fit("cup", trials, scaler=back.scaler("cup"))
    np.testing.assert_allclose(back.readout("cup").coef_, ref.readout("cup").coef_, atol=1e-9)


def test_from_params_uses_the_file_values():
    gsp = GraspStatePredictor.from_params({**GraspStatePredictor().params(), "n_units": 50,
                                           "sparsity_meaning": "connectivity"})
    assert gsp.esn_.W_.shape == (50, 50)
    assert gsp.esn_.W_.nnz == round(0.816 * 2500)


def test_use_warms_up_so_the_first_step_matches(trials):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    gsp.use("cup")
    u = gsp.scaler("cup").transform(raw_step_features(trials[2]))
    first = gsp.step(u[0])
    gsp.reset()
    assert gsp.step(u[0])[0] == first[0]
    np.testing.assert_array_equal(gsp.state_, gsp.esn_.run(u[:1])[0])


def _mirror_trial(t):
    """The same trial with the fingertips swapped (what a mirrored placement records)."""
    import copy

    m = copy.copy(t)
    m.tactile = t.tactile[:, ::-1].copy()
    m.trial_id = f"{t.trial_id}-mirror"
    return m


def test_mirror_fingers_equals_fitting_on_the_swapped_trials_too(trials):
    assert GraspStatePredictor().mirror_fingers is True  # the default
    mirror = GraspStatePredictor(**SMALL).fit("cup", trials[:3])
    swapped = [_mirror_trial(t) for t in trials[:3]]
    by_hand = GraspStatePredictor(**PLAIN).fit("cup", [*trials[:3], *swapped])
    np.testing.assert_array_equal(mirror.scaler("cup").low_, by_hand.scaler("cup").low_)
    np.testing.assert_array_equal(mirror.scaler("cup").high_, by_hand.scaler("cup").high_)
    np.testing.assert_allclose(mirror.readout("cup").coef_, by_hand.readout("cup").coef_,
                               atol=1e-12)
    assert mirror.readout("cup").n_samples_seen_ == 2 * 3 * 13
    assert mirror.trial_ids("cup") == [t.trial_id for t in trials[:3]]  # recorded ones only
    # the scaler treats both fingers alike, and a mirrored trial is no longer unseen
    np.testing.assert_array_equal(mirror.scaler("cup").high_[:2],
                                  mirror.scaler("cup").high_[1::-1])
    plain = GraspStatePredictor(**PLAIN).fit("cup", trials[:3])
    assert not np.allclose(plain.readout("cup").coef_, mirror.readout("cup").coef_)


def test_training_first_contact_counts_each_trial_and_with_mirrors_its_mirror(tmp_path,
                                                                             trials):
    from graspstate.features import first_contact_finger, raw_step_features

    fingers = [first_contact_finger(raw_step_features(t)) for t in trials[:3]]
    plain = GraspStatePredictor(**PLAIN).fit("cup", trials[:3])
    expected = {f: fingers.count(f) for f in ("left", "right", "both")}
    assert plain.training_first_contact("cup") == expected
    swapped = [_mirror_trial(t) for t in trials[:3]]
    both = GraspStatePredictor(**PLAIN).fit("cup", [*trials[:3], *swapped])
    mirror = GraspStatePredictor(**SMALL, mirror_fingers=True).fit("cup", trials[:3])
    assert mirror.training_first_contact("cup") == both.training_first_contact("cup")
    assert mirror.training_first_contact("cup")["left"] == \
        mirror.training_first_contact("cup")["right"]
    plain.save(tmp_path / "m")   # kept with the model: the stored raw step features
    assert GraspStatePredictor.load(tmp_path / "m").training_first_contact("cup") == expected


def test_mirror_fingers_partial_fit_and_save_load_equal_batch_fit(tmp_path, trials):
    inc = GraspStatePredictor(**SMALL, mirror_fingers=True)
    for t in trials[:3]:
        inc.partial_fit("cup", t)
    batch = GraspStatePredictor(**SMALL, mirror_fingers=True).fit(
        "cup", trials[:3], scaler=inc.scaler("cup"))
    np.testing.assert_allclose(inc.readout("cup").coef_, batch.readout("cup").coef_, atol=1e-9)
    inc.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "gsp.json").read_text())
    assert meta["params"]["mirror_fingers"] is True
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.mirror_fingers is True
    back.partial_fit("cup", trials[3])
    ref = GraspStatePredictor(**SMALL, mirror_fingers=True).fit(
        "cup", trials, scaler=inc.scaler("cup"))
    np.testing.assert_allclose(back.readout("cup").coef_, ref.readout("cup").coef_, atol=1e-9)


# ------------------------------------------------------------------ review fixes
def test_a_default_float32_model_loads_identically(tmp_path, trials):
    """The default model (628 units, float32: the perm layout on AVX-512 hosts) predicts the
    same scores after saving and loading, and a partial_fit continues as on the original (the
    loaded readout refits from the stored trials, the original extends its factor: equal to
    rounding). The built reservoir's perm slots were float32(W / s) * float32(s), rounded
    twice, the loaded one's float32(W): scores 4e-7 apart, the readout after a partial_fit
    6e-5 apart."""
    gsp = GraspStatePredictor().fit("cup", trials[:3])
    gsp.save(tmp_path / "m")
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.esn_.layout_ == gsp.esn_.layout_
    np.testing.assert_array_equal(back.predict_scores(trials[3]), gsp.predict_scores(trials[3]))
    gsp.partial_fit("cup", trials[3])
    back.partial_fit("cup", trials[3])
    np.testing.assert_allclose(back.readout("cup").coef_, gsp.readout("cup").coef_, rtol=0,
                               atol=1e-9)


def test_step_takes_a_list_or_tuple_and_names_a_wrong_length(trials):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:3])
    gsp.use("cup")
    u = gsp.scaler("cup").transform(raw_step_features(trials[3]))[2]
    ref = gsp.step(u)
    for form in (list(u), tuple(u)):  # AttributeError: 'list' object has no attribute 'dtype'
        gsp.reset()
        state, scores = gsp.step(form)
        assert state == ref[0]
        np.testing.assert_array_equal(scores, ref[1])
    before = gsp.state_
    with pytest.raises(ValueError, match=r"u_t must have 3 values \(left, right, force\), got 2"):
        gsp.step(u[:2])
    np.testing.assert_array_equal(gsp.state_, before)


@pytest.mark.parametrize(("edit", "field"), [
    # the reservoir block: a ValueError without a file, or blamed on gsp.npz
    (lambda m: m["esn"].update(bias_scaling=0.5), "esn.bias_scaling"),
    (lambda m: m["esn"].update(input_connectivity="x"), "esn.input_connectivity"),
    (lambda m: m["esn"].update(layout="weird"), "esn.layout"),
    # an active object the model does not have was dropped without a word
    (lambda m: m.update(active_object="bun"), "active_object"),
    (lambda m: m.update(active_object=5), "active_object"),
    # a scaler without its bounds was blamed on gsp.npz
    (lambda m: m["objects"][0]["scaler"].pop("low"), "objects[0].scaler"),
])
def test_an_edited_model_json_names_gsp_json_and_the_field(tmp_path, trials, edit, field):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    gsp.use("cup")
    gsp.save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    edit(meta)
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError) as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(meta_path)
    assert exc.value.field == field


def test_arrays_of_another_save_are_refused(tmp_path, trials):
    """gsp.npz is written before gsp.json: a re-save stopped between the two (or an edited
    gsp.npz) left a gsp.json beside arrays it does not describe, which loaded silently as a
    model that is neither save (the first's scaler and trial ids, the second's readout)."""
    GraspStatePredictor(**SMALL).fit("cup", trials[:3]).save(tmp_path / "a")
    GraspStatePredictor(**SMALL).fit("cup", trials[1:4]).save(tmp_path / "b")
    (tmp_path / "a" / "gsp.npz").write_bytes((tmp_path / "b" / "gsp.npz").read_bytes())
    with pytest.raises(InputError, match=r"not the arrays this gsp\.json was saved with") as exc:
        GraspStatePredictor.load(tmp_path / "a")
    assert exc.value.file == str(tmp_path / "a" / "gsp.npz")
    # a model saved before the checksum existed still loads
    meta_path = tmp_path / "b" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    meta.pop("npz_sha256")
    meta_path.write_text(json.dumps(meta))
    assert GraspStatePredictor.load(tmp_path / "b").trial_ids("cup") == ["t1", "t2", "t3"]


def test_load_reads_the_arrays_once_and_checks_those_bytes(tmp_path, trials, monkeypatch):
    """load_predictor parsed gsp.npz and then read it again for its checksum: twice the I/O,
    and the arrays loaded were not necessarily the bytes that were checked."""
    import builtins
    import io

    model = GraspStatePredictor(**SMALL).fit("cup", trials[:3])
    model.save(tmp_path / "m")
    opened: list[str] = []
    real_open = builtins.open

    def counting_open(file, *args, **kwargs):
        if str(file).endswith("gsp.npz"):
            opened.append(str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", counting_open)
    monkeypatch.setattr(io, "open", counting_open)
    loaded = GraspStatePredictor.load(tmp_path / "m")
    assert opened == [str(tmp_path / "m" / "gsp.npz")]
    np.testing.assert_array_equal(loaded.readout("cup").coef_, model.readout("cup").coef_)
    (tmp_path / "m" / "gsp.npz").unlink()
    with pytest.raises(InputError, match="missing file") as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(tmp_path / "m" / "gsp.npz")


def test_a_model_with_an_explicit_perm_layout_loads_in_float64(tmp_path, trials):
    """The layout is a compute choice: loading such a model with dtype float64 (or on a
    host without AVX-512) used to fail as "inconsistent reservoir arrays" of gsp.npz."""
    from graspstate.predictor import simd
    from graspstate.predictor.esn import EchoStateNetwork
    from graspstate.predictor.io import load_predictor

    if not simd.available():
        pytest.skip("no AVX-512 on this host")
    esn = EchoStateNetwork(n_units=200, dtype=np.float32, layout="perm")
    gsp = GraspStatePredictor(n_units=200, esn=esn).fit("cup", trials[:3])
    gsp.save(tmp_path / "m")
    back = load_predictor(tmp_path / "m", dtype=np.float64)
    assert back.esn_.layout_ == "csr"
    np.testing.assert_array_equal(back.predict(trials[3]), gsp.predict(trials[3]))


LADDER_02 = tuple(round(0.2 * k, 1) for k in range(1, 15))  # a stronger gripper's steps


def _with_ladder(trial, ladder):
    from dataclasses import replace

    return replace(trial, force_steps_N=ladder)


def test_the_training_ladder_is_kept_merged_saved_and_loaded(tmp_path, trials, make_trial):
    from graspstate.data.trial import DEFAULT_FORCE_STEPS_N

    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    assert gsp.training_ladder("cup") == DEFAULT_FORCE_STEPS_N
    # a ramp to 1.0 N and one to 1.8 N on the same 0.2 N ladder: the start of the longest
    def short(n, seed):
        t = make_trial("box", f"s{n}", seed=seed, n_steps=n, grasp_step=2, deform_step=4)
        return _with_ladder(t, LADDER_02[:n]).validate()

    gsp.fit("box", [short(5, 1), _with_ladder(trials[1], LADDER_02).validate()])
    assert gsp.training_ladder("box") == LADDER_02
    gsp.partial_fit("box", short(9, 2))
    assert gsp.training_ladder("box") == LADDER_02
    gsp.save(tmp_path / "m")
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.training_ladder("box") == LADDER_02
    assert back.training_ladder("cup") == DEFAULT_FORCE_STEPS_N
    # two trials with different ladders: no ladder to control with
    gsp.partial_fit("cup", _with_ladder(trials[3], LADDER_02))
    with pytest.raises(InputError, match=r"object='cup'.*different force ladders \(\[0\.1, "
                                         r"0\.2.*\] N and \[0\.2, 0\.4.*\] N differ\)"):
        gsp.training_ladder("cup")


def test_a_model_saved_before_ladders_were_kept_has_no_training_ladder(tmp_path, trials):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    del meta["objects"][0]["force_steps_N"]
    meta_path.write_text(json.dumps(meta))
    back = GraspStatePredictor.load(tmp_path / "m")
    assert back.training_ladder("cup") is None
    back.partial_fit("cup", trials[2])  # the old trials' ladders stay unknown
    assert back.training_ladder("cup") is None
    assert GraspStatePredictor(**SMALL).fit_features(
        "cup", [raw_step_features(trials[0])], [trial_states(trials[0])]
    ).training_ladder("cup") is None


@pytest.mark.parametrize("value", [[[0.2, 0.1]], [[]], [["a"]], [0.1, 0.2], "0.1", [[-0.1]],
                                   [[True]]])
def test_a_bad_ladder_in_the_model_json_names_the_field(tmp_path, trials, value):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    meta["objects"][0]["force_steps_N"] = value
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError, match=r"objects\[0\]\.force_steps_N") as exc:
        GraspStatePredictor.load(tmp_path / "m")
    assert exc.value.file == str(meta_path)


def test_the_training_step_duration_is_kept_saved_and_loaded(tmp_path, make_trial):
    slow = [make_trial("cup", f"t{i}", seed=i, dt=0.4) for i in range(2)]  # 5 x 0.4 s steps
    gsp = GraspStatePredictor(**SMALL).fit("cup", slow)
    assert gsp.training_step_duration("cup") == pytest.approx(2.0)
    gsp.partial_fit("cup", make_trial("cup", "t9", seed=9, dt=0.2))  # 1 s steps
    assert gsp.training_step_duration("cup") == pytest.approx(2.0)  # the median of 2, 2, 1
    gsp.save(tmp_path / "m")
    assert GraspStatePredictor.load(tmp_path / "m").training_step_duration("cup") == \
        pytest.approx(2.0)
    meta_path = tmp_path / "m" / "gsp.json"
    meta = json.loads(meta_path.read_text())
    del meta["objects"][0]["step_duration_s"]  # a model saved before they were kept
    meta_path.write_text(json.dumps(meta))
    assert GraspStatePredictor.load(tmp_path / "m").training_step_duration("cup") is None
    for bad in ([0.0], ["1"], 1.0, [float("nan")]):
        meta["objects"][0]["step_duration_s"] = bad
        meta_path.write_text(json.dumps(meta))
        with pytest.raises(InputError, match=r"objects\[0\]\.step_duration_s"):
            GraspStatePredictor.load(tmp_path / "m")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_non_finite_feature_is_refused_and_leaves_the_predictor_as_it_was(trials, dtype):
    # one NaN taxel made the scaler bounds NaN, which zeroed both tactile columns of every
    # trial (a force-only model, saved but then refused on loading); partial_fit in float32
    # raised ZeroDivisionError with the trial already half added
    bad = trials[3]
    bad.tactile[bad.step == 5, 0, 3, 2] = np.nan
    with pytest.raises(InputError, match=r"cup/t3: tactile_left=nan: feature is not finite "
                                         r"at step 5"):
        GraspStatePredictor(**SMALL, dtype=dtype).fit("cup", [trials[0], bad])
    gsp = GraspStatePredictor(**SMALL, dtype=dtype).fit("cup", trials[:2])
    coef = gsp.readout("cup").coef_.copy()
    with pytest.raises(InputError, match="tactile_left=nan"):
        gsp.partial_fit("cup", bad)
    assert gsp.trial_ids("cup") == ["t0", "t1"]
    np.testing.assert_array_equal(gsp.readout("cup").coef_, coef)
    with pytest.raises(InputError, match="tactile_left=nan"):
        gsp.partial_fit("new", bad)
    assert gsp.objects() == ["cup"]


def test_a_trial_counts_once_in_a_readout(trials):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    with pytest.raises(InputError, match=r"trial_id='t1': this trial is already in the "
                                         r"readout of 'cup'"):
        gsp.partial_fit("cup", trials[1])  # a notebook cell run twice
    assert gsp.trial_ids("cup") == ["t0", "t1"]
    assert gsp.readout("cup").n_samples_seen_ == 2 * 2 * 13
    with pytest.raises(InputError, match="trial_id='t0'"):
        GraspStatePredictor(**SMALL).fit("cup", [trials[0], trials[1], trials[0]])
    # another trial that only shares the id (from another dataset) is another trial
    from dataclasses import replace

    gsp.partial_fit("cup", replace(trials[2], trial_id="t1"))
    assert gsp.trial_ids("cup") == ["t0", "t1", "t1"]


def test_states_must_be_the_three_classes(trials):
    raw = raw_step_features(trials[0])
    states = trial_states(trials[0]).astype(float)
    states[4] = 1.7
    with pytest.raises(InputError, match=r"states=.*1\.7.*0 \(sliding\), 1 \(appropriate\)"):
        GraspStatePredictor(**SMALL).fit_features("cup", [raw], [states])


def test_the_ladder_of_an_unknown_object_says_so(trials):
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    with pytest.raises(InputError, match=r"object='banana': no readout for this object") as e:
        gsp.training_ladder("banana")
    assert "ladders" not in str(e.value)


def test_load_takes_the_compute_precision(tmp_path, trials):
    GraspStatePredictor(**SMALL).fit("cup", trials[:2]).save(tmp_path / "m")  # float32
    assert np.dtype(GraspStatePredictor.load(tmp_path / "m").dtype) == np.float32
    back = GraspStatePredictor.load(tmp_path / "m", dtype=np.float64)
    assert np.dtype(back.dtype) == np.float64 and back.esn_.compute_dtype == np.float64


def test_a_model_saved_with_a_trial_twice_still_takes_new_trials(tmp_path, trials):
    # an older version accepted fit([t0, t1, t0]); partial_fit re-checked the old trials and
    # then refused every new one, naming t0
    gsp = GraspStatePredictor(**SMALL).fit("cup", trials[:2])
    entry = gsp._entries()["cup"]
    entry.raw.append(entry.raw[0])  # as such an older model holds it
    entry.states.append(entry.states[0])
    entry.trial_ids.append("t0")
    gsp.partial_fit("cup", trials[3])
    assert gsp.trial_ids("cup") == ["t0", "t1", "t0", "t3"]


def test_a_ladder_logged_in_float32_is_the_same_ladder(trials):
    # 0.10000000149 N from a float32 logger differed by up to 4.8e-8 and made the readout
    # "trained on two ladders" (printed identically by :g)
    from dataclasses import replace

    from graspstate.data.trial import DEFAULT_FORCE_STEPS_N
    from graspstate.ladder import ladder_text, same_ladder

    f32 = tuple(float(np.float32(f)) for f in DEFAULT_FORCE_STEPS_N)
    assert f32 != DEFAULT_FORCE_STEPS_N and same_ladder(f32, DEFAULT_FORCE_STEPS_N)
    gsp = GraspStatePredictor(**SMALL).fit(
        "cup", [trials[0], replace(trials[1], force_steps_N=f32)])
    assert same_ladder(gsp.training_ladder("cup"), DEFAULT_FORCE_STEPS_N)
    assert not same_ladder([0.1, 0.2], [0.1, 0.2000005])
    assert ladder_text([0.1, 0.2000005]) == "[0.1, 0.2000005] N"
