"""Extended Kalman filter update from stereo landmark observations (section 2.3, Appendix A).

The observation is the implicit constraint of Eq. (10), ``G(X, O, L) = R[rho] O + X - L = 0``.
Linearised at the prediction (Eq. A.2) it becomes the linear observation of Eq. (A.3)::

    Y = -G(X^, O^, L) + dG/dX X^,   H = dG/dX,   V = dG/dO (O - O^)
    Sigma_V = dG/dO Sigma_O dG/dO^T                                       # Eq. (A.4)

so the innovation is ``Y - H X^ = -G(X^, O^, L)`` [m]: the gap, in the map, between the known
landmark and where the observation puts it. Beyond the paper, the update is iterated (see
:data:`DEFAULT_ITERATIONS`): ``dG/dX`` is re-evaluated at the updated state and the update
recomputed from the same prior. The update itself (Eq. A.5-A.7) is filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter.update` with ``z = Y``, ``Hx(x) = H x`` and the
Joseph-form covariance update, which stays symmetric and positive definite where the paper's
``(I - K H) Sigma`` can lose both to rounding. filterpy's *predict* is not used: it assumes
``x' = F x + B u``, while Eq. (1) is nonlinear; :func:`viewplan_ros.core.motion.predict` does it.

Several landmarks seen at one viewpoint are fused in one update with a stacked ``Y``, ``H`` and
a block-diagonal ``Sigma_V``. Each landmark first passes a chi-square gate on its own innovation
(Mahalanobis distance against ``H Sigma H^T + Sigma_V``), so a wrong association is rejected and
counted rather than fused.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.core.chi2 import CHI2_95_2DOF, CHI2_999_2DOF, chi2_999
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray

# chi-square quantile, 2 degrees of freedom, 99.9 %: a correct observation fails it 1 in 1000.
GATE_CHI2_999 = CHI2_999_2DOF

# Linearisations per update. The paper linearises once, at the prediction. With its own noise
# figures (3 deg of steering error per step) the predicted heading is uncertain by ~5 deg, and a
# landmark 3-5 m away then moves by ~0.3 m across the prior: the single linearisation is
# overconfident (mean NEES 4.2 for 3 states in test_ekf's single-update check, 1.4x too
# small a covariance). Re-linearising at the updated state (the iterated EKF, Gauss-Newton on
# the same cost) brings it back to 3; three passes converge to well under 1e-6 m here.
DEFAULT_ITERATIONS = 3

# Re-gating after a gate lock (see :func:`update`, ``inflate``): the pose block of the prior
# covariance is scaled by each factor in turn (standard deviations x2, x4, x8) until an
# observation passes the gate.
GATE_LOCK_INFLATION = (4.0, 16.0, 64.0)
# The gate on a landmark fused alone (see :func:`update`, ``lone_gate_chi2``): 95 % where the
# others pass 99.9 %. Beside a second landmark a wrong association shows itself in the joint
# check; alone it cannot, and a lone landmark's window holds the edges of whatever stands near
# it. When the prior is off beyond its 3 sigma (the truncated input box puts the truth there
# more often than the Gaussian says), the wrong edge is the one the prior predicts, and its
# innovation is in the tail of the correct ones. Measured, rendered perception, seed 0: every
# collision of the 1000-run tables on doorway_turn (runs 651, 885) and lab_13m (run 622) began
# with a lone wrong landmark fused at NIS 6.6-7.9 from a prior 3.4-3.9 sigma off. Of the 1684
# lone landmarks fused correctly in 300 runs of each of those maps, 66 (4 %) lay above 95 %.
LONE_GATE_CHI2 = CHI2_95_2DOF
# Landmarks a fusion under an inflated prior needs, jointly compatible (see :func:`update`): a
# wider prior asks for more evidence: under it a lone landmark's window holds more edges than
# the landmark's own, and one landmark cannot show that its association is wrong. The one
# run that needed a lone landmark here (gap_field, ideal perception, seed 0, run 746,
# standing in the gap with one landmark in view) reaches the goal with two since the landmark
# planner looks beyond the nearest landmarks (:meth:`LandmarkPlanner.select`).
INFLATED_MIN_LANDMARKS = 2
# Landmarks that make a batch rejected against the prior worth a retry under the inflated prior
# without a gate lock (see :func:`update`): three landmarks jointly compatible with each other
# under a prior only twice as wide say the prior is wrong, not the associations. (Measured:
# corridor_8m, rendered perception, seed 0, run 184: a 28 deg turn put the truth 3.9 sigma
# from the predicted heading, the three correctly associated landmarks were refused as
# 'moved', the next two stops saw nothing at 19 deg off, and the robot drove into the wall.)
CONFIRMED_LANDMARKS = 3


@dataclass(frozen=True)
class LandmarkObservation:
    """One triangulated landmark: map position ``L`` [m], camera-frame ``O = [c_x, c_y]`` [m]
    (paper axes: c_x right, c_y forward) and its covariance ``Sigma_O`` (Eq. 8) [m^2]."""

    landmark: FloatArray
    o: FloatArray
    cov: FloatArray
    landmark_id: int = -1

    def is_finite(self) -> bool:
        """All numbers finite and the covariance symmetric (within ``atol`` 1e-12, ``rtol``
        1e-9, as :func:`numpy.allclose`) and positive definite. In plain floats: the localizer
        checks every observation of every batch, and NumPy's per-call overhead made this a
        tenth of a fusion."""
        lm, o, c = self.landmark, self.o, self.cov
        if np.shape(lm) != (2,) or np.shape(o) != (2,) or np.shape(c) != (2, 2):
            return False
        a, b, b_t, d = (float(v) for v in np.asarray(c).ravel())
        values = (float(lm[0]), float(lm[1]), float(o[0]), float(o[1]), a, b, b_t, d)
        if not all(math.isfinite(v) for v in values):
            return False
        if abs(b - b_t) > 1e-12 + 1e-9 * min(abs(b), abs(b_t)):
            return False
        # positive definite (the lower triangle, as numpy.linalg.eigvalsh reads it)
        return a > 0.0 and d > 0.0 and a * d - b_t * b_t > 0.0


def turned(obs: LandmarkObservation, pan_from: float, pan_to: float) -> LandmarkObservation:
    """``obs``, made with the head at ``pan_from``, in the camera frame at ``pan_to`` [rad]
    from the same place: ``O' = R[pan_from - pan_to] O`` (Eq. 9; the head pans about the
    camera's centre), its covariance turned with it."""
    r = stereo.rotation(float(pan_from) - float(pan_to))
    return dataclasses.replace(obs, o=r @ obs.o, cov=r @ obs.cov @ r.T)


@dataclass(frozen=True)
class Carried:
    """Observations of a viewpoint that fused nothing, kept for the next one when the robot
    stops there (see :func:`joined`), and the pan they were made at [rad]."""

    observations: tuple[LandmarkObservation, ...] = ()
    pan: float = 0.0


def is_stop(command: FloatArray | None) -> bool:
    """Whether ``command`` (``[s, steering, pan]``) leaves the base where it stands."""
    return command is not None and float(command[0]) == 0.0


def joined(
    own: Sequence[LandmarkObservation], carried: Carried | None, pan: float
) -> tuple[LandmarkObservation, ...]:
    """A viewpoint's batch ``own`` and the observations ``carried`` from the viewpoint before
    it, turned to ``pan``, of the landmarks ``own`` does not hold (``own`` first, so its
    indices stay). Beyond the paper: a robot that stops and pans sees its landmarks one at a
    time, and one alone cannot pass the lone gate (:data:`LONE_GATE_CHI2`) or a gate-lock
    retry (:data:`INFLATED_MIN_LANDMARKS`); seen from the same place, two stops' landmarks are
    one batch, and the joint check judges them together."""
    if carried is None or not carried.observations:
        return tuple(own)
    ids = {o.landmark_id for o in own if o.landmark_id >= 0}
    extra = [
        turned(o, carried.pan, pan)
        for o in carried.observations
        if o.landmark_id < 0 or o.landmark_id not in ids
    ]
    return (*own, *extra)


def seen_again(own: Sequence[LandmarkObservation], carried: Carried | None) -> frozenset[int]:
    """The landmarks of ``own`` that ``carried`` holds too: the robot stood, and a landmark its
    last batch could not fuse is seen again. Left alone, such a landmark is judged by the
    99.9 % gate only (``update``'s ``lone_exempt``): one stop is the price of the lone gate,
    not being stuck where one landmark at a time is in view."""
    if carried is None:
        return frozenset()
    ids = {o.landmark_id for o in carried.observations if o.landmark_id >= 0}
    return frozenset(o.landmark_id for o in own if o.landmark_id in ids)


@dataclass(frozen=True)
class UpdateResult:
    """The posterior and which observations were fused or rejected by the gate."""

    x: FloatArray
    cov: FloatArray
    fused: tuple[int, ...]
    gated: tuple[int, ...]
    inflation: float = 1.0
    refused: str = ''  # why a batch that passed the gate was not fused ('' when it was)
    confirmed: bool = False  # fused under an inflated prior by CONFIRMED_LANDMARKS landmarks
    boxed: bool = False  # fused under the prior widened by its prediction's input box

    @property
    def all_gated(self) -> bool:
        """There were observations and the gate rejected every one of them (a refused batch
        counts as rejected)."""
        return (bool(self.gated) or bool(self.refused)) and not self.fused


def linearize(
    x: FloatArray, obs: LandmarkObservation
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. (A.2)-(A.4) for one observation: ``(Y, H, Sigma_V)``."""
    h, g_o = stereo.constraint_jacobians(x, obs.o)
    g = stereo.constraint(x, obs.o, obs.landmark)
    y = -g + h @ x  # Eq. (A.3)
    sigma_v = g_o @ obs.cov @ g_o.T  # Eq. (A.4)
    return y, h, sigma_v


def innovation_nis(x: FloatArray, cov: FloatArray, obs: LandmarkObservation) -> float:
    """Normalised innovation squared of one observation at the prior ``(x, cov)``."""
    return _nis(x, cov, linearize(x, obs))


def _nis(x: FloatArray, cov: FloatArray, lin: tuple[FloatArray, FloatArray, FloatArray]) -> float:
    """:func:`innovation_nis` from the observation's :func:`linearize` at ``x``."""
    y, h, sigma_v = lin
    r = y - h @ x
    s = h @ cov @ h.T + sigma_v
    return float(r @ np.linalg.solve(s, r))


def update(
    x: FloatArray,
    cov: FloatArray,
    observations: Sequence[LandmarkObservation],
    gate_chi2: float | None = GATE_CHI2_999,
    iterations: int = DEFAULT_ITERATIONS,
    inflate: Sequence[float] = (),
    box: FloatArray | Callable[[], FloatArray | None] | None = None,
    lone_gate_chi2: float | None = LONE_GATE_CHI2,
    lone_exempt: frozenset[int] = frozenset(),
) -> UpdateResult:
    """Eq. (A.5)-(A.7): fuse the observations made at one viewpoint into ``(x, cov)``.

    Observations whose innovation fails the gate (``gate_chi2``; None disables it) are left out
    and listed in ``gated`` by their index in ``observations``. A landmark left to be fused
    alone must also pass ``lone_gate_chi2`` (:data:`LONE_GATE_CHI2`; None: ``gate_chi2`` alone),
    because nothing can show that its association is wrong; not the landmarks of
    ``lone_exempt`` (see :func:`seen_again`). ``iterations`` > 1 re-linearises
    Eq. (A.2) at the updated state (the iterated EKF); 1 is the paper's single linearisation at
    the prediction. See :data:`DEFAULT_ITERATIONS` for why the default iterates.

    ``inflate`` (beyond the paper): when the gate rejects every observation, the update is
    tried again with the pose block (x, y, theta) of ``cov`` scaled by each factor in turn
    until one passes; ``inflation`` reports the factor used. The callers pass it after a *gate
    lock*, every observation of the previous viewpoint rejected as well (see
    :mod:`viewplan_ros.estimation.retroactive`): a filter whose estimate has drifted beyond its own
    covariance rejects every correct observation, its covariance never grows back, and the
    robot standing there sees the same thing for ever (measured: gap_field run 22, the truth
    3.2 sigma across the estimate, 20 stops with every observation gated at NIS 17-19). The
    retry needs :data:`INFLATED_MIN_LANDMARKS` landmarks and passes the checks below against the
    inflated prior. Without a gate lock, a rejected batch of :data:`CONFIRMED_LANDMARKS` or
    more landmarks is retried the same way at once, and a retry then needs that many landmarks
    jointly compatible (a wider prior asks for more evidence); ``confirmed`` says so.

    Beyond the paper, a batch that passed the per-landmark gate is still *refused* (``refused``
    says why, nothing is fused, and it counts as gated) when, at the final linearisation,

    * ``'joint'``: the landmarks are not jointly compatible with the prior: the stacked
      innovation ``Y - H X^`` at the last iterate fails the chi-square gate of ``2 m`` degrees
      of freedom (99.9 %, :func:`chi2_999`) under ``H Sigma H^T + Sigma_V``; or
    * ``'moved'``: the update moves the pose ``(x, y, theta)`` beyond the prior's 99.9 % region
      (3 degrees of freedom).

    Each landmark alone passing at the prior's linearisation does not make the set compatible,
    and the iterated update can walk away from a prior it only touched at the first step.

    ``box`` (beyond the paper): the prediction's
    :func:`viewplan_ros.core.motion_batch.box_covariance`. A batch the gate or the checks
    reject is first tried again under ``cov + box``, the prior widened just enough that every
    point of the last command's input box lies in it no farther than the linearisation of Eq.
    (3) puts the farthest, and fused there when :data:`INFLATED_MIN_LANDMARKS` landmarks pass
    (``boxed``). The executed input lies anywhere in that box, and near its corners on a short
    step Eq. (1) is far from linear, so the truth lies outside the prior's 99.9 % region more
    often than the Gaussian says; those are the fusions the wider prior lets in. A batch that
    passes at the prior is fused there, as before. ``box`` may be a function that returns it:
    it is called only for a rejected batch.
    """
    lone = lone_gate_chi2 if gate_chi2 is not None else None
    result = _update(
        x, cov, observations, gate_chi2, iterations, lone_gate_chi2=lone, lone_exempt=lone_exempt
    )
    if not result.all_gated:
        return result
    widening = None
    if box is not None and gate_chi2 is not None:
        widening = box() if callable(box) else box
    if widening is not None and np.any(widening):
        wide = np.asarray(cov, dtype=float) + np.asarray(widening, dtype=float)
        retry = _update(x, wide, observations, gate_chi2, iterations, INFLATED_MIN_LANDMARKS)
        if retry.fused:
            return dataclasses.replace(retry, boxed=True)
    if inflate:
        factors, need, confirmed = tuple(inflate), INFLATED_MIN_LANDMARKS, False
    elif gate_chi2 is not None and len(observations) >= CONFIRMED_LANDMARKS:
        factors, need, confirmed = GATE_LOCK_INFLATION, CONFIRMED_LANDMARKS, True
    else:
        return result
    for factor in factors:
        wide = np.array(cov, dtype=float)
        wide[:3, :] *= math.sqrt(factor)
        wide[:, :3] *= math.sqrt(factor)
        retry = _update(x, wide, observations, gate_chi2, iterations, need)
        if retry.fused:
            return dataclasses.replace(retry, inflation=float(factor), confirmed=confirmed)
    return result


def _update(
    x: FloatArray,
    cov: FloatArray,
    observations: Sequence[LandmarkObservation],
    gate_chi2: float | None,
    iterations: int,
    min_landmarks: int = 1,
    lone_gate_chi2: float | None = None,
    lone_exempt: frozenset[int] = frozenset(),
) -> UpdateResult:
    prior = np.array(x, dtype=float)
    fused = []
    gated = []
    # Eq. (A.2)-(A.4) at the prior: the gate's and the first iteration's linearisation
    at_prior = [linearize(prior, obs) for obs in observations]
    nis = [_nis(prior, cov, lin) for lin in at_prior] if gate_chi2 is not None else []
    for i in range(len(at_prior)):
        if gate_chi2 is not None and nis[i] > gate_chi2:
            gated.append(i)
        else:
            fused.append(i)
    if (
        len(fused) == 1
        and lone_gate_chi2 is not None
        and nis[fused[0]] > lone_gate_chi2
        and observations[fused[0]].landmark_id not in lone_exempt
    ):
        gated = sorted([*gated, fused.pop()])  # alone, nothing can show the association wrong
    if not fused:
        return UpdateResult(prior, np.array(cov, dtype=float), (), tuple(gated))
    if len(fused) < min_landmarks:
        return UpdateResult(prior, np.array(cov, dtype=float), (), tuple(range(len(at_prior))))

    kept = [observations[i] for i in fused]
    n = 2 * len(kept)
    point = prior
    from filterpy.kalman import ExtendedKalmanFilter  # (scipy.stats: 1.4 s, only to fuse)

    # one filter for every iteration: each sets its state and covariance and passes z, H and
    # R, and filterpy's update reads nothing else of it
    kf = ExtendedKalmanFilter(dim_x=prior.size, dim_z=n)
    for it in range(max(1, iterations)):
        # Eq. (A.2)-(A.4) at the current iterate
        lins = [at_prior[i] for i in fused] if it == 0 else [linearize(point, o) for o in kept]
        z, h_all, r_all = _stacked(lins, prior.size)
        kf.x = prior.copy()
        kf.P = np.array(cov, dtype=float)
        kf.update(z, HJacobian=lambda _x, h=h_all: h, Hx=lambda xx, h=h_all: h @ xx, R=r_all)
        point = np.asarray(kf.x, dtype=float)  # Eq. (A.5); Eq. (A.6), (A.7) in Joseph form
    p = 0.5 * (kf.P + kf.P.T)
    refused = ''
    if gate_chi2 is not None:
        # the final linearisation: joint compatibility of the set, and the move it makes
        y, h, r = _stacked([linearize(point, obs) for obs in kept], prior.size)
        nu = y - h @ prior
        s = h @ np.asarray(cov, dtype=float) @ h.T + r
        move = (point - prior)[:3]
        if float(nu @ np.linalg.solve(s, nu)) > chi2_999(n):
            refused = 'joint'
        elif float(move @ np.linalg.solve(np.asarray(cov)[:3, :3], move)) > chi2_999(3):
            refused = 'moved'
    if refused:
        return UpdateResult(
            prior, np.array(cov, dtype=float), (), tuple(range(len(at_prior))), refused=refused
        )
    return UpdateResult(point, p, tuple(fused), tuple(gated))


def _stacked(
    lins: Sequence[tuple[FloatArray, FloatArray, FloatArray]], dim_x: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Several landmarks' :func:`linearize` as one observation: stacked ``Y`` and ``H``, and
    the block-diagonal ``Sigma_V``."""
    n = 2 * len(lins)
    z = np.empty(n)
    h_all = np.empty((n, dim_x))
    r_all = np.zeros((n, n))
    for k, (y, h, sigma_v) in enumerate(lins):
        z[2 * k : 2 * k + 2] = y
        h_all[2 * k : 2 * k + 2] = h
        r_all[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = sigma_v
    return z, h_all, r_all


def pixel_sigma(sigma_pixel: float, quantize: bool) -> float:
    """Standard deviation of a reported image column: noise plus, if quantised, rounding.

    Rounding to whole pixels adds a uniform error of variance 1/12 px^2, independent of the noise.
    """
    return float(np.sqrt(sigma_pixel**2 + (1.0 / 12.0 if quantize else 0.0)))


def simulate_observation(
    x_true: FloatArray,
    landmark: FloatArray,
    rig: StereoRig,
    sigma_pixel: float,
    rng: np.random.Generator,
    quantize: bool = True,
    image_width: int | None = None,
    landmark_id: int = -1,
) -> LandmarkObservation | None:
    """Observe a landmark from the true state: Eq. (11) columns, pixel noise, quantisation,
    then Eq. (5) triangulation and Eq. (8) covariance (with :func:`pixel_sigma`).

    Columns are rounded as image offsets from the principal point, which sits on a pixel centre
    (``width/2`` for an even width, per this package's image convention). Returns None when the
    landmark is behind the camera, outside an image of ``image_width`` columns, or the measured
    disparity is not positive.
    """
    o_true = stereo.landmark_in_camera(x_true, landmark)
    if o_true[1] <= 0.0:
        return None
    image = stereo.project_camera(o_true, rig)
    if image_width is not None and np.any(np.abs(image) > 0.5 * image_width - 0.5):
        return None
    measured = image + sigma_pixel * rng.standard_normal(2)
    if quantize:
        measured = np.round(measured)
    if measured[0] - measured[1] <= 0.0:
        return None
    o = stereo.triangulate(measured, rig)
    cov = stereo.triangulation_covariance(measured, rig, pixel_sigma(sigma_pixel, quantize))
    return LandmarkObservation(np.asarray(landmark, dtype=float), o, cov, landmark_id)
