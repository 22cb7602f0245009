"""Synthetic rectified stereo pair of a scenario's known world (no rclpy).

The world is the scenario's obstacle polygons extruded into vertical faces from the floor (z = 0)
to :data:`WALL_HEIGHT`, seen by the paper's stereo head (section 2.2, Fig. 4) at the pan axis.

Geometry (exactly :mod:`viewplan_ros.core.stereo`, Eq. 11):

* camera axes on the ground plane: ``c_y`` forward along the viewing direction ``theta + phi``,
  ``c_x`` to the right; the left camera sits at ``c_x = -a``, the right one at ``c_x = +a``, both
  looking along ``c_y`` (a rectified pair), at ``camera.height`` above the floor;
* a point at ``(c_x, c_y, z)`` appears in the left image at column ``u = cx + f (c_x + a) / c_y``,
  in the right at ``u = cx + f (c_x - a) / c_y``, and at row ``v = cy - f (z - height) / c_y``;
* pixel-centre convention (OpenCV / ROS ``CameraInfo``): pixel column ``i`` has its centre at
  ``u = i``, row ``j`` at ``v = j``; the principal point is ``(cx, cy) = (width / 2, height / 2)``
  exactly, which is what ``K`` and ``P`` of the published ``camera_info`` say. So the paper's
  ``x_l = u - cx``.
* each pixel is *point sampled* at its centre: the ray through ``x = i - cx`` is cast against every
  face (vectorised over all columns and faces). A vertical edge at continuous column ``u_e`` is
  therefore the step between pixels ``floor(u_e)`` and ``floor(u_e) + 1``; locating it at the
  midpoint ``floor(u_e) + 0.5`` errs by at most half a pixel (the paper's "error caused by image
  quantization").

Appearance:

* every face (one polygon edge) has its own grey level (a golden-ratio sequence: consecutive faces
  of a polygon differ by at least 34 levels) plus a faint texture that varies along the face (two
  sinusoids, +-6 and +-3 levels), fixed to the world so both cameras see the same texture;
* a landmark on an obstacle boundary is the starting edge (in vertex order) of a *panel* on its
  face: a rectangle from ``z_min`` to ``z_max`` whose grey level differs by +-45 from the face, and
  that extends along the face to the next landmark on that face or to the face's end. So the
  landmark is a vertical intensity edge spanning exactly ``z_min..z_max``; consecutive panels on
  one face alternate brighter / darker so that every landmark keeps its edge (where one panel
  meets the next, the edge spans the union of the two landmarks' z ranges);
* a landmark in free space (farther than :data:`ON_FACE_TOLERANCE` from every face) is a thin
  dark pole of radius :data:`POLE_RADIUS` from ``z_min`` to ``z_max``; its centre is the landmark
  (its two silhouette edges are at +-radius);
* every other vertical edge of the world (polygon corners, occluding boundaries) appears too, as
  a distractor. The floor and the ceiling are uniform (no vertical edges);
* occlusion: per column only the nearest face is drawn (faces span floor to above the camera, so a
  nearer face hides a farther one entirely); a pole is drawn over a face only if it is nearer;
* noise: i.i.d. Gaussian of ``sigma_pixel`` *grey levels* added to every pixel, rounded and clipped
  to 0..255. For speed the Gaussian samples come from a pool drawn once per renderer; each image
  takes a window at a random offset drawn from the caller's generator (left and right from
  disjoint halves of the pool, so the two images of one pair never share noise).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray

Image = NDArray[np.uint8]

WALL_HEIGHT = 2.5  # m, height of every obstacle face
POLE_RADIUS = 0.02  # m, a landmark in free space
ON_FACE_TOLERANCE = 0.01  # m, a landmark this close to a face lies on it
PANEL_CONTRAST = 45  # grey levels between a landmark's panel and its face
CEILING_GREY = 205
FLOOR_GREY = 55
POLE_GREY = 35
# Clean intensities stay in [MARGIN, 255 - MARGIN]: noise up to MARGIN levels never clips, which
# lets the common case add noise with one wrapping uint8 addition.
MARGIN = 28
# a landmark counts as hidden behind a face nearer than itself by more than this [m]
_OCCLUSION_TOLERANCE = 0.03
_NOISE_POOL = 1 << 21  # samples per half of the pool
_TEXTURE = ((6.0, 0.31), (3.0, 0.113))  # (amplitude [grey], wavelength [m]) along a face


class LandmarkView(NamedTuple):
    """Where a landmark appears in the pair (continuous pixel coordinates, see module docs)."""

    id: int
    u_left: float  # cx + x_l [px]
    u_right: float  # cx + x_r [px]
    v_top: float  # row of z_max [px]
    v_bottom: float  # row of z_min [px]
    depth: float  # c_y [m]
    visible_left: bool  # in front, inside the image, not occluded
    visible_right: bool
    on_face: bool  # False: rendered as a pole

    @property
    def visible(self) -> bool:
        """Visible in both images."""
        return self.visible_left and self.visible_right


@dataclass(frozen=True)
class _Panel:
    """A landmark's panel: on ``face`` from arc position s0 to s1, z_min..z_max, +-grey."""

    face: int
    s0: float
    s1: float
    z_min: float
    z_max: float
    grey_delta: int


def _cross(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray) -> FloatArray:
    """The 2-D cross product ``a_x b_y - a_y b_x`` (broadcasting)."""
    return ax * by - ay * bx


class StereoRenderer:
    """Renders rectified stereo pairs of one scenario; build once, call :meth:`render` often."""

    def __init__(
        self,
        scenario: Scenario,
        wall_height: float = WALL_HEIGHT,
        noise_sigma: float | None = None,
        pole_radius: float = POLE_RADIUS,
        noise_seed: int = 0,
    ) -> None:
        cam = scenario.camera
        self.width = int(cam.image_width)
        self.height = int(cam.image_height)
        self.rig: StereoRig = cam.rig
        self.f = float(cam.focal_length_px)
        self.a = float(self.rig.half_baseline)
        self.camera_height = float(cam.height)
        self.cx = 0.5 * self.width  # principal point, pixel centre i at u = i
        self.cy = 0.5 * self.height
        self.wall_height = float(wall_height)
        if self.wall_height <= self.camera_height:
            raise ValueError('wall_height must exceed the camera height (occlusion model)')
        self.pole_radius = float(pole_radius)
        self.noise_sigma = float(
            scenario.noise.sigma_pixel if noise_sigma is None else noise_sigma
        )
        self._offsets = np.arange(self.width, dtype=float) - self.cx  # x = u - cx per column
        self._rows = np.arange(self.height)

        # faces: every polygon edge, P0 -> P1 in vertex order
        p0, p1 = [], []
        for poly in scenario.obstacles:
            n = len(poly)
            for k in range(n):
                p0.append(poly[k])
                p1.append(poly[(k + 1) % n])
        self.p0 = np.array(p0, dtype=float).reshape(-1, 2)
        self.p1 = np.array(p1, dtype=float).reshape(-1, 2)
        self.edge = self.p1 - self.p0
        self.length = np.hypot(self.edge[:, 0], self.edge[:, 1])
        self._tie_bias = 1e-9 * np.arange(len(self.p0))  # [m]
        n_faces = len(self.p0)
        golden = (np.arange(n_faces) * 0.6180339887498949 + 0.3) % 1.0
        self.face_grey = np.rint(80.0 + 90.0 * golden).astype(np.int16)
        self.face_phase = 2.0 * np.pi * ((np.arange(n_faces) * 0.37) % 1.0)

        self.landmarks = scenario.landmarks
        self._on_face: dict[int, tuple[int, float]] = {}
        poles = []
        for lm in scenario.landmarks:
            hit = self._face_of(np.array([lm.x, lm.y]))
            if hit is None:
                poles.append((lm.x, lm.y, lm.z_min, lm.z_max))
            else:
                self._on_face[lm.id] = hit
        self.poles = np.array(poles, dtype=float).reshape(-1, 4)
        lms = scenario.landmarks
        self._landmark_xy = np.array([[lm.x, lm.y] for lm in lms], dtype=float).reshape(-1, 2)
        self._landmark_z = np.array([[lm.z_min, lm.z_max] for lm in lms], dtype=float).reshape(
            -1, 2
        )
        self._landmark_on_face = np.array([lm.id in self._on_face for lm in lms], dtype=bool)

        panels: list[_Panel] = []
        by_face: dict[int, list[tuple[float, float, float]]] = {}
        for lm in scenario.landmarks:
            if lm.id in self._on_face:
                face, s = self._on_face[lm.id]
                by_face.setdefault(face, []).append((s, lm.z_min, lm.z_max))
        for face, items in by_face.items():
            items.sort()
            for rank, (s, z0, z1) in enumerate(items):
                end = items[rank + 1][0] if rank + 1 < len(items) else float(self.length[face])
                delta = PANEL_CONTRAST if rank % 2 == 0 else -PANEL_CONTRAST
                panels.append(_Panel(face, s, end, z0, z1, delta))
        self.panels = panels
        self._panel_face = np.array([p.face for p in panels], dtype=int)
        self._panel_s0 = np.array([p.s0 for p in panels], dtype=float)
        self._panel_s1 = np.array([p.s1 for p in panels], dtype=float)
        self._panel_z = np.array([[p.z_min, p.z_max] for p in panels], dtype=float).reshape(-1, 2)
        self._panel_delta = np.array([p.grey_delta for p in panels], dtype=np.int16)

        self._pool_fast = False
        self._pool: NDArray[np.generic] | None = None
        if self.noise_sigma > 0.0:
            g = np.random.default_rng(noise_seed)
            pool = np.rint(self.noise_sigma * g.standard_normal(2 * _NOISE_POOL)).astype(np.int16)
            self._pool_fast = int(np.abs(pool).max()) <= MARGIN
            self._pool = pool.astype(np.int8).view(np.uint8) if self._pool_fast else pool

    # --- geometry ---------------------------------------------------------------------------

    def _face_of(self, p: FloatArray) -> tuple[int, float] | None:
        """(face, arc position s) of the face a point lies on, or None (free space)."""
        best: tuple[float, int, float] | None = None
        for k in range(len(self.p0)):
            length = float(self.length[k])
            s = float(np.dot(p - self.p0[k], self.edge[k]) / length)
            if s < -ON_FACE_TOLERANCE or s > length + ON_FACE_TOLERANCE:
                continue
            foot = self.p0[k] + self.edge[k] * np.clip(s / length, 0.0, 1.0)
            dist = float(np.hypot(*(p - foot)))
            if dist > ON_FACE_TOLERANCE:
                continue
            # a landmark on a vertex belongs to the face that starts there (its panel has room)
            at_end = s >= length - ON_FACE_TOLERANCE
            key = (dist + (1.0 if at_end else 0.0), k, float(np.clip(s, 0.0, length)))
            if best is None or key < best:
                best = key
        return None if best is None else (best[1], best[2])

    def _axes(self, state: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pan-axis position, forward axis c_y and right axis c_x in the map (Eq. 9)."""
        alpha = float(state[2] + state[3])  # viewing direction theta + phi
        fwd = np.array([np.cos(alpha), np.sin(alpha)])
        right = np.array([np.sin(alpha), -np.cos(alpha)])
        return np.asarray(state[:2], dtype=float), fwd, right

    def _cast(
        self, centre: FloatArray, fwd: FloatArray, right: FloatArray, x: FloatArray
    ) -> tuple[FloatArray, NDArray[np.int_], FloatArray]:
        """Nearest face along each ray ``fwd + (x / f) right``: (depth c_y, face, s); inf/-1."""
        n = len(x)
        if len(self.p0) == 0:
            return np.full(n, np.inf), np.full(n, -1), np.zeros(n)
        k = x / self.f  # ray d = fwd + k right, so every cross product is linear in k
        ex, ey = self.edge[:, 0], self.edge[:, 1]  # (E,)
        wx = self.p0[:, 0] - centre[0]
        wy = self.p0[:, 1] - centre[1]
        # C + t d = P0 + u e  =>  t = (w x e) / (d x e),  u = (w x d) / (d x e)
        den = (
            _cross(fwd[0], fwd[1], ex, ey)[None, :]
            + k[:, None] * _cross(right[0], right[1], ex, ey)[None, :]
        )  # (n, E)
        u_num = (
            _cross(wx, wy, fwd[0], fwd[1])[None, :]
            + k[:, None] * _cross(wx, wy, right[0], right[1])[None, :]
        )
        with np.errstate(divide='ignore', invalid='ignore'):
            t = _cross(wx, wy, ex, ey)[None, :] / den  # depth along c_y (d . fwd = 1)
            u = u_num / den
        ok = (np.abs(den) > 1e-12) & (t > 1e-6) & (u >= 0.0) & (u <= 1.0)
        t = np.where(ok, t, np.inf)
        # coincident faces (touching obstacles with collinear sides): the lower index wins, the
        # same in every column and both cameras, instead of by rounding
        face = np.argmin(t + self._tie_bias, axis=1)
        depth = t[np.arange(n), face]
        s = np.where(np.isfinite(depth), u[np.arange(n), face] * self.length[face], 0.0)
        face = np.where(np.isfinite(depth), face, -1)
        return depth, face, s

    def _pole_cast(
        self, centre: FloatArray, fwd: FloatArray, right: FloatArray, x: FloatArray
    ) -> tuple[FloatArray, NDArray[np.int_]]:
        """Nearest pole along each ray: (depth of its centre c_y, pole index); inf/-1."""
        n = len(x)
        if len(self.poles) == 0:
            return np.full(n, np.inf), np.full(n, -1)
        rel = self.poles[:, :2] - centre  # (P, 2)
        cy = rel @ fwd
        cx = rel @ right
        # lateral distance of the pole centre from the ray at its depth: |c_x - (x/f) c_y|,
        # measured perpendicular to the ray
        k = x / self.f
        lateral = np.abs(cx[None, :] - k[:, None] * cy[None, :]) / np.sqrt(1.0 + k[:, None] ** 2)
        hit = (lateral <= self.pole_radius) & (cy[None, :] > 1e-3)
        depth = np.where(hit, cy[None, :], np.inf)
        idx = np.argmin(depth, axis=1)
        best = depth[np.arange(n), idx]
        return best, np.where(np.isfinite(best), idx, -1)

    def _row(self, z: FloatArray | float, depth: FloatArray) -> FloatArray:
        """Image row of height z at depth c_y: ``v = cy - f (z - height) / c_y``."""
        return self.cy - self.f * (z - self.camera_height) / depth

    # --- rendering --------------------------------------------------------------------------

    def _clean(self, centre: FloatArray, fwd: FloatArray, right: FloatArray) -> Image:
        """The noiseless image of one camera at ``centre`` (uint8, H x W)."""
        h, w = self.height, self.width
        x = self._offsets
        depth, face, s = self._cast(centre, fwd, right, x)
        hit = face >= 0
        fidx = np.where(hit, face, 0)

        grey = self.face_grey[fidx].astype(float)
        for amp, wavelength in _TEXTURE:
            grey += amp * np.sin(2.0 * np.pi * s / wavelength + self.face_phase[fidx])
        face_grey = np.clip(np.rint(grey), MARGIN, 255 - MARGIN).astype(np.int16)

        safe = np.where(hit, depth, 1.0)
        # rows [a, b): pixel j is covered when v(z_top) <= j <= v(z_bottom)
        a_face = np.where(hit, np.ceil(self._row(self.wall_height, safe)), self.cy)
        b_face = np.where(hit, np.floor(self._row(0.0, safe)) + 1.0, self.cy)
        a_face = np.clip(a_face, 0, h)
        b_face = np.clip(b_face, a_face, h)

        a_pan = a_face.copy()
        b_pan = a_face.copy()
        pan_grey = face_grey.copy()
        if len(self.panels):
            inside = (
                (face[:, None] == self._panel_face[None, :])
                & (s[:, None] >= self._panel_s0[None, :])
                & (s[:, None] < self._panel_s1[None, :])
            )
            has = inside.any(axis=1) & hit
            pidx = np.argmax(inside, axis=1)
            top = np.ceil(self._row(self._panel_z[pidx, 1], safe))
            bot = np.floor(self._row(self._panel_z[pidx, 0], safe)) + 1.0
            a_pan = np.where(has, np.clip(top, a_face, b_face), a_face)
            b_pan = np.where(has, np.clip(bot, a_pan, b_face), a_face)
            pan_grey = np.clip(
                face_grey + np.where(has, self._panel_delta[pidx], 0), MARGIN, 255 - MARGIN
            ).astype(np.int16)

        # base runs: ceiling, face above panel, panel, face below panel, floor
        bounds = np.stack(
            [np.zeros(w), a_face, a_pan, b_pan, b_face, np.full(w, float(h))], axis=1
        ).astype(np.int64)
        values = np.stack(
            [
                np.full(w, CEILING_GREY, np.int16),
                face_grey,
                pan_grey,
                face_grey,
                np.full(w, FLOOR_GREY, np.int16),
            ],
            axis=1,
        )

        # a nearer pole is painted over the runs: rows [p0, p1)
        pdepth, pole = self._pole_cast(centre, fwd, right, x)
        front = (pole >= 0) & (pdepth < depth)
        p0 = np.full(w, h, dtype=np.int64)
        p1 = np.full(w, h, dtype=np.int64)
        if front.any():
            pz = self.poles[np.where(front, pole, 0)]
            pd = np.where(front, pdepth, 1.0)
            top = np.clip(np.ceil(self._row(pz[:, 3], pd)), 0, h).astype(np.int64)
            bot = np.clip(np.floor(self._row(pz[:, 2], pd)) + 1, 0, h).astype(np.int64)
            p0 = np.where(front, top, h)
            p1 = np.where(front, np.maximum(bot, top), h)

        start, stop = bounds[:, :-1], bounds[:, 1:]
        before = np.clip(np.minimum(stop, p0[:, None]) - start, 0, None)
        after = np.clip(stop - np.maximum(start, p1[:, None]), 0, None)
        lengths = np.concatenate([before, (p1 - p0)[:, None], after], axis=1)
        runs = np.concatenate([values, np.full((w, 1), POLE_GREY, np.int16), values], axis=1)
        column_major = np.repeat(runs.astype(np.uint8).ravel(), lengths.ravel())
        # cv2.transpose: the same array as np.ascontiguousarray(.T), several times faster
        return cv2.transpose(column_major.reshape(w, h))  # type: ignore[return-value]  # cv2: MatLike

    def _noisy(self, clean: Image, rng: np.random.Generator, half: int) -> Image:
        """Add the pixel noise (a random window of one half of the pool)."""
        if self._pool is None:
            return clean
        n = clean.size
        start = half * _NOISE_POOL + int(rng.integers(0, _NOISE_POOL - n + 1))
        window = self._pool[start : start + n].reshape(clean.shape)
        if self._pool_fast:
            return clean + window  # type: ignore[operator]  # _pool: NDArray[np.generic]; uint8 wrap-around == exact signed add, no clipping needed
        return np.clip(clean.astype(np.int16) + window, 0, 255).astype(np.uint8)  # type: ignore[operator]  # _pool: NDArray[np.generic]

    def render(
        self, state: FloatArray, rng: np.random.Generator | None = None
    ) -> tuple[Image, Image]:
        """The (left, right) mono8 images from ``state = [x, y, theta, phi]``; no noise if rng
        is None."""
        centre, fwd, right = self._axes(np.asarray(state, dtype=float))
        left = self._clean(centre - self.a * right, fwd, right)  # left camera at c_x = -a
        right_img = self._clean(centre + self.a * right, fwd, right)  # right camera at c_x = +a
        if rng is not None:
            left = self._noisy(left, rng, 0)
            right_img = self._noisy(right_img, rng, 1)
        return left, right_img

    def landmark_views(self, state: FloatArray) -> list[LandmarkView]:
        """Ground truth: each landmark's columns (Eq. 11 plus cx), rows and visibility.

        One ray cast per camera for all the landmarks in front (each column's ray is cast on
        its own, so this is the per-landmark cast batched)."""
        centre, fwd, right = self._axes(np.asarray(state, dtype=float))
        rel = self._landmark_xy - centre  # (L, 2)
        # Eq. (12), as the 2-vector dot products of one landmark (bit for bit)
        c_x = np.array([float(r @ right) for r in rel]).reshape(-1)
        c_y = np.array([float(r @ fwd) for r in rel]).reshape(-1)
        front = c_y > 1e-6
        cy_f = np.where(front, c_y, 1.0)
        x_lr = np.stack([self.f * (c_x + self.a) / cy_f, self.f * (c_x - self.a) / cy_f])  # Eq. 11
        v_top = self._row(self._landmark_z[:, 1], cy_f)
        v_bottom = self._row(self._landmark_z[:, 0], cy_f)
        rows_in = (v_top < self.height - 0.5) & (v_bottom > -0.5)
        visible = np.zeros((2, len(c_y)), dtype=bool)
        idx = np.flatnonzero(front)
        if len(idx):
            for i, sign in enumerate((-1.0, 1.0)):
                cam = centre + sign * self.a * right
                x = x_lr[i, idx]
                inside = (-0.5 <= x + self.cx) & (x + self.cx <= self.width - 0.5) & rows_in[idx]
                depth, _, _ = self._cast(cam, fwd, right, x)
                pdepth, _ = self._pole_cast(cam, fwd, right, x)
                limit = c_y[idx] - _OCCLUSION_TOLERANCE
                # a pole never hides itself
                blocked = (depth < limit) | (self._landmark_on_face[idx] & (pdepth < limit))
                visible[i, idx] = inside & ~blocked
        out = []
        for j, lm in enumerate(self.landmarks):
            on_face = bool(self._landmark_on_face[j])
            if not front[j]:
                nan = np.nan
                out.append(
                    LandmarkView(lm.id, nan, nan, nan, nan, float(c_y[j]), False, False, False)
                )
                continue
            out.append(
                LandmarkView(
                    lm.id,
                    float(x_lr[0, j] + self.cx),
                    float(x_lr[1, j] + self.cx),
                    float(v_top[j]),
                    float(v_bottom[j]),
                    float(c_y[j]),
                    bool(visible[0, j]),
                    bool(visible[1, j]),
                    on_face,
                )
            )
        return out


@lru_cache(maxsize=8)
def renderer_for(scenario: Scenario) -> StereoRenderer:
    """A cached renderer with the scenario's defaults (used by :func:`render_pair`)."""
    return StereoRenderer(scenario)


def render_pair(
    scenario: Scenario, state: FloatArray, rng: np.random.Generator | None = None
) -> tuple[Image, Image]:
    """Render the rectified (left, right) pair seen from ``state = [x, y, theta, phi]``.

    ``rng`` draws the pixel noise (``noise.sigma_pixel`` grey levels); None renders noiselessly.
    """
    return renderer_for(scenario).render(state, rng)


def landmark_views(scenario: Scenario, state: FloatArray) -> list[LandmarkView]:
    """The true image columns and visibility of every landmark (see :class:`LandmarkView`)."""
    return renderer_for(scenario).landmark_views(state)
