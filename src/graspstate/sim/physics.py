"""Quasi-static mechanics of a two-finger, force-controlled gripper closing on a soft object.

Gripper (HSR-like, one motor, both fingers coupled; stroke ``s`` mm per finger from the open
position). The drive force follows the command with a first-order lag, off by the trial's
force-control gain ``G`` (drive friction, motor temperature), and is resisted by the
linkage's return spring with preload::

    dF_act/dt = (G (F_cmd + F0 + k_s s) - F_act) / tau_drive   (the loop adds its spring model)
    2 F_act = 2 (F0 + k_s s) + F_L(s) + F_R(s)          (solved for s at every tick)

The fingers close at most ``CLOSING_SPEED_MM_S`` (delicate force-control mode).

Each finger meets the object's surface profile over its pad (see :mod:`geometry`). With
``g_i`` the gap from the finger face to the outermost surface point in the pad's rows, the
approach is ``delta_i = s - g_i`` and the elastic element's indentation is ``e_i = delta_i -
p_i - c_i`` (plastic dent ``p``, creep ``c``), so ``F_i = kappa_i * m_i * (k1 e + k2 e^2)``
(``m_i`` hardening after compaction or the stiffness drop after buckling; see
:mod:`objects`). The net push ``F_L - F_R`` is held by table friction up to ``mu_t m g``;
beyond that the object slides toward the weaker side until it balances.

Ground truth, read from this state (never drawn at random):

- full contact of finger ``i``: it presses on the object (``F_i > 0``) and its visible gap
  ``max(0, flush_i - delta_i) + (PAD_CROWN_MM - f_i) <= GAP_VISIBLE_MM``, where ``f_i`` is
  how far the skin's domed face has flattened (``df/dt = (PAD_CROWN_MM - f) / SKIN_TAU_S``
  once the surface reaches the pad's edge rows, relaxing back otherwise),
  where ``flush_i`` is the approach at which the face lies flush on the surface over the
  pad's rows (the depth of the profile across the pad); ``t_grasp`` is the first time both
  fingers are in full contact;
- visible deformation ``V = max_i max(0, delta_i - flush_i)``, the dent depth the face makes
  beyond flush; ``t_deform`` is the first time, once both fingers are in full contact, that
  ``V >= visual_threshold_mm`` (an annotator judges deformation by the grip, so a dent made
  by the nearer finger while the other still shows a gap counts from ``t_grasp`` on).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from graspstate.sim.geometry import surface_profile
from graspstate.sim.objects import ObjectParams

GRAVITY = 9.81
GAP_VISIBLE_MM = 0.25         # a gap narrower than this is not visible (under 1 px)
PAD_SIZE_MM = 18.8            # XELA uSkin 4x4: 4 taxels at 4.7 mm pitch
TAXEL_PITCH_MM = 4.7
DRIVE_PRELOAD_N = 0.03        # F0, return-spring preload of the finger linkage
DRIVE_SPRING_N_PER_MM = 0.04  # k_s
DRIVE_TAU_S = 0.12            # lag of the drive force behind the command
FORCE_SENSOR_TAU_S = 0.04     # low-pass of the force reading
CLOSING_FORCE_DROP = 0.004    # N per mm/s of finger closing speed (motor loop lag)
DRIVE_GAIN_SD = 0.02          # sd of log(actual / commanded drive force) over trials
PROFILE_RESOLUTION_MM = 0.25  # row spacing of the surface profile across the pad
PAD_CROWN_MM = 0.8            # the skin's domed face: edge rows sit this far behind its centre
SKIN_TAU_S = 1.0              # viscoelastic flattening of the skin's dome once pressed at its edges
SPRING_COMPENSATION = 1.0     # share of the linkage spring the force loop adds to its target
PLACEMENT_BIAS_MM = 0.8       # the rig's hand-eye offset: objects sit this far right of centre
YIELD_SETTLE_S = 0.5          # a yielded structure settles under its load within this time
CLOSING_SPEED_MM_S = 2.0      # free-closing speed of the delicate force-control mode
OPENING_GAP_RANGE_MM = (1.5, 3.0)  # gap of the nearer finger when the ramp starts (uniform)


@dataclass(frozen=True)
class TrialConditions:
    """What varies from trial to trial, drawn once from the trial's seed."""

    offset_x_mm: float          # object centre right of the gripper centre
    height_offset_mm: float     # pad centre above the object's nominal grasp height
    tilt_deg: float             # object tilt in the image plane
    depth_offset_mm: float      # patch centre across the pad (not visible)
    stiffness_factor: float     # kappa
    stiffness_asymmetry: float  # kappa_R / kappa_L (density not uniform)
    temperature_C: float
    onset_force_N: float
    friction: float
    opening_gap_mm: float       # gap of the nearer finger when the gripper starts to close
    force_bias_N: float         # offset of the force reading
    drive_gain: float           # actual drive force / commanded (force-control error)

    def to_json(self) -> dict[str, Any]:
        return {k: float(v) for k, v in asdict(self).items()}


def _clipped_normal(rng: np.random.Generator, sd: float, limit: float = 2.5) -> float:
    return float(np.clip(rng.normal(0.0, sd), -limit * sd, limit * sd)) if sd > 0 else 0.0


def draw_conditions(obj: ObjectParams, rng: np.random.Generator) -> TrialConditions:
    """One trial's conditions: placement, tilt, stiffness (temperature), onset, friction."""
    lo, hi = obj.temperature_range_C
    temperature = float(rng.uniform(lo, hi)) if hi > lo else float(lo)
    kappa = math.exp(_clipped_normal(rng, obj.stiffness_spread)
                     - obj.temperature_coeff_per_C * (temperature - 20.0))
    return TrialConditions(
        offset_x_mm=PLACEMENT_BIAS_MM + _clipped_normal(rng, obj.placement_spread_mm),
        height_offset_mm=_clipped_normal(rng, obj.height_spread_mm),
        tilt_deg=_clipped_normal(rng, obj.tilt_spread_deg),
        depth_offset_mm=_clipped_normal(rng, 1.5),
        stiffness_factor=kappa,
        stiffness_asymmetry=math.exp(_clipped_normal(rng, 0.05)),
        temperature_C=temperature,
        # yield is a strain limit: a stiffer (colder, drier) object also yields at a higher
        # force, F_on = F_on,nominal * kappa * lognormal(onset_spread)
        onset_force_N=obj.onset_force_N * kappa * math.exp(_clipped_normal(rng,
                                                                           obj.onset_spread)),
        friction=max(0.05, obj.friction_mean + _clipped_normal(rng, obj.friction_spread)),
        opening_gap_mm=float(rng.uniform(*OPENING_GAP_RANGE_MM)),
        force_bias_N=_clipped_normal(rng, 0.008),
        drive_gain=math.exp(_clipped_normal(rng, DRIVE_GAIN_SD)),
    )


def bisect(below_root: Callable[[float], bool], lo: float, hi: float, steps: int) -> float:
    """Midpoint of ``[lo, hi]`` after ``steps`` halvings; ``below_root(x)`` says the root
    lies above ``x``."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if below_root(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def contact_force(e_mm: float, k1: float, k2: float) -> float:
    """F = k1 e + k2 e^2 for e > 0, else 0 (N, mm)."""
    return k1 * e_mm + k2 * e_mm * e_mm if e_mm > 0.0 else 0.0


@dataclass
class FingerContact:
    """The surface one finger meets: profile deficit across the pad rows, and its state."""

    side: int                      # -1 left, +1 right
    rows_y: np.ndarray             # pad rows (mm, world) that meet the object
    deficit_mm: np.ndarray         # outermost surface x minus surface x on each row (>= 0)
    x_max_mm: float                # outermost surface point (object-centred), mm
    flush_mm: float                # approach at which the face lies flush over the pad
    kappa: float
    plastic_mm: float = 0.0
    creep_mm: float = 0.0
    max_force_N: float = 0.0
    onset: bool = False
    onset_time_s: float | None = None
    snapped: bool = False          # the yielded structure has collapsed (snapped through)
    onset_grip_N: float = 0.0      # grip (mean finger force) this side settled at after yielding
    skin_flat_mm: float = 0.0      # how much of the skin's dome (PAD_CROWN_MM) is pressed flat

    @property
    def crown_gap_mm(self) -> float:
        """The dome's remaining height at the pad edges (a gap between skin and object)."""
        return max(0.0, PAD_CROWN_MM - self.skin_flat_mm)

    def modifier(self, obj: ObjectParams) -> float:
        if not self.onset:
            return 1.0
        if obj.post_onset == "compact":
            return 1.0 + obj.hardening * self.plastic_mm / max(obj.plastic_limit_mm, 1e-9)
        if obj.post_onset in ("buckle", "crease"):
            return obj.post_onset_stiffness_ratio if self.snapped else 1.0
        return 1.0

    def force(self, approach_mm: float, obj: ObjectParams) -> float:
        e = approach_mm - self.plastic_mm - self.creep_mm
        return self.kappa * self.modifier(obj) * contact_force(e, obj.k1_N_per_mm,
                                                               obj.k2_N_per_mm2)


def pad_rows(obj: ObjectParams, cond: TrialConditions) -> np.ndarray:
    """World heights (mm above the table) of the profile rows across the pad."""
    centre = obj.grasp_height_mm + cond.height_offset_mm
    half = PAD_SIZE_MM / 2.0
    return centre + np.arange(-half, half + 1e-9, PROFILE_RESOLUTION_MM)


def finger_contacts(obj: ObjectParams, cond: TrialConditions) -> tuple[FingerContact,
                                                                        FingerContact]:
    """Left and right surfaces from the outline (tilted as in this trial)."""
    rows = pad_rows(obj, cond)
    tilt = math.radians(cond.tilt_deg)
    out = []
    for side, kappa in ((-1, cond.stiffness_factor / math.sqrt(cond.stiffness_asymmetry)),
                        (+1, cond.stiffness_factor * math.sqrt(cond.stiffness_asymmetry))):
        prof = surface_profile(obj.shape, rows, side=side, tilt_rad=tilt)
        ok = np.isfinite(prof)
        if not ok.any():
            raise ValueError(f"{obj.name}: the pad misses the object at this grasp height")
        x_max = float(np.max(prof[ok]))
        deficit = x_max - prof[ok]
        out.append(FingerContact(side=side, rows_y=rows[ok], deficit_mm=deficit,
                                 x_max_mm=x_max, flush_mm=float(deficit.max()),
                                 kappa=kappa))
    return out[0], out[1]


class GripMechanics:
    """The gripper and object state, advanced in ticks of simulated time."""

    def __init__(self, obj: ObjectParams, cond: TrialConditions) -> None:
        self.obj = obj
        self.cond = cond
        self.left, self.right = finger_contacts(obj, cond)
        # Finger faces start at +-x_open; the nearer finger has the opening gap.
        self.object_x_mm = cond.offset_x_mm
        self.x_open_mm = max(self.right.x_max_mm + self.object_x_mm,
                             self.left.x_max_mm - self.object_x_mm) + cond.opening_gap_mm
        self.command_N = 0.0
        self.drive_N = 0.0
        self.stroke_mm = 0.0
        self.stroke_speed_mm_s = 0.0
        self.reading_N = 0.0      # low-passed force reading before bias and noise
        self.force_left_N = 0.0
        self.force_right_N = 0.0
        self.time_s = 0.0
        self.t_grasp_s: float | None = None
        self.t_deform_s: float | None = None
        self.t_first_contact_s: float | None = None
        self.max_visible_deformation_mm = 0.0  # deepest visible dent at any tick so far

    # -------------------------------------------------------------- geometry
    def face_x(self, side: int) -> float:
        """World x (mm) of a finger's face."""
        return side * (self.x_open_mm - self.stroke_mm)

    def gap_to_surface(self, finger: FingerContact) -> float:
        """Distance from the face to the outermost surface point (negative: pressed in)."""
        surface = self.object_x_mm + finger.side * finger.x_max_mm
        return finger.side * (self.face_x(finger.side) - surface)

    def approach(self, finger: FingerContact, stroke: float | None = None,
                 shift: float = 0.0) -> float:
        s = self.stroke_mm if stroke is None else stroke
        surface = self.object_x_mm + shift + finger.side * finger.x_max_mm
        return finger.side * (surface - finger.side * (self.x_open_mm - s))

    def object_gap_mm(self, finger: FingerContact) -> float:
        """Gap between the flat-pressed face and the surface at the pad's far rows; the surface
        also conforms to the face (a thin wall bends, loose surface grains settle:
        ``conform_mm_per_N`` per newton the finger carries)."""
        force = self.force_left_N if finger.side < 0 else self.force_right_N
        return max(0.0, finger.flush_mm - self.approach(finger)
                   - self.obj.conform_mm_per_N * force)

    def visible_gap_mm(self, finger: FingerContact) -> float:
        """Widest gap along the pad's edge: the surface's and the skin dome's."""
        return self.object_gap_mm(finger) + finger.crown_gap_mm

    def dent_mm(self, finger: FingerContact) -> float:
        return max(0.0, self.approach(finger) - finger.flush_mm)

    @property
    def visible_deformation_mm(self) -> float:
        return max(self.dent_mm(self.left), self.dent_mm(self.right))

    @property
    def full_contact(self) -> bool:
        return (self.force_left_N > 0.0 and self.force_right_N > 0.0
                and self.visible_gap_mm(self.left) <= GAP_VISIBLE_MM
                and self.visible_gap_mm(self.right) <= GAP_VISIBLE_MM)

    @property
    def object_force_N(self) -> float:
        """The grip on the object: the mean of the two finger forces (N)."""
        return 0.5 * (self.force_left_N + self.force_right_N)

    # ---------------------------------------------------------------- solver
    def _forces(self, stroke: float, shift: float) -> tuple[float, float]:
        return (self.left.force(self.approach(self.left, stroke, shift), self.obj),
                self.right.force(self.approach(self.right, stroke, shift), self.obj))

    def _solve_stroke(self, shift: float) -> float:
        target = 2.0 * (self.drive_N - DRIVE_PRELOAD_N)
        if target <= 0.0:
            return 0.0

        def residual(s: float) -> float:
            fl, fr = self._forces(s, shift)
            return 2.0 * DRIVE_SPRING_N_PER_MM * s + fl + fr - target

        hi = self.x_open_mm + 5.0
        if residual(hi) < 0.0:
            return hi
        return bisect(lambda s: residual(s) <= 0.0, 0.0, hi, 44)

    def _solve_shift(self, stroke: float, limit: float) -> float:
        """Object shift (mm, + right) that brings |F_L - F_R| down to the table's hold."""
        fl, fr = self._forces(stroke, 0.0)
        if abs(fl - fr) <= limit:
            return 0.0
        sign = 1.0 if fl > fr else -1.0   # pushed away from the stronger finger

        def excess(u: float) -> float:
            a, b = self._forces(stroke, sign * u)
            return sign * (a - b) - limit

        return sign * bisect(lambda u: excess(u) > 0.0, 0.0, 2.0 * self.x_open_mm, 40)

    # ------------------------------------------------------------------ step
    def advance(self, dt: float, now: float | None = None) -> None:
        """Advance the state by ``dt`` seconds (one tick) to time ``now`` (default
        ``time_s + dt``)."""
        obj = self.obj
        spring = DRIVE_PRELOAD_N + DRIVE_SPRING_N_PER_MM * self.stroke_mm
        target = (self.command_N + SPRING_COMPENSATION * spring) * self.cond.drive_gain
        self.drive_N += (target - self.drive_N) * (1.0 - math.exp(-dt / DRIVE_TAU_S))
        prev_stroke = self.stroke_mm
        limit = obj.table_friction * obj.weight_N
        # free closing (no finger touched last tick): the fingers travel at most this far, and
        # the object is pushed only by what they reach, not by the quasi-static stroke
        free = self.force_left_N <= 0.0 and self.force_right_N <= 0.0
        reach = prev_stroke + CLOSING_SPEED_MM_S * dt if free else math.inf
        stroke = min(self._solve_stroke(0.0), reach)
        shift = self._solve_shift(stroke, limit)
        if shift:
            self.object_x_mm += shift
            stroke = min(self._solve_stroke(0.0), reach)
        self.stroke_mm = stroke
        self.stroke_speed_mm_s = (stroke - prev_stroke) / dt
        fl, fr = self._forces(stroke, 0.0)
        self.force_left_N, self.force_right_N = fl, fr
        self.time_s = self.time_s + dt if now is None else float(now)
        for finger, f in ((self.left, fl), (self.right, fr)):
            self._update_material(finger, f, dt)
        # the reading is the drive's own estimate: it assumes the nominal gain
        measured = (self.drive_N / self.cond.drive_gain
                    - SPRING_COMPENSATION * (DRIVE_PRELOAD_N + DRIVE_SPRING_N_PER_MM * stroke)
                    - CLOSING_FORCE_DROP * max(self.stroke_speed_mm_s, 0.0))
        self.reading_N += (measured - self.reading_N) * (1.0 - math.exp(-dt / FORCE_SENSOR_TAU_S))
        self._update_ground_truth()

    def _update_material(self, finger: FingerContact, force: float, dt: float) -> None:
        """Creep, skin flattening, yield onset, plastic flow and collapse.

        Past the onset force the yielded material flows toward ``yield_flow_mm +
        plastic_mm_per_N (F_max - F_on)`` (``compact``: saturating at ``plastic_limit_mm``)
        with time constant ``plastic_tau_s``: the surface under the pad flattens (the patch
        spreads) but the dent is not yet deep enough to see. Objects with a collapse
        (``collapse_jump_mm > 0``: rice grains giving way, bread crumb and foam cells
        collapsing, a cup wall or tray wall snapping through) collapse once the excess
        grip past the load it settled at after the onset (within ``YIELD_SETTLE_S``) reaches
        ``collapse_excess_N``: the dent jumps by
        ``collapse_jump_mm`` (buckle / crease: the wall's stiffness drops to
        ``post_onset_stiffness_ratio``).
        """
        obj = self.obj
        # the dome's edges are pressed only once the surface reaches the pad's edge rows;
        # the silicone then flattens viscoelastically
        flat_target = PAD_CROWN_MM if force > 0.0 and self.object_gap_mm(finger) <= 0.0 else 0.0
        finger.skin_flat_mm += (flat_target - finger.skin_flat_mm) * (
            1.0 - math.exp(-dt / SKIN_TAU_S))
        creep_target = obj.creep_fraction * force / (finger.kappa * obj.k1_N_per_mm)
        relax = 1.0 - math.exp(-dt / obj.creep_tau_s)
        finger.creep_mm += (creep_target - finger.creep_mm) * relax
        finger.max_force_N = max(finger.max_force_N, force)
        if not finger.onset and force >= self.cond.onset_force_N:
            finger.onset = True
            finger.onset_time_s = self.time_s
            finger.onset_grip_N = self.object_force_N
        if not finger.onset:
            return
        excess = finger.max_force_N - self.cond.onset_force_N
        # the yielded structure settles under the load it yielded at (the grip it reached
        # within YIELD_SETTLE_S of the onset); a further rise of the squeeze on the object by
        # collapse_excess_N collapses it (a yielding side sheds load to the other finger, so
        # the grip, not the side's own force, is what keeps rising)
        if self.time_s - (finger.onset_time_s or 0.0) <= YIELD_SETTLE_S:
            finger.onset_grip_N = max(finger.onset_grip_N, self.object_force_N)
        if (obj.collapse_jump_mm > 0.0 and not finger.snapped
                and self.object_force_N - finger.onset_grip_N >= obj.collapse_excess_N):
            finger.snapped = True
            finger.plastic_mm += obj.collapse_jump_mm
        target = obj.yield_flow_mm + obj.plastic_mm_per_N * excess
        if finger.snapped:
            target += obj.collapse_jump_mm
        if obj.post_onset == "compact":
            lim = max(obj.plastic_limit_mm, 1e-9)
            target = lim * (1.0 - math.exp(-target / lim))
        if target > finger.plastic_mm:
            finger.plastic_mm += (target - finger.plastic_mm) * (
                1.0 - math.exp(-dt / obj.plastic_tau_s))

    def _update_ground_truth(self) -> None:
        self.max_visible_deformation_mm = max(self.max_visible_deformation_mm,
                                              self.visible_deformation_mm)
        if self.t_first_contact_s is None and (self.force_left_N > 0 or self.force_right_N > 0):
            self.t_first_contact_s = self.time_s
        if self.t_grasp_s is None and self.full_contact:
            self.t_grasp_s = self.time_s
        if (self.t_deform_s is None and self.t_grasp_s is not None
                and self.visible_deformation_mm >= self.obj.visual_threshold_mm):
            self.t_deform_s = self.time_s

    @property
    def onset_passed(self) -> bool:
        return self.left.onset or self.right.onset

    @property
    def onset_time_s(self) -> float | None:
        times = [f.onset_time_s for f in (self.left, self.right) if f.onset_time_s is not None]
        return min(times) if times else None
