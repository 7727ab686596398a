"""Folds, baselines and the GSP evaluation protocols."""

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


@pytest.mark.parametrize(("n", "k"), [(4, 4), (10, 4), (7, 3)])
def test_kfold_matches_sklearn(n, k):
    model_selection = pytest.importorskip("sklearn.model_selection")
    ours = kfold_splits(n, k)
    ref = list(model_selection.KFold(n_splits=k).split(np.arange(n)))
    for (a_tr, a_te), (b_tr, b_te) in zip(ours, ref, strict=True):
        np.testing.assert_array_equal(a_tr, b_tr)
        np.testing.assert_array_equal(a_te, b_te)
    with pytest.raises(ValueError, match="at least 4"):
        kfold_splits(3, 4)


def test_combination_splits_cover_every_subset():
    splits = combination_splits(4, 2)
    assert [tuple(tr) for tr, _ in splits] == list(combinations(range(4), 2))
    assert all(set(tr) | set(te) == {0, 1, 2, 3} and not set(tr) & set(te) for tr, te in splits)
    assert len(combination_splits(10, 3, max_splits=7)) == 7
    with pytest.raises(ValueError):
        combination_splits(3, 3)


def test_logistic_regression_matches_sklearn():
    linear = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(0)
    U = rng.random((60, 3))
    y = np.digitize(U[:, 2] + 0.2 * rng.normal(size=60), [0.35, 0.7])
    ours = LogisticRegressionBaseline(C=1.0).fit(U, y)
    ref = linear.LogisticRegression(C=1.0, tol=1e-10, max_iter=5000).fit(U, y)
    np.testing.assert_allclose(ours.predict_proba(U), ref.predict_proba(U), atol=1e-5)
    np.testing.assert_array_equal(ours.predict(U), ref.predict(U))


@pytest.mark.parametrize("classes", [(0, 1), (1, 2), (0, 2)])
def test_logistic_regression_with_two_training_classes_matches_sklearn(classes):
    # a training fold without one state (e.g. no trial reached excessive): scikit-learn fits
    # the binomial model; a free softmax pair was regularised half as much (0.08 apart)
    linear = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(3)
    U = rng.random((60, 3))
    y = np.where(U[:, 2] + 0.3 * rng.normal(size=60) > 0.5, classes[1], classes[0])
    ours = LogisticRegressionBaseline(C=1.0).fit(U, y)
    ref = linear.LogisticRegression(C=1.0, tol=1e-10, max_iter=5000).fit(U, y)
    np.testing.assert_allclose(ours.predict_proba(U), ref.predict_proba(U), atol=1e-5)
    np.testing.assert_array_equal(ours.predict(U), ref.predict(U))
    np.testing.assert_array_equal(ours.classes_, ref.classes_)


def test_force_threshold_is_the_best_pair_by_brute_force():
    rng = np.random.default_rng(1)
    f = np.round(rng.random(40), 2)
    y = np.digitize(f + 0.1 * rng.normal(size=40), [0.3, 0.6])
    U = np.column_stack([np.zeros(40), np.zeros(40), f])
    model = ForceThresholdBaseline().fit(U, y)
    best = max(np.mean(np.where(f < a, 0, np.where(f < b, 1, 2)) == y)
               for a in np.linspace(-0.01, 1.01, 205) for b in np.linspace(-0.01, 1.01, 205)
               if a <= b)
    assert np.mean(model.predict(U) == y) == pytest.approx(best)
    t1, t2 = model.thresholds_
    assert t1 <= t2


@pytest.fixture
def dataset(make_trial):
    return {obj: [make_trial(obj, f"t{i}", seed=i + 10 * k, grasp_step=2 + k + i % 2,
                             deform_step=8 + k - i % 2) for i in range(4)]
            for k, obj in enumerate(["rice_ball", "sandwich"])}


def test_predictability_shape_and_fold_means(dataset):
    res = ev.predictability(dataset, SMALL)
    assert set(res["per_object"]) == {"rice_ball", "sandwich"}
    for r in res["per_object"].values():
        assert r["n_splits"] == 4 and len(r["splits"]) == 4
        assert r["paper"] == {"accuracy": 1.0, "f1": 1.0, "iou_appropriate": 1.0}
        for m in ev.METRICS:
            assert r[m] == pytest.approx(np.mean([s[m] for s in r["splits"]]))
            assert 0.0 <= r[m] <= 1.0
        assert set(r["baselines"]) == {"force_threshold", "logistic_regression"}
        assert [s["test"] for s in r["splits"]] == [["t0"], ["t1"], ["t2"], ["t3"]]
        assert len(r["transitions"]) == 4
    # rice_ball trials: grasp_step 2 + i % 2, deform_step 8 - i % 2 (see the fixture)
    tr = res["per_object"]["rice_ball"]["transitions"]
    assert [t["grasp_step"] for t in tr] == [2, 3, 2, 3]
    assert [t["deform_step"] for t in tr] == [8, 7, 8, 7]
    assert [t["appropriate_steps"] for t in tr] == [6, 4, 6, 4]
    # one fold by hand: train on t1..t3, test t0, score the next-step pairs
    gsp = GraspStatePredictor.from_params(SMALL).fit("rice_ball", dataset["rice_ball"][1:])
    pred = gsp.predict(dataset["rice_ball"][0])
    from graspstate.features import trial_states
    from graspstate.metrics import score
    ref = score(trial_states(dataset["rice_ball"][0])[1:], pred[:-1])
    first = res["per_object"]["rice_ball"]["splits"][0]
    assert {m: first[m] for m in ev.METRICS} == pytest.approx(ref)


def _labelled(trial_id, states):
    states = np.asarray(states)
    return ev.LabelledTrial(trial_id, np.zeros((states.size, 3)), states,
                            0.1 * np.arange(1, states.size + 1))


def test_boundary_check_numbers_steps_like_the_labels():
    test = _labelled("a", [0, 0, 0, 1, 1, 1, 2, 2])            # grasp 3, deform 6
    train = [_labelled("b", [0, 0, 1, 1, 1, 1, 2, 2]),           # grasp 2, deform 6
             _labelled("c", [0, 0, 1, 1, 1, 2, 2, 2])]           # grasp 2, deform 5
    # predicted_next[t] is the state announced for step t + 1
    pred = np.array([0, 1, 1, 1, 1, 2, 2])                       # grasp at 2, deform at 6
    b = ev.boundary_check(test, pred, train)
    assert b == {"trial_id": "a", "grasp_step": 3, "predicted_grasp_step": 2,
                 "grasp_step_in_training": False, "deform_step": 6,
                 "predicted_deform_step": 6, "deform_step_in_training": True}
    never = ev.boundary_check(test, np.zeros(7, dtype=int), train)
    assert never["predicted_grasp_step"] is None and never["predicted_deform_step"] is None
    splits = [{"boundaries": [b]}, {"boundaries": [never]}]
    assert ev.boundary_summary(splits) == {
        "grasp": {"trials": 2, "missed": 2, "unseen": 2, "missed_unseen": 2},
        "deform": {"trials": 2, "missed": 1, "unseen": 0, "missed_unseen": 0}}


def test_predictability_reports_where_each_fold_put_the_transitions(dataset):
    res = ev.predictability(dataset, SMALL, baselines=False)
    for r in res["per_object"].values():
        transitions = {t["trial_id"]: t for t in r["transitions"]}
        for split in r["splits"]:
            (b,) = split["boundaries"]
            assert b["trial_id"] == split["test"][0]
            assert b["grasp_step"] == transitions[b["trial_id"]]["grasp_step"]
            assert b["deform_step"] == transitions[b["trial_id"]]["deform_step"]
        summary = r["boundary_misses"]
        assert summary == ev.boundary_summary(r["splits"])
        assert summary["grasp"]["trials"] == summary["deform"]["trials"] == 4


def test_adaptability_shape(dataset):
    res = ev.adaptability(dataset, SMALL)
    for r in res["per_object"].values():
        assert list(r) == ["1", "2", "3"]
        assert [r[n]["n_splits"] for n in r] == [4, 6, 4]
    assert set(res["holds_or_improves"]) == {"rice_ball", "sandwich"}
    for obj, r in res["per_object"].items():
        expected = all(r["3"][m] >= r["1"][m] - 1e-12 for m in ("accuracy", "iou_appropriate"))
        assert res["holds_or_improves"][obj] is expected


def test_predictability_rmse_by_hand(dataset):
    params = dict(SMALL, encoding="onehot")  # the objective always uses the ordinal readout
    rmse = ev.predictability_rmse(ev.prepare(dataset), params)
    errs = []
    for trials in dataset.values():
        for k in range(4):
            train = [t for i, t in enumerate(trials) if i != k]
            gsp = GraspStatePredictor.from_params(dict(SMALL, encoding="ordinal"))
            gsp.fit("x", train)
            y_hat = gsp.predict_scores(trials[k], "x")[:-1, 0]
            from graspstate.features import trial_states
            errs.append(y_hat - trial_states(trials[k])[1:])
    assert rmse == pytest.approx(np.sqrt(np.mean(np.concatenate(errs) ** 2)), rel=1e-10)


def test_adaptability_figure(tmp_path, dataset):
    curves = ev.adaptability_curves(dataset, SMALL)
    assert set(curves["sandwich"]["predicted"]) == {"1", "3"}
    out = ev.plot_adaptability(curves, tmp_path / "adapt.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
