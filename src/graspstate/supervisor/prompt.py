"""The versioned few-shot prompt (paper §III-B): definitions, k references, then the target.

A prompt is a list of parts, text and video in order, that every backend translates to its
own API: k in {0, 1, 2, ...} reference videos of the same object, each followed by its human
times, then the target video. Retries append the rejected answer and the reason
(``LabelRequest.feedback``). The instructions state the target trial's own force steps
(from its composite's sidecar, 3 significant digits), not an assumed 0.1 N ladder. Bump
``PROMPT_VERSION`` whenever the wording changes: it is part of the response-cache key and
of every supervisor annotation's ``meta``.

A trial without a camera has a heatmap-only composite. A request with such a video says
``no camera`` in that video's introduction and adds :data:`NO_CAMERA_NOTE` after the instructions
(which describe the camera panel); its version is ``PROMPT_VERSION + NO_CAMERA_SUFFIX``
(:meth:`LabelRequest.prompt_version`), so its cached answers and labels are told apart from
those of the camera wording. Requests whose videos all have a camera are worded, keyed and
recorded exactly as before.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graspstate.video import format_mmss

PROMPT_VERSION = "sg-2"
NO_CAMERA_SUFFIX = "+no-camera"

INSTRUCTIONS = """\
You annotate videos of a robot gripper grasping a deformable object ({object}).
Every frame has three parts. The header bar shows the frame index, the time as MM:SS.s,
the current grasping-force step and its force in N (the force rises step by step:
{force_steps}). Below it, on the left, is the hand camera looking at the gripper and the
object. On the right is a heatmap of the z-axis (pushing direction) displacement of the
4x4 taxels of the left (L) and right (R) fingertip tactile sensors, in the cmocean "thermal"
colours: dark means no pressure, bright means strong pressure, on a colour scale fixed for
this object (colour bar at the right).

Mark two moments in the video:
- t_grasp (grasp completion): the gripper securely holds the object; the first moment one can
  visually judge that no gap exists between the gripper and the object.
- t_deform (deformation onset): the first moment one can judge that visual deformations, such
  as dents on the object outline or surface, begin to appear due to the increasing grasping
  force, so that the object starts to lose its original appearance.
The grasp is "sliding" before t_grasp, "appropriate" from t_grasp until t_deform, and
"excessive" from t_deform on. Always 0 <= t_grasp <= t_deform <= the video's duration.
Read both times from the header of the frame where the moment first appears.
Answer with one JSON object only:
{{"reasoning": "...", "t_grasp": "MM:SS.s", "t_deform": "MM:SS.s"}}."""

NO_CAMERA_NOTE = (
    'A video introduced with "no camera" has no camera panel: below its header there is only '
    "the heatmap. For such a video, judge both moments from the tactile heatmap and the force, "
    "as the person's times on the references show them.")
NO_CAMERA_MARK = ", no camera"

REFERENCE_INTRO = ("Reference example {i} of {k}: the same object ({object}), annotated by a "
                   "person (duration {duration}{camera}).")
REFERENCE_TIMES = ("The person marked this reference: t_grasp = {t_grasp}, t_deform = "
                   "{t_deform}. Apply the same person's criteria to the target.")
TARGET_INTRO = "Target video to annotate (duration {duration}{camera}):"
TARGET_ASK = ("Give t_grasp and t_deform for the target video as JSON "
              '{"reasoning", "t_grasp", "t_deform"}.')
RETRY = ("Your previous answer was rejected: {reason}. Answer again with one valid JSON object "
         "and a short reasoning.")


def describe_force_steps(steps: Sequence[float]) -> str:
    """The force steps in words, 3 significant digits: ``14 steps from 0.1 N to 1.4 N,
    0.1 N apart``, or each force when the spacing is uneven."""
    if not steps:
        return "the forces are printed in the header"
    fs = np.asarray(steps, dtype=np.float64)
    if fs.size == 1:
        return f"one step of {fs[0]:.3g} N"
    gaps = np.diff(fs)
    if np.allclose(gaps, gaps[0], rtol=1e-6, atol=1e-9):
        return (f"{fs.size} steps from {fs[0]:.3g} N to {fs[-1]:.3g} N, {gaps[0]:.3g} N "
                "apart")
    return f"{fs.size} steps: " + ", ".join(f"{f:.3g}" for f in fs) + " N"


def prompt_version(has_camera: Sequence[bool]) -> str:
    """The prompt version of a request whose videos have (or lack) a camera panel."""
    return PROMPT_VERSION if all(has_camera) else PROMPT_VERSION + NO_CAMERA_SUFFIX


def prompt_versions(requests: Iterable[LabelRequest]) -> str:
    """The prompt versions a run's requests carry, sorted and comma-separated
    (:data:`PROMPT_VERSION` when there are none)."""
    return ", ".join(sorted({req.prompt_version for req in requests}) or [PROMPT_VERSION])


def _mark(video: VideoRef) -> str:
    return "" if video.has_camera else NO_CAMERA_MARK


@dataclass(frozen=True)
class VideoRef:
    """One composite video: where it is, its content hash, its fps and duration, and the
    force of each step of its trial (empty when unknown)."""

    trial_id: str
    path: Path
    sha256: str
    fps: float
    duration_s: float
    meta_path: Path | None = None
    force_steps_N: tuple[float, ...] = ()
    has_camera: bool = True


@dataclass(frozen=True)
class Reference:
    video: VideoRef
    t_grasp_s: float
    t_deform_s: float


@dataclass(frozen=True)
class TextPart:
    text: str


@dataclass(frozen=True)
class VideoPart:
    video: VideoRef
    role: str  # "reference" or "target"


Part = TextPart | VideoPart


@dataclass(frozen=True)
class LabelRequest:
    """Everything a backend needs to label one target video."""

    object: str
    target: VideoRef
    references: tuple[Reference, ...] = ()
    feedback: tuple[tuple[str, str], ...] = field(default=())  # (rejected answer, reason)

    @property
    def duration_s(self) -> float:
        return self.target.duration_s

    @property
    def prompt_version(self) -> str:
        """``PROMPT_VERSION``, with ``NO_CAMERA_SUFFIX`` when a video has no camera panel."""
        return prompt_version([self.target.has_camera,
                               *(r.video.has_camera for r in self.references)])

    def parts(self) -> list[Part]:
        """The first user turn: instructions, each reference and its times, the target."""
        k = len(self.references)
        out: list[Part] = [TextPart(INSTRUCTIONS.format(
            object=self.object, force_steps=describe_force_steps(self.target.force_steps_N)))]
        if self.prompt_version != PROMPT_VERSION:
            out.append(TextPart(NO_CAMERA_NOTE))
        for i, ref in enumerate(self.references, start=1):
            out.append(TextPart(REFERENCE_INTRO.format(
                i=i, k=k, object=self.object, duration=format_mmss(ref.video.duration_s),
                camera=_mark(ref.video))))
            out.append(VideoPart(ref.video, "reference"))
            out.append(TextPart(REFERENCE_TIMES.format(
                t_grasp=format_mmss(ref.t_grasp_s, 2), t_deform=format_mmss(ref.t_deform_s, 2))))
        out.append(TextPart(TARGET_INTRO.format(duration=format_mmss(self.target.duration_s),
                                                camera=_mark(self.target))))
        out.append(VideoPart(self.target, "target"))
        out.append(TextPart(TARGET_ASK))
        return out

    def retry_text(self, reason: str) -> str:
        return RETRY.format(reason=reason)

    def with_feedback(self, answer: str, reason: str) -> LabelRequest:
        return LabelRequest(self.object, self.target, self.references,
                            (*self.feedback, (answer, reason)))
