"""The tuning objective against an independent reference (per-sequence ESN + scikit-learn)."""

from __future__ import annotations

import math

import numpy as np
import optuna
import pytest
from sklearn.linear_model import Ridge

from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.features import FeatureScaler
from graspstate.predictor.esn import EchoStateNetwork
from graspstate.predictor.params import load_params
from graspstate.tuning.objective import (
    PredictabilityObjective,
    build_objective,
    build_reservoir,
    dual_ridge_predict,
    labelled_sequences,
)
from graspstate.tuning.study import evaluate_trial, full_rmse

from .conftest import make_dataset

SMALL = {**load_params(None), "n_units": 120, "input_scaling": 0.9, "spectral_radius": 0.8,
         "leak_rate": 0.5, "ridge": 1e-3}


def reference_rmse(trials_by_object, params):
    """Straight from the protocol: leave-one-trial-out per object, one ESN run per sequence,
    scikit-learn's Ridge (intercept not penalised) on (x_t, s_{t+1}), pooled squared error.
    With ``mirror_fingers`` the training trials also enter with columns 0 and 1 swapped."""
    esn = EchoStateNetwork(n_units=params["n_units"], input_scaling=params["input_scaling"],
                           spectral_radius=params["spectral_radius"],
                           sparsity=params["sparsity"], leak_rate=params["leak_rate"],
                           seed=params["seed"], sparsity_meaning=params["sparsity_meaning"])
    errors = []
    for seqs in trials_by_object.values():
        for k in range(len(seqs)):
            train = [(s.raw, s.states) for j, s in enumerate(seqs) if j != k]
            if params["mirror_fingers"]:
                train += [(raw[:, [1, 0, 2]], states) for raw, states in train]
            scaler = FeatureScaler().fit(raw for raw, _ in train)
            x = np.vstack([esn.run(scaler.transform(raw))[:-1] for raw, _ in train])
            y = np.concatenate([states[1:] for _, states in train])
            model = Ridge(alpha=params["ridge"], solver="cholesky").fit(x, y)
            test = seqs[k]
            pred = model.predict(esn.run(scaler.transform(test.raw))[:-1])
            errors.append(pred - test.states[1:])
    e = np.concatenate(errors)
    return math.sqrt(float(e @ e) / e.size)


@pytest.mark.parametrize("mirror", [True, False])
@pytest.mark.parametrize("sparsity", [0.816, 0.3])  # sparse and dense reservoir layouts
def test_objective_matches_the_reference(tune_dataset, sparsity, mirror):
    params = {**SMALL, "sparsity": sparsity, "mirror_fingers": mirror}
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    objective = PredictabilityObjective(seqs, radius="arpack")
    assert objective.n_folds == 4
    by_object = {}
    for s in seqs:
        by_object.setdefault(s.object, []).append(s)
    assert full_rmse(objective, params) == pytest.approx(reference_rmse(by_object, params),
                                                          rel=1e-7)
    assert full_rmse(objective, params) > 0


def test_one_objective_scores_sets_that_differ_only_in_the_optional_reservoir_settings(
        tune_dataset):
    # the objective keeps the last reservoir; a set that changes only input_connectivity or
    # bias_scaling must get its own, as a fresh objective would build it
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    shared = PredictabilityObjective(seqs, radius="arpack")
    for extra in ({}, {"input_connectivity": 0.3}, {"bias_scaling": 0.2}, {}):
        params = {**SMALL, **extra}
        fresh = PredictabilityObjective(seqs, radius="arpack")
        assert full_rmse(shared, params) == full_rmse(fresh, params)


def test_cheap_radius_reservoir_is_the_predictors_up_to_the_scale_of_w():
    params = {**SMALL, "n_units": 300}
    exact = EchoStateNetwork(n_units=300, input_scaling=SMALL["input_scaling"],
                             spectral_radius=SMALL["spectral_radius"],
                             sparsity=SMALL["sparsity"], leak_rate=SMALL["leak_rate"],
                             seed=SMALL["seed"])
    cheap = build_reservoir(params, "circular")
    np.testing.assert_array_equal(cheap.W_in_, exact.W_in_)
    np.testing.assert_array_equal(cheap.bias_, exact.bias_)
    np.testing.assert_array_equal(cheap.W_.indices, exact.W_.indices)
    ratio = cheap.W_.data / exact.W_.data
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    assert abs(ratio[0] - 1) < 0.05  # the circular law is within a few % at n = 300
    rho = np.max(np.abs(np.linalg.eigvals(cheap.W_.toarray())))
    assert rho == pytest.approx(SMALL["spectral_radius"], rel=0.05)


@pytest.mark.parametrize(("input_connectivity", "bias_scaling"), [(0.1, 0.0), (0.5, 0.3)])
def test_objective_reservoir_follows_the_optional_reservoir_settings(input_connectivity,
                                                                     bias_scaling):
    params = {**SMALL, "n_units": 300, "input_connectivity": input_connectivity,
              "bias_scaling": bias_scaling}
    exact = EchoStateNetwork(n_units=300, input_scaling=SMALL["input_scaling"],
                             spectral_radius=SMALL["spectral_radius"],
                             sparsity=SMALL["sparsity"], leak_rate=SMALL["leak_rate"],
                             seed=SMALL["seed"], input_connectivity=input_connectivity,
                             bias_scaling=bias_scaling)
    for radius in ("circular", "arpack"):
        esn = build_reservoir(params, radius)
        np.testing.assert_array_equal(esn.W_in_, exact.W_in_)
        np.testing.assert_array_equal(esn.bias_, exact.bias_)
    assert np.count_nonzero(exact.W_in_) < exact.W_in_.size


def test_dual_ridge_predict_matches_scikit_learn():
    rng = np.random.default_rng(0)
    X, Z = rng.normal(size=(3, 20, 50)), rng.normal(size=(3, 7, 50))
    y = rng.normal(size=(3, 20))
    got = dual_ridge_predict(X, y, Z, 0.3)
    for o in range(3):
        want = Ridge(alpha=0.3).fit(X[o], y[o]).predict(Z[o])
        np.testing.assert_allclose(got[o], want, rtol=1e-9, atol=1e-12)


def test_folds_pool_into_the_full_rmse(tune_dataset):
    objective = build_objective(tune_dataset)
    errors = [objective.fold_errors(SMALL, k) for k in range(4)]
    assert all(n == 3 * 13 for _, n in errors)  # 3 objects x one test trial x 13 steps ahead
    assert full_rmse(objective, SMALL) == pytest.approx(
        math.sqrt(sum(e for e, _ in errors) / sum(n for _, n in errors)))


def test_too_few_trials_is_an_input_error(tmp_path):
    root = make_dataset(tmp_path / "ds", n_objects=2, n_trials=1)
    with pytest.raises(InputError, match="at least 2 annotated trials"):
        build_objective(root)


def test_objects_with_one_trial_are_skipped(tmp_path, tune_dataset):
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    lonely = [s for s in seqs if s.object == "obj2"][:1]
    objective = PredictabilityObjective([s for s in seqs if s.object != "obj2"] + lonely)
    assert objective.skipped_objects_ == ["obj2"]
    assert set(objective.objects_) == {"obj0", "obj1"}


class CountingObjective:
    def __init__(self, inner):
        self.inner, self.n_folds, self.calls = inner, inner.n_folds, []

    def fold_errors(self, params, fold):
        self.calls.append(fold)
        return self.inner.fold_errors(params, fold)


def test_a_poor_trial_is_pruned_after_its_first_fold(tune_dataset):
    study = optuna.create_study(pruner=optuna.pruners.MedianPruner(n_startup_trials=5,
                                                                    n_warmup_steps=0))
    dist = {"x": optuna.distributions.FloatDistribution(0, 1)}
    for i in range(5):  # five finished trials that were perfect at every fold
        study.add_trial(optuna.trial.create_trial(
            params={"x": i / 10}, distributions=dist, value=0.0,
            intermediate_values={0: 0.0, 1: 0.0, 2: 0.0}))
    objective = CountingObjective(build_objective(tune_dataset))
    trial = study.ask()
    with pytest.raises(optuna.TrialPruned):
        evaluate_trial(trial, objective, SMALL)
    assert objective.calls == [0]
    assert trial.params.keys() >= {"n_units", "ridge", "leak_rate"}


def test_sequences_of_different_lengths_match_the_reference(tmp_path):
    from .conftest import ramp_trial

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([ramp_trial("a", f"t{k}", seed=k, grasp_step=2, deform_step=7,
                              n_steps=14 if k != 2 else 10) for k in range(4)]
                  + [ramp_trial("b", f"t{k}", seed=9 + k, grasp_step=3, deform_step=9)
                     for k in range(3)])
    seqs = labelled_sequences(list(ds.trials()))
    objective = PredictabilityObjective(seqs, radius="arpack")
    by_object = {}
    for s in seqs:
        by_object.setdefault(s.object, []).append(s)
    assert objective.n_folds == 4  # object b (3 trials) sits out fold 3
    assert full_rmse(objective, SMALL) == pytest.approx(reference_rmse(by_object, SMALL),
                                                         rel=1e-7)


def test_objective_equals_the_evaluation_modules_predictability_rmse(tune_dataset):
    from graspstate.evaluation.gsp import predictability_rmse

    ds = Dataset(tune_dataset)
    by_object = {o: [ds.load(o, t) for t in ds.trial_ids(o)] for o in ds.objects()}
    objective = build_objective(tune_dataset, radius="arpack")
    for params in (SMALL, load_params(None), {**SMALL, "encoding": "onehot"},
                   {**SMALL, "mirror_fingers": False}):
        assert full_rmse(objective, params) == pytest.approx(
            predictability_rmse(by_object, params, dtype=np.float64), rel=1e-9)


def test_reservoirpy_on_the_same_matrices_gives_the_same_rmse(tune_dataset):
    """Independent reference: ReservoirPy's Reservoir and Ridge nodes run the protocol on the
    predictor's own W, W_in and b (the ReservoirPy objective of benchmarks/bench_tune.py)."""
    pytest.importorskip("reservoirpy")
    from reservoirpy.nodes import Reservoir
    from reservoirpy.nodes import Ridge as RpyRidge

    esn = build_reservoir(SMALL, "circular")
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    errors = []
    for obj in sorted({s.object for s in seqs}):
        mine = [s for s in seqs if s.object == obj]
        for k in range(len(mine)):
            train = [(s.raw, s.states) for j, s in enumerate(mine) if j != k]
            train += [(raw[:, [1, 0, 2]], states) for raw, states in train]  # mirrors
            scaler = FeatureScaler().fit(raw for raw, _ in train)
            res = Reservoir(units=esn.n_units_, lr=SMALL["leak_rate"], W=esn.W_,
                            Win=esn.W_in_, bias=esn.bias_, input_dim=3)

            def run(raw, res=res, scaler=scaler):
                if res.initialized:
                    res.reset()
                return res.run(scaler.transform(raw))[:-1]

            x = np.vstack([run(raw) for raw, _ in train])
            y = np.concatenate([states[1:] for _, states in train]).astype(float)[:, None]
            readout = RpyRidge(ridge=SMALL["ridge"]).fit(x, y)
            errors.append(readout.predict(run(mine[k].raw))[:, 0] - mine[k].states[1:])
    e = np.concatenate(errors)
    want = math.sqrt(float(e @ e) / e.size)
    assert full_rmse(build_objective(tune_dataset), SMALL) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize(("n", "c", "meaning"), [(1, 0.0, "fraction_zero"),
                                                  (7, 0.3, "connectivity"),
                                                  (120, 0.95, "fraction_zero"),
                                                  (300, 0.9, "connectivity")])
def test_objective_reservoir_is_the_predictors_draw(n, c, meaning):
    """The cheap-radius reservoir of the objective is the predictor's W up to one scale
    factor (same positions, same values), and the same W_in and b."""
    params = {**SMALL, "n_units": n, "sparsity": c, "sparsity_meaning": meaning, "seed": 5}
    cheap = build_reservoir(params, "circular")
    exact = build_reservoir(params, "arpack")
    a, b = cheap.W_, exact.W_
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
    ratio = a.data / b.data
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    np.testing.assert_array_equal(cheap.W_in_, exact.W_in_)
    np.testing.assert_array_equal(cheap.bias_, exact.bias_)


class DivergingObjective:
    n_folds = 4

    def __init__(self):
        self.calls = 0

    def fold_errors(self, params, fold):
        self.calls += 1
        return math.nan, 13


def test_a_diverging_set_scores_inf_and_stops_at_once():
    objective = DivergingObjective()
    trial = optuna.create_study().ask()
    assert evaluate_trial(trial, objective, SMALL) == math.inf
    assert objective.calls == 1


def test_fingerprint_names_the_w_draw(tune_dataset):
    from graspstate.predictor.esn import W_DRAW

    fp = build_objective(tune_dataset).fingerprint()
    assert fp["w_draw"] == W_DRAW
    assert set(fp) == {"objects", "sha256", "n_folds", "w_draw"}


def test_closed_loop_runs_are_not_tuned_on(tmp_path):
    """``train`` and ``evaluate gsp`` skip the runs 'graspstate control' records (into the
    training dataset by default); once labelled, the objective trained and tested on them
    too, with other folds: not the data the tuned set is then trained and evaluated on."""
    from graspstate.evaluation.gsp import predictability_rmse

    from .conftest import ramp_trial

    root = make_dataset(tmp_path / "ds", n_objects=2, n_trials=4)
    run = ramp_trial("obj0", "control_01", seed=99, grasp_step=3, deform_step=6, n_steps=8)
    run.extra = {"control": {"stop_reason": "excessive_next"}}
    Dataset(root).add_trials([run])
    objective = build_objective(root, radius="arpack")
    assert "control_01" not in objective.fingerprint()["objects"]["obj0"]
    assert "1 closed-loop run" in objective.describe()
    ramps: dict[str, list] = {}
    for t in Dataset(root).trials():
        if t.trial_id != "control_01":
            ramps.setdefault(t.object, []).append(t)
    assert full_rmse(objective, SMALL) == pytest.approx(
        predictability_rmse(ramps, SMALL, dtype=np.float64), rel=1e-9)
