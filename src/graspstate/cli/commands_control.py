"""``import rosbag``, ``control``, ``evaluate stability``."""

from __future__ import annotations

import argparse
import itertools
import math
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import (
    App,
    Output,
    add_objects_option,
    check_output_file,
    fmt,
    held_and_carried_line,
    parse_objects,
    seed_value,
)
from graspstate.data.trial import check_name
from graspstate.errors import InputError


def register(app: App) -> None:
    app.command("control", "closed-loop grip-force adjustment with the GSP (paper §IV-C-3): "
                           "fresh simulated trials plus simulated transport (--sim), or one "
                           "grasp on a Toyota HSR with XELA fingertips (--robot hsr)",
                _configure_control, _run_control)
    app.command("stability", "the paper's stability protocol: train the GSP on DS, run the "
                             "closed loop on 3 objects x 3 fresh simulated trials; the table, "
                             "and a PNG with --figure",
                _configure_stability, _run_stability, group="evaluate")
    app.command("rosbag", "import grasp trials from a ROS 1 .bag or ROS 2 .db3/.mcap bag",
                _configure_import_rosbag, _run_import_rosbag, group="import")


# -------------------------------------------------------------------- control
def _common_closed_loop(p: argparse.ArgumentParser, seed_default: int | None = 0) -> None:
    # control takes None so that --seed given with --robot is an error (SIM_DEFAULTS fills 0)
    p.add_argument("--seed", type=seed_value, default=seed_default,
                   help="seed of the fresh simulated trials (the simulator's fresh stream: "
                        "never a dataset's trials; default 0)")
    p.add_argument("--model", type=Path, help="a saved GSP folder (instead of training)")
    p.add_argument("--params", type=Path,
                   help="GSP hyperparameter file when training (default: the paper's)")
    p.add_argument("--max-force", type=float, default=1.4,
                   help="never command more than this (N, default 1.4)")
    p.add_argument("--runs", type=Path,
                   help="dataset folder to record the closed-loop trials in (default: the "
                        "training dataset)")
    p.add_argument("--camera", action="store_true",
                   help="record the hand camera of each run into its trial (slower)")
    p.add_argument("--figure", type=Path, help="write the paper-style PNG here")


#: ``control`` options of one mode only, with their defaults in that mode.
ROBOT_DEFAULTS: dict[str, Any] = {"xela_url": "ws://127.0.0.1:5000", "xela_sensors": "1,2",
                                  "xela_wait": 5.0, "step_duration": None,
                                  "samples_per_step": 10, "trial_id": None}
SIM_DEFAULTS: dict[str, Any] = {"trials": 3, "camera": False, "figure": None, "seed": 0}


def _configure_control(p: argparse.ArgumentParser) -> None:
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true",
                       help="run on the simulated robot, then simulate the transport")
    where.add_argument("--robot", choices=("hsr",),
                       help="run one grasp on a real Toyota HSR (hsrb_interface) with XELA "
                            "fingertips from xela_server; no transport (your motion code)")
    # mode-only options default to None so that one given to the other mode is an error
    p.add_argument("--xela-url",
                   help=f"--robot: xela_server (default {ROBOT_DEFAULTS['xela_url']})")
    p.add_argument("--xela-sensors",
                   help="--robot: XELA sensor numbers of the left,right fingertips "
                        f"(default {ROBOT_DEFAULTS['xela_sensors']})")
    p.add_argument("--xela-wait", type=float,
                   help="--robot: seconds to wait for xela_server's first frame before the "
                        "gripper is commanded at all "
                        f"(default {ROBOT_DEFAULTS['xela_wait']:g})")
    p.add_argument("--step-duration", type=float,
                   help="--robot: seconds each force step is held (default: as long as the "
                        "steps of the object's training trials, else 1)")
    p.add_argument("--samples-per-step", type=int,
                   help="--robot: sensor samples per step (the last one is the step's value; "
                        f"default {ROBOT_DEFAULTS['samples_per_step']})")
    p.add_argument("--trial-id", help="--robot: id of the recorded trial")
    add_objects_option(p, "the object(s) to grasp", flags=("--object", "--objects"),
                       required=True)
    p.add_argument("--trials", type=int,
                   help=f"--sim: closed-loop trials per object (default {SIM_DEFAULTS['trials']})")
    p.add_argument("--dataset", type=Path,
                   help="train each object's readout on this dataset's labelled trials")
    _common_closed_loop(p, seed_default=None)


def _configure_stability(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="training dataset (e.g. from graspstate simulate)")
    add_objects_option(p, "objects (default: the paper's three; with --from-runs: every "
                          "object in the runs)")
    p.add_argument("--trials", type=int, default=3, help="closed-loop trials per object")
    p.add_argument("--from-runs", action="store_true",
                   help="do not run anything: report on the closed-loop trials stored in "
                        "--runs (or DATASET)")
    _common_closed_loop(p)


def _check_max_force(value: float) -> None:
    """``--max-force``: finite, > 0 and at or above the first force step of the ladder."""
    from graspstate.control.force_adjuster import force_ladder
    from graspstate.data.trial import DEFAULT_FORCE_STEPS_N

    if not (math.isfinite(value) and value > 0):
        raise InputError("must be a finite number of newtons > 0", field="--max-force",
                         value=value)
    try:
        force_ladder(DEFAULT_FORCE_STEPS_N, value)
    except ValueError as exc:
        raise InputError(str(exc), field="--max-force", value=value) from None


def _check_figure(path: Path | None) -> None:
    """``--figure``: not a folder, and no part of its folder path is a file."""
    check_output_file(path, "--figure", "PNG file")


def _predictor(args: argparse.Namespace, ds: Any, objects: list[str]) -> Any:
    from graspstate.evaluation.stability import fit_predictor

    if args.model is not None:
        from graspstate.predictor.gsp import GraspStatePredictor

        model = GraspStatePredictor.load(args.model)
        missing = [o for o in objects if o not in model.objects()]
        if missing:
            raise InputError(f"the model has no readout for these objects (it has "
                             f"{model.objects()})", file=args.model, field="object",
                             value=missing[0])
        return model
    if ds is None:
        raise InputError("give --model MODEL or --dataset DS to train on", field="--model")
    params = None
    if args.params is not None:
        from graspstate.predictor.params import load_params

        params = load_params(args.params)
    return fit_predictor(ds, objects, params)


def _check_ladders(model: Any, objects: list[str], max_force_N: float) -> None:
    """Each object's force steps (those its readout was trained on, cut at --max-force),
    before anything runs: a trained ladder that starts above --max-force, or a readout
    trained on two different ladders, is one error line."""
    from graspstate.control.force_adjuster import ForceAdjuster

    adjuster = ForceAdjuster(max_force_N=max_force_N)
    for obj in objects:
        try:
            adjuster.ladder_for(model, obj)
        except InputError as exc:
            if exc.field != "max_force_N":
                raise
            raise InputError(f"object {obj!r}: {exc.reason}", field="--max-force",
                             value=max_force_N) from None


def _closed_loop(args: argparse.Namespace, out: Output, train_root: Path | None,
                 objects: list[str]) -> int:
    """Everything is checked and the model loaded (or trained) before RUNS is created."""
    from graspstate.data.store import Dataset
    from graspstate.evaluation.stability import run_stability, used_seeds

    if args.trials < 1:
        raise InputError("must be at least 1", field="--trials", value=args.trials)
    _check_max_force(args.max_force)
    _check_figure(args.figure)
    ds = Dataset(train_root) if train_root is not None else None
    runs_root = args.runs if args.runs is not None else train_root
    if runs_root is None:
        raise InputError("give --runs RUNS (where the closed-loop trials are recorded)",
                         field="--runs")
    if runs_root.exists() and not runs_root.is_dir():
        raise InputError("exists and is not a folder; a dataset is a folder", file=runs_root,
                         field="--runs")
    model = _predictor(args, ds, objects)
    _check_ladders(model, objects, args.max_force)
    out.info(f"closed loop: {len(objects)} object(s) x {args.trials} fresh simulated trial(s)")
    with Dataset.writing(runs_root) as runs:  # a failed run leaves no empty RUNS
        report = run_stability(model, objects, args.trials, args.seed, runs=runs,
                               exclude_seeds=used_seeds(ds), figure=args.figure,
                               max_force_N=args.max_force, record_camera=args.camera)
    out.emit(report, lambda c: _render(c, report))
    return 0


def _sim_objects(values: list[str] | None, default: tuple[str, ...], option: str) -> list[str]:
    from graspstate.sim import OBJECTS

    return parse_objects(values, known=OBJECTS, default=default, option=option)


def _run_control(args: argparse.Namespace, out: Output) -> int:
    mine, other = ((ROBOT_DEFAULTS, SIM_DEFAULTS) if args.robot
                   else (SIM_DEFAULTS, ROBOT_DEFAULTS))
    for name in other:
        value = getattr(args, name)
        if value is not None and value is not False:
            raise InputError(f"only with {'--sim' if args.robot else '--robot'}",
                             field="--" + name.replace("_", "-"),
                             value=str(value) if isinstance(value, Path) else value)
    for name, default in mine.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.robot:
        return _real_robot(args, out)
    return _closed_loop(args, out, args.dataset, _sim_objects(args.objects, (), "--object"))


def _real_robot(args: argparse.Namespace, out: Output) -> int:
    """One closed-loop grasp on the real robot, recorded as a trial in --runs."""
    from datetime import UTC, datetime

    from graspstate.control.adapters.hsr import HsrGripper
    from graspstate.control.adapters.xela import XelaWebsocketSensor, max_age_for_step
    from graspstate.control.faults import SensorTimeout
    from graspstate.control.force_adjuster import ForceAdjuster, held_step_duration
    from graspstate.control.interrupts import RecordedInterrupt, sigint_held
    from graspstate.data.store import Dataset
    from graspstate.robot import WallClock

    objects = parse_objects(args.objects, option="--object")
    if len(objects) != 1:
        raise InputError("the real robot grasps one object at a time", field="--object",
                         value=",".join(objects))
    obj = objects[0]
    try:
        left, right = (int(v) for v in args.xela_sensors.split(","))
    except ValueError:
        raise InputError("must be two sensor numbers, e.g. 1,2", field="--xela-sensors",
                         value=args.xela_sensors) from None
    _check_max_force(args.max_force)
    if args.step_duration is not None and not (math.isfinite(args.step_duration)
                                               and args.step_duration > 0):
        raise InputError("must be a finite number of seconds > 0", field="--step-duration",
                         value=args.step_duration)
    if args.samples_per_step < 1:
        raise InputError("must be at least 1", field="--samples-per-step",
                         value=args.samples_per_step)
    if not (math.isfinite(args.xela_wait) and args.xela_wait > 0):
        raise InputError("must be a finite number of seconds > 0", field="--xela-wait",
                         value=args.xela_wait)
    ds = Dataset(args.dataset) if args.dataset is not None else None
    runs_root = args.runs if args.runs is not None else args.dataset
    if runs_root is None:
        raise InputError("give --runs RUNS (where the closed-loop trial is recorded)",
                         field="--runs")
    if runs_root.exists() and not runs_root.is_dir():
        raise InputError("exists and is not a folder; a dataset is a folder", file=runs_root,
                         field="--runs")
    model = _predictor(args, ds, [obj])
    _check_ladders(model, [obj], args.max_force)
    trained_s = model.training_step_duration(obj)
    # before the adjuster: the XELA client's frame age and the read timeout depend on it
    step_s, _ = held_step_duration(args.step_duration, model.training_step_durations(obj), obj)
    trial_id = args.trial_id or "cl-hsr-" + datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    check_name(trial_id, None, "--trial-id")  # before the ramp: after it the run is lost
    with Dataset.writing(runs_root) as runs:  # a failed run leaves no empty RUNS
        if runs.has_trial(obj, trial_id):
            if args.trial_id is not None:
                raise InputError("a trial of this id is already in --runs; nothing was "
                                 "commanded", file=runs.trial_dir(obj, trial_id),
                                 field="--trial-id", value=trial_id)
            trial_id = next(f"{trial_id}-{i}" for i in itertools.count(2)
                            if not runs.has_trial(obj, f"{trial_id}-{i}"))
        try:
            gripper = HsrGripper(max_force_N=args.max_force)
        except ModuleNotFoundError as exc:
            if exc.name != "hsrb_interface":
                raise
            raise InputError("needs the HSR's hsrb_interface (run on the robot's ROS "
                             "environment)", field="--robot", value=args.robot) from None
        adjuster = ForceAdjuster(max_force_N=args.max_force, step_duration_s=step_s,
                                 samples_per_step=args.samples_per_step,
                                 read_timeout_s=max(0.5, step_s / 2), record_camera=False)
        # a step's settled (last) sample is a sweep received after the step's command
        with XelaWebsocketSensor(args.xela_url, sensor_ids=(left, right),
                                 max_age_s=max_age_for_step(step_s),
                                 timeout_s=adjuster.read_timeout_s) as tactile:
            try:  # a tactile stream first: without one the gripper is never commanded
                tactile.wait_for_stream(args.xela_wait)
            except SensorTimeout as exc:
                raise InputError(f"no tactile stream, nothing was commanded ({exc}); is "
                                 "xela_server running and streaming?", field="--xela-url",
                                 value=args.xela_url) from None
            interrupted = False
            try:
                result = adjuster.run(model, obj, gripper, tactile, clock=WallClock(),
                                      trial_id=trial_id,
                                      extra={"robot": {"kind": "hsr",
                                                       "xela_url": args.xela_url,
                                                       "xela_sensors": [left, right]}})
            except RecordedInterrupt as exc:  # Ctrl-C while the record was built: keep it
                result, interrupted = exc.result, True
        with sigint_held() as held:  # a Ctrl-C while saving: after the run is saved
            if result.trial is not None:
                runs.add_trials([result.trial])
        interrupted = interrupted or bool(held)
    payload = {"object": obj, "trial_id": trial_id, "runs": str(runs.root),
               "recorded": result.trial is not None, **result.control_record(),
               **_first_contact(result.trial, model, obj),
               "step_duration_s": step_s, "training_step_duration_s": trained_s,
               "step_duration_note": result.step_duration_note}

    def render(c: Console) -> None:
        c.print(f"{obj}: {result.stop_reason}: {result.detail} (chosen "
                f"{fmt(result.chosen_force_N, 1)} N, max commanded "
                f"{result.max_commanded_N:.1f} N)", markup=False)
        if result.step_duration_note is not None:
            c.print(f"note: {result.step_duration_note}", markup=False)
        if payload["first_contact_in_training"] is False:
            c.print(f"note: {first_touch(payload['first_contact_finger'])}, which no "
                    f"training trial of {obj} did: the prediction extrapolated")

    out.emit(payload, render)
    if interrupted:  # the user asked to stop while the run was being recorded
        print("interrupted (after the run was recorded)", file=sys.stderr)
        return 130
    return 1 if result.faulted else 0


def _first_contact(trial: Any, model: Any, obj: str) -> dict[str, Any]:
    """Which fingertip touched first in the recorded run, and whether a training trial of
    the object did the same (None when nothing was recorded or nothing touched)."""
    from graspstate.evaluation.stability import mark_unseen_first_contact
    from graspstate.features import first_contact_finger, raw_step_features

    entry = {"object": obj, "first_contact_finger":
             None if trial is None else first_contact_finger(raw_step_features(trial))}
    mark_unseen_first_contact([entry], model)
    return {k: entry[k] for k in ("first_contact_finger", "first_contact_in_training",
                                  "training_mirrored")}


#: ``evaluate stability`` options that only matter when it runs the closed loop.
FROM_RUNS_UNUSED = ("trials", "seed", "model", "params", "max_force", "camera")


def _run_stability(args: argparse.Namespace, out: Output) -> int:
    from graspstate.sim import PAPER_OBJECTS

    if args.from_runs:
        from graspstate.data.store import Dataset
        from graspstate.evaluation.stability import is_closed_loop, stability_report

        for name in FROM_RUNS_UNUSED:  # it runs nothing: these would be ignored
            value = getattr(args, name)
            if value != args._parser.get_default(name):
                raise InputError("does nothing with --from-runs (it runs nothing; it "
                                 "reports the stored runs)", field="--" + name.replace("_", "-"),
                                 value=None if isinstance(value, bool) else
                                 str(value) if isinstance(value, Path) else value)
        _check_figure(args.figure)
        runs = Dataset(args.runs if args.runs is not None else args.dataset)
        known = runs.objects()
        objects = parse_objects(args.objects, known=known, default=known, where=runs.root)
        trials = [t for o in objects for t in runs.trials(o) if is_closed_loop(t)]
        if not trials:
            raise InputError("no closed-loop trial stored here", file=runs.root)
        report = stability_report(trials, figure=args.figure, root=runs.root)
        out.emit(report, lambda c: _render(c, report))
        return 0
    return _closed_loop(args, out, args.dataset,
                        _sim_objects(args.objects, PAPER_OBJECTS, "--objects"))


def first_touch(finger: str) -> str:
    """``"the left fingertip touched first"``, or ``"both fingertips touched at once"``."""
    return ("both fingertips touched at once" if finger == "both"
            else f"the {finger} fingertip touched first")


def _render(console: Console, report: dict[str, Any]) -> None:
    runs = Table(title="closed-loop trials")
    for col in ("object", "trial", "held N", "GT appropriate N", "in interval", "stop",
                "transport"):
        runs.add_column(col)
    for r in report["trials"]:
        gt = r["gt_appropriate_N"]
        tr = r["transport"]
        why = "ok" if r["transport_success"] else "not recorded" if not tr else (
            "slipped" if tr.get("slipped") else "damaged" if tr.get("damaged") else
            tr.get("reason", "failed"))
        # "≥": the run never saw a step above the interval, so it may reach further
        top = "" if r.get("gt_appropriate_top_known", True) else "≥"
        runs.add_row(r["object"], r["trial_id"], fmt(r["chosen_force_N"], 1),
                     "—" if gt is None else f"{gt[0]:.1f}–{top}{gt[1]:.1f}",
                     "yes" if r["in_appropriate_interval"] else "no", str(r["stop_reason"]),
                     why)
    console.print(runs)
    table = Table(title="stability (paper Table IV beside ours)")
    for col in ("object", "accuracy", "F1", "IoU@Appr.", "paper acc.", "paper F1",
                "paper IoU", "in interval", "transport ok"):
        table.add_column(col)
    rows = [*report["per_object"].items(), ("all objects", report["overall"])]
    for name, v in rows:
        paper = v.get("paper") or {}  # the report leaves out figures with no match here
        table.add_row(name, fmt(v["accuracy"]), fmt(v["f1"]), fmt(v["iou_appropriate"]),
                      fmt(paper.get("accuracy")), fmt(paper.get("f1")),
                      fmt(paper.get("iou_appropriate")),
                      f"{v['in_appropriate_interval']}/{v['trials']}",
                      f"{v['transport_success']}/{v.get('transport_recorded', v['trials'])}"
                      if v.get("transport_recorded", v["trials"]) else "not recorded")
    console.print(table)
    console.print(held_and_carried_line(report["overall"]))
    for r in report["trials"]:
        held = r["in_appropriate_interval"] and r["transport_success"]
        if not held and r.get("first_contact_in_training") is False:
            remedy = ("a training trial placed that way covers it" if r.get("training_mirrored")
                      else "a training trial placed that way, or \"mirror_fingers\": true in "
                           "a --params file, covers it")
            console.print(f"{r['object']} {r['trial_id']}: "
                          f"{first_touch(r['first_contact_finger'])}, which no training trial "
                          f"of {r['object']} did, so the readout extrapolated ({remedy})")
    if report.get("figure"):
        console.print(f"figure: {report['figure']}")


# -------------------------------------------------------------- import rosbag
def _configure_import_rosbag(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="ROS 1 .bag file, or ROS 2 bag folder / .db3 / .mcap")
    p.add_argument("--dataset", "-d", type=Path, required=True,
                   help="dataset folder (created if it does not exist)")
    p.add_argument("--topics", type=Path, required=True,
                   help="JSON topics file (see docs/control.md#ros-bags)")
    p.add_argument("--object", help="object name (overrides the topics file)")
    p.add_argument("--trial-id", help="trial id (default: the bag's name; _01, _02... when "
                                      "the bag holds several ramps)")


def _run_import_rosbag(args: argparse.Namespace, out: Output) -> int:
    from graspstate.data.rosbag import TopicMap, read_rosbag
    from graspstate.data.store import Dataset

    topics = TopicMap.load(args.topics)
    scratch = Path(tempfile.mkdtemp(prefix="graspstate-rosbag-"))
    try:
        trials = read_rosbag(args.bag, topics, object_name=args.object,
                             trial_id=args.trial_id, camera_dir=scratch)
        with Dataset.writing(args.dataset) as ds:  # no empty dataset left if this fails
            ds.add_trials(trials, sources=[f"{args.bag}#{t.trial_id}" for t in trials],
                          move_camera=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    payload = {"dataset": str(args.dataset), "bag": str(args.bag), "imported": len(trials),
               "object": trials[0].object, "trials": [t.trial_id for t in trials],
               "details": [{"trial_id": t.trial_id, "samples": t.n_samples, "steps": t.n_steps,
                            "duration_s": t.duration_s,
                            "has_camera": t.camera_path is not None} for t in trials]}
    out.emit(payload, lambda c: c.print(
        f"imported {len(trials)} trial(s) from {args.bag} into {args.dataset}: "
        + ", ".join(f"{t.object}/{t.trial_id} ({t.n_steps} steps)" for t in trials)))
    return 0
