"""``train`` (fit the GSP's per-object readouts) and ``evaluate gsp`` (paper §IV-C1/2)."""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import (
    App,
    Output,
    add_objects_option,
    check_output_file,
    check_output_folder,
    fmt,
    parse_objects,
)
from graspstate.errors import InputError

DTYPE_CHOICES = ("float32", "float64")
DEFAULT_FIGURE = "gsp_adaptability.png"


def register(app: App) -> None:
    app.command("train", "fit the grasp state predictor: one readout per object on the trials' "
                "active labels (human, else supervisor), saved to a model folder",
                _configure_train, _run_train)
    app.command("gsp", "grasp state predictor: predictability (k-fold CV, paper Table III) or "
                "adaptability (train on 1, 2, 3 trials), with baselines on the same folds",
                _configure_eval, _run_eval, group="evaluate")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder")
    add_objects_option(p, "only these objects (default: all)", several_tokens=True)
    p.add_argument("--params", type=Path, default=None,
                   help="hyperparameter file (default: the paper's Table II)")
    p.add_argument("--dtype", choices=DTYPE_CHOICES, default="float32",
                   help="reservoir precision (default float32: same classes as float64 on "
                        "the benchmark's evaluation splits, states within 1e-5; float64 "
                        "equals ReservoirPy to 1e-9)")


def _load_trials(args: argparse.Namespace, out: Output, *, require_all: bool
                 ) -> dict[str, list[Any]]:
    from graspstate.data.store import Dataset
    from graspstate.evaluation.stability import is_closed_loop

    ds = Dataset(args.dataset)
    known = ds.objects()
    objects = parse_objects(args.objects, known=known, default=known, where=args.dataset)
    by_object: dict[str, list[Any]] = {}
    for obj in objects:
        trials = list(ds.trials(obj))
        runs = [t.trial_id for t in trials if is_closed_loop(t)]
        if runs:  # recorded by 'graspstate control': not ramp trials to learn from
            out.info(f"{obj}: skipping {len(runs)} closed-loop run(s): {', '.join(runs)}")
            trials = [t for t in trials if not is_closed_loop(t)]
        labelled = [t for t in trials if t.active_annotation is not None]
        missing = [t.trial_id for t in trials if t.active_annotation is None]
        if missing and require_all:
            raise InputError(f"every trial needs a label for this protocol ({len(missing)} "
                             f"of {len(trials)} have none): add a human one with 'graspstate "
                             "annotate' or label the rest with 'graspstate label'",
                             file=ds.trial_dir(obj, missing[0]), field="annotations")
        if missing:
            out.info(f"{obj}: skipping {len(missing)} unlabelled trial(s): "
                     f"{', '.join(missing)}")
        if not labelled:
            raise InputError("object has no labelled trial to train on: add human "
                             "annotations with 'graspstate annotate' (and label the rest "
                             "with 'graspstate label')", file=args.dataset / obj,
                             field="annotations")
        by_object[obj] = labelled
    return by_object


# ------------------------------------------------------------------ train
def _configure_train(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--out", type=Path, required=True, help="model folder to write")


def _run_train(args: argparse.Namespace, out: Output) -> int:
    import numpy as np

    from graspstate.control.force_adjuster import STEP_DURATION_TOLERANCE, held_step_duration
    from graspstate.evaluation.gsp import METRICS
    from graspstate.features import trial_states
    from graspstate.metrics import score
    from graspstate.predictor.gsp import GraspStatePredictor, next_step_pairs
    from graspstate.predictor.params import load_params

    check_output_folder(args.out, "--out", "model folder")  # before any training
    params = load_params(args.params)
    by_object = _load_trials(args, out, require_all=False)
    gsp = GraspStatePredictor.from_params(params, dtype=np.dtype(args.dtype).type)
    report: dict[str, Any] = {}
    with out.progress("training", len(by_object)) as advance:
        for obj, trials in by_object.items():
            gsp.fit(obj, trials)
            truth, pred = zip(*(next_step_pairs(gsp.predict(t), trial_states(t))
                                for t in trials), strict=True)
            train_scores = score(np.concatenate(truth), np.concatenate(pred))
            sources = Counter(t.active_annotation.source for t in trials)
            try:  # what `graspstate control` will ramp for this object
                ladder = gsp.training_ladder(obj)
            except InputError as exc:
                ladder = None
                out.info(f"{obj}: {exc.reason}; the controller refuses such a readout")
            durations = gsp.training_step_durations(obj)
            _, spread = held_step_duration(None, durations, obj)
            if spread is not None:
                out.info(f"{obj}: the training trials' steps lasted {min(durations):.2f}-"
                         f"{max(durations):.2f} s; `control --robot` holds the median, "
                         f"{float(np.median(durations)):.2f} s, more than "
                         f"{STEP_DURATION_TOLERANCE:.0%} off some of them")
            report[obj] = {"trials": [t.trial_id for t in trials],
                           "n_pairs": gsp.readout(obj).n_samples_seen_,
                           "label_sources": dict(sources),
                           "train": {m: train_scores[m] for m in METRICS},
                           "force_steps_N": None if ladder is None else list(ladder),
                           "step_duration_s": durations}
            advance(1)
    gsp.save(args.out)
    payload = {"model": str(args.out), "params": params, "dtype": args.dtype,
               "objects": report}

    def render(console: Console) -> None:
        mirrored = ", mirrored fingers" if params["mirror_fingers"] else ""
        table = Table(title=f"GSP trained → {args.out} (n={params['n_units']}, "
                            f"{params['encoding']}, ridge {params['ridge']}{mirrored})")
        for col in ("object", "trials", "pairs", "labels", "train acc", "train IoU@A"):
            table.add_column(col, no_wrap=True)
        for obj, r in report.items():
            table.add_row(obj, str(len(r["trials"])), str(r["n_pairs"]),
                          ", ".join(f"{k}×{v}" for k, v in r["label_sources"].items()),
                          fmt(r["train"]["accuracy"]), fmt(r["train"]["iou_appropriate"]))
        console.print(table)
        if params["mirror_fingers"]:
            console.print("pairs count each trial twice: as recorded and with its fingertips "
                          "swapped (\"mirror_fingers\": false in a --params file trains on "
                          "the recorded trials only, as the paper)")

    out.emit(payload, render)
    return 0


# --------------------------------------------------------------- evaluate
def _configure_eval(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--protocol", choices=("predictability", "adaptability"),
                   default="predictability", help="which evaluation of §IV-C (default "
                   "predictability)")
    p.add_argument("--folds", type=int, default=4, help="predictability: folds per object")
    p.add_argument("--figure", type=Path, default=None,
                   help="adaptability: PNG of GT vs prediction, 1 vs 3 training trials "
                        "(1 vs n - 1 for an object with fewer than 4 trials; default "
                        f"{DEFAULT_FIGURE} in the current folder)")
    p.add_argument("--no-baselines", action="store_true", help="skip the baselines")


def verdicts(gsp_scores: dict[str, Any], baselines: dict[str, Any]) -> dict[str, str]:
    """'wins', 'ties' or 'loses' against each baseline on mean accuracy (±0.005)."""
    out = {}
    for name, b in baselines.items():
        d = gsp_scores["accuracy"] - b["accuracy"]
        out[name] = "wins" if d > 0.005 else ("loses" if d < -0.005 else "ties")
    return out


def _run_eval(args: argparse.Namespace, out: Output) -> int:
    import numpy as np

    from graspstate.evaluation import gsp as ev
    from graspstate.predictor.params import load_params

    if args.figure is not None and args.protocol != "adaptability":
        raise InputError("only with --protocol adaptability", field="--figure",
                         value=str(args.figure))
    figure = args.figure or Path(DEFAULT_FIGURE)
    if args.protocol == "adaptability":  # before the evaluation, not at its last write
        check_output_file(figure, "--figure", "PNG file")
    params = load_params(args.params)
    by_object = _load_trials(args, out, require_all=True)
    dtype = np.dtype(args.dtype).type
    baselines = not args.no_baselines
    if args.protocol == "predictability":
        if args.folds < 2:
            raise InputError("must be at least 2", field="--folds", value=args.folds)
        for obj, trials in by_object.items():
            if len(trials) < args.folds:
                hint = (f"give --folds {len(trials)} or fewer" if len(trials) >= 2
                        else "annotate or label more trials")
                raise InputError(f"{args.folds}-fold CV needs at least {args.folds} labelled "
                                 f"trials ({hint})", file=args.dataset / obj, field="trials",
                                 value=len(trials))
        result = ev.predictability(by_object, params, n_folds=args.folds, dtype=dtype,
                                   baselines=baselines)
        if baselines:
            for r in result["per_object"].values():
                r["verdict"] = verdicts(r, r["baselines"])
        out.emit(result, lambda console: _render_predictability(console, result))
        return 0
    for obj, trials in by_object.items():
        if len(trials) < 2:
            raise InputError("adaptability needs at least 2 trials", file=args.dataset / obj,
                             field="trials", value=len(trials))
    result = ev.adaptability(by_object, params, dtype=dtype, baselines=baselines)
    ev.plot_adaptability(ev.adaptability_curves(by_object, params, dtype=dtype), figure)
    result["figure"] = str(figure)
    out.emit(result, lambda console: _render_adaptability(console, result))
    return 0


#: what the GSP never announced when a transition's predicted step is None
NEVER = {"grasp": "appropriate or excessive", "deform": "excessive"}


def _render_predictability(console: Any, result: dict[str, Any]) -> None:
    table = Table(title=f"GSP predictability, {result['n_folds']}-fold CV, one step ahead "
                        "(mean over folds; paper Table III: 1.00 everywhere)")
    for col in ("object", "acc", "F1", "IoU@A", "thr acc/IoU", "LR acc/IoU"):
        table.add_column(col, no_wrap=True)
    for obj, r in result["per_object"].items():
        b = r.get("baselines", {})
        table.add_row(obj, fmt(r["accuracy"]), fmt(r["f1"]), fmt(r["iou_appropriate"]),
                      *(f"{fmt(b[k]['accuracy'])}/{fmt(b[k]['iou_appropriate'])}" if k in b
                        else "—" for k in ("force_threshold", "logistic_regression")))
    a = result["all_objects"]
    if a:
        table.add_row("all", fmt(a["accuracy"]), fmt(a["f1"]), fmt(a["iou_appropriate"]),
                      "", "")
    console.print(table)
    for obj, r in result["per_object"].items():
        if "verdict" in r:
            console.print(f"{obj}: ESN {r['verdict']['force_threshold']} vs force threshold, "
                          f"{r['verdict']['logistic_regression']} vs logistic regression "
                          "(mean accuracy)")
    for obj, r in result["per_object"].items():
        for split in r["splits"]:
            for b in split["boundaries"]:
                for name in ("grasp", "deform"):
                    truth, pred = b[f"{name}_step"], b[f"predicted_{name}_step"]
                    if truth is None or pred == truth:
                        continue
                    where = ("" if b[f"{name}_step_in_training"]
                             else f" (no training trial has it at step {truth})")
                    said = (f"predicted at step {pred}" if pred is not None
                            else f"never predicted (no step announced {NEVER[name]})")
                    console.print(f"{obj} {b['trial_id']}: {name} transition {said}, "
                                  f"labelled at step {truth}{where}")


def _render_adaptability(console: Any, result: dict[str, Any]) -> None:
    table = Table(title="GSP adaptability: train on n trials, test on the others "
                        "(mean ± std over all subsets)")
    for col in ("object", "n", "splits", "acc±sd", "F1", "IoU@A±sd", "thr acc",
                "LR acc"):
        table.add_column(col, no_wrap=True)
    for obj, per_n in result["per_object"].items():
        for i, (n, r) in enumerate(per_n.items()):
            b = r.get("baselines", {})
            table.add_row(obj if i == 0 else "", n, str(r["n_splits"]),
                          f"{fmt(r['accuracy'])}±{fmt(r['std']['accuracy'])}", fmt(r["f1"]),
                          f"{fmt(r['iou_appropriate'])}±{fmt(r['std']['iou_appropriate'])}",
                          *(fmt(b[k]["accuracy"]) if k in b else "—"
                            for k in ("force_threshold", "logistic_regression")))
    console.print(table)
    holds = result["holds_or_improves"]
    console.print("holds or improves from the smallest to the largest n: " + ", ".join(
        f"{o} {'yes' if v else 'NO'}" for o, v in holds.items()))
    console.print(f"figure: {result['figure']}")
