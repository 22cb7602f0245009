"""Step 6 of the detector (section 4, last paragraphs): which landmark each segment pair is.

Every two candidates of two different landmarks imply a camera pose (:func:`implied_pose`, from
Eq. 9); the implied poses must lie inside the predicted uncertainty. The paper checks the implied
*position* against the 3-sigma ellipse and takes the closest; :func:`associate` checks position
and camera heading jointly against the predicted covariance plus the implied pose's own
(:func:`implied_poses`), and ranks the survivors by how many other landmarks they explain
(:func:`support_d2_many`) before the paper's distance: with evenly spaced landmarks in view the
closest pair is not always the right one. The other landmarks then take their nearest candidate
as predicted from the chosen pose. The paper's "single landmark given" takes the candidate
nearest its prediction.

Used by :class:`viewplan_ros.perception.detector.SegmentDetector`; imports no rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import stereo
from viewplan_ros.core.angles import wrap_angles
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.matching import SegmentPair


@dataclass
class Triangulated:
    """A matched segment pair, triangulated: ``o`` (Eq. 5) [m] with covariance ``cov`` (Eq. 8)
    [m^2], ``xl``/``xr`` the image offsets from the principal points [px]."""

    pair: SegmentPair
    o: FloatArray
    cov: FloatArray
    xl: float
    xr: float


@dataclass(frozen=True)
class AssociationParams:
    """The gates and limits of :func:`associate` (see
    :class:`viewplan_ros.perception.detector.DetectorConfig`, whose fields of the same names
    they are)."""

    gate_chi2: float
    pair_gate_chi2: float
    sigma_pixel: float
    pair_landmarks: int
    min_pair_separation: float
    single_fallback: bool


@dataclass
class Association:
    """What :func:`associate` decided.

    ``assignment``: pair index -> landmark id; ``mode``: ``'pair'``, ``'single'`` or ``'none'``;
    with ``'pair'``, ``pair_landmarks`` the chosen landmark pair, ``implied_pose`` ``[x, y, rho]``
    and ``implied_cov`` the pose it implies fused with the prediction, ``support`` how many other
    landmarks it explains. ``rejected_pairs``: hypotheses outside the predicted uncertainty;
    ``ambiguous``: decisions left undone for want of evidence (``ambiguous_pairs`` of them
    between pose hypotheses).
    """

    assignment: dict[int, int] = field(default_factory=dict)
    mode: str = 'none'
    pair_landmarks: tuple[int, int] | None = None
    implied_pose: FloatArray | None = None
    implied_cov: FloatArray | None = None
    support: int = 0
    rejected_pairs: int = 0
    ambiguous: int = 0
    ambiguous_pairs: int = 0


def camera_jacobian(p: FloatArray, landmark: FloatArray) -> FloatArray:
    """``dO/d[x, y, rho]`` of Eq. (12), ``O = R^T[rho] (L - p)``::

    dO/dp = -R^T[rho],   dO/drho = dR^T[rho]/drho (L - p)    [1, m/rad]
    """
    c, s = math.cos(p[2]), math.sin(p[2])
    rel = np.asarray(landmark) - p[:2]
    out = np.empty((2, 3))
    out[:, :2] = -np.array([[c, s], [-s, c]])
    out[:, 2] = np.array([[-s, c], [-c, -s]]) @ rel
    return out


def implied_pose(
    o_a: FloatArray, o_b: FloatArray, l_a: FloatArray, l_b: FloatArray
) -> FloatArray | None:
    """The camera pose ``[x, y, rho]`` that maps observations ``O_a, O_b`` onto ``L_a, L_b``.

    From Eq. (9), ``L_b - L_a = R[rho] (O_b - O_a)`` fixes ``rho``; the position is the mean of
    ``L - R[rho] O`` over the two landmarks. None if the observations coincide.
    """
    do = o_b - o_a
    dl = l_b - l_a
    if float(do @ do) < 1e-12:
        return None
    rho = math.atan2(dl[1], dl[0]) - math.atan2(do[1], do[0])
    r = stereo.rotation(rho)
    p = 0.5 * ((l_a - r @ o_a) + (l_b - r @ o_b))
    return np.array([p[0], p[1], rho])


def implied_cov(
    o_a: FloatArray,
    o_b: FloatArray,
    cov_a: FloatArray,
    cov_b: FloatArray,
    pose: FloatArray,
) -> FloatArray:
    """Covariance of :func:`implied_pose` from the observations' (first order, analytic).

    With ``D = O_b - O_a`` and ``r^2 = |D|^2``: ``drho/dO_b = [D_y, -D_x] / r^2 = -drho/dO_a``;
    ``p = (L_a + L_b)/2 - R[rho] (O_a + O_b)/2`` gives
    ``dp/dO_a = -R/2 - R'[rho] (O_a + O_b)/2 drho/dO_a`` and the same with ``b``.
    """
    d = o_b - o_a
    r2 = float(d @ d)
    g_b = np.array([d[1], -d[0]]) / r2
    rho = float(pose[2])
    r = stereo.rotation(rho)
    c, s_ = math.cos(rho), math.sin(rho)
    dr_m = np.array([-s_, -c, c, -s_]).reshape(2, 2) @ (0.5 * (o_a + o_b))
    jac = np.empty((3, 4))
    jac[2, :2] = -g_b
    jac[2, 2:] = g_b
    jac[:2, :2] = -0.5 * r - np.outer(dr_m, -g_b)
    jac[:2, 2:] = -0.5 * r - np.outer(dr_m, g_b)
    cz = np.zeros((4, 4))
    cz[:2, :2] = cov_a
    cz[2:, 2:] = cov_b
    return jac @ cz @ jac.T


def implied_poses(
    o_a: FloatArray,
    o_b: FloatArray,
    l_a: FloatArray,
    l_b: FloatArray,
    cov_a: FloatArray,
    cov_b: FloatArray,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """:func:`implied_pose` and its covariance for stacks of ``n`` observation pairs at once.

    Returns the poses ``(n, 3)``, their covariances ``(n, 3, 3)`` (first order, as
    ``implied_cov``) and which are defined (the observations do not coincide); the others hold
    finite garbage.
    """
    do = o_b - o_a
    dl = l_b - l_a
    r2 = np.einsum('ni,ni->n', do, do)
    valid = r2 >= 1e-12
    rho = np.arctan2(dl[:, 1], dl[:, 0]) - np.arctan2(do[:, 1], do[:, 0])
    c, s_ = np.cos(rho), np.sin(rho)
    rot = np.stack([np.stack([c, -s_], 1), np.stack([s_, c], 1)], 1)
    p = 0.5 * (
        (l_a - np.einsum('nij,nj->ni', rot, o_a)) + (l_b - np.einsum('nij,nj->ni', rot, o_b))
    )
    pose = np.concatenate([p, rho[:, None]], axis=1)
    g_b = np.stack([do[:, 1], -do[:, 0]], 1) / np.where(valid, r2, 1.0)[:, None]
    drot = np.stack([np.stack([-s_, -c], 1), np.stack([c, -s_], 1)], 1)
    dr_m = np.einsum('nij,nj->ni', drot, 0.5 * (o_a + o_b))
    jac = np.empty((len(do), 3, 4))
    jac[:, 2, :2] = -g_b
    jac[:, 2, 2:] = g_b
    jac[:, :2, :2] = -0.5 * rot + dr_m[:, :, None] * g_b[:, None, :]
    jac[:, :2, 2:] = -0.5 * rot - dr_m[:, :, None] * g_b[:, None, :]
    cov = np.einsum('nij,njk,nlk->nil', jac[:, :, :2], cov_a, jac[:, :, :2])
    cov += np.einsum('nij,njk,nlk->nil', jac[:, :, 2:], cov_b, jac[:, :, 2:])
    return pose, cov, valid


def _mahalanobis2(innov: FloatArray, cov: FloatArray) -> FloatArray:
    """``e^T S^-1 e`` for stacks of 2-vectors ``(n, 2)`` and 2x2 covariances ``(n, 2, 2)``."""
    a, b, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    det = a * d - b * b
    ex, ey = innov[:, 0], innov[:, 1]
    with np.errstate(divide='ignore', invalid='ignore'):
        out = (d * ex * ex - 2.0 * b * ex * ey + a * ey * ey) / det
    return np.where(det > 0.0, out, np.inf)


def associate(
    pairs: Sequence[Triangulated],
    gated: Mapping[int, list[tuple[int, float]]],
    positions: Mapping[int, FloatArray],
    p_hat: FloatArray,
    cov3: FloatArray,
    rig: StereoRig,
    params: AssociationParams,
    single_given: bool = False,
    windowed: Mapping[int, list[int]] | None = None,
) -> Association:
    """Step 6: the pair of landmarks that explains the image best, then the others.

    ``gated``: per landmark id, its candidates ``(index into pairs, squared image distance)``
    that passed the gate and the extent check at the predicted ``[x, y, rho]`` ``p_hat`` with
    covariance ``cov3`` (:func:`~viewplan_ros.perception.segments.heading_state`);
    ``windowed``: per landmark id, every extent-checked candidate in its window (the support
    set; the gated ones by default); ``positions``: the landmarks' map positions;
    ``single_given``: the paper's "single landmark given".

    Every two candidates of two different landmarks imply a pose (:func:`implied_pose`);
    those outside the predicted uncertainty (chi-square on ``[x, y, rho]`` with the
    predicted plus the implied covariance) are rejected. The paper then takes the implied
    pose closest to the prediction; with more than two landmarks in view (a corridor of
    evenly spaced landmarks) a wrong pair can be closer, so we add what the other landmarks
    say. Each hypothesis is fused with the prediction (information form); its *support* is
    the number of other landmarks with a candidate inside the gate where the fused pose
    puts them (in the image, Eq. 11 and 14). Hypotheses are ranked by support, then by
    cost = the paper's distance (Mahalanobis, implied vs predicted) plus each other
    landmark's best squared image distance capped at the gate. All hypotheses are
    evaluated at once (numpy over the stack of candidate pairs).
    """
    cfg = params
    out = Association()
    ids = sorted(gated, key=lambda lid: float(np.hypot(*(positions[lid] - p_hat[:2]))))
    if not ids:
        return out
    # Flat arrays of every candidate for the vectorised support count.
    c_lid = np.array([lid for lid in ids for _ in gated[lid]])
    c_idx = np.array([idx for lid in ids for idx, _ in gated[lid]])
    c_i = np.array([[pairs[i].xl, pairs[i].xr] for i in c_idx])
    c_l = np.array([positions[int(lid)] for lid in c_lid])
    ids_arr = np.array(ids)
    sizes = [len(gated[lid]) for lid in ids]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
    # Every hypothesis (landmark a, landmark b, candidate of a, candidate of b), in the
    # order of the nested loops over the nearest ``pair_landmarks`` landmarks.
    n_pair = min(cfg.pair_landmarks, len(ids))
    hyp: list[tuple[int, int, int, int]] = []
    for ai in range(n_pair):
        for bi in range(ai + 1, n_pair):
            l_a, l_b = positions[ids[ai]], positions[ids[bi]]
            if float(np.hypot(*(l_b - l_a))) < cfg.min_pair_separation:
                continue
            for ka in range(starts[ai], starts[ai] + sizes[ai]):
                for kb in range(starts[bi], starts[bi] + sizes[bi]):
                    if c_idx[ka] != c_idx[kb]:
                        hyp.append((ai, bi, ka, kb))
    # the candidates that count as support: every extent-checked one in each window
    win = windowed or {lid: [idx for idx, _ in gated[lid]] for lid in ids}
    s_sizes = [len(win[lid]) for lid in ids]
    s_idx = np.array([idx for lid in ids for idx in win[lid]], dtype=np.intp)
    s_i = np.array([[pairs[i].xl, pairs[i].xr] for i in s_idx])
    s_l = np.array([positions[lid] for lid in ids for _ in win[lid]])
    s_starts = np.concatenate([[0], np.cumsum(s_sizes)[:-1]]).astype(np.intp)
    assignment = out.assignment
    best = _best_hypothesis(
        hyp, pairs, c_idx, (s_idx, s_i, s_l, s_starts), c_l, ids_arr, p_hat, cov3, rig, cfg, out
    )
    if best is not None:
        ai, bi, ka, kb, pose, c_imp = best
        la, lb = ids[ai], ids[bi]
        out.pair_landmarks = (la, lb)
        ia, ib = int(c_idx[ka]), int(c_idx[kb])
        assignment[ia] = la
        assignment[ib] = lb
        out.mode = 'pair'
        out.implied_pose = pose
        out.implied_cov = c_imp
        # The other landmarks, as seen from the chosen pose: a landmark and a candidate are
        # associated when each is the other's nearest (mutual nearest neighbours inside the
        # gate), so two far landmarks a few pixels apart are not swapped by a greedy order.
        d2 = support_d2(pose, c_imp, c_i, c_l, rig, cfg.sigma_pixel)
        inside = (d2 <= cfg.gate_chi2) & (c_idx != ia) & (c_idx != ib)
        inside &= (c_lid != la) & (c_lid != lb)
        rows = np.flatnonzero(inside)
        best_of_lm: dict[int, tuple[float, int]] = {}
        best_of_pair: dict[int, tuple[float, int]] = {}
        for k in rows.tolist():
            lid, idx, dk = int(c_lid[k]), int(c_idx[k]), float(d2[k])
            if lid not in best_of_lm or dk < best_of_lm[lid][0]:
                best_of_lm[lid] = (dk, idx)
            if idx not in best_of_pair or dk < best_of_pair[idx][0]:
                best_of_pair[idx] = (dk, lid)
        for lid, (_, idx) in best_of_lm.items():
            if best_of_pair[idx][1] == lid:
                assignment[idx] = lid
            else:
                out.ambiguous += 1
        return out
    # A single landmark (or no pair passes): the candidate nearest its prediction.
    singles = [(d2, lid, idx) for lid in ids for idx, d2 in gated[lid]]
    if singles and (single_given or cfg.single_fallback):
        _, lid, idx = min(singles)
        if single_given and len(gated[lid]) > 1:
            # beyond the paper: two edges in the window of the one landmark given, and
            # nothing else to tell them apart; the nearer is no more likely the landmark
            # (measured: doorway_turn run 78 of 200, rendered, a 7 deg heading sigma)
            out.ambiguous += 1
            return out
        assignment[idx] = lid
        out.mode = 'single'
    return out


def _best_hypothesis(
    hyp: list[tuple[int, int, int, int]],
    pairs: Sequence[Triangulated],
    c_idx: NDArray[np.int_],
    support_set: tuple[NDArray[np.intp], FloatArray, FloatArray, NDArray[np.intp]],
    c_l: FloatArray,
    ids_arr: NDArray[np.int_],
    p_hat: FloatArray,
    cov3: FloatArray,
    rig: StereoRig,
    params: AssociationParams,
    out: Association,
) -> tuple[int, int, int, int, FloatArray, FloatArray] | None:
    """The best pose hypothesis of :func:`associate`: ``(a, b, ka, kb, pose, cov)`` with
    ``a, b`` indices into the landmark list, ``ka, kb`` into the candidate arrays and the
    pose fused with the prediction; None if every hypothesis fails the implied-pose check (or
    two disagree, beyond the paper). Counts into ``out``'s ``rejected_pairs``, ``ambiguous``,
    ``ambiguous_pairs`` and sets its ``support``.
    """
    cfg = params
    if not hyp:
        return None
    h = np.array(hyp, dtype=np.intp)
    ka, kb = h[:, 2], h[:, 3]
    pa = [pairs[int(i)] for i in c_idx[ka]]
    pb = [pairs[int(i)] for i in c_idx[kb]]
    o_a = np.array([p.o for p in pa])
    o_b = np.array([p.o for p in pb])
    cov_a = np.array([p.cov for p in pa])
    cov_b = np.array([p.cov for p in pb])
    pose, c_imp, valid = implied_poses(o_a, o_b, c_l[ka], c_l[kb], cov_a, cov_b)
    diff = pose - p_hat
    diff[:, 2] = wrap_angles(diff[:, 2])
    d2 = np.einsum('ni,ni->n', diff, np.linalg.solve(cov3 + c_imp, diff[:, :, None])[:, :, 0])
    ok = valid & (d2 <= cfg.pair_gate_chi2)
    out.rejected_pairs += int(np.count_nonzero(valid & ~ok))
    keep = np.flatnonzero(ok)
    if not len(keep):
        return None
    # Fuse with the prediction: the support check then uses the pose both agree on, so a
    # loose far pair cannot explain everything.
    eps = 1e-12 * np.eye(3)
    info = np.linalg.inv(cov3 + eps)
    ci = c_imp[keep] + eps
    c_f = np.linalg.inv(info + np.linalg.inv(ci))
    pose_f = p_hat + np.einsum(
        'nij,nj->ni', c_f, np.linalg.solve(ci, diff[keep][:, :, None])[:, :, 0]
    )
    s_idx, s_i, s_l, starts = support_set
    d2_all = support_d2_many(pose_f, c_f, s_i, s_l, rig, cfg.sigma_pixel)
    hk = h[keep]
    own = (s_idx[None, :] == c_idx[hk[:, 2]][:, None]) | (
        s_idx[None, :] == c_idx[hk[:, 3]][:, None]
    )
    d2_all[own] = np.inf
    per_lm = np.minimum.reduceat(d2_all, starts, axis=1)
    lm_idx = np.arange(len(ids_arr))
    mask = (lm_idx[None, :] != hk[:, 0:1]) & (lm_idx[None, :] != hk[:, 1:2])
    support = np.count_nonzero(mask & (per_lm <= cfg.gate_chi2), axis=1)
    cost = d2[keep] + np.where(mask, np.minimum(per_lm, cfg.gate_chi2), 0.0).sum(axis=1)
    k = int(np.lexsort((np.arange(len(keep)), cost, -support))[0])
    # Ambiguity, beyond the paper: another hypothesis with as much support whose pose
    # disagrees with this one (chi-square beyond the pair gate) is as good an explanation,
    # and closeness to the prediction cannot choose between them: the truth may be the
    # farther one. (Measured on lab_13m over DDS, seed 6: the truth's pair, 4.65 from the
    # prediction, lost to a wrong one at 3.26 with no support for either; the wrong fusion
    # put the estimate 0.37 m off with a 0.14 m 3-sigma, and the robot hit the wall.)
    rivals = np.flatnonzero(support >= support[k])
    rivals = rivals[rivals != k]
    if len(rivals):
        dp = pose_f[rivals] - pose_f[k]
        dp[:, 2] = wrap_angles(dp[:, 2])
        c_sum = c_f[rivals] + c_f[k]
        d2_r = np.einsum('ni,ni->n', dp, np.linalg.solve(c_sum, dp[:, :, None])[:, :, 0])
        if np.any(d2_r > cfg.pair_gate_chi2):
            out.ambiguous += 1
            out.ambiguous_pairs += 1
            return None
    a, b, kka, kkb = (int(v) for v in hk[k])
    out.support = int(support[k])
    return a, b, kka, kkb, pose_f[k], c_f[k]


def support_d2_many(
    pose: FloatArray,
    c_imp: FloatArray,
    c_i: FloatArray,
    c_l: FloatArray,
    rig: StereoRig,
    sigma_pixel: float,
) -> FloatArray:
    """:func:`support_d2` for a stack of poses ``(h, 3)`` and covariances
    ``(h, 3, 3)`` against every candidate at once: ``(h, m)``."""
    c, s_ = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    rel_x = c_l[None, :, 0] - pose[:, 0:1]
    rel_y = c_l[None, :, 1] - pose[:, 1:2]
    ox = c * rel_x + s_ * rel_y  # Eq. (12)
    oy = -s_ * rel_x + c * rel_y
    a, f = rig.half_baseline, rig.focal_length
    front = oy > 0.0
    oy_s = np.where(front, oy, 1.0)
    xl_p, xr_p = f * (ox + a) / oy_s, f * (ox - a) / oy_s  # Eq. (11)
    shape = ox.shape
    hj = np.empty((*shape, 2, 3))
    hj[..., 0, 0] = -np.broadcast_to(c, shape)
    hj[..., 0, 1] = -np.broadcast_to(s_, shape)
    hj[..., 1, 0] = np.broadcast_to(s_, shape)
    hj[..., 1, 1] = -np.broadcast_to(c, shape)
    hj[..., 0, 2] = oy
    hj[..., 1, 2] = -ox
    di = np.empty((*shape, 2, 2))
    di[..., 0, 0] = di[..., 1, 0] = f / oy_s
    di[..., 0, 1] = -xl_p / oy_s
    di[..., 1, 1] = -xr_p / oy_s
    j = np.einsum('hmij,hmjk->hmik', di, hj)
    s_mat = np.einsum('hmij,hjk,hmlk->hmil', j, c_imp, j)
    s_mat[..., 0, 0] += sigma_pixel**2
    s_mat[..., 1, 1] += sigma_pixel**2
    ex = c_i[None, :, 0] - xl_p
    ey = c_i[None, :, 1] - xr_p
    sa, sb, sd = s_mat[..., 0, 0], s_mat[..., 0, 1], s_mat[..., 1, 1]
    det = sa * sd - sb * sb
    with np.errstate(divide='ignore', invalid='ignore'):
        d2 = (sd * ex * ex - 2.0 * sb * ex * ey + sa * ey * ey) / det
    return np.where(front & (det > 0.0), d2, np.inf)


def support_d2(
    pose: FloatArray,
    c_imp: FloatArray,
    c_i: FloatArray,
    c_l: FloatArray,
    rig: StereoRig,
    sigma_pixel: float,
) -> FloatArray:
    """How far each candidate ``c_i`` ``(n, 2)`` is seen from where ``pose`` puts its landmark
    ``c_l`` ``(n, 2)``: the squared Mahalanobis distance (inf behind the camera).

    In the image: the measured ``[x_l, x_r]`` against Eq. (11) from ``pose``, with the
    implied pose's covariance through Eq. (14) plus the pixel noise of Eq. (6).
    """
    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    rel = c_l - pose[:2]
    ox = c * rel[:, 0] + s_ * rel[:, 1]  # Eq. (12)
    oy = -s_ * rel[:, 0] + c * rel[:, 1]
    a, f = rig.half_baseline, rig.focal_length
    with np.errstate(divide='ignore', invalid='ignore'):
        i_pred = np.stack([f * (ox + a) / oy, f * (ox - a) / oy], 1)  # Eq. (11)
    # dO/d[x, y, rho] (see camera_jacobian) and dI/dO, per candidate.
    h = np.empty((len(c_l), 2, 3))
    h[:, 0, 0], h[:, 0, 1] = -c, -s_
    h[:, 1, 0], h[:, 1, 1] = s_, -c
    h[:, 0, 2] = oy
    h[:, 1, 2] = -ox
    di = np.empty((len(c_l), 2, 2))
    di[:, 0, 0] = di[:, 1, 0] = f / oy
    di[:, 0, 1] = -f * (ox + a) / oy**2
    di[:, 1, 1] = -f * (ox - a) / oy**2
    j = np.einsum('nij,njk->nik', di, h)
    s_mat = np.einsum('nij,jk,nlk->nil', j, c_imp, j)
    s_mat[:, 0, 0] += sigma_pixel**2
    s_mat[:, 1, 1] += sigma_pixel**2
    d2 = _mahalanobis2(c_i - i_pred, s_mat)
    return np.where(oy > 0.0, d2, np.inf)
