"""Corner landmarks: when the two cameras of the stereo pair see a corner the same way.

At a convex corner one camera of the pair can see a face meeting there that the other does not
(the face's plane passes between the cameras), or see it nearly edge-on: the corner is then a
face boundary in one image and a silhouette against the background in the other, with another
polarity, and a stereo match goes to a neighbouring edge. The detector does not report such a
corner, and the landmark planner does not choose it (section 3.3 "visible" extended by this
rule), so the two always agree on what can be observed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from viewplan_ros.core.types import FloatArray

# [m] a landmark this close to a polygon vertex is a corner of that polygon
CORNER_TOLERANCE = 0.01
# [deg] default: a face seen within this angle of edge-on makes its corner unreliable
CORNER_MARGIN_DEG = 8.0


def corner_faces(
    landmarks: Mapping[int, Sequence[float]], obstacles: Sequence[Sequence[Sequence[float]]]
) -> dict[int, list[FloatArray]]:
    """Unit directions, from the vertex, of the faces meeting at each corner landmark."""
    out: dict[int, list[FloatArray]] = {}
    for lid, xy in landmarks.items():
        p = np.asarray(xy, dtype=float)
        dirs: list[FloatArray] = []
        for poly in obstacles:
            pts = np.asarray(poly, dtype=float)
            for k in range(len(pts)):
                if float(np.hypot(*(pts[k] - p))) <= CORNER_TOLERANCE:
                    for nb in (pts[k - 1], pts[(k + 1) % len(pts)]):
                        d = nb - pts[k]
                        dirs.append(d / float(np.hypot(*d)))
        if dirs:
            out[int(lid)] = dirs
    return out


def cameras(pan_axis: Sequence[float], view: float, half_baseline: float) -> list[FloatArray]:
    """Left and right camera centres for viewing direction ``view`` = theta + phi [rad].

    The paper's camera x axis points right, ``[sin(view), -cos(view)]``; the left camera sits at
    ``-a`` along it, the right at ``+a`` (Eq. 11).
    """
    p = np.asarray(pan_axis, dtype=float)[:2]
    right = np.array([math.sin(view), -math.cos(view)])
    return [p - half_baseline * right, p + half_baseline * right]


def corner_unreliable(
    cams: Sequence[FloatArray],
    corner: Sequence[float],
    faces: Sequence[FloatArray],
    margin_deg: float = CORNER_MARGIN_DEG,
) -> bool:
    """True if, for a face at the corner, the cameras lie on different sides of its plane or
    within ``margin_deg`` of it (see the module docstring)."""
    c0 = np.asarray(corner, dtype=float)
    limit = math.sin(math.radians(margin_deg))
    for e in faces:
        sines = []
        for c in cams:
            rel = np.asarray(c, dtype=float) - c0
            dist = float(np.hypot(*rel))
            if dist < 1e-6:
                return True
            sines.append(float(e[0] * rel[1] - e[1] * rel[0]) / dist)
        if sines[0] * sines[1] <= 0.0 or min(abs(v) for v in sines) < limit:
            return True
    return False
