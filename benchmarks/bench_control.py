"""Per-step overhead of the ForceAdjuster itself (sensors, robot and predictor excluded).

Runs full 14-step ramps against instant in-memory sensors and a constant predictor, times
every call into them, and reports the controller's own time per force step:

    overhead_step = (wall time of the ramp - time inside sensor/robot/clock/predictor
                     - calls x the timing wrapper's own cost) / steps

The peer, in the same run, is the obvious way to build u_k: recompute the features of the
whole trial so far with :func:`graspstate.features.raw_step_features` at every step (what an
offline pipeline does), timed on the same samples against the adjuster's own u_k path (the
settled sample minus the baseline, scaled), so the ratio compares like with like. Also
reports one ESN step of the real GSP when ``graspstate.predictor`` is available, to put the
overhead in proportion.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_control.py [--runs 300]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from graspstate.control.force_adjuster import ForceAdjuster, _FastScaler, settled_features
from graspstate.data.trial import Trial
from graspstate.features import BASELINE_SAMPLES, FeatureScaler, raw_step_features
from graspstate.states import APPROPRIATE

SAMPLES_PER_STEP = 10  # --samples-per-step; the simulator's trials have 40 (40 Hz, 1 s steps)


class Meter:
    """Times calls into the rig; call counts let the wrappers' own cost be subtracted."""

    def __init__(self) -> None:
        self.inside = 0.0
        self.calls = [0, 0]  # calls with no argument, with one argument

    def timed(self, fn):
        def wrapper(*a):
            self.calls[len(a)] += 1
            t = time.perf_counter()
            try:
                return fn(*a)
            finally:
                self.inside += time.perf_counter() - t
        return wrapper


class _Dummy:
    def zero(self) -> None:
        return None

    def one(self, x: object) -> None:
        return None


def wrapper_cost(n: int = 50000) -> tuple[float, float]:
    """Seconds per wrapped call (no argument, one argument) spent outside the timed
    interval: the meter's own cost, measured on bound methods like the rig's."""
    out = []
    d = _Dummy()
    for args in ((), (1.0,)):
        meter = Meter()
        f = meter.timed(d.one if args else d.zero)
        best = float("inf")
        for _ in range(5):
            meter.inside = 0.0
            t = time.perf_counter()
            for _ in range(n):
                f(*args)
            best = min(best, (time.perf_counter() - t - meter.inside) / n)
        out.append(max(0.0, best))
    return out[0], out[1]


class InstantRig:
    def __init__(self, meter: Meter, rng: np.random.Generator) -> None:
        self.readings = 37400 + rng.normal(0, 2, (64, 2, 16, 3))
        self.i = 0
        self.force = 0.0
        self.t = 0.0
        self.apply_force = meter.timed(self._apply)
        self.read_force = meter.timed(self._read_force)
        self.read = meter.timed(self._read)
        self.now = meter.timed(self._now)
        self.sleep = meter.timed(self._sleep)

    def _apply(self, f: float) -> None:
        self.force = f

    def _read_force(self) -> float:
        return self.force

    def _read(self) -> np.ndarray:
        self.i = (self.i + 1) % 64
        return self.readings[self.i]

    def _now(self) -> float:
        return self.t

    def _sleep(self, s: float) -> None:
        self.t += s


class ConstantPredictor:
    def __init__(self, meter: Meter) -> None:
        self._scaler = FeatureScaler(np.zeros(3), np.array([3000.0, 3000.0, 1.4]))
        self._scores = np.array([0.0, 1.0, 0.0])
        self.step = meter.timed(self._step)

    def use(self, name: str) -> None:
        return None

    def reset(self) -> None:
        return None

    def scaler(self, name: str) -> FeatureScaler:
        return self._scaler

    def _step(self, u: np.ndarray) -> tuple[int, np.ndarray]:
        return APPROPRIATE, self._scores


def controller_overhead(runs: int, seed: int, samples_per_step: int = SAMPLES_PER_STEP
                        ) -> tuple[list[float], Trial]:
    rng = np.random.default_rng(seed)
    adjuster = ForceAdjuster(samples_per_step=samples_per_step, record_camera=False)
    per_step = []
    trial = None
    cost = wrapper_cost()
    for _ in range(runs):
        meter = Meter()
        rig = InstantRig(meter, rng)
        pred = ConstantPredictor(meter)
        t = time.perf_counter()
        result = adjuster.run(pred, "bench", rig, rig, clock=rig)
        wall = time.perf_counter() - t
        steps = len(result.steps)
        own = wall - meter.inside - meter.calls[0] * cost[0] - meter.calls[1] * cost[1]
        per_step.append(own / steps)
        trial = result.trial
    assert trial is not None
    return per_step, trial


def peer_recompute(trial: Trial, runs: int) -> list[float]:
    """u_k by recomputing the features of the trial so far at every step."""
    scaler = FeatureScaler(np.zeros(3), np.array([3000.0, 3000.0, 1.4]))
    ends = np.flatnonzero(np.r_[trial.step[1:] != trial.step[:-1], True]) + 1
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        for end in ends:
            part = Trial(trial.object, trial.trial_id, trial.time_s[:end], trial.force_N[:end],
                         trial.step[:end], trial.tactile[:end])
            scaler.transform(raw_step_features(part)[-1])
        out.append((time.perf_counter() - t) / len(ends))
    return out


def ours_u_k(trial: Trial, runs: int) -> list[float]:
    """u_k as the adjuster builds it, per step: the settled sample minus the step-0
    baseline (:func:`settled_features`), then the object's scaler, on the same samples as
    :func:`peer_recompute` (the baseline once, at step 0, as in the ramp)."""
    scaler = _FastScaler(FeatureScaler(np.zeros(3), np.array([3000.0, 3000.0, 1.4])))
    last = np.flatnonzero(np.r_[trial.step[1:] != trial.step[:-1], True])
    raw = np.empty(3)
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        baseline = np.median(trial.tactile[np.flatnonzero(trial.step == 0)[:BASELINE_SAMPLES]],
                             axis=0)
        for i in last:
            settled_features(trial.tactile[i], baseline, trial.force_N[i], raw)
            scaler(raw)
        out.append((time.perf_counter() - t) / len(last))
    return out


def esn_step_time(runs: int) -> float | None:
    """Median time of one reservoir update of the paper-sized GSP (628 units, float32 as the
    GSP runs it), for scale."""
    try:
        from graspstate.predictor.esn import EchoStateNetwork
    except ImportError:
        return None
    esn = EchoStateNetwork(seed=0, dtype=np.float32)  # the GSP's default precision
    x = esn.zero_state()
    scratch = np.empty_like(x)
    u = np.array([0.3, 0.3, 0.5], dtype=np.float32)
    for _ in range(50):
        esn.step(u, x, scratch)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        esn.step(u, x, scratch)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples-per-step", type=int, default=SAMPLES_PER_STEP)
    args = parser.parse_args()
    n = args.samples_per_step
    controller_overhead(20, args.seed, n)  # warm up
    ours, trial = controller_overhead(args.runs, args.seed, n)
    peer = peer_recompute(trial, args.runs)
    u_ours = ours_u_k(trial, args.runs)
    med, p90 = statistics.median(ours), float(np.percentile(ours, 90))
    peer_med, u_med = statistics.median(peer), statistics.median(u_ours)
    print(f"ForceAdjuster own overhead per force step ({n} samples/step, "
          f"{args.runs} ramps of 14 steps; recording every sample, u_k, decision, record):")
    print(f"  median {med * 1e6:8.1f} us   p90 {p90 * 1e6:8.1f} us   (target: median <= 100 us)")
    print("u_k per step, same samples:")
    print(f"  ours (settled sample - baseline, scaled):           median {u_med * 1e6:8.1f} us")
    print(f"  peer (recompute features of the trial so far):      median "
          f"{peer_med * 1e6:8.1f} us")
    print(f"  ratio peer / ours: {peer_med / u_med:6.2f}x")
    esn = esn_step_time(args.runs)
    if esn is not None:
        print(f"for scale: one reservoir step of the GSP (628 units): median "
              f"{esn * 1e6:8.1f} us")
    ok = med <= 100e-6
    print("PASS" if ok else "FAIL", "median <= 100 us")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
