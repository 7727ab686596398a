"""Stacked bars of survey answers per trial, in the colours of the paper's figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from graspstate.data.atomic import atomic_write_png
from graspstate.states import STATE_NAMES

COLOURS = {"sliding": "#1f77b4", "appropriate": "#2ca02c", "excessive": "#ff7f0e"}


def survey_figure(results: dict[str, Any]) -> Any:
    """The bar chart as a matplotlib figure (the caller closes it). Counts are whole
    respondents (integer ticks); the legend sits right of the bars, never over them (inside,
    it hid the last bars whenever every participant rated them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    trials = results["trials"]
    labels = [f"{t['object']}\n{t['trial_id']}" for t in trials]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(trials) + 1.5) + 1.3, 3.2))
    bottom = [0] * len(trials)
    for name in STATE_NAMES:
        values = [t["counts"][name] for t in trials]
        ax.bar(labels, values, bottom=bottom, color=COLOURS[name], label=name)
        bottom = [b + v for b, v in zip(bottom, values, strict=True)]
    ax.set_ylabel("respondents")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if results.get("repeat_submissions"):  # from an older graspstate; see survey_store
        ax.set_title(f"Survey: {results['participants']} participants\n"
                     f"({results['repeat_submissions']} repeat submissions: latest answer "
                     "per trial counts)", fontsize="medium")
    else:
        ax.set_title(f"Survey: {results['participants']} participants")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
              borderaxespad=0.0)
    ax.tick_params(axis="x", labelsize="small")
    fig.tight_layout()
    return fig


def plot_survey(results: dict[str, Any], path: str | Path) -> Path:
    import matplotlib.pyplot as plt

    fig = survey_figure(results)
    try:
        return atomic_write_png(path, fig, dpi=120)
    finally:
        plt.close(fig)
