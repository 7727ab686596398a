"""Measure the XELA calibration figures of docs/simulator.md from the real sample.

Usage::

    .venv/bin/python scripts/measure_xela_sample.py [SAMPLE_DIR] [--simulated] [--json]

SAMPLE_DIR is the sample's folder; it defaults to $GRASPSTATE_SHARED/data/xela_real_sample,
else ``shared/data/xela_real_sample`` in the repository's parent folder (the development
layout; in another checkout, give SAMPLE_DIR or set GRASPSTATE_SHARED). Every
episode folder's ``xela_sensor1.csv`` and ``xela_sensor2.csv`` is read with
``graspstate.data.xela.read_xela_sensor_csv`` and measured with
``graspstate.sim.calibration.sensor_statistics``. ``--simulated`` also measures the same
statistics on the simulator's default dataset (seed 0, both fingertips of every trial, no
video) for the side-by-side table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from graspstate.data.xela import read_xela_sensor_csv
from graspstate.sim import PAPER_OBJECTS, simulate_trial, trial_seed
from graspstate.sim.calibration import sensor_statistics, summarize

REPO = Path(__file__).resolve().parents[1]


def default_sample() -> Path:
    shared = os.environ.get("GRASPSTATE_SHARED")
    base = Path(shared) if shared else REPO.parent / "shared"
    return base / "data" / "xela_real_sample"


def missing_sample(sample: Path, given: bool) -> str:
    """The one-line error for a sample folder that is not there."""
    if given:
        return f"error: SAMPLE_DIR={sample}: no such folder"
    return (f"error: no real XELA sample at {sample} (the default: "
            "$GRASPSTATE_SHARED/data/xela_real_sample, else ../shared/data/xela_real_sample "
            "from the repository's root); pass the sample's folder: "
            "scripts/measure_xela_sample.py SAMPLE_DIR [--simulated]")


def real_statistics(sample: Path) -> dict:
    episodes = sorted(p for p in sample.iterdir() if (p / "xela_sensor1.csv").is_file())
    if not episodes:
        raise SystemExit(f"no episode folders with xela_sensor1.csv in {sample}")
    stats = [sensor_statistics(read_xela_sensor_csv(ep / f"xela_sensor{k}.csv"))
             for ep in episodes for k in (1, 2)]
    return summarize(stats)


def simulated_statistics(seed: int = 0) -> dict:
    stats = []
    for name in PAPER_OBJECTS:
        for i in range(4):
            trial = simulate_trial(name, seed=trial_seed(seed, name, i), trial_id="t",
                                   render=False)
            stats += [sensor_statistics(trial.tactile[:, f]) for f in (0, 1)]
    return summarize(stats)


def _fmt(v: float) -> str:
    if isinstance(v, int):
        return str(v)
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sample", nargs="?", type=Path, default=None, metavar="SAMPLE_DIR",
                    help="the real sample's folder, one subfolder per episode holding "
                         "xela_sensor1.csv and xela_sensor2.csv (default: "
                         "$GRASPSTATE_SHARED/data/xela_real_sample, else "
                         "../shared/data/xela_real_sample beside the repository)")
    ap.add_argument("--simulated", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    sample = args.sample or default_sample()
    if not sample.is_dir():
        print(missing_sample(sample, args.sample is not None), file=sys.stderr)
        return 2
    result = {"real": real_statistics(sample)}
    if args.simulated:
        result["simulated"] = simulated_statistics()
    if args.json:
        print(json.dumps(result))
        return 0
    keys = list(result["real"])
    print(f"| statistic | real sample ({result['real']['recordings']} recordings) |"
          + (f" simulated (seed 0, {result['simulated']['recordings']} recordings) |"
             if args.simulated else ""))
    print("|---|---|" + ("---|" if args.simulated else ""))
    for k in keys:
        row = f"| {k} | {_fmt(result['real'][k])} |"
        if args.simulated:
            row += f" {_fmt(result['simulated'][k])} |"
        print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
