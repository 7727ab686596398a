"""The simulated objects: one parameter set each (mechanics, variation, looks).

Contact law of one finger on the object (per finger, indentation ``e`` in mm of the elastic
element, force in N)::

    F(e) = kappa * (k1 * e + k2 * e**2)

with ``kappa`` the trial's stiffness factor (lognormal, ``stiffness_spread``; for the rice ball
also ``exp(-temperature_coeff_per_C * (T - 20 C))``: warm rice is softer). Past the trial's
deformation-onset force ``F_on`` the object yields and flows plastically toward
``q = yield_flow_mm + plastic_mm_per_N * (F_max - F_on)`` with time constant ``plastic_tau_s``,
as ``post_onset`` says:

- ``compact`` (rice ball): grains compact, dent ``p = plastic_limit_mm * (1 - exp(-q /
  plastic_limit_mm))`` and the stiffness grows by ``1 + hardening * p / plastic_limit_mm``;
- ``dent`` (bread): ``p = q``, kept when the force drops;
- ``buckle`` (paper cup): the wall ovalises (``p = q``) and snaps through when ``p`` reaches
  ``buckle_trigger_mm``: a dent jump ``buckle_jump_mm`` and the wall's stiffness drops to
  ``post_onset_stiffness_ratio`` of its value;
- ``crush`` (sponge cake): foam cells collapse: ``p = q`` with strong creep;
- ``crease`` (tofu tray): as ``buckle``, a smaller jump and drop.

The yield flattens the surface under the pad to the dent's depth, so the tactile patch spreads
before the dent is deep enough to see (see :mod:`sensor`). Friction is the finger-object
coefficient of XELA's silicone skin (about 1 on film-wrapped food, 0.8 on paper).

``F_max`` is the largest force that finger has pressed with so far; plastic dents grow toward
their target with time constant ``plastic_tau_s``. Viscoelastic creep adds up to
``creep_fraction * F / (kappa * k1)`` mm with time constant ``creep_tau_s``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from graspstate.sim.geometry import Shape

PostOnset = Literal["compact", "dent", "buckle", "crush", "crease"]
RGB = tuple[int, int, int]


@dataclass(frozen=True)
class ObjectParams:
    """Mechanics, trial-to-trial variation and looks of one object (units in names)."""

    name: str
    description: str
    mass_kg: float
    friction_mean: float            # finger-object Coulomb coefficient, mean
    friction_spread: float          # its standard deviation over trials
    k1_N_per_mm: float
    k2_N_per_mm2: float
    stiffness_spread: float         # sigma of log(kappa) over trials
    onset_force_N: float            # deformation onset (object force on one finger), mean
    onset_spread: float             # sigma of log(F_on / kappa) over trials
    post_onset: PostOnset
    plastic_mm_per_N: float
    visual_threshold_mm: float      # a dent this deep (beyond the flush face) is visible
    shape: Shape
    grasp_height_mm: float          # height of the finger pad centre above the table
    depth_radius_mm: float          # curvature of the surface across the pad (not visible)
    colours: dict[str, RGB] = field(default_factory=dict)
    plastic_limit_mm: float = 0.0   # compact: dent limit
    hardening: float = 0.0          # compact: stiffening per unit of p / limit
    collapse_jump_mm: float = 0.0   # dent jump when the yielded structure collapses
    post_onset_stiffness_ratio: float = 1.0
    plastic_tau_s: float = 0.3      # viscoplastic flow after the yield onset
    yield_flow_mm: float = 0.0      # dent the yielded material flows to at the onset force
    collapse_excess_N: float = 0.05  # grip rise past the settled yield load that collapses it
    conform_mm_per_N: float = 0.0   # the surface conforms to the pad: far-row gap closes per N
    creep_fraction: float = 0.15
    creep_tau_s: float = 0.6
    temperature_coeff_per_C: float = 0.0
    temperature_range_C: tuple[float, float] = (20.0, 20.0)
    table_friction: float = 0.4     # object-table coefficient (holds the object in place)
    placement_spread_mm: float = 0.5  # sd of the lateral offset around the rig's bias
    height_spread_mm: float = 2.0     # sd of the grasp height
    tilt_spread_deg: float = 1.0      # sd of the tilt in the image plane

    @property
    def weight_N(self) -> float:
        return self.mass_kg * 9.81

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["colours"] = {k: list(v) for k, v in self.colours.items()}
        out["temperature_range_C"] = list(self.temperature_range_C)
        return out


OBJECTS: dict[str, ObjectParams] = {
    "rice_ball": ObjectParams(
        name="rice_ball",
        description="onigiri wrapped in film, nori band at the bottom; rice compacts",
        mass_kg=0.11, friction_mean=1.1, friction_spread=0.08,
        k1_N_per_mm=0.18, k2_N_per_mm2=0.08, stiffness_spread=0.04,
        temperature_coeff_per_C=0.025, temperature_range_C=(16.0, 24.0),
        onset_force_N=0.85, onset_spread=0.015, conform_mm_per_N=3.0,
        post_onset="compact", plastic_mm_per_N=3.0, plastic_limit_mm=5.0, hardening=0.8,
        yield_flow_mm=0.5, collapse_jump_mm=2.0,
        visual_threshold_mm=2.5, creep_fraction=0.12, creep_tau_s=0.7,
        shape=Shape("rounded_triangle", width=90.0, height=84.0, corner_radius=40.0),
        grasp_height_mm=40.0, depth_radius_mm=12.0, table_friction=0.25,
        height_spread_mm=0.5, tilt_spread_deg=0.4,
        colours={"body": (244, 243, 236), "grain": (225, 224, 214), "nori": (22, 36, 28),
                 "film": (250, 252, 255)},
    ),
    "sandwich": ObjectParams(
        name="sandwich",
        description="egg sandwich seen on its cut face; bread dents and stays dented",
        mass_kg=0.13, friction_mean=1.4, friction_spread=0.1,
        k1_N_per_mm=0.6, k2_N_per_mm2=0.06, stiffness_spread=0.04,
        onset_force_N=0.9, onset_spread=0.015,
        post_onset="dent", plastic_mm_per_N=3.0, yield_flow_mm=0.6,
        collapse_jump_mm=2.2,
        visual_threshold_mm=2.6, creep_fraction=0.25, creep_tau_s=0.5,
        shape=Shape("rounded_box", width=46.0, height=72.0, corner_radius=7.0, face_bulge=1.2),
        grasp_height_mm=36.0, depth_radius_mm=15.0, table_friction=0.25,
        colours={"bread": (240, 228, 200), "crust": (176, 118, 62), "egg": (240, 206, 86),
                 "lettuce": (110, 170, 70)},
    ),
    "paper_cup": ObjectParams(
        name="paper_cup",
        description="empty paper cup; the wall buckles and its resistance drops",
        mass_kg=0.012, friction_mean=0.8, friction_spread=0.06,
        k1_N_per_mm=0.6, k2_N_per_mm2=0.03, stiffness_spread=0.04,
        onset_force_N=0.9, onset_spread=0.015,
        post_onset="buckle", plastic_mm_per_N=3.0, collapse_jump_mm=2.2,
        conform_mm_per_N=5.0,
        yield_flow_mm=1.0, post_onset_stiffness_ratio=0.45,
        visual_threshold_mm=3.0, creep_fraction=0.05, creep_tau_s=0.4,
        shape=Shape("trapezoid", width=70.0, height=84.0, corner_radius=3.0, bottom_width=66.0),
        grasp_height_mm=48.0, depth_radius_mm=20.0, table_friction=0.35,
        tilt_spread_deg=0.5,
        colours={"paper": (246, 246, 242), "band": (196, 40, 48), "rim": (230, 230, 226)},
    ),
    "sponge_cake": ObjectParams(
        name="sponge_cake",
        description="castella slice, brown crust on top; the foam crushes",
        mass_kg=0.05, friction_mean=1.0, friction_spread=0.08,
        k1_N_per_mm=0.6, k2_N_per_mm2=0.03, stiffness_spread=0.10,
        onset_force_N=0.80, onset_spread=0.04,
        post_onset="crush", plastic_mm_per_N=3.0, yield_flow_mm=0.3,
        collapse_jump_mm=2.0,
        visual_threshold_mm=3.5, creep_fraction=0.25, creep_tau_s=0.9,
        shape=Shape("rounded_box", width=52.0, height=46.0, corner_radius=3.0, face_bulge=0.6),
        grasp_height_mm=22.0, depth_radius_mm=25.0,
        colours={"crumb": (246, 212, 120), "crust": (140, 78, 34), "paper": (236, 232, 220)},
    ),
    "tofu_pack": ObjectParams(
        name="tofu_pack",
        description="silken tofu in a thin PET tray under film; the tray wall creases",
        mass_kg=0.17, friction_mean=0.9, friction_spread=0.06,
        k1_N_per_mm=0.5, k2_N_per_mm2=0.05, stiffness_spread=0.08,
        onset_force_N=1.0, onset_spread=0.04,
        post_onset="crease", plastic_mm_per_N=2.5, collapse_jump_mm=1.2,
        conform_mm_per_N=3.0,
        yield_flow_mm=0.3, post_onset_stiffness_ratio=0.7,
        visual_threshold_mm=2.6, creep_fraction=0.1, creep_tau_s=0.5,
        shape=Shape("trapezoid", width=64.0, height=40.0, corner_radius=4.0, bottom_width=61.0),
        grasp_height_mm=22.0, depth_radius_mm=30.0, table_friction=0.2,
        colours={"tray": (214, 226, 232), "tofu": (248, 246, 236), "film": (200, 215, 235)},
    ),
}

PAPER_OBJECTS: tuple[str, str, str] = ("rice_ball", "sandwich", "paper_cup")


def get_object(name: str) -> ObjectParams:
    """The parameter set named ``name``; KeyError lists the known ones."""
    try:
        return OBJECTS[name]
    except KeyError:
        raise KeyError(f"unknown object {name!r}; known: {', '.join(OBJECTS)}") from None
