"""Throughput of ``graspstate tune``: trials per second with 1 and 2 workers, against a
ReservoirPy-based objective (same protocol, same hyperparameter sets) in the same run.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_tune.py [--dataset DS]
        [--trials 60] [--sets 24] [--repeats 5]

Without ``--dataset`` it simulates the default dataset (``graspstate.sim.simulate_dataset``,
seed 0, no video) into a temporary folder. It prints:

1. ``graspstate tune``'s study (seeded TPE, fold pruning, journal file, claim lock) with 1
   and with 2 worker processes: trials per second over the wall time (with the workers'
   start-up) and over the trials' own span (first start to last finish);
2. the same ``--sets`` trials through Optuna for both objectives: a RandomSampler with seed 0
   (so both see the same hyperparameter sets), no pruning, a journal file; trials per second
   (best of ``--repeats`` interleaved repeats) and the ratio (target >= 10x), and the two
   objectives alone, set by set in turn, fastest of ``--repeats`` per set;
3. a check that the two objectives compute the same thing: ReservoirPy given the predictor's
   own matrices (exact radius) reproduces graspstate's RMSE for the paper's set.

The ReservoirPy objective is written as a ReservoirPy user would: per trial one
``Reservoir`` (units, lr, sr, input_scaling, rc_connectivity, bias, seed: ReservoirPy draws and
scales W itself), per sequence ``reset()`` + ``run()``, per object and fold
``Ridge(ridge).fit`` then ``predict``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Mapping  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import optuna  # noqa: E402

from graspstate.features import FeatureScaler  # noqa: E402
from graspstate.predictor.esn import connectivity_from_sparsity  # noqa: E402
from graspstate.predictor.params import OPTIONAL_PARAMS, load_params  # noqa: E402
from graspstate.tuning.objective import (  # noqa: E402
    PredictabilityObjective,
    build_objective,
    build_reservoir,
)
from graspstate.tuning.space import suggest_params  # noqa: E402
from graspstate.tuning.storage import open_storage  # noqa: E402
from graspstate.tuning.study import (  # noqa: E402
    TuneRequest,
    evaluate_trial,
    full_rmse,
    prepare_study,
    run_workers,
    summarize,
)

NO_RESERVOIRPY = ("error: this benchmark compares against ReservoirPy, which is not installed: "
                  "install the bench extra with .venv/bin/pip install -e \".[bench]\" "
                  "(in the repository's root)")


class ReservoirPyObjective:
    """The predictability protocol of :class:`PredictabilityObjective`, on ReservoirPy."""

    def __init__(self, ours: PredictabilityObjective) -> None:
        self.ours = ours
        self.n_folds = ours.n_folds
        self._key: Any = None
        self._reservoir: Any = None

    def _build(self, params: Mapping[str, Any]) -> Any:
        from reservoirpy.nodes import Reservoir

        key = tuple(sorted(params.items()))
        if key != self._key:
            c = connectivity_from_sparsity(params["sparsity"], params["sparsity_meaning"])
            self._reservoir = Reservoir(
                units=int(params["n_units"]), lr=float(params["leak_rate"]),
                sr=float(params["spectral_radius"]), input_scaling=float(params["input_scaling"]),
                input_connectivity=1.0, rc_connectivity=c, bias=1.0, seed=int(params["seed"]))
            self._key = key
        return self._reservoir

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]:
        from reservoirpy.nodes import Ridge

        reservoir = self._build(params)
        seqs = self.ours.sequences
        sse, count = 0.0, 0
        for idx in self.ours.objects_.values():
            groups = np.array_split(np.asarray(idx), min(self.ours.n_folds, len(idx)))
            if fold >= len(groups):
                continue
            train_idx = np.concatenate([g for j, g in enumerate(groups) if j != fold])
            train = [(seqs[i].raw, seqs[i].states) for i in train_idx]
            if params.get("mirror_fingers", OPTIONAL_PARAMS["mirror_fingers"]):
                train += [(raw[:, [1, 0, 2]], st) for raw, st in train]  # fingertips swapped
            scaler = FeatureScaler().fit(raw for raw, _ in train)

            def states(raw: np.ndarray, scaler: FeatureScaler = scaler) -> np.ndarray:
                if reservoir.initialized:
                    reservoir.reset()
                return reservoir.run(scaler.transform(raw))

            x = np.vstack([states(raw)[:-1] for raw, _ in train])
            y = np.concatenate([st[1:] for _, st in train]).astype(float)[:, None]
            readout = Ridge(ridge=float(params["ridge"])).fit(x, y)
            for i in groups[fold]:
                err = readout.predict(states(seqs[i].raw)[:-1])[:, 0] - seqs[i].states[1:]
                sse += float(err @ err)
                count += err.size
        return sse, count


def study_rate(dataset: Path, work: Path, name: str, n_trials: int,
               workers: int) -> tuple[float, float, Any]:
    """``graspstate tune``'s runner: (trials/s over wall time, over the trials' span, summary)."""
    request = TuneRequest(dataset=dataset, n_trials=n_trials, storage=str(work / f"{name}.j"),
                          study_name=name, seed=0, workers=workers,
                          base_params=load_params(None))
    prepare_study(request, {"bench": name})
    t0 = time.perf_counter()
    run_workers(request)
    wall = time.perf_counter() - t0
    summary = summarize(request.storage, name, request.base_params)
    store = open_storage(request.storage)
    trials = optuna.load_study(study_name=name, storage=store.storage).get_trials()
    store.close()
    span = (max(t.datetime_complete for t in trials)
            - min(t.datetime_start for t in trials)).total_seconds()
    return summary.n_trials / wall, summary.n_trials / span, summary


def random_trials_rate(objective: Any, work: Path, name: str, n_trials: int) -> float:
    """Trials/s of ``n_trials`` RandomSampler(seed 0) trials, no pruning, journal storage."""
    store = open_storage(str(work / f"{name}.j"))
    study = optuna.create_study(study_name=name, storage=store.storage,
                                sampler=optuna.samplers.RandomSampler(seed=0),
                                pruner=optuna.pruners.NopPruner())
    base = load_params(None)
    t0 = time.perf_counter()
    study.optimize(lambda t: evaluate_trial(t, objective, base), n_trials=n_trials)
    rate = n_trials / (time.perf_counter() - t0)
    store.close()
    return rate


def fixed_sets(n: int) -> list[dict[str, Any]]:
    """The first ``n`` sets a RandomSampler(seed 0) draws (what section 2 evaluates)."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    base = load_params(None)
    return [suggest_params(study.ask(), base) for _ in range(n)]


def per_set_min_seconds(objectives: list[Any], sets: list[dict[str, Any]],
                        repeats: int) -> list[float]:
    """Per objective, the mean over ``sets`` of the fastest of ``repeats`` full evaluations.

    The objectives take turns set by set, so a burst of load on the shared machine hits both;
    the minimum per set keeps the least disturbed run of each.
    """
    best = np.full((len(objectives), len(sets)), math.inf)
    for _ in range(repeats):
        for j, q in enumerate(sets):
            for i, objective in enumerate(objectives):
                t0 = time.perf_counter()
                full_rmse(objective, q)
                best[i, j] = min(best[i, j], time.perf_counter() - t0)
    return [float(v) for v in best.mean(axis=1)]


def same_matrices_rmse(ours_exact: PredictabilityObjective) -> tuple[float, float]:
    """Paper's set: graspstate (exact radius) and ReservoirPy run on the same W, W_in, b."""
    from reservoirpy.nodes import Reservoir

    params = load_params(None)
    esn = build_reservoir(params, "arpack")
    rpy = ReservoirPyObjective(ours_exact)
    rpy._key = tuple(sorted(params.items()))
    rpy._reservoir = Reservoir(units=esn.n_units_, lr=params["leak_rate"], W=esn.W_,
                               Win=esn.W_in_, bias=esn.bias_, input_dim=3)
    return full_rmse(ours_exact, params), full_rmse(rpy, params)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, default=None)
    p.add_argument("--trials", type=int, default=60)
    p.add_argument("--sets", type=int, default=24)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    try:  # before any work: the ReservoirPy side runs only after graspstate's studies
        import reservoirpy  # noqa: F401
    except ImportError:
        raise SystemExit(NO_RESERVOIRPY) from None
    warnings.filterwarnings("ignore")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with tempfile.TemporaryDirectory(prefix="bench_tune.") as tmp:
        work = Path(tmp)
        dataset = args.dataset
        if dataset is None:
            from graspstate.sim import simulate_dataset

            dataset = work / "ds"
            simulate_dataset(dataset, render=False)
        dataset = dataset.resolve()
        ours = build_objective(dataset)
        print(f"dataset: {dataset if args.dataset else 'simulated default (seed 0)'}: "
              f"{ours.describe()}")
        print(f"threads per process: OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
        rpy = ReservoirPyObjective(ours)
        full_rmse(ours, load_params(None))  # warm-up: numba kernels, imports
        full_rmse(rpy, load_params(None))

        print("\n1. graspstate tune (seeded TPE, fold pruning, journal file):")
        rates = {}
        for workers in (1, 2):
            wall, span, s = study_rate(dataset, work, f"tpe{workers}", args.trials, workers)
            rates[workers] = span
            print(f"  {workers} worker(s): {wall:6.2f} trials/s wall (with start-up), "
                  f"{span:6.2f} trials/s over the trials' span; {s.n_trials} trials, "
                  f"{s.n_pruned} pruned, best RMSE {s.best_rmse:.4f}")
        print(f"  2 workers / 1 worker (span): x{rates[2] / rates[1]:.2f}")

        # Interleaved repeats, best of each: the machine is shared, so the fastest repeat is
        # the one least disturbed by other processes.
        sets = fixed_sets(args.sets)
        r_ours = r_rpy = 0.0
        for rep in range(args.repeats):
            r_ours = max(r_ours, random_trials_rate(ours, work, f"rand-ours-{rep}", args.sets))
            r_rpy = max(r_rpy, random_trials_rate(rpy, work, f"rand-rpy-{rep}", args.sets))
        o_ours, o_rpy = per_set_min_seconds([ours, rpy], sets, args.repeats)
        units = [q["n_units"] for q in sets]
        print(f"\n2. the same {args.sets} random sets (n_units {min(units)}..{max(units)}), "
              f"no pruning, 1 process, best of {args.repeats} interleaved repeats:")
        print(f"  through Optuna (journal file): graspstate {r_ours:7.2f} trials/s, "
              f"ReservoirPy {r_rpy:6.2f} trials/s, ratio x{r_ours / r_rpy:.1f} (target >= x10)")
        print(f"  objective alone (per set, fastest of {args.repeats}): graspstate "
              f"{1e3 * o_ours:6.1f} ms/set, ReservoirPy {1e3 * o_rpy:6.1f} ms/set, "
              f"ratio x{o_rpy / o_ours:.1f}")

        a, b = same_matrices_rmse(build_objective(dataset, radius="arpack"))
        print(f"\n3. same matrices, paper's set: graspstate RMSE {a:.12f}, ReservoirPy "
              f"{b:.12f} (|diff| {abs(a - b):.1e})")
    checks = [("trials/s through Optuna >= x10 ReservoirPy's", r_ours / r_rpy >= 10,
               f"x{r_ours / r_rpy:.1f}"),
              ("same RMSE as ReservoirPy on the same matrices (|diff| <= 1e-9)",
               abs(a - b) <= 1e-9, f"{abs(a - b):.1e}")]
    print("\ntargets:")
    for name, ok, value in checks:
        print(f"  {'PASS' if ok else 'FAIL'}  {name:62s} {value}")
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
