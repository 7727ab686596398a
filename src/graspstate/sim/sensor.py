"""XELA uSkin 4x4 model: from the contact on a finger pad to raw Hall-effect counts.

Pad: 4x4 taxels at 4.7 mm pitch; taxel 1 top-left, row by row (XELA order), rows along the
image's vertical ``y``, columns across the pad ``w``. Load path, per finger and sample:

1. Contact patch (Winkler foundation): on a 16x16 grid over the pad the interpenetration
   ``h(y, w) = delta - max(p, deficit(y) + dome(y) + (w - w0)^2 / (2 R_w))`` (approach
   ``delta``, the surface profile's ``deficit`` across the pad rows, ``dome(y) = crown *
   (2 y / PAD_SIZE_MM)^2`` the skin dome not yet pressed flat, ``crown`` its remaining height
   at the pad edges, the surface curvature ``R_w`` across the pad centred on ``w0``, and the
   plastic dent ``p`` that has flattened the surface down to its depth); rows of the pad
   without object carry nothing; the finger force ``F`` is shared in proportion to
   ``max(h, 0)`` (all of it on the nearest cell if no cell is inside). The patch grows with
   force and with the object's compliance (and jumps when it deforms plastically). Past the
   deformation onset the yielded material carries at most ``YIELD_PLATEAU * max(h)``: the
   pressure flattens and spreads, so the same force lights up more taxels.
2. Skin spreading: each grid cell's load reaches the taxels through a Gaussian of width
   ``SKIN_SPREAD_MM``; loads past the pad edge are lost. ``f_j`` is taxel ``j``'s load (N).
3. Saturating Hall response with per-taxel gain ``g_j`` (lognormal, sigma ``GAIN_SPREAD``):
   ``r_j = g_j * A_SAT * (1 - exp(-f_j / F_SAT))`` counts of z (strongly saturating, so mean
   z follows the contact area more than the force).
4. Skin creep: ``z_j = r_j + CREEP_GAIN * y_j`` with ``dy_j/dt = (r_j - y_j) / CREEP_TAU_S``.
5. Shear: x and y follow the outward spreading of the skin, ``SHEAR_GAIN * z_j * (u_j -
   u_c) / 9.4 mm`` plus a fixed per-taxel crosstalk ``c_j * z_j``.
6. Rest: ``raw = baseline_j + drift_j(t) + noise``; the drift is a per-taxel negative trend
   ``DRIFT_RATE`` (counts/s) plus an Ornstein-Uhlenbeck wander, the noise white; the result
   is rounded to integer counts and clipped to the uint16 range.

Calibration (docs/simulator.md; ``scripts/measure_xela_sample.py --simulated`` prints both
sides): the model's z baseline is 37,400 counts with a taxel spread of 380, x 48,900 and y
16,390; frame-to-frame noise (std of differences) about 2 counts for z and 0.7 for x and y.
Real sample (3 episodes x 2 sensors): z baseline median 37,168; drift below the first sample
before contact median -10, 10th percentile -15 (-17 / -28 over the upstream dataset); contact
raises mean z by 1,080-2,815 counts; the largest single-taxel rise is about 5,700 in the
median recording (5,730) and 8,986 at most. Simulated seed-0 dataset (12 trials x 2): drift
-7 / -11; mean z rises 2,780-2,842; single taxels reach about 3,200-3,300 (median 3,233, max
3,294): the soft objects spread the load over most of the pad.
"""

from __future__ import annotations

import math

import numpy as np

from graspstate.sim.physics import PAD_SIZE_MM, TAXEL_PITCH_MM

RIG_SEED = 20211124            # the rig's two sensor units: fixed across all trials
Z_BASELINE = 37_400.0
Z_BASELINE_SPREAD = 380.0
X_BASELINE, Y_BASELINE = 48_900.0, 16_390.0
XY_BASELINE_SPREAD = 20.0
TRIAL_OFFSET_SD = 15.0         # per-trial baseline shift (temperature), counts
GAIN_SPREAD = 0.10
A_SAT = 2_750.0                # counts of z at saturation (gain 1)
F_SAT = 0.015                  # N per taxel at which the response reaches 63 %
CREEP_GAIN = 0.06
CREEP_TAU_S = 2.5
SHEAR_GAIN = 0.08
CROSSTALK_SD = 0.03
NOISE_SD = (0.40, 0.40, 1.38)  # white noise per axis; std of differences ~0.7, 0.7, 2 counts
DRIFT_RATE = (0.0, 0.0, -4.0)  # mean trend, counts/s (z drifts below rest)
DRIFT_RATE_SD = (1.0, 1.0, 1.6)
WANDER_SD = (1.0, 1.0, 2.0)    # stationary sd of the OU wander, counts
WANDER_TAU_S = 3.0
SKIN_SPREAD_MM = 1.6
GRID = 16
YIELD_PLATEAU = 0.15           # yielded material: pressure capped at this share of the peak
RAW_MAX = 65_535.0


def taxel_positions() -> np.ndarray:
    """Taxel centres (16, 2) as (y, w) mm from the pad centre; taxel 1 top-left."""
    half = 1.5 * TAXEL_PITCH_MM
    rows = half - TAXEL_PITCH_MM * np.arange(4)           # top row first
    cols = -half + TAXEL_PITCH_MM * np.arange(4)
    yy, ww = np.meshgrid(rows, cols, indexing="ij")
    return np.column_stack([yy.ravel(), ww.ravel()])


def pad_grid() -> tuple[np.ndarray, np.ndarray]:
    """Grid cell centres over the pad: y (GRID,) top to bottom and w (GRID,) mm."""
    cell = PAD_SIZE_MM / GRID
    centres = -PAD_SIZE_MM / 2.0 + cell * (np.arange(GRID) + 0.5)
    return centres[::-1].copy(), centres


def spread_matrix() -> np.ndarray:
    """(16, GRID*GRID): share of a grid cell's load each taxel picks up (columns sum <= 1)."""
    gy, gw = pad_grid()
    yy, ww = np.meshgrid(gy, gw, indexing="ij")
    cells = np.column_stack([yy.ravel(), ww.ravel()])
    # normalise against an unbounded lattice so loads near the edge leak off the pad
    k = np.arange(-6, 10)
    half = 1.5 * TAXEL_PITCH_MM
    lat = np.array([(half - TAXEL_PITCH_MM * i, -half + TAXEL_PITCH_MM * j)
                    for i in k for j in k])
    def weights(centres: np.ndarray) -> np.ndarray:
        d2 = ((centres[:, None, :] - cells[None, :, :]) ** 2).sum(-1)
        return np.exp(-d2 / (2.0 * SKIN_SPREAD_MM ** 2))
    return weights(taxel_positions()) / weights(lat).sum(axis=0, keepdims=True)


def patch_loads(force_N: float, approach_mm: float, deficit_rows_y: np.ndarray,
                deficit_mm: np.ndarray, pad_centre_y: float, depth_offset_mm: float,
                depth_radius_mm: float, yielded: bool = False,
                plastic_mm: float = 0.0, crown_mm: float = 0.0) -> np.ndarray:
    """Load (N) on each pad grid cell (GRID*GRID,), Winkler share of ``force_N``.

    ``deficit_rows_y``/``deficit_mm``: the surface profile's deficit on world rows; rows of
    the pad without object get no load. Once the material under the pad has ``yielded``
    (deformation onset passed), the pressure cannot exceed the yield plateau
    ``YIELD_PLATEAU * max(h)`` and the rest of the load spreads over the patch.
    """
    out = np.zeros(GRID * GRID)
    if force_N <= 0.0:
        return out
    gy, gw = pad_grid()
    row_y = pad_centre_y + gy
    lo, hi = deficit_rows_y[0], deficit_rows_y[-1]
    d = np.interp(row_y, deficit_rows_y, deficit_mm)
    d = np.where((row_y >= lo - 1e-9) & (row_y <= hi + 1e-9), d, np.inf)
    crown = crown_mm * (2.0 * gy / PAD_SIZE_MM) ** 2       # the skin dome not yet flat
    depth = (d[:, None] + crown[:, None]
             + (gw[None, :] - depth_offset_mm) ** 2 / (2.0 * depth_radius_mm))
    # a plastic dent p has flattened the surface down to depth p under the pad
    h = approach_mm - np.maximum(depth, plastic_mm)
    h = np.maximum(h, 0.0).ravel()
    total = h.sum()
    if total <= 0.0:
        # contact smaller than a grid cell: put it on the cell nearest the touching point
        iy = int(np.argmin(np.where(np.isfinite(d), d, np.inf)))
        iw = int(np.argmin(np.abs(gw - depth_offset_mm)))
        out[iy * GRID + iw] = force_N
        return out
    if yielded:
        h = np.minimum(h, YIELD_PLATEAU * h.max())
        total = h.sum()
    return force_N * h / total


def hall_response(load_N: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Saturating z response (counts above rest): ``g * A_SAT * (1 - exp(-f / F_SAT))``."""
    return gain * A_SAT * -np.expm1(-np.maximum(load_N, 0.0) / F_SAT)


class SensorUnit:
    """One fingertip sensor: fixed per-taxel baselines, gains and crosstalk (the rig's)."""

    def __init__(self, finger: int) -> None:
        rng = np.random.default_rng([RIG_SEED, finger])
        self.baseline = np.empty((16, 3))
        self.baseline[:, 0] = X_BASELINE + rng.normal(0, XY_BASELINE_SPREAD, 16)
        self.baseline[:, 1] = Y_BASELINE + rng.normal(0, XY_BASELINE_SPREAD, 16)
        self.baseline[:, 2] = Z_BASELINE + rng.normal(0, Z_BASELINE_SPREAD, 16)
        self.gain = np.exp(rng.normal(0, GAIN_SPREAD, 16))
        self.crosstalk = rng.normal(0, CROSSTALK_SD, (16, 2))


class TactileChannel:
    """Dynamic state of one fingertip in one trial: creep, drift, trial offset."""

    def __init__(self, unit: SensorUnit, rng: np.random.Generator) -> None:
        self.unit = unit
        self.rng = rng
        self.offset = rng.normal(0.0, TRIAL_OFFSET_SD, (16, 3)) * np.array([0.3, 0.3, 1.0])
        self.drift_rate = rng.normal(DRIFT_RATE, DRIFT_RATE_SD, (16, 3))
        self.wander = rng.normal(0.0, 1.0, (16, 3)) * np.asarray(WANDER_SD) * 0.3
        self.drift = np.zeros((16, 3))
        self.creep = np.zeros(16)
        self.response = np.zeros(16)
        self.shear = np.zeros((16, 2))
        self._spread = _SPREAD
        self._taxels = taxel_positions()

    def set_contact(self, cell_loads: np.ndarray) -> None:
        """New static response from this tick's grid-cell loads."""
        loads = self._spread @ cell_loads
        self.response = hall_response(loads, self.unit.gain)
        if loads.sum() > 0:
            centre = (self._taxels * loads[:, None]).sum(0) / loads.sum()
        else:
            centre = np.zeros(2)
        self.shear = SHEAR_GAIN * (self._taxels - centre) / (PAD_SIZE_MM / 2.0)

    def advance(self, dt: float) -> None:
        a = math.exp(-dt / CREEP_TAU_S)
        self.creep = self.response + (self.creep - self.response) * a
        b = math.exp(-dt / WANDER_TAU_S)
        self.wander = self.wander * b + self.rng.normal(0.0, 1.0, (16, 3)) * (
            np.asarray(WANDER_SD) * math.sqrt(1.0 - b * b))
        self.drift += self.drift_rate * dt

    def read(self, noise_rng: np.random.Generator) -> np.ndarray:
        """One reading (16, 3) raw counts."""
        z = self.response + CREEP_GAIN * self.creep
        out = self.unit.baseline + self.offset + self.drift + self.wander
        out[:, 2] += z
        out[:, 0:2] += z[:, None] * (self.shear + self.unit.crosstalk)
        out += noise_rng.normal(0.0, 1.0, (16, 3)) * np.asarray(NOISE_SD)
        return np.clip(np.rint(out), 0.0, RAW_MAX)


_SPREAD = spread_matrix()
