"""``import rosbag``, ``control``, ``evaluate stability``."""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from graspstate.cli.app import App, Output


def register(app: App) -> None:
    app.command("rosbag", "import grasp trials from a ROS 1 .bag or ROS 2 .db3/.mcap bag",
                _configure_import_rosbag, _run_import_rosbag, group="import")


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
        ds = Dataset.create(args.dataset)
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
