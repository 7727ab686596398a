"""Recorded ramp trials from the simulated rig, and datasets of them.

:func:`simulate_trial` drives a :class:`SimRobot` through the paper's ramp (0.1 -> 1.4 N by
0.1 N, each step held ``STEP_DURATION_S``), sampling force and tactile at ``TACTILE_RATE_HZ``
(with a little timing jitter, as a real logger has) and, with ``render``, the hand camera at
``CAMERA_FPS``. The closed loop (``graspstate.control``) drives the same ``SimRobot``, so the
recorded trials and the controlled grasps share one model.

Seeds. Trial ``i`` (0-based) of object ``o`` in a dataset made with ``seed`` (an int >= 0)
uses ``trial_seed(seed, o, i)``: a ``SeedSequence`` over ``(seed, crc32(o), i, stream)``. For trials
the dataset has not seen (held-out, closed-loop runs), use another stream:
``trial_seed(seed, o, i, stream=FRESH_STREAM)`` never collides with a dataset's seeds.
"""

from __future__ import annotations

import tempfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.camera import write_mp4
from graspstate.data.store import Dataset
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N, HUMAN, Annotation, Trial
from graspstate.features import step_last_indices
from graspstate.sim.objects import PAPER_OBJECTS, get_object
from graspstate.sim.physics import GAP_VISIBLE_MM
from graspstate.sim.rig import SimRobot, check_seed

MODEL_VERSION = 3
STEP_DURATION_S = 1.0
TACTILE_RATE_HZ = 40.0
CAMERA_FPS = 15.0
TIMING_JITTER_S = 0.003
DATASET_STREAM = 0
FRESH_STREAM = 1
ANNOTATOR = "simulator"


def check_dataset_seed(seed: int) -> int:
    """``seed`` as an int; a ``ValueError`` naming it unless it is an integer >= 0."""
    return check_seed(seed, "dataset seed")


def trial_seed(seed: int, object_name: str, index: int, stream: int = DATASET_STREAM) -> int:
    """The seed of trial ``index`` (0-based) of ``object_name`` in a dataset made with ``seed``.

    ``seed`` must be >= 0 (``ValueError`` otherwise); it enters the ``SeedSequence`` whole,
    so seeds of 2**32 and more are distinct from the smaller ones.
    """
    words = [check_dataset_seed(seed), zlib.crc32(object_name.encode("utf-8")), int(index),
             int(stream)]
    return int(np.random.SeedSequence(words).generate_state(2, dtype=np.uint32).astype(
        np.uint64) @ np.array([1 << 32, 1], dtype=np.uint64) % np.uint64(2 ** 63))


def sample_times(n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """Tactile/force sample times: an even rate with jitter, strictly increasing."""
    n = round(n_steps * STEP_DURATION_S * TACTILE_RATE_HZ)
    t = (np.arange(n) + 0.5) / TACTILE_RATE_HZ
    return t + rng.uniform(-TIMING_JITTER_S, TIMING_JITTER_S, n)


def frame_times(n_steps: int) -> np.ndarray:
    """Camera frame times (s, whole milliseconds) over the ramp."""
    n = int(np.floor(n_steps * STEP_DURATION_S * CAMERA_FPS))
    return np.round((np.arange(n) + 0.5) / CAMERA_FPS, 3)


def simulate_trial(object_name: str, *, seed: int, trial_id: str, render: bool = True,
                   video_dir: Path | None = None,
                   force_steps_N: Sequence[float] = DEFAULT_FORCE_STEPS_N) -> Trial:
    """One ramp trial on the simulated rig: a validated Trial in raw counts.

    It carries a ``human`` annotation by author ``simulator`` holding the physical ground
    truth (t_grasp: both fingers first in full contact; t_deform: first visible deformation
    past the object's threshold), and the same in ``extra["ground_truth"]`` with the steps,
    forces and the trial's physical conditions. ``render=False`` makes no video.
    """
    obj = get_object(object_name)
    robot = SimRobot(obj, seed=seed)
    steps = tuple(float(f) for f in force_steps_N)
    k = len(steps)
    timing_rng = np.random.default_rng(np.random.SeedSequence([int(seed) % 2**63, 7]))
    ts = sample_times(k, timing_rng)
    fts = frame_times(k) if render else np.empty(0)
    n = ts.shape[0]
    force = np.empty(n)
    tactile = np.empty((n, 2, 16, 3))
    step_idx = np.minimum((ts // STEP_DURATION_S).astype(np.int64), k - 1)
    frames: list[np.ndarray] = []
    events = sorted([(t, 0, i) for i, t in enumerate(ts)] + [(t, 1, j) for j, t in
                                                              enumerate(fts)])
    current = -1
    for t, kind, i in events:
        due = min(int(t // STEP_DURATION_S), k - 1)
        while current < due:   # step boundaries come before the sample that follows them
            current += 1
            robot.sleep(current * STEP_DURATION_S - robot.now())
            robot.apply_force(steps[current])
        robot.sleep(t - robot.now())
        if kind == 0:
            force[i] = robot.read_force()
            tactile[i] = robot.tactile.read()
        else:
            frames.append(robot.camera.read()[0])
    gt = robot.ground_truth()
    trial = Trial(object=obj.name, trial_id=trial_id, time_s=ts, force_N=force, step=step_idx,
                  tactile=tactile, tactile_units="raw_counts", force_steps_N=steps,
                  notes=f"simulated by graspstate.sim (model {MODEL_VERSION}), seed {seed}")
    trial.extra = {"ground_truth": _ground_truth(trial, gt, steps),
                   "simulator": {"model_version": MODEL_VERSION, "seed": int(seed),
                                 "tactile_rate_hz": TACTILE_RATE_HZ, "camera_fps": CAMERA_FPS,
                                 "step_duration_s": STEP_DURATION_S,
                                 "conditions": gt["conditions"]}}
    if gt["t_grasp_s"] is not None and gt["t_deform_s"] is not None:
        trial.annotations = [Annotation(
            t_grasp_s=round(float(gt["t_grasp_s"]), 6),
            t_deform_s=round(float(gt["t_deform_s"]), 6),
            source=HUMAN, author=ANNOTATOR,
            reasoning="physics ground truth: t_grasp = both fingers in full contact (visible "
                      f"gap <= {GAP_VISIBLE_MM} mm); t_deform = visible dent >= "
                      f"{obj.visual_threshold_mm} mm")]
    if render:
        folder = Path(video_dir) if video_dir is not None else Path(
            tempfile.mkdtemp(prefix="graspstate-sim-"))
        trial.camera_path = write_mp4(folder / f"{obj.name}_{trial_id}.mp4", frames, fts,
                                      fps=CAMERA_FPS)
    return trial.validate()


def _ground_truth(trial: Trial, gt: dict[str, Any], steps: tuple[float, ...]) -> dict[str, Any]:
    step_t = trial.time_s[step_last_indices(trial.step)]
    def first_step(t: float | None) -> int | None:
        if t is None:
            return None
        hits = np.flatnonzero(step_t >= t)
        return int(hits[0]) if hits.size else None
    g, d = first_step(gt["t_grasp_s"]), first_step(gt["t_deform_s"])
    appropriate = [steps[g], steps[d - 1]] if g is not None and d is not None and d > g \
        else None
    cond = gt["conditions"]
    return {
        "t_grasp_s": gt["t_grasp_s"], "t_deform_s": gt["t_deform_s"],
        "grasp_step": g, "deform_step": d, "appropriate_force_N": appropriate,
        "deformation_onset_force_N": gt["deformation_onset_force_N"],
        "t_onset_s": gt["t_onset_s"], "t_first_contact_s": gt["t_first_contact_s"],
        "friction": gt["friction"], "mass_kg": gt["mass_kg"], "seed": gt["seed"],
        "visual_threshold_mm": gt["visual_threshold_mm"],
        "gap_visible_mm": GAP_VISIBLE_MM,
        "final_visible_deformation_mm": gt["visible_deformation_mm"],
        "plastic_dent_mm": gt["plastic_dent_mm"],
        "stiffness_factor": cond["stiffness_factor"], "temperature_C": cond["temperature_C"],
        "offset_x_mm": cond["offset_x_mm"], "tilt_deg": cond["tilt_deg"],
    }


def simulate_dataset(out: Path, objects: Sequence[str] = PAPER_OBJECTS, n_trials: int = 4,
                     seed: int = 0, render: bool = True,
                     on_trial: Callable[[Trial], None] | None = None,
                     first_index: int = 0) -> Dataset:
    """Simulate ``n_trials`` per object into the dataset at ``out`` (``trial_01``...).

    Trial ``i`` is ``trial_{first_index + i + 1:02d}`` with seed ``trial_seed(seed, object,
    first_index + i)``, so a dataset can be extended with the trials a larger one would have.

    All trials land in one :meth:`Dataset.add_trials` (all or nothing; videos moved in).
    ``on_trial`` is called after each trial is simulated (progress).
    """
    for name in objects:
        get_object(name)
    check_dataset_seed(seed)
    if n_trials < 1 or first_index < 0:
        raise ValueError("n_trials must be >= 1 and first_index >= 0")
    ds = Dataset.create(out)
    with tempfile.TemporaryDirectory(prefix="graspstate-sim-") as tmp:
        trials = []
        for name in objects:
            for i in range(first_index, first_index + n_trials):
                trial = simulate_trial(name, seed=trial_seed(seed, name, i),
                                       trial_id=f"trial_{i + 1:02d}", render=render,
                                       video_dir=Path(tmp))
                trials.append(trial)
                if on_trial is not None:
                    on_trial(trial)
        ds.add_trials(trials, move_camera=True)
    return ds
