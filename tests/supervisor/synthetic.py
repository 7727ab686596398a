"""Hand-made grasp trials for the supervisor's tests, independent of the simulator.

A toy scene drawn with numpy: two dark fingers close on a light ellipse; contact happens at
force step ``contact_step``; from ``deform_step`` on, the ellipse is squeezed narrower in
proportion to the extra force. Tactile z counts rise with force after contact. The human
annotation marks the first sample of the contact step and of the deformation step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspstate.data.camera import write_mp4
from graspstate.data.trial import Annotation, Trial

SAMPLES_PER_STEP = 8
STEP_S = 0.4
FPS = 10.0
H, W = 96, 128


def make_trial(tmp: Path, obj: str, trial_id: str, *, contact_step: int, deform_step: int,
               seed: int, n_steps: int = 14, camera: bool = True,
               annotate: bool = True) -> Trial:
    rng = np.random.default_rng(seed)
    n = n_steps * SAMPLES_PER_STEP
    time_s = np.arange(n) * (STEP_S / SAMPLES_PER_STEP) + 0.05
    step = np.repeat(np.arange(n_steps), SAMPLES_PER_STEP)
    force_cmd = 0.1 * (step + 1)
    contact = step >= contact_step
    force = np.where(contact, force_cmd, 0.0) + rng.normal(0, 0.005, n)
    pattern = rng.uniform(0.6, 1.0, (2, 16))
    tactile = 1000.0 + rng.normal(0, 1.5, (n, 2, 16, 3))
    tactile[:, :, :, 2] += (np.where(contact, force_cmd, 0.0) * 400.0)[:, None, None] * pattern
    t_grasp = float(time_s[np.argmax(step == contact_step)])
    t_deform = float(time_s[np.argmax(step == deform_step)])
    trial = Trial(object=obj, trial_id=trial_id, time_s=time_s, force_N=force, step=step,
                  tactile=tactile)
    if camera:
        times = np.arange(0.0, time_s[-1], 1.0 / FPS)
        frames = [_draw(t, time_s, step, contact_step, deform_step, rng) for t in times]
        path = tmp / f"{obj}_{trial_id}.mp4"
        write_mp4(path, frames, times, fps=FPS)
        trial.camera_path = path
    if annotate:
        trial.annotations = [Annotation(t_grasp, t_deform, "human", "test")]
    return trial.validate()


def _draw(t: float, time_s: np.ndarray, step: np.ndarray, contact_step: int, deform_step: int,
          rng: np.random.Generator) -> np.ndarray:
    j = max(int(np.searchsorted(time_s, t, side="right")) - 1, 0)
    k = int(step[j])
    img = np.full((H, W, 3), 90, dtype=np.float64)
    half_w = 30.0 - max(0, k - deform_step + 1) * 2.5
    half_h = 22.0 + max(0, k - deform_step + 1) * 1.0
    gap = max(0, contact_step - k) * 4.0
    yy, xx = np.mgrid[0:H, 0:W]
    cx, cy = W / 2, H / 2
    inside = ((xx - cx) / half_w) ** 2 + ((yy - cy) / half_h) ** 2 <= 1.0
    img[inside] = (230, 200, 150)
    for sign in (-1, 1):
        x_in = cx + sign * (half_w + gap)
        x0, x1 = sorted((x_in, x_in + sign * 12))
        img[int(cy - 20):int(cy + 20), int(max(x0, 0)):int(min(x1, W))] = (30, 30, 40)
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)
