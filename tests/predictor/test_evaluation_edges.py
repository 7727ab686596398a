"""Folds, baselines and evaluation summaries the other tests left unchecked (found by a
mutation audit)."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from graspstate.evaluation import gsp as ev
from graspstate.evaluation.baselines import ForceThresholdBaseline, LogisticRegressionBaseline
from graspstate.evaluation.folds import combination_splits, kfold_splits
from graspstate.predictor.gsp import GraspStatePredictor
from graspstate.predictor.params import load_params

SMALL = dict(load_params(None), n_units=120)


# ---------------------------------------------------------------- folds
def test_kfold_needs_at_least_two_folds():
    with pytest.raises(ValueError, match="n_folds must be at least 2, got 1"):
        kfold_splits(5, 1)


def test_a_random_subset_of_splits_is_seeded_and_in_lexicographic_order():
    all_train = list(combinations(range(10), 3))
    a = combination_splits(10, 3, max_splits=7, seed=4)
    b = combination_splits(10, 3, max_splits=7, seed=4)
    train = [tuple(tr.tolist()) for tr, _ in a]
    assert len(set(train)) == 7 and set(train) <= set(all_train)
    assert train == sorted(train)
    assert train == [tuple(tr.tolist()) for tr, _ in b]   # the same seed, the same splits
    for tr, te in a:
        np.testing.assert_array_equal(te, np.setdiff1d(np.arange(10), tr))


# ---------------------------------------------------------------- baselines
def _reference_thresholds(f, y):
    """The module doc's rule by brute force: θ₁ ≤ θ₂ among ±∞ and the midpoints between
    consecutive distinct forces, best training accuracy, then the largest margin to the
    nearest training force, then the smallest θ₁, θ₂."""
    levels = np.unique(f)
    cands = [-np.inf, *((levels[:-1] + levels[1:]) / 2), np.inf]

    def margin(c):
        return np.min(np.abs(f - c)) if np.isfinite(c) else np.inf

    best_key, best = None, None
    for a in cands:
        for b in cands:
            if a > b:
                continue
            pred = np.where(f < a, 0, np.where(f < b, 1, 2))
            key = (int(np.sum(pred == y)), min(margin(a), margin(b)), -a, -b)
            if best_key is None or key > best_key:
                best_key, best = key, (float(a), float(b))
    return best


def _force_only(f):
    return np.column_stack([np.zeros(len(f)), np.zeros(len(f)), f])


@pytest.mark.parametrize("seed", range(12))
def test_force_thresholds_follow_the_documented_rule(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 30))
    f = np.round(rng.random(n), 1)        # few levels: many ties to break
    cuts = [0.3, 0.6] if seed % 3 else [0.5, 0.5]   # some folds have no class 1
    y = np.digitize(f + 0.15 * rng.normal(size=n), cuts)
    model = ForceThresholdBaseline().fit(_force_only(f), y)
    assert model.thresholds_ == _reference_thresholds(f, y)


def test_force_threshold_ties_go_to_the_larger_margin():
    # (0.5, 2.1) and (2.1, 2.1) both get 3 of 4 right; the second keeps 0.9 from every
    # training force, the first only 0.5
    f = np.array([0.0, 1.0, 1.2, 3.0])
    model = ForceThresholdBaseline().fit(_force_only(f), np.array([0, 1, 0, 2]))
    assert model.thresholds_ == pytest.approx((2.1, 2.1))
    # no class 1 in training: both thresholds at the one gap, never a class-1 band
    model = ForceThresholdBaseline().fit(_force_only(np.array([0.0, 0.1, 0.2, 1.0])),
                                         np.array([0, 0, 0, 2]))
    assert model.thresholds_ == pytest.approx((0.6, 0.6))
    # thresholds are midpoints between training forces
    model = ForceThresholdBaseline().fit(_force_only(np.arange(1, 7) / 10),
                                         np.array([0, 0, 1, 1, 2, 2]))
    assert model.thresholds_ == pytest.approx((0.25, 0.45))


def test_force_threshold_prediction_at_the_thresholds():
    """``ŝ = 0 if f < θ₁, 1 if θ₁ ≤ f < θ₂, 2 otherwise``."""
    model = ForceThresholdBaseline().fit(_force_only(np.arange(1, 7) / 10),
                                         np.array([0, 0, 1, 1, 2, 2]))
    t1, t2 = model.thresholds_
    f = np.array([np.nextafter(t1, -1), t1, np.nextafter(t2, -1), t2])
    assert model.predict(_force_only(f)).tolist() == [0, 1, 1, 2]


@pytest.mark.parametrize("C", [0.05, 0.3, 4.0])
def test_logistic_regression_matches_sklearn_for_other_regularisation(C):
    linear = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(2)
    U = rng.random((60, 3))
    y = np.digitize(U[:, 2] + 0.2 * rng.normal(size=60), [0.35, 0.7])
    ours = LogisticRegressionBaseline(C=C).fit(U, y)
    ref = linear.LogisticRegression(C=C, tol=1e-10, max_iter=5000).fit(U, y)
    np.testing.assert_allclose(ours.predict_proba(U), ref.predict_proba(U), atol=1e-5)


# ---------------------------------------------------------------- evaluation
def _ramp(trial_id, grasp, deform, k=14, jitter=0.0):
    states = np.zeros(k, dtype=np.int64)
    states[grasp:] = 1
    states[deform:] = 2
    force = 0.1 * np.arange(1, k + 1) + jitter
    raw = np.column_stack([np.zeros(k), np.zeros(k), force])
    return ev.LabelledTrial(trial_id, raw, states, force)


def test_baselines_learn_the_next_state_from_the_current_step():
    """The baselines are trained on (u_t, s_{t+1}) and predict s_{t+1} from u_t: on ramps whose
    next state is a function of the current force they are exact."""
    train = [_ramp(f"t{i}", 3, 9, jitter=0.001 * i) for i in range(3)]
    test = [_ramp("x", 3, 9, jitter=0.0015)]
    gsp = GraspStatePredictor.from_params(dict(SMALL, n_units=50))
    preds = ev.split_predictions(gsp, "obj", train, test)
    for name in ("force_threshold", "logistic_regression"):
        ((truth, pred),) = preds[name]
        np.testing.assert_array_equal(truth, test[0].states[1:])
        if name == "force_threshold":
            np.testing.assert_array_equal(pred, truth)
        # the same as a baseline fitted by hand on the documented pairs
        scaler = gsp.scaler("obj")
        U = np.vstack([scaler.transform(t.raw)[:-1] for t in train])
        y = np.concatenate([t.states[1:] for t in train])
        model = {"force_threshold": ForceThresholdBaseline,
                 "logistic_regression": LogisticRegressionBaseline}[name]().fit(U, y)
        np.testing.assert_array_equal(pred, model.predict(scaler.transform(test[0].raw)[:-1]))


@pytest.fixture
def dataset(make_trial):
    # rice_ball's t0 is the only trial to grasp at step 2: unseen when it is held out
    steps = {"rice_ball": [(2, 9), (3, 9), (4, 8), (3, 8)],
             "sandwich": [(3, 8), (3, 9), (4, 9), (4, 8)]}
    return {obj: [make_trial(obj, f"t{i}", seed=i + 10 * k, grasp_step=g, deform_step=d)
                  for i, (g, d) in enumerate(steps[obj])]
            for k, obj in enumerate(steps)}


def test_fold_summaries_are_population_spread_and_minimum(dataset):
    res = ev.predictability(dataset, SMALL)
    spread = False
    for r in res["per_object"].values():
        for summary, splits in ((r, r["splits"]),
                                *((r["baselines"][b], [s["baselines"][b] for s in r["splits"]])
                                  for b in r["baselines"])):
            for m in ev.METRICS:
                vals = [s[m] for s in splits]
                assert summary["std"][m] == pytest.approx(np.std(vals), abs=1e-15)
                assert summary["min"][m] == min(vals)
                spread |= np.ptp(vals) > 0
    assert spread  # the data make std and min differ from their look-alikes
    # all objects: the mean of the per-object means
    for m in ev.METRICS:
        per = [r[m] for r in res["per_object"].values()]
        assert res["all_objects"][m] == pytest.approx(np.mean(per))
        for b in res["all_objects"]["baselines"]:
            assert res["all_objects"]["baselines"][b][m] == pytest.approx(
                np.mean([r["baselines"][b][m] for r in res["per_object"].values()]))
    assert any(len({r[m] for r in res["per_object"].values()}) > 1 for m in ev.METRICS)


def test_a_transition_is_in_training_only_if_a_training_trial_has_it(dataset):
    res = ev.predictability(dataset, SMALL, baselines=False)
    unseen = 0
    for r in res["per_object"].values():
        grasp = {t["trial_id"]: t["grasp_step"] for t in r["transitions"]}
        deform = {t["trial_id"]: t["deform_step"] for t in r["transitions"]}
        for split in r["splits"]:
            (b,) = split["boundaries"]
            assert b["grasp_step_in_training"] == (
                b["grasp_step"] in {grasp[t] for t in split["train"]})
            assert b["deform_step_in_training"] == (
                b["deform_step"] in {deform[t] for t in split["train"]})
            unseen += not b["grasp_step_in_training"]
    assert unseen >= 1


def test_adaptability_skips_training_sizes_that_leave_no_test_trial(dataset):
    three = {obj: trials[:3] for obj, trials in dataset.items()}
    res = ev.adaptability(three, SMALL, baselines=False)
    for r in res["per_object"].values():
        assert list(r) == ["1", "2"]
        assert [r[n]["n_splits"] for n in r] == [3, 3]
    for obj, r in res["per_object"].items():
        assert res["holds_or_improves"][obj] is all(
            r["2"][m] >= r["1"][m] - 1e-12 for m in ("accuracy", "iou_appropriate"))


def test_adaptability_curves_never_train_on_the_test_trial(dataset):
    curves = ev.adaptability_curves(dataset, SMALL, n_small=1, n_large=10)
    for obj, c in curves.items():
        assert c["test_trial"] == "t3"
        assert set(c["predicted"]) == {"1", "3"}
        gsp = GraspStatePredictor.from_params(SMALL).fit(obj, dataset[obj][:3])
        assert c["predicted"]["3"] == gsp.predict(dataset[obj][3])[:-1].tolist()
