"""Stability of the GSP in closed loop (paper §IV-C-3, Table IV) on the simulated robot.

Protocol: for each object, fresh simulated trials (seeds the training dataset did not use)
run the :class:`~graspstate.control.ForceAdjuster`: raise the force from 0.1 N by 0.1 N
until the GSP predicts that the next step is excessive, hold the current level, then carry
the object (:func:`graspstate.sim.transport.carry_on_robot`: lift, rotate 90°, move 2 m,
place, the simulator's physics stepped through the motion while the force is held). Per
trial we report the chosen force, whether it lies in the ground-truth appropriate interval,
and the transport outcome.

Scoring follows the predictor's convention (:func:`graspstate.predictor.gsp.next_step_pairs`):
the prediction made at step k is for step k + 1, so the online predictions ``p_0..p_{n-1}``
are compared with the ground-truth states ``s_1..s_n``. The executed steps' states come from
the run itself; ``s_n``, the step the loop stopped before (the one foreseen as excessive),
comes from a counterfactual replay: the simulator is deterministic, so a fresh robot with the
same seed, the same commands and then one more step shows what that step would have been
(:func:`next_step_truth`). Without it (stored runs from elsewhere) the last prediction is
left out. Ground truth comes
from the simulator's physics (its ``t_grasp_s``, ``t_deform_s`` on the trial clock) or, for a
run with no simulator record (a real robot's), from its human annotation (a run with neither
is refused), never from the predictor. A row's ``gt_appropriate_N`` spans the executed steps
and the replayed one; ``gt_appropriate_top_known`` says whether a step above it was seen.
Accuracy, macro F1 and IoU@Appropriate are computed per object on the concatenated steps of
its trials and overall on all steps, as in the paper's table.

Every closed-loop run is stored as a trial (``extra["control"]`` the controller's record,
``extra["ground_truth"]`` the simulator's, ``extra["transport"]`` the outcome), and
:func:`stability_report` recomputes the whole report from stored runs alone.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.control.force_adjuster import ForceAdjuster, StatePredictor
from graspstate.data.store import Dataset
from graspstate.data.trial import Trial, is_closed_loop
from graspstate.errors import InputError
from graspstate.features import (
    first_contact_finger,
    labels_from_times,
    raw_step_features,
    step_times,
    trial_states,
)
from graspstate.metrics import score, wilson_interval
from graspstate.sim import FRESH_STREAM, PAPER_OBJECTS, SimRobot, get_object, trial_seed
from graspstate.sim.transport import TransportPlan, carry_on_robot
from graspstate.sim.trials import CAMERA_FPS, STEP_DURATION_S, TACTILE_RATE_HZ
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


def closed_loop_pairs(predicted_next: np.ndarray, gt_states: np.ndarray,
                      next_state: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(truth, prediction), one step ahead: ``gt[1:]`` against ``predicted_next[:-1]``.

    With ``next_state`` (the ground truth of the step after the last executed one, from
    the simulator's counterfactual replay) the last prediction is scored too.
    """
    p = np.asarray(predicted_next, dtype=np.int64)
    g = np.asarray(gt_states, dtype=np.int64)
    n = min(p.size, g.size)
    if next_state is not None and n:
        return np.r_[g[1:n], int(next_state)], p[:n]
    return g[1:n], p[: n - 1] if n else p[:0]


def run_ground_truth(trial: Trial, root: str | Path | None = None
                     ) -> tuple[np.ndarray, int | None, str]:
    """(per-step states, state of the step not taken or None, source) of a closed-loop run.

    The simulator's physics (``extra["ground_truth"]``) when the run has it; else the
    trial's human annotation (a real-robot run: a person marks its video, as for the
    paper's Table IV). Neither is an :class:`InputError` naming the trial.
    """
    gt = trial.ground_truth
    if gt is not None and ("t_grasp_s" in gt or "t_deform_s" in gt):
        states = ground_truth_states(trial, gt.get("t_grasp_s"), gt.get("t_deform_s"))
        nxt = gt.get("next_step_state")
        return states, None if nxt is None else int(nxt), "simulator"
    human = trial.human_annotation
    if human is None:
        raise InputError("no ground truth to score this closed-loop run against (no "
                         "simulator record, no human annotation); mark its two times "
                         "with graspstate annotate, read off its video or, for a run "
                         "without one, chosen against the step times graspstate features "
                         "prints", file=root, field="trial",
                         value=f"{trial.object}/{trial.trial_id}")
    return (labels_from_times(step_times(trial), human.t_grasp_s, human.t_deform_s), None,
            "human annotation")


def trial_entry(trial: Trial, root: str | Path | None = None) -> dict[str, Any]:
    """One closed-loop trial's row of the report, from its stored record alone."""
    control = trial.extra.get("control")
    if not isinstance(control, dict):
        raise ValueError(f"{trial.object}/{trial.trial_id} is not a closed-loop trial")
    gt = trial.ground_truth or {}
    states, next_state, gt_source = run_ground_truth(trial, root)
    predicted = np.asarray([s["predicted_next"] for s in control["steps"]], dtype=np.int64)
    truth, pred = closed_loop_pairs(predicted, states, next_state)
    # the states known: the executed steps' and, from the replay, the step not taken
    known = states if next_state is None else np.r_[states[:predicted.size], next_state]
    interval = appropriate_interval_N(trial, known)
    top_known = bool(interval is not None and
                     int(np.flatnonzero(known == APPROPRIATE)[-1]) < known.size - 1)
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
        # over the executed steps and the replayed one; top_known: a later step was seen
        # (not appropriate), so the interval ends there rather than beyond what was run
        "gt_appropriate_N": interval, "gt_appropriate_top_known": top_known,
        "ground_truth_source": gt_source,
        "transport_success": bool(transport.get("success", False)),
        # a real robot's run has none (its motion is the user's code): not a failed carry
        "transport_recorded": bool(transport),
        "transport": transport,
        "steps": int(states.size),
        "gt_states": [int(s) for s in states],
        "gt_next_step_state": None if next_state is None else int(next_state),
        "predicted_next": [int(s) for s in predicted],
        "scored_steps": int(truth.size),
        "first_contact_finger": first_contact_finger(raw_step_features(trial)),
        "_truth": truth, "_pred": pred,
    }


def appropriate_interval_N(trial: Trial, states: np.ndarray) -> list[float] | None:
    """[lowest, highest] executed force step whose ground truth is appropriate, or None."""
    idx = np.flatnonzero(states == APPROPRIATE)
    if idx.size == 0:
        return None
    steps = trial.force_steps_N
    return [float(steps[int(idx[0])]), float(steps[int(idx[-1])])]


def held_and_carried(entries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Trials that held a force in the appropriate interval *and* carried the object (the
    issue's success criterion), with the Wilson 95 % interval of that rate: with 9 trials
    one more or one fewer success lies well inside it.

    Only trials with a transport record count (``held_and_carried_of``); with none (runs
    on a real robot, whose motion is the user's code) both figures are None.
    """
    carried = [e for e in entries if e.get("transport_recorded", True)]
    if not carried:
        return {"held_and_carried": None, "held_and_carried_ci95": None,
                "held_and_carried_of": 0}
    k = sum(bool(e["in_appropriate_interval"] and e["transport_success"]) for e in carried)
    lo, hi = wilson_interval(k, len(carried))
    return {"held_and_carried": k, "held_and_carried_ci95": [lo, hi],
            "held_and_carried_of": len(carried)}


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
            "transport_recorded": sum(e.get("transport_recorded", True) for e in rows),
            **held_and_carried(rows),
            "paper": PAPER_TABLE.get(obj)}
    t = np.concatenate(all_t) if all_t else np.zeros(0, int)
    p = np.concatenate(all_p) if all_p else np.zeros(0, int)
    overall = score(t, p) if t.size else {"accuracy": None, "f1": None,
                                          "iou_appropriate": None}
    overall.update({"trials": len(entries), "scored_steps": int(t.size),
                    "in_appropriate_interval": sum(e["in_appropriate_interval"]
                                                   for e in entries),
                    "transport_success": sum(e["transport_success"] for e in entries),
                    "transport_recorded": sum(e.get("transport_recorded", True)
                                              for e in entries),
                    **held_and_carried(entries),
                    # the paper's overall row is over its three objects: beside no other set
                    "paper": PAPER_TABLE["overall"] if set(objects) == set(PAPER_OBJECTS)
                    else None})
    return {"per_object": per_object, "overall": overall}


def stability_report(trials: Sequence[Trial], *, figure: str | Path | None = None,
                     root: str | Path | None = None) -> dict[str, Any]:
    """The report (JSON-able) from stored closed-loop trials; optionally the PNG.

    ``root``: the dataset the trials come from, named in errors."""
    entries = [trial_entry(t, root) for t in trials]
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

    from graspstate.data.atomic import atomic_write_png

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
        if e.get("gt_next_step_state") is not None and k < steps.size:
            ax.step(steps[k - 1: k + 1], [e["gt_states"][-1], e["gt_next_step_state"]],
                    where="mid", color="tab:blue", lw=2, ls=":",
                    label="GT of the step not taken (replay)")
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
    out = atomic_write_png(path, fig, dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------ the simulated protocol
def sim_adjuster(max_force_N: float = 1.4, record_camera: bool = False) -> ForceAdjuster:
    """A ForceAdjuster sampling like the simulator's recorded trials (1 s steps, 40 Hz), so the
    online u_k are read exactly as the training trials' features were."""
    return ForceAdjuster(max_force_N=max_force_N, step_duration_s=STEP_DURATION_S,
                         samples_per_step=round(STEP_DURATION_S * TACTILE_RATE_HZ),
                         record_camera=record_camera, camera_fps=CAMERA_FPS)


def run_closed_loop_sim(predictor: StatePredictor, object_name: str, seed: int, *,
                        trial_id: str, adjuster: ForceAdjuster | None = None,
                        plan: TransportPlan = TransportPlan(),  # noqa: B008 - frozen
                        camera_dir: str | Path | None = None) -> Trial:
    """One closed-loop grasp and transport on a fresh :class:`SimRobot`, as a Trial.

    ``extra["control"]`` is the adjuster's record, ``extra["ground_truth"]`` the simulator's
    physics (``t_grasp_s``/``t_deform_s`` on this trial's clock, the steps they fall in and
    the appropriate force interval of the executed steps), ``extra["transport"]`` the outcome
    (not attempted unless :attr:`ControlResult.holds_object`).
    """
    adjuster = adjuster if adjuster is not None else sim_adjuster()
    robot = SimRobot(get_object(object_name), seed=seed)
    camera = robot.camera if adjuster.record_camera else None
    result = adjuster.run(predictor, object_name, robot.gripper, robot.tactile, camera=camera,
                          clock=robot.clock, trial_id=trial_id, camera_dir=camera_dir)
    trial = result.trial
    if trial is None:
        raise RuntimeError(f"{object_name} seed {seed}: the ramp recorded no sample "
                           f"({result.stop_reason}: {result.detail})")
    gt = robot.ground_truth()
    shift = result.clock_start_s
    t_grasp = None if gt["t_grasp_s"] is None else float(gt["t_grasp_s"]) - shift
    t_deform = None if gt["t_deform_s"] is None else float(gt["t_deform_s"]) - shift
    states = ground_truth_states(trial, t_grasp, t_deform)
    # the steps that gave a prediction: a fault during step k leaves its command in
    # commands_N without a record, and the last prediction (made at step k − 1) is for step k
    executed = result.commands_N[:len(result.steps)]
    ladder = trial.force_steps_N  # the run's own (the adjuster's, cut at its maximum)
    step_s = float(result.step_duration_s or STEP_DURATION_S)  # what the run held
    next_state, replay_gt = next_step_truth(get_object(object_name), seed, executed, adjuster,
                                            ladder, step_s)
    truth = {**gt, "t_grasp_s": t_grasp, "t_deform_s": t_deform,
             "grasp_step": _first(states, APPROPRIATE, above=True),
             "deform_step": _first(states, 2, above=False),
             "appropriate_force_N": appropriate_interval_N(trial, states),
             "states": [int(v) for v in states],
             "next_step_state": next_state,
             "next_step": {"method": "replay of the same seed and commands, one step further",
                           "force_N": None if next_state is None else
                           float(ladder[len(executed)]),
                           "replay_t_grasp_s": None if replay_gt is None else
                           replay_gt["t_grasp_s"],
                           "replay_t_deform_s": None if replay_gt is None else
                           replay_gt["t_deform_s"]}}
    transport: dict[str, Any]
    if not result.holds_object:
        transport = {"attempted": False, "success": False,
                     "reason": f"not lifted, the ramp stopped with {result.stop_reason}"}
    else:
        held = robot.object_state()
        outcome = carry_on_robot(robot, plan)
        transport = {"attempted": True, **outcome.to_json(),
                     "commanded_force_N": held.commanded_force_N,
                     "friction": held.friction, "mass_kg": held.mass_kg,
                     # the coefficient that would have held: peak need / (2 * min grip)
                     "friction_needed": (outcome.required_peak_N * held.friction
                                         / outcome.capacity_N
                                         if outcome.capacity_N > 0 else math.inf),
                     "plan": plan.to_json()}
    trial.extra["ground_truth"] = truth
    trial.extra["transport"] = transport
    trial.extra["simulator"] = {"seed": int(seed), "stream": "fresh",
                                "step_duration_s": step_s,
                                "samples_per_step": adjuster.samples_per_step}
    return trial.validate()


def next_step_truth(obj: Any, seed: int, commands_N: Sequence[float],
                    adjuster: ForceAdjuster, ladder: Sequence[float], step_s: float
                    ) -> tuple[int | None, dict[str, Any] | None]:
    """Ground truth of the step the closed loop did not take (it stopped before it).

    The simulator is deterministic for a seed and a sequence of commands and sleeps (sensor
    reads do not move the physics), so a fresh :class:`SimRobot` with the same seed, given
    the same commands with the same sleeps and then the next force step, shows what that
    step would have been. ``ladder`` and ``step_s``: the run's force steps (cut at its
    maximum) and how long it held each. Returns
    (state, replay ground truth), or (None, None) when the ramp had reached the top of the
    ladder.
    """
    k = len(commands_N)
    if k == 0 or k >= len(ladder):
        return None, None
    robot = SimRobot(obj, seed=seed)
    dt = step_s / adjuster.samples_per_step
    for force in [*commands_N, ladder[k]]:
        robot.apply_force(force)
        for _ in range(adjuster.samples_per_step):
            robot.sleep(dt)
    t_end = robot.now()
    gt = robot.ground_truth()
    tg = np.inf if gt["t_grasp_s"] is None else gt["t_grasp_s"]
    td = np.inf if gt["t_deform_s"] is None else gt["t_deform_s"]
    return int(labels_from_times(np.array([t_end]), tg, td)[0]), gt


def mark_unseen_first_contact(entries: Sequence[dict[str, Any]], predictor: Any) -> None:
    """Add ``first_contact_in_training`` to each report row: did some training trial of the
    object (its readout's, mirrors included) touch with the same finger first? None when
    the predictor keeps no training features or the run made no contact. Also
    ``training_mirrored``: whether the readout was trained with mirrored fingers (None when
    the predictor does not say)."""
    counts = getattr(predictor, "training_first_contact", None)
    mirrored_training = getattr(predictor, "mirror_fingers", None)
    for e in entries:
        e["training_mirrored"] = (None if mirrored_training is None
                                  else bool(mirrored_training))
        finger = e.get("first_contact_finger")
        if counts is None or finger is None:
            e["first_contact_in_training"] = None
            continue
        e["first_contact_in_training"] = counts(e["object"]).get(finger, 0) > 0


def _first(states: np.ndarray, value: int, *, above: bool) -> int | None:
    hits = np.flatnonzero(states >= value) if above else np.flatnonzero(states == value)
    return int(hits[0]) if hits.size else None


def training_trials(ds: Dataset, obj: str) -> list[Trial]:
    """The object's labelled trials that are not closed-loop runs."""
    return [t for t in ds.trials(obj) if not is_closed_loop(t) and trial_states(t) is not None]


def fit_predictor(ds: Dataset, objects: Sequence[str], params: dict[str, Any] | None = None
                  ) -> Any:
    """A GraspStatePredictor (``params`` or the paper's) fitted per object on ``ds``."""
    from graspstate.predictor.gsp import GraspStatePredictor
    from graspstate.predictor.params import load_params

    model = GraspStatePredictor.from_params(params if params is not None else load_params(None))
    for obj in objects:
        trials = training_trials(ds, obj)
        if not trials:
            raise InputError("no labelled trial of this object to train on", file=ds.root,
                             field="object", value=obj)
        model.fit(obj, trials)
    return model


def used_seeds(ds: Dataset | None) -> set[int]:
    """Simulator seeds of every trial in ``ds`` (training and earlier runs)."""
    out: set[int] = set()
    if ds is None:
        return out
    for t in ds.trials():
        for key in ("ground_truth", "simulator"):
            seed = (t.extra.get(key) or {}).get("seed")
            if isinstance(seed, int):
                out.add(seed)
    return out


def fresh_seeds(seed: int, obj: str, n: int, exclude: set[int]) -> list[int]:
    """``n`` closed-loop seeds of ``obj`` from the simulator's fresh stream, none in ``exclude``."""
    seeds: list[int] = []
    i = 0
    while len(seeds) < n:
        s = trial_seed(seed, obj, i, stream=FRESH_STREAM)
        if s not in exclude:
            seeds.append(s)
        i += 1
    return seeds


def run_stability(predictor: StatePredictor, objects: Sequence[str] = PAPER_OBJECTS,
                  n_trials: int = 3, seed: int = 0, *, runs: Dataset | None = None,
                  exclude_seeds: set[int] | None = None, figure: str | Path | None = None,
                  max_force_N: float = 1.4, record_camera: bool = False,
                  plan: TransportPlan = TransportPlan(),  # noqa: B008 - frozen
                  id_prefix: str = "cl") -> dict[str, Any]:
    """The paper's stability protocol on fresh simulated trials; returns the report JSON.

    ``n_trials`` closed-loop runs per object on seeds from the simulator's fresh stream (never
    a dataset's), skipping ``exclude_seeds`` and every seed already in ``runs``. The runs are
    added to ``runs`` (all or nothing) when given. Report: ``{"trials": [{"object",
    "chosen_force_N", "max_commanded_N", "in_appropriate_interval", "transport_success",
    ...}], "per_object": {...}, "overall": {"accuracy", "f1", "iou_appropriate", ...}}`` with
    the paper's figures beside ours (``"paper"``).
    """
    if n_trials < 1:
        raise InputError("needs at least one trial per object", field="trials", value=n_trials)
    adjuster = sim_adjuster(max_force_N, record_camera)
    exclude = set(exclude_seeds or set()) | used_seeds(runs)
    trials: list[Trial] = []
    with tempfile.TemporaryDirectory(prefix="graspstate-cl-") as tmp:
        for obj in objects:
            get_object(obj)
            for i, s in enumerate(fresh_seeds(seed, obj, n_trials, exclude)):
                tid = f"{id_prefix}-s{seed}-{i + 1:02d}"
                if runs is not None and runs.has_trial(obj, tid):
                    tid = f"{id_prefix}-s{seed}-{i + 1:02d}-{s % 100000:05d}"
                trials.append(run_closed_loop_sim(predictor, obj, s, trial_id=tid,
                                                  adjuster=adjuster, plan=plan,
                                                  camera_dir=tmp))
        if runs is not None:
            runs.add_trials(trials)
    report = stability_report(trials, figure=figure)
    mark_unseen_first_contact(report["trials"], predictor)
    report["seed"] = int(seed)
    report["runs"] = None if runs is None else str(runs.root)
    return report


__all__ = [
    "PAPER_TABLE",
    "appropriate_interval_N",
    "closed_loop_pairs",
    "fit_predictor",
    "fresh_seeds",
    "ground_truth_states",
    "is_closed_loop",
    "mark_unseen_first_contact",
    "plot_stability",
    "run_closed_loop_sim",
    "run_stability",
    "sim_adjuster",
    "stability_report",
    "summarize",
    "training_trials",
    "trial_entry",
    "used_seeds",
]
