"""``graspstate tune``: the Optuna hyperparameter search of §IV-C (see docs/tuning.md)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import time
from pathlib import Path
from typing import Any

from rich.table import Table

from graspstate.cli.app import App, Output, check_output_folder, fmt, seed_value
from graspstate.errors import InputError

STUDY_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
# The keys of a hyperparameter file that are not searched: every trial takes them from
# --params (graspstate.predictor.params.GSP_KEYS minus tuning.space.SEARCHED_KEYS; written out
# here so that `--help` does not import optuna; tests/tuning/test_cli_tune.py checks it).
UNSEARCHED_KEYS = ("sparsity_meaning", "encoding", "seed", "mirror_fingers",
                   "input_connectivity", "bias_scaling")


def register(app: App) -> None:
    app.command("tune", "search the ESN and ridge hyperparameters with Optuna (RMSE of the "
                "ordinal readout, 4-fold predictability protocol, all objects)",
                _configure, _run)


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path,
                   help="dataset folder; its annotated trials are used (objects need at least 2)")
    p.add_argument("--trials", type=int, default=60,
                   help="the study's total number of trials (complete + pruned), counted over "
                        "all workers and earlier runs, not new trials: on an existing study "
                        "only the missing ones run (default 60)")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes on this machine (default 1)")
    p.add_argument("--storage", default=None,
                   help="journal file path, or postgresql://user:pass@host:port/db for workers "
                        "on several machines; other URLs (sqlite://, mysql://, ...) are "
                        "refused (default OUT/study.journal)")
    p.add_argument("--study", default="gsp", help="study name (default gsp); the same "
                   "--storage and --study join an existing study")
    p.add_argument("--seed", type=seed_value, default=0, help="seed of the TPE sampler (default 0)")
    p.add_argument("--params", type=Path, default=None,
                   help="hyperparameter file whose unsearched keys ("
                        + ", ".join(UNSEARCHED_KEYS)
                        + ") every trial keeps (default: the paper's file)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for params.json, history.png, summary.json (default "
                        "DATASET/_cache/tune/STUDY)")


def _run(args: argparse.Namespace, out: Output) -> int:
    from graspstate.data.atomic import atomic_write_json
    from graspstate.data.store import Dataset
    from graspstate.predictor.params import load_params, save_params
    from graspstate.tuning.objective import build_objective
    from graspstate.tuning.plot import history_png
    from graspstate.tuning.space import SEARCHED_KEYS
    from graspstate.tuning.storage import check_storage, describe
    from graspstate.tuning.study import (
        TuneRequest,
        full_rmse,
        prepare_study,
        run_workers,
        summarize,
    )

    optuna_quiet()
    if args.trials < 1:
        raise InputError("must be at least 1", field="--trials", value=args.trials)
    if args.workers < 1:
        raise InputError("must be at least 1", field="--workers", value=args.workers)
    if not STUDY_NAME.fullmatch(args.study):
        raise InputError("letters, digits, '.', '_' and '-' only (at most 64)",
                         field="--study", value=args.study)
    # Every check before anything is created: a URL is never taken for a file path (resolving
    # "sqlite:///x.db" made it the folder "sqlite:"), and a bad --out fails now, not at the end.
    storage = check_storage(args.storage) if args.storage is not None else None
    check_output_folder(args.out, "--out")
    dataset = Dataset(args.dataset)
    paper_file = load_params(None)
    base = load_params(args.params) if args.params is not None else paper_file
    # the paper's six searched values, trained as every trial of this study is (the unsearched
    # keys of --params: mirror_fingers, encoding, seed, ...), so the comparison is like for like
    paper = {**base, **{k: paper_file[k] for k in SEARCHED_KEYS}}
    objective = build_objective(args.dataset)  # validates the data before any worker starts
    out_dir = args.out if args.out is not None else dataset.cache_dir("tune") / args.study
    if storage is None:
        storage = check_storage(out_dir / "study.journal")
    request = TuneRequest(dataset=args.dataset.resolve(), n_trials=args.trials,
                          storage=storage, study_name=args.study, seed=args.seed,
                          workers=args.workers, base_params=dict(base))
    prepare_study(request, objective.fingerprint())  # opens (a journal: creates) the storage
    out_dir.mkdir(parents=True, exist_ok=True)
    before = summarize(storage, args.study, base)
    # no more workers than new trials (64 workers for 3 trials spawned 64 processes)
    to_run = max(0, args.trials - before.n_trials - before.n_running)
    workers = max(1, min(args.workers, to_run))
    if workers != request.workers:
        request = dataclasses.replace(request, workers=workers)
    cores = os.cpu_count() or 1
    if workers > cores:
        out.info(f"{workers} workers on {cores} cores: they will share the cores, and each "
                 "trial takes that much longer")
    out.info(f"study {args.study!r} on {describe(storage)}: "
             f"{_plan(before.n_trials, before.n_running, args.trials, workers)}; "
             f"{objective.describe()}")

    started = time.perf_counter()
    with out.progress("tuning", args.trials) as advance:
        seen = [0]

        def on_poll(n_finished: int) -> None:
            if n_finished > seen[0]:
                advance(n_finished - seen[0])
                seen[0] = n_finished

        codes = run_workers(request, on_poll=on_poll)
    elapsed = time.perf_counter() - started
    if any(codes):
        out.info(f"worker exit codes {codes}: see the traceback above")
        return 1
    summary = summarize(storage, args.study, base)
    paper_rmse = full_rmse(objective, paper)
    # The search scales W with the cheap circular-law radius; evaluate/control build the
    # predictor's reservoir with the exact one. Both sets re-scored that way, for the record.
    exact = build_objective(args.dataset, radius="arpack")
    exact_rmse = {"paper_rmse": full_rmse(exact, paper),
                  "best_rmse": (None if summary.best_params is None
                                else full_rmse(exact, summary.best_params))}

    params_file = out_dir / "params.json"
    if summary.best_params is not None:
        save_params(params_file, summary.best_params,
                    source=f"graspstate tune: study {args.study}, trial {summary.best_trial}",
                    rmse=summary.best_rmse)
    png = out_dir / "history.png"
    history_png(png, summary.history, paper_rmse=paper_rmse,
                title=f"study {args.study}: {summary.n_trials} trials "
                      f"({summary.n_pruned} pruned)")
    payload: dict[str, Any] = {
        "n_trials": summary.n_trials, "n_new": summary.n_trials - before.n_trials,
        "budget": args.trials, "n_complete": summary.n_complete,
        "n_pruned": summary.n_pruned, "n_failed": summary.n_failed,
        "best_rmse": summary.best_rmse, "paper_rmse": paper_rmse,
        "best_no_worse_than_paper": (summary.best_rmse is not None
                                     and summary.best_rmse <= paper_rmse),
        "exact_radius": exact_rmse,
        "best_trial": summary.best_trial, "best_params": summary.best_params,
        "paper_params": paper, "study": args.study, "storage": describe(storage),
        "workers": workers, "seed": args.seed, "elapsed_s": elapsed,
        "params_file": str(params_file) if summary.best_params is not None else None,
        "history_png": str(png), "objective": objective.describe(),
    }
    atomic_write_json(out_dir / "summary.json", payload)
    out.emit(payload, lambda c: _render(c, payload))
    return 0


def _render(console: Any, p: dict[str, Any]) -> None:
    table = Table(title=f"graspstate tune: study {p['study']}")
    table.add_column("hyperparameter")
    table.add_column("best", justify="right")
    table.add_column("paper", justify="right")
    best = p["best_params"] or {}
    for key in ("n_units", "input_scaling", "spectral_radius", "sparsity", "leak_rate",
                "ridge"):
        b, q = best.get(key), p["paper_params"].get(key)
        table.add_row(key, "—" if b is None else f"{b:.4g}", f"{q:.4g}")
    table.add_row("RMSE (search)", fmt(p["best_rmse"], 4), fmt(p["paper_rmse"], 4),
                  style="bold")
    ex = p["exact_radius"]
    table.add_row("RMSE (exact ρ, as evaluate gsp)", fmt(ex["best_rmse"], 4),
                  fmt(ex["paper_rmse"], 4))
    console.print(table)
    console.print(f"{p['n_trials']} trials in the study ({p['n_complete']} complete, "
                  f"{p['n_pruned']} pruned, {p['n_failed']} failed), {p['n_new']} new in "
                  f"{p['elapsed_s']:.1f} s, on {p['storage']}")
    if p["params_file"]:
        console.print(f"best set: {p['params_file']}  (use with --params)")
    console.print(f"history: {p['history_png']}")


def _plan(n_existing: int, n_running: int, budget: int, workers: int) -> str:
    """What this run will do: ``--trials`` is the study's total, not a number of new trials."""
    running = f", {n_running} running" if n_running else ""
    if n_existing == 0 and not n_running:
        return f"{budget} trials to run, {workers} worker(s)"
    to_run = max(0, budget - n_existing - n_running)
    if to_run == 0:
        return (f"{n_existing} trials already{running}, --trials {budget} is the study's "
                f"total: no new trial (give a larger --trials to extend it)")
    return (f"{n_existing} trials already{running}, {to_run} new to reach --trials {budget}, "
            f"{workers} worker(s)")


def optuna_quiet() -> None:
    """Optuna's per-trial INFO lines would drown the progress bar; warnings still show."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
