"""Shortest curvature-bounded paths (Dubins) for the planner's re-join manoeuvre.

The robot of Eq. (1) steers its front wheel: with steering ``lambda`` the *front* wheel moves in
the direction ``theta + lambda``, so its path has a kink wherever the steering changes. The
*rear* axle midpoint ``r = p - d [cos theta, sin theta]`` moves along ``theta`` with curvature
``tan(lambda) / d``: a classic Dubins car of minimum radius ``d / tan(lambda_max)``. The
manoeuvre is therefore planned for the rear axle, and each of its pieces becomes one
constant-steering command: steering ``turn * atan(d / radius)``, front-wheel travel
``rear length / cos(lambda)``.

:func:`shortest_path` tries the six Dubins words (LSL, RSR, LSR, RSL, RLR, LRL) with the
textbook closed forms and keeps only those whose integration ends on the target pose (to 1e-6),
so a wrong case of the formulas can never yield a wrong path.
"""

from __future__ import annotations

import math

import numpy as np

from viewplan_ros.core.angles import wrap_angle
from viewplan_ros.core.types import FloatArray

_TWO_PI = 2.0 * math.pi

Piece = tuple[int, float]  # (turn: +1 left, -1 right, 0 straight; rear length [m])


def _mod(a: float) -> float:
    return a % _TWO_PI


def _words(alpha: float, beta: float, dist: float) -> list[tuple[str, float, float, float]]:
    """(word, t, p, q) in units of the radius, for the normalised problem."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    cab = math.cos(alpha - beta)
    out = []
    p2 = 2.0 + dist * dist - 2.0 * cab + 2.0 * dist * (sa - sb)
    if p2 >= 0.0:
        tmp = math.atan2(cb - ca, dist + sa - sb)
        out.append(('LSL', _mod(-alpha + tmp), math.sqrt(p2), _mod(beta - tmp)))
    p2 = 2.0 + dist * dist - 2.0 * cab + 2.0 * dist * (sb - sa)
    if p2 >= 0.0:
        tmp = math.atan2(ca - cb, dist - sa + sb)
        out.append(('RSR', _mod(alpha - tmp), math.sqrt(p2), _mod(-beta + tmp)))
    p2 = -2.0 + dist * dist + 2.0 * cab + 2.0 * dist * (sa + sb)
    if p2 >= 0.0:
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, dist + sa + sb) - math.atan2(-2.0, p)
        out.append(('LSR', _mod(-alpha + tmp), p, _mod(-_mod(beta) + tmp)))
    p2 = -2.0 + dist * dist + 2.0 * cab - 2.0 * dist * (sa + sb)
    if p2 >= 0.0:
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, dist - sa - sb) - math.atan2(2.0, p)
        out.append(('RSL', _mod(alpha - tmp), p, _mod(beta - tmp)))
    tmp = (6.0 - dist * dist + 2.0 * cab + 2.0 * dist * (sa - sb)) / 8.0
    if abs(tmp) <= 1.0:
        p = _mod(_TWO_PI - math.acos(tmp))
        t = _mod(alpha - math.atan2(ca - cb, dist - sa + sb) + 0.5 * p)
        out.append(('RLR', t, p, _mod(alpha - beta - t + p)))
    tmp = (6.0 - dist * dist + 2.0 * cab + 2.0 * dist * (-sa + sb)) / 8.0
    if abs(tmp) <= 1.0:
        p = _mod(_TWO_PI - math.acos(tmp))
        t = _mod(-alpha - math.atan2(ca - cb, dist + sa - sb) + 0.5 * p)
        out.append(('LRL', t, p, _mod(-alpha + beta - t + p)))
    return out


def integrate(pose: FloatArray, pieces: list[Piece], radius: float) -> FloatArray:
    """End pose ``[x, y, heading]`` after driving ``pieces`` from ``pose`` with ``radius``."""
    x, y, h = (float(v) for v in pose[:3])
    for turn, length in pieces:
        if turn == 0:
            x += length * math.cos(h)
            y += length * math.sin(h)
        else:
            h2 = h + turn * length / radius
            x += turn * radius * (math.sin(h2) - math.sin(h))
            y -= turn * radius * (math.cos(h2) - math.cos(h))
            h = h2
    return np.array([x, y, h])


def sample(pose: FloatArray, pieces: list[Piece], radius: float, step: float) -> FloatArray:
    """Poses (n, 3) along ``pieces`` from ``pose``, at most ``step`` [m] apart, both ends
    included."""
    out = [np.asarray(pose[:3], dtype=float)]
    cur = out[0]
    for turn, length in pieces:
        m = max(1, math.ceil(length / step))
        for j in range(1, m + 1):
            out.append(integrate(cur, [(turn, length * j / m)], radius))
        cur = out[-1]
    return np.array(out)


def shortest_path(start: FloatArray, goal: FloatArray, radius: float) -> list[Piece] | None:
    """The shortest Dubins path from ``start`` to ``goal`` (poses ``[x, y, heading]``) with
    turning ``radius``, as pieces ``(turn, length)``; None if none verifies."""
    dx, dy = float(goal[0] - start[0]), float(goal[1] - start[1])
    dist = math.hypot(dx, dy) / radius
    phi = math.atan2(dy, dx) if dist > 1e-12 else 0.0
    alpha = _mod(float(start[2]) - phi)
    beta = _mod(float(goal[2]) - phi)
    best: tuple[float, list[Piece]] | None = None
    turns = {'L': 1, 'R': -1, 'S': 0}
    for word, t, p, q in _words(alpha, beta, dist):
        pieces = [(turns[c], v * radius) for c, v in zip(word, (t, p, q), strict=True)]
        total = sum(length for _, length in pieces)
        end = integrate(start, pieces, radius)
        dh = wrap_angle(end[2] - float(goal[2]))
        if math.hypot(end[0] - goal[0], end[1] - goal[1]) > 1e-6 * max(1.0, radius) or (
            abs(dh) > 1e-6
        ):
            continue
        if best is None or total < best[0]:
            best = (total, pieces)
    if best is None:
        return None
    return [(turn, length) for turn, length in best[1] if length > 1e-9]


__all__ = ['Piece', 'integrate', 'sample', 'shortest_path']
