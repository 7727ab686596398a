"""``simulate`` (trials from the simulated rig into a dataset) and ``contact-sheet``."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import (
    App,
    Output,
    add_objects_option,
    check_output_file,
    check_output_folder,
    parse_objects,
)
from graspstate.data.store import Dataset
from graspstate.data.trial import Trial
from graspstate.errors import InputError
from graspstate.sim import OBJECTS, PAPER_OBJECTS, simulate_dataset, simulate_trial, trial_seed
from graspstate.sim.contact_sheet import write_contact_sheet

DEFAULT_SHEET = Path("docs/figures/sim_contact_sheet.png")


def register(app: App) -> None:
    app.command("simulate", "simulate ramp trials on the simulated rig into a dataset "
                "(physics ground truth as a human annotation by 'simulator')",
                _configure_simulate, _run_simulate)
    app.command("contact-sheet", "PNG of hand-camera frames before grasp, at grasp, at "
                "deformation and at the trial's end (1.4 N on a full ramp) for each object",
                _configure_sheet, _run_sheet)


# ------------------------------------------------------------------ simulate
def _configure_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", "-o", type=Path, required=True,
                   help="dataset folder (created; may be an existing dataset without these "
                        "trials)")
    add_objects_option(p, f"objects to simulate (default: {','.join(PAPER_OBJECTS)}; "
                       f"known: {', '.join(OBJECTS)})")
    p.add_argument("--trials", type=int, default=4, help="trials per object (default 4)")
    p.add_argument("--first-trial", type=int, default=1,
                   help="number of the first trial (default 1): trial_05 is the same trial "
                        "whether made by --trials 8 or by --first-trial 5, so a dataset can be "
                        "extended")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    p.add_argument("--no-video", action="store_true", help="no camera videos (faster)")


def _trial_row(t: Trial) -> dict[str, object]:
    gt = t.ground_truth or {}
    return {"object": t.object, "trial_id": t.trial_id, "steps": t.n_steps,
            "samples": t.n_samples, "grasp_step": gt.get("grasp_step"),
            "deform_step": gt.get("deform_step"), "t_grasp_s": gt.get("t_grasp_s"),
            "t_deform_s": gt.get("t_deform_s"),
            "appropriate_force_N": gt.get("appropriate_force_N"),
            "has_camera": t.camera_path is not None}


def _run_simulate(args: argparse.Namespace, out: Output) -> int:
    objects = parse_objects(args.objects, known=OBJECTS, default=PAPER_OBJECTS)
    if args.trials < 1:
        raise InputError("must be at least 1", field="--trials", value=args.trials)
    if not 1 <= args.first_trial <= 99 - args.trials + 1:
        raise InputError("trial numbers must stay within 1..99", field="--first-trial",
                         value=args.first_trial)
    if args.seed < 0:
        raise InputError("must be >= 0", field="--seed", value=args.seed)
    check_output_folder(args.out, "--out", "dataset folder")
    start = time.perf_counter()
    with out.progress("simulating", len(objects) * args.trials) as advance:
        ds = simulate_dataset(args.out, objects=objects, n_trials=args.trials, seed=args.seed,
                              render=not args.no_video, on_trial=lambda _t: advance(1),
                              first_index=args.first_trial - 1)
    elapsed = time.perf_counter() - start
    rows = [_trial_row(ds.load(o, tid)) for o in objects
            for tid in [f"trial_{args.first_trial + i:02d}" for i in range(args.trials)]]
    payload = {"dataset": str(args.out), "seed": args.seed, "objects": list(objects),
               "trials_per_object": args.trials, "video": not args.no_video,
               "elapsed_s": round(elapsed, 2), "trials": rows}

    def render(console: Console) -> None:
        table = Table(title=f"simulated {len(rows)} trial(s) into {args.out} "
                      f"in {elapsed:.1f} s (seed {args.seed})")
        for col in ("object", "trial", "grasp step", "deform step", "t_grasp s", "t_deform s",
                    "appropriate N", "video"):
            table.add_column(col)
        for r in rows:
            app = r["appropriate_force_N"]
            table.add_row(str(r["object"]), str(r["trial_id"]), str(r["grasp_step"]),
                          str(r["deform_step"]), f"{r['t_grasp_s']:.2f}" if r["t_grasp_s"]
                          is not None else "—", f"{r['t_deform_s']:.2f}" if r["t_deform_s"]
                          is not None else "—",
                          f"{app[0]:.1f}-{app[1]:.1f}" if app else "—",
                          "yes" if r["has_camera"] else "no")
        console.print(table)

    out.emit(payload, render)
    return 0


# ------------------------------------------------------------- contact sheet
def _configure_sheet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", "-o", type=Path, default=DEFAULT_SHEET,
                   help=f"PNG to write (default {DEFAULT_SHEET})")
    p.add_argument("--dataset", "-d", type=Path,
                   help="take the trials from this dataset (default: simulate them)")
    add_objects_option(p, "objects (default: all simulated objects, or the dataset's)")
    p.add_argument("--trial", default="1",
                   help="trial per object: a number (3 is trial_03; default 1) or, with "
                        "--dataset, a trial id such as cl-s0-01 (closed-loop runs)")
    p.add_argument("--seed", type=int, default=0, help="dataset seed when simulating")


def _sheet_trial(text: str, simulating: bool) -> tuple[int | None, str]:
    """``--trial``: (number, trial id); a number is ``trial_NN``, anything else a trial id
    (only of a dataset: simulated trials are numbered)."""
    text = text.strip()
    try:
        number = int(text)
    except ValueError:
        if simulating or not text:
            raise InputError("must be a trial number (a trial id needs --dataset)",
                             field="--trial", value=text) from None
        return None, text
    if number < 1:
        raise InputError("must be at least 1", field="--trial", value=number)
    return number, f"trial_{number:02d}"


def _run_sheet(args: argparse.Namespace, out: Output) -> int:
    number, tid = _sheet_trial(args.trial, simulating=args.dataset is None)
    if args.seed < 0:
        raise InputError("must be >= 0", field="--seed", value=args.seed)
    check_output_file(args.out, "--out", "PNG file")  # before the trials are simulated
    with tempfile.TemporaryDirectory(prefix="graspstate-sheet-") as tmp:
        if args.dataset is not None:
            ds = Dataset(args.dataset)
            known = ds.objects()
            objects = parse_objects(args.objects, known=known, default=known, where=ds.root)
            for o in objects:
                if tid not in ds.trial_ids(o):
                    raise InputError(f"no such trial (it has: {', '.join(ds.trial_ids(o))})",
                                     file=ds.root / o, field="--trial", value=args.trial)
            trials = [ds.load(o, tid) for o in objects]
        else:
            objects = parse_objects(args.objects, known=OBJECTS, default=tuple(OBJECTS))
            assert number is not None
            trials = [simulate_trial(o, seed=trial_seed(args.seed, o, number - 1),
                                     trial_id=tid, render=True, video_dir=Path(tmp))
                      for o in objects]
        path = write_contact_sheet(trials, args.out)
    payload = {"png": str(path), "objects": list(objects), "trial_id": tid,
               "frames": ["before grasp", "at grasp", "at deformation", "end of ramp"],
               "ground_truth": {t.object: {k: (t.ground_truth or {}).get(k) for k in
                                           ("t_grasp_s", "t_deform_s", "grasp_step",
                                            "deform_step")} for t in trials}}
    out.emit(payload, lambda c: c.print(f"wrote {path} ({len(trials)} object(s))"))
    return 0
