"""Throughput of ``graspstate tune``: trials per second with 1 and 2 workers, against a
ReservoirPy-based objective (same protocol, same hyperparameter sets) in the same run.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_tune.py [--dataset DS]
        [--trials 60] [--rpy-trials 12] [--sets 12]

Without ``--dataset`` it simulates the default dataset (``graspstate.sim.simulate_dataset``,
seed 0, no video) into a temporary folder. Three figures:

1. study throughput: ``--trials`` trials of a fresh study (seeded TPE, fold pruning, journal
   file) with 1 and with 2 worker processes, wall time from first ask to last tell;
2. the same study with the ReservoirPy objective (1 worker, ``--rpy-trials`` trials);
3. per-evaluation cost: ``--sets`` fixed hyperparameter sets (Optuna's RandomSampler, seed 0,
   over the search space) scored in full (4 folds, no pruning) by both objectives, with the
   largest difference in RMSE between the two (they differ only through the random reservoir
   draws, so the RMSEs are close but not equal).

The ReservoirPy objective is written as a ReservoirPy user would: per trial one
``Reservoir`` (units, lr, sr, input_scaling, rc_connectivity, seed), per sequence
``reset()`` + ``run()``, per object and fold ``Ridge(ridge).fit`` then ``predict``.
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
from graspstate.predictor.params import load_params  # noqa: E402
from graspstate.tuning.objective import PredictabilityObjective, build_objective  # noqa: E402
from graspstate.tuning.space import suggest_params  # noqa: E402
from graspstate.tuning.study import (  # noqa: E402
    TuneRequest,
    full_rmse,
    prepare_study,
    run_workers,
    summarize,
)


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
            train = np.concatenate([g for j, g in enumerate(groups) if j != fold])
            scaler = FeatureScaler().fit(seqs[i].raw for i in train)

            def states(i: int, scaler: FeatureScaler = scaler) -> np.ndarray:
                if reservoir.initialized:
                    reservoir.reset()
                return reservoir.run(scaler.transform(seqs[i].raw))

            x = np.vstack([states(i)[:-1] for i in train])
            y = np.concatenate([seqs[i].states[1:] for i in train]).astype(float)[:, None]
            readout = Ridge(ridge=float(params["ridge"])).fit(x, y)
            for i in groups[fold]:
                err = readout.predict(states(i)[:-1])[:, 0] - seqs[i].states[1:]
                sse += float(err @ err)
                count += err.size
        return sse, count


def build_reservoirpy_objective(dataset: Path) -> ReservoirPyObjective:
    return ReservoirPyObjective(build_objective(dataset))


def study_rate(dataset: Path, work: Path, name: str, n_trials: int, workers: int,
               factory: str) -> tuple[float, Any]:
    request = TuneRequest(dataset=dataset, n_trials=n_trials, storage=str(work / f"{name}.j"),
                          study_name=name, seed=0, workers=workers,
                          base_params=load_params(None), objective_factory=factory)
    prepare_study(request, {"bench": name})
    t0 = time.perf_counter()
    run_workers(request)
    wall = time.perf_counter() - t0
    summary = summarize(request.storage, name, request.base_params)
    return summary.n_trials / wall, summary


def fixed_sets(n: int) -> list[dict[str, Any]]:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    base = load_params(None)
    return [suggest_params(study.ask(), base) for _ in range(n)]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, default=None)
    p.add_argument("--trials", type=int, default=60)
    p.add_argument("--rpy-trials", type=int, default=12)
    p.add_argument("--sets", type=int, default=12)
    args = p.parse_args()
    warnings.filterwarnings("ignore")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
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
        full_rmse(ours, load_params(None))  # warm-up: numba kernels, imports

        ours_factory = "graspstate.tuning.objective:build_objective"
        rpy_factory = "bench_tune:build_reservoirpy_objective"
        rate1, s1 = study_rate(dataset, work, "ours1", args.trials, 1, ours_factory)
        rate2, s2 = study_rate(dataset, work, "ours2", args.trials, 2, ours_factory)
        rate_r, sr = study_rate(dataset, work, "rpy1", args.rpy_trials, 1, rpy_factory)
        print("\nstudy throughput (fresh study, seeded TPE, fold pruning, journal file):")
        print(f"  graspstate, 1 worker : {rate1:7.2f} trials/s  ({s1.n_trials} trials, "
              f"{s1.n_pruned} pruned, best RMSE {s1.best_rmse:.4f})")
        print(f"  graspstate, 2 workers: {rate2:7.2f} trials/s  ({s2.n_trials} trials, "
              f"{s2.n_pruned} pruned, best RMSE {s2.best_rmse:.4f})  "
              f"x{rate2 / rate1:.2f} vs 1 worker (includes process start-up)")
        print(f"  ReservoirPy, 1 worker: {rate_r:7.2f} trials/s  ({sr.n_trials} trials, "
              f"{sr.n_pruned} pruned)")
        print(f"  ratio graspstate/ReservoirPy (1 worker): x{rate1 / rate_r:.1f}")

        sets = fixed_sets(args.sets)
        rpy = ReservoirPyObjective(ours)
        full_rmse(rpy, sets[0])  # warm-up
        t0 = time.perf_counter()
        ours_rmse = [full_rmse(ours, q) for q in sets]
        t_ours = (time.perf_counter() - t0) / len(sets)
        t0 = time.perf_counter()
        rpy_rmse = [full_rmse(rpy, q) for q in sets]
        t_rpy = (time.perf_counter() - t0) / len(sets)
        diff = max(abs(a - b) for a, b in zip(ours_rmse, rpy_rmse, strict=True)
                   if math.isfinite(a) and math.isfinite(b))
        units = [q["n_units"] for q in sets]
        print(f"\nfull evaluation (4 folds, no pruning) of {len(sets)} fixed random sets "
              f"(n_units {min(units)}..{max(units)}), 1 process:")
        print(f"  graspstate : {1e3 * t_ours:8.1f} ms/set  ({1 / t_ours:6.2f} sets/s)")
        print(f"  ReservoirPy: {1e3 * t_rpy:8.1f} ms/set  ({1 / t_rpy:6.2f} sets/s)")
        print(f"  ratio: x{t_rpy / t_ours:.1f} (target >= x10); largest |RMSE difference| "
              f"{diff:.4f} (different random reservoirs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
