"""``import csv``, ``import xela``, ``export csv``, ``dataset info``, ``features``."""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import (
    App,
    Output,
    add_objects_option,
    check_output_folder,
    parse_objects,
)
from graspstate.data.csv_io import export_csv, import_csv
from graspstate.data.store import Dataset
from graspstate.data.trial import (
    DEFAULT_FORCE_STEPS_N,
    HUMAN,
    Annotation,
    check_name,
)
from graspstate.data.xela import (
    RATE_TOLERANCE,
    partial_ramp_note,
    read_episode_rate,
    xela_trial,
)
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
    app.command("features", "per-step features u_t scaled to [0, 1] and states (--json: "
                "the raw values too)", _configure_features, _run_features)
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
                        "(right) and meta_data.csv (frequency_hz); trial id = folder name "
                        "(or --trial-id for one episode)")
    p.add_argument("--left", type=Path, help="left fingertip log (instead of episodes)")
    p.add_argument("--right", type=Path, help="right fingertip log (another file than --left)")
    p.add_argument("--trial-id", help="trial id: required with --left/--right; for one episode "
                                      "instead of its folder name")
    p.add_argument("--object", required=True, help="object name")
    p.add_argument("--dataset", "-d", type=Path, required=True)
    p.add_argument("--rate-hz", type=float,
                   help="row rate when the logs have no time column; with an episode's "
                        "meta_data.csv it must agree with its frequency_hz within "
                        f"{RATE_TOLERANCE * 100:g} %% (leave it out to use frequency_hz)")
    p.add_argument("--force-log", type=Path,
                   help="CSV time_s,force_N[,step] on the tactile loggers' clock (for "
                        "--left/--right or one episode)")
    p.add_argument("--commanded-ramp", action="store_true",
                   help="no force log: split the recording into equal steps of the commanded "
                        "force ramp (recorded as such in the trial notes)")
    p.add_argument("--force-steps", default=None,
                   help="comma-separated force steps in N (default 0.1..1.4 by 0.1)")


def _parse_force_steps(text: str | None) -> tuple[float, ...]:
    """``--force-steps``: comma-separated, positive, finite, strictly increasing (an empty
    value is refused, not read as the default ladder)."""
    if text is None:
        return DEFAULT_FORCE_STEPS_N
    try:
        steps = tuple(float(s) for s in text.split(","))
    except ValueError:
        raise InputError("must be comma-separated numbers in N (leave the option out for the "
                         "default ladder 0.1..1.4)", field="--force-steps", value=text) from None
    if not all(math.isfinite(f) and f > 0 for f in steps) or any(
            b <= a for a, b in itertools.pairwise(steps)):
        raise InputError("must be positive, finite and strictly increasing",
                         field="--force-steps", value=text)
    return steps


def _check_left_right(args: argparse.Namespace) -> None:
    """--left, --right and --trial-id: all three, two different files, no episodes."""
    missing = [opt for opt, v in (("--left", args.left), ("--right", args.right),
                                  ("--trial-id", args.trial_id)) if v is None]
    if missing:
        given = [o for o in ("--left", "--right", "--trial-id") if o not in missing]
        raise InputError(f"missing: {' and '.join(given)} given without it; --left and --right "
                         "are the two fingertips' logs and --trial-id names their trial",
                         field=missing[0])
    if args.episodes:
        raise InputError("give episode folders or --left/--right, not both",
                         field="episodes", value=[str(e) for e in args.episodes])
    same = args.left == args.right
    if not same and args.left.exists() and args.right.exists():
        same = args.left.resolve() == args.right.resolve() or args.left.samefile(args.right)
    if same:
        raise InputError(f"is the same file as --left={str(args.left)!r}: give each "
                         "fingertip's own log", field="--right", value=str(args.right))


def _episode_rate(ep: Path, rate_hz: float | None) -> tuple[float | None, str]:
    """The row rate of an episode and where it came from.

    ``frequency_hz`` of ``meta_data.csv`` unless ``--rate-hz`` is given; both given, they must
    agree within :data:`RATE_TOLERANCE` (a rate off by more times the whole trial wrongly),
    and ``--rate-hz`` is used.
    """
    meta = ep / "meta_data.csv"
    if not meta.is_file():
        return rate_hz, "--rate-hz"
    if rate_hz is None:
        return read_episode_rate(meta), f"frequency_hz of {meta}"
    try:
        meta_rate = read_episode_rate(meta)
    except InputError as exc:
        if exc.reason == "missing column":  # a meta_data.csv without a rate: --rate-hz it is
            return rate_hz, f"--rate-hz; {meta} has no frequency_hz"
        raise
    if abs(rate_hz / meta_rate - 1.0) > RATE_TOLERANCE:
        raise InputError(f"--rate-hz={rate_hz:g} is {rate_hz / meta_rate:.3g} times this "
                         f"episode's rate (they may differ by {RATE_TOLERANCE:.0%}), so the "
                         f"trial would last {meta_rate / rate_hz:.3g} times as long as recorded: "
                         "leave out --rate-hz to use frequency_hz, or correct meta_data.csv",
                         file=meta, field="frequency_hz", value=meta_rate)
    return rate_hz, f"--rate-hz; frequency_hz={meta_rate:g} of {meta} agrees within " \
        f"{RATE_TOLERANCE:.0%}"


def _run_import_xela(args: argparse.Namespace, out: Output) -> int:
    check_name(args.object, None, "--object")  # before any log is read
    steps = _parse_force_steps(args.force_steps)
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
    if args.trial_id is not None:
        check_name(args.trial_id, None, "--trial-id")
    trials = []
    if args.left or args.right:
        _check_left_right(args)
        trials.append(xela_trial(args.left, args.right, object=args.object,
                                 trial_id=args.trial_id, rate_hz=args.rate_hz,
                                 force_log=args.force_log, commanded_ramp=args.commanded_ramp,
                                 force_steps_N=steps, rate_source="--rate-hz"))
    else:
        if not args.episodes:
            raise InputError("give episode folders or --left/--right", field="episodes")
        if args.force_log is not None and len(args.episodes) > 1:
            raise InputError(f"one force log cannot serve {len(args.episodes)} episodes; "
                             "import each episode separately with its own --force-log",
                             field="--force-log", value=str(args.force_log))
        if args.trial_id is not None and len(args.episodes) > 1:
            raise InputError(f"names one trial, but {len(args.episodes)} episodes are given "
                             "(each is named after its folder): leave --trial-id out, or "
                             "import each episode separately", field="--trial-id",
                             value=args.trial_id)
        for ep in args.episodes:
            _check_episode_folder(ep)
            rate, source = _episode_rate(ep, args.rate_hz)
            trials.append(xela_trial(ep / "xela_sensor1.csv", ep / "xela_sensor2.csv",
                                     object=args.object, trial_id=args.trial_id or ep.name,
                                     rate_hz=rate, force_log=args.force_log,
                                     commanded_ramp=args.commanded_ramp, force_steps_N=steps,
                                     rate_source=source))
    with Dataset.writing(args.dataset) as ds:
        ds.add_trials(trials)
    imported = []
    for t in trials:
        warnings = [w for w in (partial_ramp_note(t.step, t.force_N, t.force_steps_N),)
                    if w is not None]
        for w in warnings:  # even with --quiet (which only turns off progress bars)
            out.err.print(f"warning: {t.object}/{t.trial_id}: {w} (recorded in the trial's "
                          "notes)", markup=False)
        imported.append({"object": t.object, "trial_id": t.trial_id, "samples": t.n_samples,
                         "steps": t.n_steps, "ladder_steps": len(t.force_steps_N),
                         "duration_s": t.duration_s, "notes": t.notes, "warnings": warnings})
    out.emit({"dataset": str(args.dataset), "imported": imported},
             lambda c: c.print(f"imported {len(trials)} trial(s) into {args.dataset}"))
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
    check_output_folder(args.out, "out", "destination folder")  # before the dataset is read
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
