"""Stability of the GSP in closed loop (paper §IV-C-3, Table IV) on the simulated robot.

Protocol: for each object, fresh simulated trials (seeds the training dataset did not use)
run the :class:`~graspstate.control.ForceAdjuster`: raise the force from 0.1 N by 0.1 N
until the GSP predicts that the next step is excessive, hold the current level, then carry
the object (:func:`graspstate.sim.transport.simulate_transport`: lift, rotate 90°, move 2 m,
place). Per trial we report the chosen force, whether it lies in the ground-truth
appropriate interval, and the transport outcome.

Scoring follows the predictor's convention (:func:`graspstate.predictor.gsp.next_step_pairs`):
the prediction made at step k is for step k + 1, so the online predictions ``p_0..p_{n-2}``
are compared with the ground-truth states ``s_1..s_{n-1}`` of the executed steps (the last
prediction, for the step that was never executed, has no ground truth). Ground truth comes
from the simulator's physics (its ``t_grasp_s``, ``t_deform_s`` on the trial clock), never
from the predictor. Accuracy, macro F1 and IoU@Appropriate are computed per object on the
concatenated steps of its trials and overall on all steps, as in the paper's table.

Every closed-loop run is stored as a trial (``extra["control"]`` the controller's record,
``extra["ground_truth"]`` the simulator's, ``extra["transport"]`` the outcome), and
:func:`stability_report` recomputes the whole report from stored runs alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.trial import Trial
from graspstate.features import labels_from_times, step_times
from graspstate.metrics import score
from graspstate.states import APPROPRIATE, STATE_NAMES

REPORT_FORMAT_VERSION = 1

PAPER_TABLE: dict[str, dict[str, float]] = {
    "rice_ball": {"accuracy": 0.93, "f1": 0.90, "iou_appropriate": 0.78},
    "sandwich": {"accuracy": 1.00, "f1": 1.00, "iou_appropriate": 1.00},
    "paper_cup": {"accuracy": 1.00, "f1": 1.00, "iou_appropriate": 1.00},
    "overall": {"accuracy": 0.98, "f1": 0.97, "iou_appropriate": 0.93},
}


def ground_truth_states(trial: Trial, t_grasp_s: float | None,
                        t_deform_s: float | None) -> np.ndarray:
    """Per-step states of a closed-loop trial from the physics' times (None: not reached)."""
    tg = np.inf if t_grasp_s is None else float(t_grasp_s)
    td = np.inf if t_deform_s is None else float(t_deform_s)
    return labels_from_times(step_times(trial), tg, td)


def closed_loop_pairs(predicted_next: np.ndarray, gt_states: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(truth, prediction): ``gt[1:]`` against ``predicted_next[:-1]`` (one step ahead)."""
    p = np.asarray(predicted_next, dtype=np.int64)
    g = np.asarray(gt_states, dtype=np.int64)
    n = min(p.size, g.size)
    return g[1:n], p[: n - 1] if n else p[:0]


def trial_entry(trial: Trial) -> dict[str, Any]:
    """One closed-loop trial's row of the report, from its stored record alone."""
    control = trial.extra.get("control")
    if not isinstance(control, dict):
        raise ValueError(f"{trial.object}/{trial.trial_id} is not a closed-loop trial")
    gt = trial.ground_truth or {}
    states = ground_truth_states(trial, gt.get("t_grasp_s"), gt.get("t_deform_s"))
    predicted = np.asarray([s["predicted_next"] for s in control["steps"]], dtype=np.int64)
    truth, pred = closed_loop_pairs(predicted, states)
    chosen = control.get("chosen_force_N")
    chosen_step = len(control["steps"]) - 1 if control["steps"] else None
    in_interval = bool(chosen is not None and chosen_step is not None and
                       not control.get("faulted") and
                       int(states[min(chosen_step, states.size - 1)]) == APPROPRIATE)
    transport = trial.extra.get("transport") or {}
    return {
        "object": trial.object, "trial_id": trial.trial_id,
        "seed": gt.get("seed"),
        "chosen_force_N": None if chosen is None else float(chosen),
        "max_commanded_N": float(control.get("max_commanded_N", 0.0)),
        "stop_reason": control.get("stop_reason"),
        "in_appropriate_interval": in_interval,
        "gt_appropriate_N": appropriate_interval_N(trial, states),
        "transport_success": bool(transport.get("success", False)),
        "transport": transport,
        "steps": int(states.size),
        "gt_states": [int(s) for s in states],
        "predicted_next": [int(s) for s in predicted],
        "scored_steps": int(truth.size),
        "_truth": truth, "_pred": pred,
    }


def appropriate_interval_N(trial: Trial, states: np.ndarray) -> list[float] | None:
    """[lowest, highest] executed force step whose ground truth is appropriate, or None."""
    idx = np.flatnonzero(states == APPROPRIATE)
    if idx.size == 0:
        return None
    steps = trial.force_steps_N
    return [float(steps[int(idx[0])]), float(steps[int(idx[-1])])]


def summarize(entries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-object and overall figures, the paper's table beside ours."""
    objects = sorted({e["object"] for e in entries}, key=lambda o: (
        list(PAPER_TABLE).index(o) if o in PAPER_TABLE else 99, o))
    per_object: dict[str, Any] = {}
    all_t, all_p = [], []
    for obj in objects:
        rows = [e for e in entries if e["object"] == obj]
        t = np.concatenate([e["_truth"] for e in rows]) if rows else np.zeros(0, int)
        p = np.concatenate([e["_pred"] for e in rows]) if rows else np.zeros(0, int)
        all_t.append(t)
        all_p.append(p)
        per_object[obj] = {
            **(score(t, p) if t.size else {"accuracy": None, "f1": None,
                                           "iou_appropriate": None}),
            "trials": len(rows), "scored_steps": int(t.size),
            "in_appropriate_interval": sum(e["in_appropriate_interval"] for e in rows),
            "transport_success": sum(e["transport_success"] for e in rows),
            "paper": PAPER_TABLE.get(obj)}
    t = np.concatenate(all_t) if all_t else np.zeros(0, int)
    p = np.concatenate(all_p) if all_p else np.zeros(0, int)
    overall = score(t, p) if t.size else {"accuracy": None, "f1": None,
                                          "iou_appropriate": None}
    overall.update({"trials": len(entries), "scored_steps": int(t.size),
                    "in_appropriate_interval": sum(e["in_appropriate_interval"]
                                                   for e in entries),
                    "transport_success": sum(e["transport_success"] for e in entries),
                    "paper": PAPER_TABLE["overall"]})
    return {"per_object": per_object, "overall": overall}


def stability_report(trials: Sequence[Trial], *, figure: str | Path | None = None
                     ) -> dict[str, Any]:
    """The report (JSON-able) from stored closed-loop trials; optionally the PNG."""
    entries = [trial_entry(t) for t in trials]
    summary = summarize(entries)
    public = [{k: v for k, v in e.items() if not k.startswith("_")} for e in entries]
    report = {"format_version": REPORT_FORMAT_VERSION, "protocol": "paper §IV-C-3",
              "trials": public, **summary}
    if figure is not None:
        report["figure"] = str(plot_stability(trials, entries, figure))
    return report


def plot_stability(trials: Sequence[Trial], entries: Sequence[dict[str, Any]],
                   path: str | Path) -> Path:
    """Predicted vs ground-truth state over the force steps, one panel per trial, like the
    paper's rice-ball figure; the chosen (held) force is marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graspstate.data.atomic import atomic_write_bytes

    n = len(trials)
    cols = min(3, max(n, 1))
    rows = max(1, (n + cols - 1) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for ax, trial, e in zip(axes.ravel(), trials, entries, strict=False):
        steps = np.asarray(trial.force_steps_N)
        k = len(e["gt_states"])
        x_gt = steps[:k]
        ax.step(x_gt, e["gt_states"], where="mid", color="tab:blue", lw=2, label="GT")
        pred = e["predicted_next"]
        x_pred = steps[1: len(pred) + 1] if len(pred) + 1 <= steps.size else \
            np.r_[steps[1:], steps[-1] + 0.1][: len(pred)]
        ax.step(x_pred, pred, where="mid", color="tab:orange", lw=2, ls="--",
                label="GSP (one step ahead)")
        if e["chosen_force_N"] is not None:
            ax.axvline(e["chosen_force_N"], color="tab:green", lw=1.5,
                       label=f"held {e['chosen_force_N']:.1f} N")
        ax.set_yticks([0, 1, 2], list(STATE_NAMES))
        ax.set_ylim(-0.3, 2.3)
        ax.set_xlim(0.05, float(steps[-1]) + 0.15)
        ok = "ok" if e["transport_success"] else "failed"
        ax.set_title(f"{trial.object} {trial.trial_id}: transport {ok}", fontsize=9)
        ax.set_xlabel("grasping force step (N)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes.ravel()[0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


__all__ = ["PAPER_TABLE", "appropriate_interval_N", "closed_loop_pairs", "ground_truth_states",
           "plot_stability", "stability_report", "summarize", "trial_entry"]
