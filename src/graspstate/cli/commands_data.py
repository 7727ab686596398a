"""``import csv``, ``import xela``, ``export csv``, ``dataset info``, ``features``."""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import App, Output, add_objects_option, parse_objects
from graspstate.data.csv_io import export_csv, import_csv
from graspstate.data.store import Dataset
from graspstate.data.trial import (
    DEFAULT_FORCE_STEPS_N,
    HUMAN,
    Annotation,
    check_name,
)
from graspstate.data.xela import read_episode_rate, xela_trial
from graspstate.errors import InputError
from graspstate.features import FeatureScaler, raw_step_features, step_times, trial_states
from graspstate.states import STATE_NAMES


def register(app: App) -> None:
    app.command("csv", "import trials from the CSV interchange layout SRC/<object>/<trial_id>/",
                _configure_import_csv, _run_import_csv, group="import")
    app.command("xela", "import XELA uSkin CSV logs (one file per sensor) as trials",
                _configure_import_xela, _run_import_xela, group="import")
    app.command("csv", "export a dataset to the CSV interchange layout",
                _configure_export_csv, _run_export_csv, group="export")
    app.command("info", "objects, trials, steps and label sources of a dataset",
                _configure_info, _run_info, group="dataset")
    app.command("features", "per-step features u_t (raw and scaled to [0, 1]) and states",
                _configure_features, _run_features)
    app.command("annotate", "add a human annotation (t_grasp, t_deform) to a trial; the "
                "newest human annotation is the trial's label",
                _configure_annotate, _run_annotate)


def _trial_dir_or_error(ds: Dataset, obj: str, trial_id: str) -> None:
    """An :class:`InputError` naming the known objects / trial ids when one is not there."""
    known = ds.objects()
    if obj not in known:
        raise InputError(f"no such object in the dataset (known: {', '.join(known) or 'none'})",
                         file=ds.root, field="object", value=obj)
    ids = ds.trial_ids(obj)
    if trial_id not in ids:
        shown = ", ".join(ids[:10]) + (f", ... ({len(ids)} trials)" if len(ids) > 10 else "")
        raise InputError(f"no such trial of {obj!r} (known: {shown or 'none'})",
                         file=ds.root / obj, field="trial_id", value=trial_id)


# ----------------------------------------------------------------- import csv
def _configure_import_csv(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="folder holding <object>/<trial_id>/trial.json")
    p.add_argument("--dataset", "-d", type=Path, required=True,
                   help="dataset folder (created if it does not exist)")


def _run_import_csv(args: argparse.Namespace, out: Output) -> int:
    trials = import_csv(args.src, args.dataset)
    payload = {"dataset": str(args.dataset), "imported": [
        {"object": t.object, "trial_id": t.trial_id, "samples": t.n_samples, "steps": t.n_steps,
         "has_camera": t.camera_path is not None,
         "human_annotation": t.human_annotation is not None} for t in trials]}
    out.emit(payload, lambda c: c.print(f"imported {len(trials)} trial(s) into {args.dataset}"))
    return 0


# ---------------------------------------------------------------- import xela
def _configure_import_xela(p: argparse.ArgumentParser) -> None:
    p.add_argument("episodes", nargs="*", type=Path,
                   help="episode folders with xela_sensor1.csv (left), xela_sensor2.csv "
                        "(right) and meta_data.csv (frequency_hz); trial id = folder name")
    p.add_argument("--left", type=Path, help="left fingertip log (instead of episodes)")
    p.add_argument("--right", type=Path, help="right fingertip log")
    p.add_argument("--trial-id", help="trial id for --left/--right")
    p.add_argument("--object", required=True, help="object name")
    p.add_argument("--dataset", "-d", type=Path, required=True)
    p.add_argument("--rate-hz", type=float, help="row rate when the logs have no time column")
    p.add_argument("--force-log", type=Path,
                   help="CSV time_s,force_N[,step] on the tactile loggers' clock (for "
                        "--left/--right or one episode)")
    p.add_argument("--commanded-ramp", action="store_true",
                   help="no force log: split the recording into equal steps of the commanded "
                        "force ramp (recorded as such in the trial notes)")
    p.add_argument("--force-steps", default=None,
                   help="comma-separated force steps in N (default 0.1..1.4 by 0.1)")


def _run_import_xela(args: argparse.Namespace, out: Output) -> int:
    check_name(args.object, None, "--object")  # before any log is read
    steps = DEFAULT_FORCE_STEPS_N
    if args.force_steps:
        try:
            steps = tuple(float(s) for s in args.force_steps.split(","))
        except ValueError:
            raise InputError("must be comma-separated numbers", field="--force-steps",
                             value=args.force_steps) from None
        if not all(math.isfinite(f) and f > 0 for f in steps) or any(
                b <= a for a, b in itertools.pairwise(steps)):
            raise InputError("must be positive, finite and strictly increasing",
                             field="--force-steps", value=args.force_steps)
    if args.force_log is None and not args.commanded_ramp:
        raise InputError("XELA logs carry no force: give --force-log FILE (CSV time_s,"
                         "force_N[,step]) or --commanded-ramp (equal steps of the commanded "
                         "ramp)", field="--force-log")
    if args.force_log is not None and args.commanded_ramp:
        raise InputError("give --force-log or --commanded-ramp, not both", field="--force-log",
                         value=str(args.force_log))
    if args.rate_hz is not None and not (args.rate_hz > 0 and args.rate_hz < float("inf")):
        raise InputError("must be a positive number of rows per second", field="--rate-hz",
                         value=args.rate_hz)
    trials = []
    if args.left or args.right:
        if not (args.left and args.right and args.trial_id):
            raise InputError("--left, --right and --trial-id go together", field="--trial-id",
                             value=args.trial_id, has_value=True)
        if args.episodes:
            raise InputError("give episode folders or --left/--right, not both",
                             field="episodes", value=[str(e) for e in args.episodes])
        trials.append(xela_trial(args.left, args.right, object=args.object,
                                 trial_id=args.trial_id, rate_hz=args.rate_hz,
                                 force_log=args.force_log, commanded_ramp=args.commanded_ramp,
                                 force_steps_N=steps))
    else:
        if not args.episodes:
            raise InputError("give episode folders or --left/--right", field="episodes")
        if args.force_log is not None and len(args.episodes) > 1:
            raise InputError(f"one force log cannot serve {len(args.episodes)} episodes; "
                             "import each episode separately with its own --force-log",
                             field="--force-log", value=str(args.force_log))
        for ep in args.episodes:
            _check_episode_folder(ep)
            meta = ep / "meta_data.csv"
            rate = args.rate_hz if args.rate_hz else (
                read_episode_rate(meta) if meta.is_file() else None)
            trials.append(xela_trial(ep / "xela_sensor1.csv", ep / "xela_sensor2.csv",
                                     object=args.object, trial_id=ep.name, rate_hz=rate,
                                     force_log=args.force_log,
                                     commanded_ramp=args.commanded_ramp, force_steps_N=steps))
    with Dataset.writing(args.dataset) as ds:
        ds.add_trials(trials)
    payload = {"dataset": str(args.dataset), "imported": [
        {"object": t.object, "trial_id": t.trial_id, "samples": t.n_samples,
         "steps": t.n_steps, "duration_s": t.duration_s} for t in trials]}
    out.emit(payload, lambda c: c.print(f"imported {len(trials)} trial(s) into {args.dataset}"))
    return 0


def _check_episode_folder(ep: Path) -> None:
    """A missing folder, or a folder of episodes given as one episode, named as such."""
    if not ep.is_dir():
        raise InputError("no such episode folder" if not ep.exists() else
                         "not a folder (give episode folders, or --left/--right for files)",
                         file=ep, field="episodes")
    if (ep / "xela_sensor1.csv").exists():
        return
    inner = sorted(p.name for p in ep.iterdir() if (p / "xela_sensor1.csv").is_file())
    if inner:
        shown = ", ".join(inner[:3]) + (", ..." if len(inner) > 3 else "")
        raise InputError(f"holds no xela_sensor1.csv but {len(inner)} episode folder(s) "
                         f"({shown}): give those, e.g. {ep}/*", file=ep, field="episodes")


# ----------------------------------------------------------------- export csv
def _configure_export_csv(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path)
    p.add_argument("out", type=Path, help="output folder (must not hold the same trials)")
    add_objects_option(p, "only these objects (default: all)")


def _run_export_csv(args: argparse.Namespace, out: Output) -> int:
    known = Dataset(args.dataset).objects()
    objects = parse_objects(args.objects, known=known, default=known, where=args.dataset)
    ds = Dataset(args.dataset)
    machine = [f"{o}/{tid}" for o in objects for tid in ds.trial_ids(o)
               if any(not a.is_human for a in ds.annotations(o, tid))]
    n = export_csv(args.dataset, args.out, objects)
    if machine:
        out.info(f"not exported: the supervisor labels of {len(machine)} trial(s) "
                 f"({', '.join(machine[:3])}{', ...' if len(machine) > 3 else ''}); the CSV "
                 "layout carries the human annotation only")
    out.emit({"exported": n, "out": str(args.out), "supervisor_labels_not_exported": machine},
             lambda c: c.print(f"exported {n} trial(s) to {args.out}"))
    return 0


# --------------------------------------------------------------- dataset info
def _configure_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path)


def dataset_info(ds: Dataset) -> dict:
    objects: dict[str, dict] = {}
    for obj in ds.objects():
        rows = []
        for trial in ds.trials(obj):
            ann = trial.active_annotation
            states = trial_states(trial, ann) if ann is not None else None
            rows.append({"trial_id": trial.trial_id, "steps": trial.n_steps,
                         "samples": trial.n_samples, "duration_s": trial.duration_s,
                         "has_camera": trial.camera_path is not None,
                         "annotations": len(trial.annotations),
                         "label_source": ann.source if ann is not None else None,
                         "states": None if states is None else states.tolist()})
        objects[obj] = {"trials": rows}
    return {"dataset": str(ds.root), "objects": objects}


def _run_info(args: argparse.Namespace, out: Output) -> int:
    info = dataset_info(Dataset(args.dataset))

    def render(console: Console) -> None:
        table = Table(title=f"dataset {args.dataset}")
        for col in ("object", "trial", "steps", "camera", "labels", "states (S/A/E)"):
            table.add_column(col)
        for obj, o in info["objects"].items():
            for t in o["trials"]:
                st = "".join("SAE"[s] for s in t["states"]) if t["states"] else "—"
                table.add_row(obj, t["trial_id"], str(t["steps"]),
                              "yes" if t["has_camera"] else "no", t["label_source"] or "—", st)
        console.print(table)

    out.emit(info, render)
    return 0


# ------------------------------------------------------------------- annotate
def _configure_annotate(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path)
    p.add_argument("object", help="object name (as in 'graspstate dataset info')")
    p.add_argument("trial_id", help="trial id")
    p.add_argument("--t-grasp", type=float, required=True, metavar="SECONDS",
                   help="t_grasp_s: first time the object is held with no gap (seconds from "
                        "trial start; steps from here on are appropriate)")
    p.add_argument("--t-deform", type=float, required=True, metavar="SECONDS",
                   help="t_deform_s: first time visible deformation begins (steps from here "
                        "on are excessive)")
    p.add_argument("--author", required=True, help="who marked the times (a person's name)")


def _run_annotate(args: argparse.Namespace, out: Output) -> int:
    ds = Dataset(args.dataset)
    _trial_dir_or_error(ds, args.object, args.trial_id)
    if not args.author.strip():
        raise InputError("must name who annotated", field="--author", value=args.author)
    ann = Annotation(t_grasp_s=args.t_grasp, t_deform_s=args.t_deform, source=HUMAN,
                     author=args.author)
    try:
        ds.add_annotation(args.object, args.trial_id, ann)  # checks the times, writes nothing
    except InputError as exc:  # otherwise; name the options the user typed
        option = {"annotation.t_grasp_s": "--t-grasp", "annotation.t_deform_s": "--t-deform"}
        raise InputError(exc.reason, file=exc.file, field=option.get(exc.field, exc.field),
                         value=exc.value) from None
    trial = ds.load(args.object, args.trial_id)
    states = trial_states(trial)
    payload = {"dataset": str(args.dataset), "object": args.object,
               "trial_id": args.trial_id, "annotation": ann.to_json(),
               "annotations": len(trial.annotations), "human_annotations":
               sum(a.is_human for a in trial.annotations),
               "states": None if states is None else states.tolist()}
    out.emit(payload, lambda c: c.print(
        f"{args.object}/{args.trial_id}: human annotation by {args.author} "
        f"(t_grasp {args.t_grasp:g} s, t_deform {args.t_deform:g} s) → states "
        + "".join("SAE"[s] for s in payload["states"])))
    return 0


# ------------------------------------------------------------------- features
def _configure_features(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path)
    add_objects_option(p, "only these objects (default: all)")


def _run_features(args: argparse.Namespace, out: Output) -> int:
    ds = Dataset(args.dataset)
    known = ds.objects()
    objects = parse_objects(args.objects, known=known, default=known, where=ds.root)
    result: dict[str, dict] = {}
    for obj in objects:
        trials = list(ds.trials(obj))
        raw = [raw_step_features(t) for t in trials]
        scaler = FeatureScaler().fit(raw)
        per_trial = {}
        for t, r in zip(trials, raw, strict=True):
            st = trial_states(t)
            per_trial[t.trial_id] = {"step_times_s": step_times(t).tolist(),
                                     "u_raw": r.tolist(), "u": scaler.transform(r).tolist(),
                                     "states": None if st is None else st.tolist()}
        result[obj] = {"scaler": scaler.to_json(), "trials": per_trial}

    def render(console: Console) -> None:
        for obj, o in result.items():
            table = Table(title=f"{obj}: u_t scaled with bounds fitted on these trials")
            for col in ("trial", "step", "t (s)", "left", "right", "force", "state"):
                table.add_column(col, justify="right")
            for tid, t in o["trials"].items():
                for k, (ts, u) in enumerate(zip(t["step_times_s"], t["u"], strict=True)):
                    state = STATE_NAMES[t["states"][k]] if t["states"] else "—"
                    table.add_row(tid if k == 0 else "", str(k), f"{ts:.2f}", f"{u[0]:.3f}",
                                  f"{u[1]:.3f}", f"{u[2]:.3f}", state)
            console.print(table)

    out.emit({"objects": result}, render)
    return 0
