"""GSP benchmark against ReservoirPy 0.4 in one run (identical W, W_in, b).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_predictor.py [--quick]

Prints: the largest state difference to ReservoirPy (float64, must be <= 1e-9) and
of float32 to float64; best-of-rounds times and ratios for reservoir build, fit on 3x14
steps, one online step (reservoir + readout), a 14-step run, predict 14 steps, partial_fit
of one trial; what bounds the step (bytes of W per step against a measured streaming
rate); the ratio targets of issue 4 with PASS/FAIL; which readout encoding predicts better on the
simulated default dataset; and whether float32 gives the same predicted classes as float64
on every evaluation split (which decides the default precision).

Needs the ``bench`` extra (``.venv/bin/pip install -e ".[bench]"``); BLAS is pinned to one
thread below, before NumPy loads.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

NO_RESERVOIRPY = ("error: this benchmark compares against ReservoirPy, which is not installed: "
                  "install the bench extra with .venv/bin/pip install -e \".[bench]\" "
                  "(in the repository's root)")


def best_s(fn: Callable[[], object], reps: int, warmup: int = 3,
           setup: Callable[[], object] | None = None) -> float:
    """Fastest of ``reps`` timed calls (the machine is shared: the minimum is the figure
    least disturbed by other processes; both libraries are measured the same way)."""
    for _ in range(warmup):
        if setup:
            setup()
        fn()
    times = []
    for _ in range(reps):
        if setup:
            setup()
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.min(times))


def per_call_s(fn: Callable[[], object], calls: int, rounds: int) -> float:
    """Fastest over rounds of the mean time of ``calls`` back-to-back calls."""
    for _ in range(min(calls, 200)):
        fn()
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t) / calls)
    return float(np.min(out))


def fmt_t(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:8.1f} µs"
    return f"{seconds * 1e3:8.2f} ms"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    q = 0.25 if args.quick else 1.0

    try:
        import reservoirpy
        from reservoirpy.nodes import Reservoir, Ridge
    except ImportError:
        raise SystemExit(NO_RESERVOIRPY) from None

    from graspstate.evaluation import gsp as ev
    from graspstate.predictor import esn as esn_mod
    from graspstate.predictor.esn import EchoStateNetwork, connectivity_from_sparsity
    from graspstate.predictor.gsp import GraspStatePredictor, labelled_steps
    from graspstate.predictor.params import load_params
    from graspstate.predictor.ridge import decode_scores, encode_states
    from graspstate.sim import simulate_dataset

    params = load_params(None)
    c = connectivity_from_sparsity(params["sparsity"], params["sparsity_meaning"])
    print(f"graspstate GSP benchmark — ReservoirPy {reservoirpy.__version__}, "
          f"NumPy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"paper ESN: n={params['n_units']}, connectivity {c:.3f} "
          f"(sparsity {params['sparsity']} read as {params['sparsity_meaning']}), "
          f"sr {params['spectral_radius']}, leak {params['leak_rate']}, "
          f"ridge {params['ridge']}")

    with tempfile.TemporaryDirectory(prefix="gsp-bench-") as tmp:
        ds = simulate_dataset(Path(tmp) / "ds", render=False)
        trials_by_object = {o: list(ds.trials(o)) for o in ds.objects()}
    data = ev.prepare(trials_by_object)
    obj = next(iter(data))
    trials = trials_by_object[obj]

    # ----------------------------------------------------------- models
    esn64 = EchoStateNetwork(dtype=np.float64)
    esn32 = EchoStateNetwork(dtype=np.float32)
    # Against ReservoirPy the training is the paper's (the recorded trials only): the peer
    # fits the same 3 sequences. The package default also fits each trial's mirror; its
    # fit and partial_fit are timed below as well, and the partial_fit target is on it.
    gsp = {dt: GraspStatePredictor(dtype=dt, mirror_fingers=False)
           for dt in (np.float64, np.float32)}
    for g in gsp.values():
        g.fit(obj, trials[:3]).use(obj)
    scaler = gsp[np.float64].scaler(obj)
    U_list = [scaler.transform(labelled_steps(t)[0]) for t in trials[:3]]
    # ReservoirPy wants one target per input step: the next-step label, the last repeated
    Y_list = [encode_states(np.r_[labelled_steps(t)[1][1:], labelled_steps(t)[1][-1]],
                            "ordinal") for t in trials[:3]]
    U = U_list[0]

    def rpy_reservoir(esn: EchoStateNetwork) -> Reservoir:
        return Reservoir(W=esn.W_.tocsr(), Win=esn.W_in_.copy(), bias=esn.bias_.copy(),
                         lr=esn.leak_rate)

    # ---------------------------------------------------------- equality
    rp_res = rpy_reservoir(esn64)
    ref = rp_res.run(U)
    diff64 = float(np.max(np.abs(esn64.run(U) - ref)))
    diff32 = float(np.max(np.abs(esn32.run(U).astype(np.float64) - ref)))
    long_u = np.random.default_rng(0).random((500, 3))
    diff64_long = float(np.max(np.abs(esn64.run(long_u) - rpy_reservoir(esn64).run(long_u))))
    print("\nstates vs ReservoirPy (same W, W_in, b):")
    print(f"  float64  max |Δx| = {diff64:.2e} (14 steps), {diff64_long:.2e} (500 random steps)")
    print(f"  float32  max |Δx| = {diff32:.2e} (layout {esn32.layout_})")

    # ---------------------------------------------- spectral radius check
    # The build scales W by a cheap estimate of ρ(W) (Arnoldi on W⁴); against LAPACK's dense
    # eigenvalues, and what its error does to the states (same W up to the scale factor).
    import scipy.linalg

    rel_errs = []
    for s_ in range(4):
        w0, rho_est = esn_mod.unit_reservoir(params["n_units"], c, 50_000 + s_)
        rho_ref = float(np.max(np.abs(scipy.linalg.eigvals(w0.toarray()))))
        rel_errs.append(abs(rho_est - rho_ref) / rho_ref)
    rho_true = float(np.max(np.abs(scipy.linalg.eigvals(esn64.W_.toarray()))))
    esn_exact = EchoStateNetwork.from_matrices(
        esn64.W_ * (params["spectral_radius"] / rho_true), esn64.W_in_, esn64.bias_,
        esn64.leak_rate)
    dx_radius = max(float(np.max(np.abs(esn64.run(u_) - esn_exact.run(u_))))
                    for u_ in (U, long_u))
    print(f"spectral radius: max relative error {max(rel_errs):.1e} over 4 new seeds, "
          f"{abs(rho_true - params['spectral_radius']) / params['spectral_radius']:.1e} for "
          f"the paper ESN, whose states move by {dx_radius:.1e} against exact scaling")

    # ----------------------------------------------------------- timings
    rows: list[tuple[str, float, float | None]] = []
    seeds = iter(range(1000, 100000))

    def ours_build() -> None:
        esn_mod.unit_reservoir.cache_clear()
        EchoStateNetwork(seed=next(seeds), dtype=np.float32)

    def rpy_build() -> None:
        r = Reservoir(params["n_units"], lr=params["leak_rate"], sr=params["spectral_radius"],
                      input_scaling=params["input_scaling"], rc_connectivity=c,
                      input_connectivity=1.0, seed=next(seeds))
        r.initialize(U[:1])

    reps = max(5, int(20 * q))
    rows.append(("reservoir build (cold, new seed)", best_s(ours_build, reps),
                 best_s(rpy_build, reps)))

    g32 = gsp[np.float32]
    raws = [labelled_steps(t)[0] for t in trials[:3]]
    sts = [labelled_steps(t)[1] for t in trials[:3]]

    def rpy_fit() -> None:
        model = rpy_reservoir(esn64) >> Ridge(ridge=params["ridge"])
        model.fit(U_list, Y_list)

    rows.append(("fit on 3 x 14 steps", best_s(lambda: g32.fit_features(obj, raws, sts),
                                                   max(10, int(50 * q))),
                 best_s(rpy_fit, max(5, int(20 * q)))))
    g32m = GraspStatePredictor(dtype=np.float32, esn=g32.esn_)  # default: mirrored fingers
    g64m = GraspStatePredictor(dtype=np.float64, esn=gsp[np.float64].esn_)
    assert g32m.mirror_fingers and g64m.mirror_fingers
    rows.append(("  fit, mirrored fingers (default)",
                 best_s(lambda: g32m.fit_features(obj, raws, sts), max(10, int(50 * q))),
                 None))

    u_t = U[5].astype(np.float32)
    rp_model = rpy_reservoir(esn64) >> Ridge(ridge=params["ridge"])
    rp_model.fit(U_list, Y_list)
    calls, rounds = int(4000 * q) + 100, 7
    rows.append(("one online step (reservoir+readout)", per_call_s(lambda: g32.step(u_t),
                                                                    calls, rounds),
                 per_call_s(lambda: rp_model.step(U[5]), calls, rounds)))
    x32 = esn32.zero_state()
    rp_single = rpy_reservoir(esn64)
    rp_single.run(U[:1])
    rows.append(("  reservoir step only", per_call_s(lambda: esn32.step(u_t, x32), calls,
                                                     rounds),
                 per_call_s(lambda: rp_single.step(U[5]), calls, rounds)))
    U32 = U.astype(np.float32)
    rows.append(("14-step run (reservoir)", per_call_s(lambda: esn32.run(U32), calls // 10,
                                                       rounds),
                 per_call_s(lambda: rp_single.run(U), calls // 10, rounds)))
    # features -> states on both sides: the raw step features of a held-out trial, scaled,
    # run through reservoir and readout, decoded (the step features themselves, ~50 µs, are
    # not timed: the peer never computes them)
    raw_test = labelled_steps(trials[3])[0]
    scaler32 = g32.scaler(obj)

    def ours_predict() -> np.ndarray:
        return decode_scores(g32.scores_from_features(obj, raw_test), "ordinal")

    def rpy_predict() -> np.ndarray:
        return decode_scores(rp_model.run(scaler32.transform(raw_test)), "ordinal")

    assert np.array_equal(ours_predict(), g32.predict(trials[3]))
    rows.append(("predict 14 steps", per_call_s(ours_predict, calls // 20, rounds),
                 per_call_s(rpy_predict, calls // 20, rounds)))

    def refit() -> None:
        g32m.fit(obj, trials[:3])

    pf = best_s(lambda: g32m.partial_fit(obj, trials[3]), max(10, int(40 * q)), setup=refit)
    rows.append(("partial_fit of one trial (default)", pf, None))
    pf_plain = best_s(lambda: g32.partial_fit(obj, trials[3]), max(10, int(40 * q)),
                      setup=lambda: g32.fit(obj, trials[:3]))
    rows.append(("  partial_fit, unmirrored (paper)", pf_plain, None))
    # the readout's Cholesky factor is extended, not recomputed: the cost grows as N² with
    # the stored samples, not N³ (N = 260 after ten mirrored trials)
    from graspstate.sim.trials import simulate_trial, trial_seed

    more = [simulate_trial(obj, seed=trial_seed(1, obj, i), trial_id=f"extra_{i:02d}",
                           render=False) for i in range(11)]
    pf_11 = best_s(lambda: g32m.partial_fit(obj, more[10]), max(10, int(40 * q)),
                   setup=lambda: g32m.fit(obj, more[:10]))
    rows.append(("  partial_fit of the 11th trial", pf_11, None))
    pf_refit = best_s(lambda: g32m.partial_fit(obj, trials[3], refit_scaler=True),
                      max(10, int(40 * q)), setup=refit)
    rows.append(("  partial_fit, refit_scaler=True", pf_refit, None))
    pf64 = best_s(lambda: g64m.partial_fit(obj, trials[3]), max(10, int(40 * q)),
                  setup=lambda: g64m.fit(obj, trials[:3]))
    rows.append(("  partial_fit, float64", pf64, None))
    g64 = gsp[np.float64]
    t64_step = per_call_s(lambda: g64.step(U[5]), calls, rounds)
    rows.append(("  one online step, float64 (csr)", t64_step, None))

    print(f"\n{'operation':38s} {'graspstate':>12s} {'ReservoirPy':>12s} {'ratio':>7s}")
    ratio: dict[str, float] = {}
    for name, ours, theirs in rows:
        r = ours / theirs if theirs else float("nan")
        ratio[name.strip()] = r
        print(f"{name:38s} {fmt_t(ours):>12s} {fmt_t(theirs) if theirs else '—':>12s} "
              f"{(f'{r:7.3f}' if theirs else '     —')}")
    run_row = next(r for r in rows if r[0] == "14-step run (reservoir)")
    per_step_run = run_row[1] / U.shape[0]
    per_step_rpy = run_row[2] / U.shape[0]  # type: ignore[operator]
    print(f"  (14-step run per step: {fmt_t(per_step_run).strip()} vs "
          f"{fmt_t(per_step_rpy).strip()})")
    layout = esn32._perm
    if layout is not None:
        from graspstate.predictor import simd

        print(f"  perm layout: {layout.vals.size // 16} slots for {esn32.W_.nnz} non-zeros "
              f"({layout.vals.size / esn32.W_.nnz:.2f}x), {layout.bytes_per_step / 1024:.0f} "
              f"KiB of W per step (dense float32 {esn32.n_units_ ** 2 * 4 / 1024:.0f} KiB, "
              f"CSR float64 {esn32.W_.nnz * 12 / 1024:.0f} KiB)")
        # the bound: streaming rate of a cache-resident matrix, measured with BLAS sgemv
        xs = np.zeros(layout.padded_x, dtype=np.float32)
        xs[: esn32.n_units_] = 0.1
        rs = np.zeros(layout.padded_out, dtype=np.float32)
        from numba import njit

        cf = simd.perm_matvec_cfunc()

        @njit
        def repeat_matvec(vals, idx, tptr, ns, nb, x, out, reps):  # pragma: no cover
            for _ in range(reps):
                cf(vals.ctypes.data, idx.ctypes.data, tptr.ctypes.data, x.ctypes.data,
                   out.ctypes.data, ns, nb)

        reps_mv = 20
        t_mv = per_call_s(lambda: repeat_matvec(layout.vals, layout.idx, layout.tile_ptr,
                                                layout.n_slices, layout.n_blocks, xs, rs,
                                                reps_mv), 5, 4 * rounds) / reps_mv
        @njit(fastmath=True)
        def stream_sum(a, reps):  # pragma: no cover - a pure L2 read of the same bytes
            total = np.float32(0)
            for _ in range(reps):
                acc = np.float32(0)
                for i in range(a.shape[0]):
                    acc += a[i]
                total += acc
            return total

        a = np.full(layout.bytes_per_step // 4, 1e-3, dtype=np.float32)
        t_read = per_call_s(lambda: stream_sum(a, reps_mv), 5, 4 * rounds) / reps_mv
        rate = a.nbytes / t_read
        print(f"  W·x alone (perm kernel, called from numba): {fmt_t(t_mv).strip()}; "
              f"a plain vectorised read of the same {a.nbytes / 1024:.0f} KiB (L2-resident) "
              f"takes {fmt_t(t_read).strip()} ({rate / 1e9:.0f} GB/s) -> kernel at "
              f"{t_read / t_mv:.0%} of the read bound")

    # ------------------------------------------------------------ targets
    targets = [
        ("state difference to ReservoirPy <= 1e-9", diff64 <= 1e-9 and diff64_long <= 1e-9,
         f"{max(diff64, diff64_long):.1e}"),
        ("one step <= 1/3 of ReservoirPy", ratio["one online step (reservoir+readout)"] <= 1 / 3,
         f"{ratio['one online step (reservoir+readout)']:.3f}"),
        ("14-step run <= 1/3", ratio["14-step run (reservoir)"] <= 1 / 3,
         f"{ratio['14-step run (reservoir)']:.3f}"),
        ("fit <= 1/12", ratio["fit on 3 x 14 steps"] <= 1 / 12,
         f"{ratio['fit on 3 x 14 steps']:.3f}"),
        ("build <= 1/5", ratio["reservoir build (cold, new seed)"] <= 1 / 5,
         f"{ratio['reservoir build (cold, new seed)']:.3f}"),
        ("partial_fit <= 1 ms", pf <= 1e-3, fmt_t(pf).strip()),
    ]
    print("\ntargets (issue 4):")
    for name, ok, value in targets:
        print(f"  {'PASS' if ok else 'FAIL'}  {name:42s} {value}")

    # -------------------------------------------------- encodings / dtype
    print("\nreadout encodings, predictability on the simulated default dataset (seed 0):")
    preds: dict[str, dict] = {}
    for enc in ("ordinal", "onehot"):
        res = ev.predictability(data, dict(params, encoding=enc), baselines=False,
                                dtype=np.float32)
        preds[enc] = res
        print(f"  {enc:8s} " + "  ".join(
            f"{o}: acc {r['accuracy']:.3f} IoU {r['iou_appropriate']:.3f}"
            for o, r in res["per_object"].items())
            + f"  | all: acc {res['all_objects']['accuracy']:.3f}")
    def rank(e: str) -> tuple[float, float]:
        return (preds[e]["all_objects"]["accuracy"], preds[e]["all_objects"]["iou_appropriate"])

    better = max(preds, key=rank)
    if all(rank(e) == rank(better) for e in preds):
        print("  better on this dataset: neither (a tie in accuracy and IoU)")
    else:
        print(f"  better on this dataset: {better}")

    print("\nfloat32 vs float64 on every evaluation split (predictability + adaptability):")
    same = True
    worst = 0.0
    for o, items in data.items():
        for dt_pair in ((np.float64, np.float32),):
            g_a, g_b = (GraspStatePredictor(dtype=d) for d in dt_pair)
            splits = [(tr, te) for n_tr in (1, 2, 3)
                      for tr, te in ev.combination_splits(len(items), n_tr)]
            for tr, te in splits:
                for g in (g_a, g_b):
                    g.fit_features(o, [items[i].raw for i in tr],
                                   [items[i].states for i in tr])
                for i in te:
                    s_a = g_a.scores_from_features(o, items[i].raw)
                    s_b = g_b.scores_from_features(o, items[i].raw)
                    x_a = g_a.esn_.run(g_a.scaler(o).transform(items[i].raw))
                    x_b = g_b.esn_.run(g_b.scaler(o).transform(items[i].raw))
                    worst = max(worst, float(np.max(np.abs(x_a - x_b))))
                    if not np.array_equal(decode_scores(s_a, "ordinal"),
                                          decode_scores(s_b, "ordinal")):
                        same = False
    print(f"  max |x32 − x64| = {worst:.2e} (<= 1e-5: {worst <= 1e-5}); identical classes: "
          f"{same}")
    print(f"  default precision: {'float32' if same and worst <= 1e-5 else 'float64'}")
    return 0 if all(ok for _, ok, _ in targets) else 1


if __name__ == "__main__":
    raise SystemExit(main())
