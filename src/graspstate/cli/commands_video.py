"""``video``: build the composite camera | tactile-heatmap videos the supervisor watches."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import App, Output, add_objects_option, parse_objects
from graspstate.data.store import Dataset
from graspstate.video import composite_dir, ensure_composites


def register(app: App) -> None:
    app.command("video", "build each trial's composite video (camera | thermal tactile heatmap "
                "with frame, time and force-step overlay) under DS/_cache/composite/",
                _configure, _run)


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder")
    add_objects_option(p, "only these objects (default: all)", several_tokens=True)
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")


def _run(args: argparse.Namespace, out: Output) -> int:
    ds = Dataset(args.dataset)
    known = ds.objects()
    objects = parse_objects(args.objects, known=known, default=known, where=ds.root)
    rows = []
    total = sum(len(ds.trial_ids(o)) for o in objects)
    with out.progress("composite videos", total) as advance:
        for obj in objects:
            for tid, comp in ensure_composites(ds, obj, force=args.force,
                                               advance=advance).items():
                rows.append({"object": obj, "trial_id": tid, "video": str(comp.video_path),
                             "frames": comp.n_frames, "fps": comp.fps, "vmax": comp.vmax,
                             "width": comp.layout.width, "height": comp.layout.height})

    def render(console: Console) -> None:
        table = Table(title=f"composite videos in {composite_dir(ds, '<object>')}")
        for col in ("object", "trial", "frames", "fps", "colour scale", "size"):
            table.add_column(col)
        for r in rows:
            table.add_row(r["object"], r["trial_id"], str(r["frames"]), f"{r['fps']:.3g}",
                          f"0..{r['vmax']:.4g}", f"{r['width']}x{r['height']}")
        console.print(table)

    out.emit({"dataset": str(ds.root), "videos": rows}, render)
    return 0
