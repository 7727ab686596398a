"""Hand-camera frames of the simulated rig, drawn with numpy from the mechanics' state.

The camera sits on the gripper and looks along the approach: the object stands on the table
between the two fingers, which enter from the left and right. Scale ``PX_PER_MM`` (about
2.3 px/mm at 320x240). What a person needs to mark the two times is drawn from the same
state the ground truth reads:

- the gap: the finger's skin face at ``x = +-(x_open - s)`` over the pad's height, the object
  outline (signed distance of :mod:`geometry`) where it is; table shows through a gap;
- the deformation: the finger face covers the object where it presses in; the displaced
  material bulges out just above and below the pad by ``BULGE * V_i`` (``V_i`` the dent depth
  of finger ``i``), the pressed region darkens with the dent, and object-specific marks grow
  with it: creases from the pad edges on a buckled cup wall or creased tray, cracks on
  compacted rice, compressed (darker) crumb on bread and cake.
"""

from __future__ import annotations

import math

import numpy as np

from graspstate.sim.geometry import rotate_to_object, signed_distance
from graspstate.sim.objects import ObjectParams
from graspstate.sim.physics import (
    PAD_SIZE_MM,
    TAXEL_PITCH_MM,
    FingerContact,
    GripMechanics,
    TrialConditions,
)

WIDTH, HEIGHT = 320, 240
PX_PER_MM = 2.3
TABLE_ROW = 214             # image row of the table surface (y = 0)
SKIN_MM = 2.5               # silicone skin thickness on the finger face
FINGER_HALF_MM = PAD_SIZE_MM / 2.0 + 1.0
BULGE = 0.45                # outline bulge per mm of dent
PIXEL_NOISE_SD = 1.6


def _world_grid() -> tuple[np.ndarray, np.ndarray]:
    cols = (np.arange(WIDTH) + 0.5 - WIDTH / 2.0) / PX_PER_MM
    rows = (TABLE_ROW - (np.arange(HEIGHT) + 0.5)) / PX_PER_MM
    return np.meshgrid(cols, rows)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale: int) -> np.ndarray:
    """Value noise in [-1, 1]: a coarse random grid upsampled bilinearly."""
    gh, gw = shape[0] // scale + 2, shape[1] // scale + 2
    coarse = rng.uniform(-1.0, 1.0, (gh, gw))
    yi = np.arange(shape[0]) / scale
    xi = np.arange(shape[1]) / scale
    y0, x0 = np.floor(yi).astype(int), np.floor(xi).astype(int)
    fy, fx = (yi - y0)[:, None], (xi - x0)[None, :]
    a = coarse[y0][:, x0]
    b = coarse[y0][:, x0 + 1]
    c = coarse[y0 + 1][:, x0]
    d = coarse[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _segment_distance(px: np.ndarray, py: np.ndarray, a: tuple[float, float],
                      b: tuple[float, float]) -> np.ndarray:
    ax, ay = a
    bx, by = b
    vx, vy = bx - ax, by - ay
    t = np.clip(((px - ax) * vx + (py - ay) * vy) / max(vx * vx + vy * vy, 1e-12), 0.0, 1.0)
    return np.hypot(px - ax - t * vx, py - ay - t * vy)


def _colour(c: tuple[int, int, int]) -> np.ndarray:
    return np.asarray(c, dtype=np.float32) / 255.0


class Renderer:
    """Draws frames for one trial (static layers made once, state drawn per frame).

    The object layer is drawn once where the object is when the renderer is made (``x0``,
    :class:`SimCamera` makes it at the first camera read); later frames shift it by whole
    pixels. Each ``render`` draws its pixel noise from ``noise_rng``, so a frame depends on
    how many frames were drawn before it.
    """

    def __init__(self, obj: ObjectParams, cond: TrialConditions, mech: GripMechanics,
                 seed: np.random.SeedSequence | int) -> None:
        self.obj = obj
        self.cond = cond
        self.tilt = math.radians(cond.tilt_deg)
        self.pad_y = obj.grasp_height_mm + cond.height_offset_mm
        rng = np.random.default_rng(seed)
        self.X, self.Y = _world_grid()
        self.background = self._background(rng)
        self.x0 = mech.object_x_mm
        self.sd, self.texture = self._object_layer(rng, self.x0)
        self.crack_seeds = rng.uniform(0.0, 1.0, (6, 4))
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._noise = rng.normal(0.0, PIXEL_NOISE_SD, (4, HEIGHT, WIDTH, 3)).astype(np.float32)
        rows = np.flatnonzero(np.abs(self.Y[:, 0] - self.pad_y) < PAD_SIZE_MM / 2.0 + 22.0)
        self.band_rows = (int(rows[0]), int(rows[-1]) + 1)
        rows = np.flatnonzero(np.abs(self.Y[:, 0] - self.pad_y) < FINGER_HALF_MM + 4.0)
        self.finger_rows = (int(rows[0]), int(rows[-1]) + 1)

    # ---------------------------------------------------------- static layers
    def _background(self, rng: np.random.Generator) -> np.ndarray:
        img = np.empty((HEIGHT, WIDTH, 3), np.float32)
        y = self.Y
        wall = np.array([0.80, 0.82, 0.84], np.float32) - 0.0008 * y[..., None]
        table = np.array([0.72, 0.62, 0.48], np.float32)
        grain = 0.04 * _smooth_noise(rng, (HEIGHT, WIDTH), 3)[..., None]
        grain += 0.02 * np.sin(self.X * 0.9 + 3.0 * _smooth_noise(rng, (HEIGHT, WIDTH), 25))[
            ..., None]
        on_table = (y < 0.0)[..., None]
        # the far table edge as a horizon line some way behind the object
        img[:] = np.where(on_table | (y < 14.0)[..., None], table + grain, wall)
        img *= np.where(((y > 13.0) & (y < 14.0))[..., None], 0.8, 1.0)
        # contact shadow under the object
        half = self.obj.shape.width / 2.0
        shadow = np.exp(-((self.X - self.cond.offset_x_mm) / (0.7 * half)) ** 6
                        - (np.maximum(y, 0.0) / 2.5) ** 2) * (y < 3.0)
        img *= (1.0 - 0.35 * shadow)[..., None]
        return img

    def _object_layer(self, rng: np.random.Generator, x_obj: float) -> tuple[np.ndarray,
                                                                             np.ndarray]:
        xo, yo = rotate_to_object(self.X, self.Y, centre_x=x_obj, tilt_rad=self.tilt)
        sd = signed_distance(self.obj.shape, xo, yo)
        tex = self._texture(rng, xo, yo, sd)
        # soft 3-D shading: darker toward the outline, light from the upper left
        shade = 1.0 - 0.16 * np.exp(np.minimum(sd, 0.0) / 5.0) - 0.0012 * xo + 0.0008 * yo
        return sd, np.clip(tex * shade[..., None].astype(np.float32), 0.0, 1.0)

    def _texture(self, rng: np.random.Generator, xo: np.ndarray, yo: np.ndarray,
                 sd: np.ndarray) -> np.ndarray:
        c = self.obj.colours
        shape = xo.shape
        fine = _smooth_noise(rng, shape, 2)[..., None].astype(np.float32)
        coarse = _smooth_noise(rng, shape, 9)[..., None].astype(np.float32)
        name = self.obj.name
        if name == "rice_ball":
            tex = _colour(c["body"]) + 0.05 * fine * (fine > 0.3) - 0.05 * (fine < -0.6)
            nori = (yo < 30.0) & (np.abs(xo) < 24.0 + 0.2 * yo)
            tex = np.where(nori[..., None], _colour(c["nori"]) + 0.03 * coarse, tex)
            film = (sd > -1.5)[..., None]
            tex = np.where(film, tex * 0.85 + 0.15 * _colour(c["film"]), tex)
        elif name == "sandwich":
            tex = _colour(c["bread"]) + 0.04 * fine
            edge = 5.0 + 0.6 * coarse[..., 0]
            tex = np.where((np.abs(xo) < edge)[..., None], _colour(c["egg"]) + 0.05 * fine, tex)
            lettuce = np.abs(np.abs(xo) - edge) < 0.9 + 0.5 * np.sin(yo * 0.7)
            tex = np.where(lettuce[..., None], _colour(c["lettuce"]), tex)
            tex = np.where((sd > -2.2)[..., None], _colour(c["crust"]) + 0.05 * fine, tex)
        elif name == "paper_cup":
            tex = _colour(c["paper"]) + 0.01 * fine
            band = (yo > 28.0) & (yo < 58.0)
            tex = np.where(band[..., None], _colour(c["band"]) + 0.02 * fine, tex)
            logo = np.hypot(xo, yo - 43.0) < 8.0
            tex = np.where(logo[..., None], _colour(c["paper"]), tex)
            tex = np.where((yo > self.obj.shape.height - 4.0)[..., None], _colour(c["rim"]), tex)
            hw = self.obj.shape.width / 2.0
            tex = tex * (1.0 - 0.22 * (xo / hw) ** 2)[..., None]
        elif name == "sponge_cake":
            tex = _colour(c["crumb"]) + 0.05 * fine - 0.12 * (fine < -0.7)
            tex = np.where((yo > self.obj.shape.height - 6.0)[..., None],
                           _colour(c["crust"]) + 0.04 * fine, tex)
            tex = np.where((yo < 2.5)[..., None], _colour(c["paper"]), tex)
        else:  # tofu_pack and anything else: a tray around a pale block
            tex = _colour(c.get("tofu", (240, 240, 235))) + 0.02 * fine
            tex = np.where((sd > -2.5)[..., None], _colour(c.get("tray", (210, 220, 230))), tex)
            tex = np.where((yo > self.obj.shape.height - 3.0)[..., None],
                           _colour(c.get("film", (200, 215, 235))), tex)
        return np.clip(tex, 0.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ frame
    def _static(self, shift_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undeformed composite, signed distance and texture for an object shifted by
        ``shift_px`` pixels (cached: the object slides by a few pixels at most)."""
        hit = self._cache.get(shift_px)
        if hit is not None:
            return hit
        sd = np.roll(self.sd, shift_px, axis=1)
        tex = np.roll(self.texture, shift_px, axis=1)
        if shift_px > 0:
            sd[:, :shift_px] = 1e3
        elif shift_px < 0:
            sd[:, shift_px:] = 1e3
        alpha = np.clip(0.5 - sd * PX_PER_MM, 0.0, 1.0)[..., None].astype(np.float32)
        composite = self.background * (1.0 - alpha) + tex * alpha
        self._cache[shift_px] = (composite, sd, tex)
        return composite, sd, tex

    def render(self, mech: GripMechanics, noise_rng: np.random.Generator) -> np.ndarray:
        """One RGB frame (HEIGHT, WIDTH, 3) uint8 of the current state."""
        shift_px = round((mech.object_x_mm - self.x0) * PX_PER_MM)
        composite, sd_full, tex_full = self._static(shift_px)
        img = composite.copy()
        r0, r1 = self.band_rows
        X, Y = self.X[r0:r1], self.Y[r0:r1]
        x_obj = self.x0 + shift_px / PX_PER_MM
        dy = np.abs(Y - self.pad_y)
        outside = np.clip(dy - (PAD_SIZE_MM / 2.0), 0.0, None)
        sd_eff = sd_full[r0:r1]
        darken = np.zeros(X.shape, np.float32)
        deformed = False
        for finger in (mech.left, mech.right):
            side = finger.side
            dent = mech.dent_mm(finger)
            if dent <= 0.0:
                continue
            deformed = True
            on_side = (X - x_obj) * side > 0.0
            face = mech.face_x(side)
            near = np.exp(-(outside / 6.0) ** 2) * on_side
            sd_eff = sd_eff - BULGE * dent * near * (dy > PAD_SIZE_MM / 2.0 - 1.0)
            level = min(1.0, dent / self.obj.visual_threshold_mm)
            depth = (face - X) * side            # mm inside the object from the face
            pressed = np.exp(-np.clip(depth, 0.0, None) / (1.5 + 1.5 * dent)) * on_side * (
                dy < PAD_SIZE_MM / 2.0 + 3.0)
            darken += 0.28 * level * pressed.astype(np.float32)
            darken += self._marks(mech, finger, face, level, X, Y)
        if deformed:
            alpha = np.clip(0.5 - sd_eff * PX_PER_MM, 0.0, 1.0)[..., None].astype(np.float32)
            colour = tex_full[r0:r1] * (1.0 - np.clip(darken, 0.0, 0.7))[..., None]
            img[r0:r1] = self.background[r0:r1] * (1.0 - alpha) + colour * alpha
        for side in (-1, 1):
            self._finger(img, mech.face_x(side), side)
        noise = self._noise[int(noise_rng.integers(len(self._noise)))]
        shift = int(noise_rng.integers(WIDTH))
        out = img * 255.0 + np.roll(noise, shift, axis=1)
        return np.clip(out, 0.0, 255.0).astype(np.uint8)

    def _marks(self, mech: GripMechanics, finger: FingerContact, face: float, level: float,
               X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Creases (cup, tray) or cracks (rice) that grow with the dent."""
        kind = self.obj.post_onset
        out = np.zeros(X.shape, np.float32)
        side = finger.side
        dent = mech.dent_mm(finger)
        half = PAD_SIZE_MM / 2.0
        if kind in ("buckle", "crease") and finger.onset:
            length = (2.0 + 2.0 * dent) * (1.0 if kind == "buckle" else 0.6)
            for sgn in (-1.0, 1.0):
                a = (face, self.pad_y + sgn * half)
                b = (face - side * length, self.pad_y + sgn * (half + 0.5 * length))
                d = _segment_distance(X, Y, a, b)
                out += (0.45 * np.exp(-(d / 0.45) ** 2)).astype(np.float32)
            d = np.abs((face - side * (0.8 + 0.6 * dent)) - X) + np.clip(
                np.abs(Y - self.pad_y) - half, 0.0, None)
            out += (0.35 * level * np.exp(-(d / 0.5) ** 2)).astype(np.float32)
        elif kind == "compact" and finger.plastic_mm > 0.05:
            grow = min(1.0, finger.plastic_mm / max(self.obj.visual_threshold_mm, 1e-6))
            for u in self.crack_seeds:
                y0 = self.pad_y + (u[0] - 0.5) * 2.2 * half
                a = (face, y0)
                ln = (2.0 + 6.0 * u[1]) * grow
                b = (face - side * ln, y0 + (u[2] - 0.5) * ln)
                d = _segment_distance(X, Y, a, b)
                out += (0.45 * np.exp(-(d / 0.4) ** 2)).astype(np.float32)
        return out

    def _finger(self, img: np.ndarray, face: float, side: int) -> None:
        """Draw one finger (metal body, black skin with taxel domes) into ``img`` in place."""
        r0, r1 = self.finger_rows
        c_face = WIDTH / 2.0 + face * PX_PER_MM
        c0, c1 = (int(max(0, c_face - 2)), WIDTH) if side > 0 else (0, int(min(WIDTH,
                                                                              c_face + 2)))
        if c1 <= c0:
            return
        X, Y = self.X[r0:r1, c0:c1], self.Y[r0:r1, c0:c1]
        depth = (X - face) * side                         # mm behind the face
        cover = np.clip(depth * PX_PER_MM + 0.5, 0.0, 1.0)
        dyy = np.abs(Y - self.pad_y)
        vertical = np.clip((FINGER_HALF_MM - dyy) * PX_PER_MM + 0.5, 0.0, 1.0)
        body_v = np.clip((FINGER_HALF_MM + 0.6 - dyy) * PX_PER_MM + 0.5, 0.0, 1.0)
        skin = depth < SKIN_MM
        bumps = np.zeros(X.shape, np.float32)
        for k in range(4):
            yk = self.pad_y + (1.5 - k) * TAXEL_PITCH_MM
            bumps += np.exp(-(((Y - yk) / 1.3) ** 2) - ((depth - 0.8) / 0.8) ** 2)
        skin_col = np.float32(0.12) + 0.10 * bumps[..., None]
        metal = (0.50 + 0.12 * np.cos((Y - self.pad_y) / (FINGER_HALF_MM + 3.0) * 1.4)
                 - 0.0015 * depth)[..., None] * np.array([1.0, 1.0, 1.05], np.float32)
        a_skin = (cover * vertical * skin)[..., None]
        a_body = (cover * body_v * (~skin))[..., None]
        block = img[r0:r1, c0:c1]
        block *= (1.0 - a_body - a_skin)
        block += metal.astype(np.float32) * a_body + skin_col.astype(np.float32) * a_skin
