"""The optimisation-history figure of a study: every trial, the best so far, the paper's set."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from graspstate.data.atomic import atomic_write_png


def history_png(path: str | Path, history: Sequence[dict[str, Any]], *,
                paper_rmse: float | None, title: str) -> None:
    """Write the history PNG (atomically).

    x: trial number; y: RMSE. Complete trials are dots; pruned trials are crosses at the
    pooled RMSE of the folds they ran (an easy first fold can sit below the full RMSE of
    complete trials: the pruner compares fold by fold, with other trials' same folds); the
    line is the best complete RMSE so far and the dashed line the paper's set on the same data.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.2), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    done = [(h["number"], h["value"]) for h in history
            if h["state"] == "complete" and _finite(h["value"])]
    pruned = [(h["number"], h["last_reported"]) for h in history
              if h["state"] == "pruned" and _finite(h["last_reported"])]
    if done:
        ax.scatter(*zip(*done, strict=True), s=18, color="tab:blue", label="complete", zorder=3)
        best_x, best_y, best = [], [], math.inf
        for number, value in sorted(done):
            best = min(best, value)
            best_x.append(number)
            best_y.append(best)
        ax.step(best_x, best_y, where="post", color="tab:red", label="best so far", zorder=2)
    if pruned:
        ax.scatter(*zip(*pruned, strict=True), s=22, marker="x", color="0.55",
                   label="pruned (pooled RMSE of the folds it ran)", zorder=3)
    if paper_rmse is not None and _finite(paper_rmse):
        ax.axhline(paper_rmse, color="tab:green", linestyle="--",
                   label=f"paper's set ({paper_rmse:.4f})")
    values = [v for _, v in done + pruned] + ([paper_rmse] if _finite(paper_rmse) else [])
    if values and min(values) > 0 and max(values) / min(values) > 20:
        ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("RMSE of the ordinal readout (4-fold CV)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if done or pruned or paper_rmse is not None:
        ax.legend(loc="upper right", fontsize=8)
    atomic_write_png(path, fig, bbox_inches="tight")


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)
