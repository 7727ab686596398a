"""Object outlines as signed distance functions, in millimetres, as the hand camera sees them.

Coordinates: ``x`` across the grip (the fingers close along x), ``y`` up from the table,
origin at the bottom centre of the object. ``sd(x, y) < 0`` inside, ``> 0`` outside, ``|sd|``
about the distance to the outline (exact for the primitives, approximate where a face bulge is
added). Both the renderer (pixels inside the outline) and the physics (the surface profile
each finger meets) read the same function, so what is drawn is what is touched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ShapeKind = Literal["rounded_triangle", "rounded_box", "trapezoid"]


@dataclass(frozen=True)
class Shape:
    """An outline: ``kind`` and its sizes (mm).

    - ``rounded_triangle``: width ``width``, height ``height``, every corner rounded with
      ``corner_radius`` (a triangle inflated by that radius; the onigiri shape);
    - ``rounded_box``: ``width`` x ``height`` with ``corner_radius``; the two side faces bulge
      outwards by ``face_bulge`` at mid-height (bread, sponge);
    - ``trapezoid``: ``width`` at the top, ``bottom_width`` at the bottom (a cup), corners
      rounded with ``corner_radius``.
    """

    kind: ShapeKind
    width: float
    height: float
    corner_radius: float = 2.0
    face_bulge: float = 0.0
    bottom_width: float = 0.0


def _sd_round_box(x: np.ndarray, y: np.ndarray, hw: float, hh: float, r: float) -> np.ndarray:
    qx = np.abs(x) - (hw - r)
    qy = np.abs(y) - (hh - r)
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0) - r


def _sd_trapezoid(x: np.ndarray, y: np.ndarray, r1: float, r2: float, he: float) -> np.ndarray:
    """Exact distance to an isosceles trapezoid: half-widths r1 (bottom, y=-he), r2 (top)."""
    px = np.abs(x)
    py = y
    cax = px - np.minimum(px, np.where(py < 0.0, r1, r2))
    cay = np.abs(py) - he
    k1x, k1y = r2, he
    k2x, k2y = r2 - r1, 2.0 * he
    t = np.clip(((k1x - px) * k2x + (k1y - py) * k2y) / (k2x * k2x + k2y * k2y), 0.0, 1.0)
    cbx = px - k1x + k2x * t
    cby = py - k1y + k2y * t
    sign = np.where((cbx < 0.0) & (cay < 0.0), -1.0, 1.0)
    return sign * np.sqrt(np.minimum(cax * cax + cay * cay, cbx * cbx + cby * cby))


def _sd_triangle(x: np.ndarray, y: np.ndarray, half_base: float, height: float) -> np.ndarray:
    """Exact distance to the isosceles triangle with apex (0, height), base y=0, |x|<=half_base."""
    # Work in apex-at-origin coordinates with the base at depth q_y = height below it.
    px = np.abs(x)
    py = height - y
    qx, qy = half_base, height
    t = np.clip((px * qx + py * qy) / (qx * qx + qy * qy), 0.0, 1.0)
    ax, ay = px - qx * t, py - qy * t
    bx, by = px - qx * np.clip(px / qx, 0.0, 1.0), py - qy
    da = ax * ax + ay * ay
    db = bx * bx + by * by
    sa = px * qy - py * qx       # > 0 outside the slanted side
    sb = py - qy                  # > 0 below the base
    d = np.minimum(da, db)
    inside = (sa < 0.0) & (sb < 0.0)
    return np.where(inside, -1.0, 1.0) * np.sqrt(d)


def signed_distance(shape: Shape, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (mm) of points (x, y) to the outline; negative inside."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = shape.corner_radius
    if shape.kind == "rounded_triangle":
        # Inner triangle inflated by r: outer width/height are the shape's.
        h_in = shape.height - 2.0 * r
        # half base of the inner triangle such that inflation keeps the outer width
        hb_in = shape.width / 2.0 - r
        return _sd_triangle(x, y - r, hb_in, h_in) - r
    if shape.kind == "rounded_box":
        hh = shape.height / 2.0
        sd = _sd_round_box(x, y - hh, shape.width / 2.0, hh, r)
        if shape.face_bulge:
            rel = np.clip(1.0 - ((y - hh) / hh) ** 2, 0.0, None)
            sd = sd - shape.face_bulge * rel * np.clip(np.abs(x) / (shape.width / 2.0), 0, 1)
        return sd
    if shape.kind == "trapezoid":
        he = shape.height / 2.0 - r
        return _sd_trapezoid(x, y - shape.height / 2.0, shape.bottom_width / 2.0 - r,
                             shape.width / 2.0 - r, he) - r
    raise ValueError(f"unknown shape kind {shape.kind!r}")


def rotate_to_object(x_w: np.ndarray, y_w: np.ndarray, *, centre_x: float, tilt_rad: float,
                     y_shift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World (camera-plane) mm -> object-frame mm for an object tilted by ``tilt_rad``
    about its bottom centre, which sits at (centre_x, y_shift) in the world."""
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    dx = np.asarray(x_w) - centre_x
    dy = np.asarray(y_w) - y_shift
    return c * dx + s * dy, -s * dx + c * dy


def surface_profile(shape: Shape, rows_y: np.ndarray, *, side: int, tilt_rad: float,
                    resolution_mm: float = 0.02) -> np.ndarray:
    """Outermost x (mm, object centred at 0) of the outline on each world row ``rows_y``.

    ``side=+1`` gives the right surface (max x inside), ``-1`` the left one as a positive
    distance from the centre (``-min x``). Rows that miss the object give NaN.
    """
    span = shape.width
    xs = np.arange(0.0, span + resolution_mm, resolution_mm) * side
    xo, yo = rotate_to_object(xs[None, :], np.asarray(rows_y, dtype=np.float64)[:, None],
                              centre_x=0.0, tilt_rad=tilt_rad)
    inside = signed_distance(shape, xo, yo) <= 0.0
    any_inside = inside.any(axis=1)
    last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
    out = np.abs(xs[last])
    return np.where(any_inside, out, np.nan)
