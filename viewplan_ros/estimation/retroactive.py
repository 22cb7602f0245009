"""Retroactive state estimation for non-stop motion (section 3.2.4, Fig. 9), generalised.

The robot captures an image at viewpoint k (stamp ``t_k``) and immediately starts executing
``U_k``; the detections of that image arrive during the motion, or later. Fig. 9 folds the
observation in at k (e3) and re-predicts through ``U_k`` (e4). This module keeps a bounded
history of viewpoints, each with its prior (the prediction, e2), its posterior, the
observations fused there and the command executed from it, so that an observation arriving one
or more cycles late is fused *at its own viewpoint* and the state re-predicted through every
command executed since. Delivering an observation late gives the same state and covariance as
delivering it on time (the same arithmetic, in the same order).

Matching observations to viewpoints: an observation stamped ``t`` belongs to the viewpoint whose
capture stamp is within ``stamp_tolerance`` of ``t`` (default a quarter cycle). The capture stamp
of viewpoint k+1 is the stamp of the command that left viewpoint k plus the cycle time T: the
base arrives there after T and the camera captures on arrival; while the base waits for a late
command it does not move, so the state at arrival is the state for the whole wait.

What is counted and ignored, never fused (:class:`Counters`):

* ``too_late``: the observation's viewpoint has already left the bounded history;
* ``duplicate``: the viewpoint already has an observation batch (one batch per image pair);
* ``out_of_order``: a later viewpoint already has observations fused; fusing an older batch
  after a newer one is still exact here (the history is replayed), but it means the detector's
  output stream is disordered, which the policy of this package treats as a fault to surface,
  not to paper over (``accept_out_of_order=True`` fuses them instead);
* ``non_finite``: a NaN or infinite number, or a covariance that is not positive definite;
* ``unmatched``: the stamp matches no viewpoint in the history (between viewpoints, or newer
  than the newest);
* ``gated``: single landmarks rejected by the EKF's chi-square gate (the rest of the batch is
  fused), or by the tighter gate on a landmark fused alone (``lone_gate_chi2``);
* ``refused``: batches that passed the gate landmark by landmark but were not jointly compatible
  with the prior at the final linearisation, or moved the estimate beyond the prior's 99.9 %
  region (:func:`viewplan_ros.core.ekf.update`); nothing of them is fused.

Stops (beyond the paper): a viewpoint whose batch fused nothing passes it on to the next one
when the command leaving it is a stop, and the next batch is fused with it, turned to the new
pan (:func:`viewplan_ros.core.ekf.joined`; counted as ``carried_fusions`` when a carried
observation is fused): from the same place two stops' landmarks are one batch.

The input box (beyond the paper; ``box_sigma``): each prediction keeps what its prior needs
beyond Eq. (3) to hold the last command's truncated input box
(:func:`viewplan_ros.core.motion_batch.box_covariance`, ``Viewpoint.prior_box``), and a rejected
batch is first tried again under the prior widened by it (``box_fusions``).

Gate lock (beyond the paper): when the gate rejected every observation of a viewpoint and of the
one before it, the estimate is taken to have drifted beyond its own covariance, and the update
is retried with the pose covariance inflated (:data:`viewplan_ros.core.ekf.GATE_LOCK_INFLATION`,
counted as ``gate_lock_inflations``); the retry must pass the same joint checks as any fusion,
see :func:`viewplan_ros.core.ekf.update`. A rejected batch of at least
:data:`viewplan_ros.core.ekf.CONFIRMED_LANDMARKS` landmarks is retried that way at once, and is
fused only if that many are jointly compatible under the inflated prior (``confirmed_inflations``).
The evaluation (:mod:`viewplan_ros.evaluation.monte_carlo`) fuses through this class with
either perception.

Commands: a command not stamped later than the previous one is a duplicate or out-of-order
command and is ignored (``stale_commands``), as is a non-finite one (``bad_commands``).

Capture instants (:meth:`RetroactiveEstimator.anchor`): a predicted capture stamp assumes the
next command starts when the base arrives (or when it receives the command, if later). The
capture instant itself (a camera trigger or strobe time) re-anchors the newest viewpoint not yet
anchored whose prediction is not after it (a prediction is never later than the real arrival,
and the next viewpoint's is at least a cycle later), and shifts the later predictions with it;
detections then match their viewpoints exactly, however long the base waited.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from viewplan_ros.core import ekf, motion, motion_batch
from viewplan_ros.core.ekf import LandmarkObservation
from viewplan_ros.core.motion import MotionNoise
from viewplan_ros.core.types import FloatArray


@dataclass
class Viewpoint:
    """One viewpoint of the history: prior (e2), posterior, observations, outgoing command."""

    index: int
    stamp: float
    prior_x: FloatArray
    prior_cov: FloatArray
    x: FloatArray
    cov: FloatArray
    observations: tuple[LandmarkObservation, ...] | None = None
    command: FloatArray | None = None
    command_stamp: float | None = None
    anchored: bool = False  # the stamp is a real capture instant, not a prediction
    earliest: float | None = None  # predicted arrival had the base not waited (see anchor)
    all_gated: bool = False  # observations there, and the gate rejected every one
    # what computes the prediction's input-box widening (ekf.update's box), called only for a
    # batch the gate rejects at the prior
    box_source: Callable[[], FloatArray] | None = None
    fused_count: int = 0  # observations the last fusion took (its own and those carried)
    carry: ekf.Carried | None = None  # what it passes to the next viewpoint (ekf.joined)

    @property
    def prior_box(self) -> FloatArray | None:
        """The prediction's :func:`viewplan_ros.core.motion_batch.box_covariance` (None for the
        first viewpoint, after a stop, or without ``box_sigma``), computed on each call."""
        return None if self.box_source is None else self.box_source()

    def predicted(
        self, x: FloatArray, cov: FloatArray, box_source: Callable[[], FloatArray] | None
    ) -> None:
        """Set the prior of a new prediction (``_fuse`` then sets the posterior)."""
        self.prior_x, self.prior_cov = x, cov
        self.box_source = box_source


@dataclass
class Counters:
    """How many observation batches and commands were fused, folded in late, or ignored."""

    fused: int = 0
    fused_late: int = 0
    empty: int = 0
    too_late: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    non_finite: int = 0
    unmatched: int = 0
    gated: int = 0
    refused: int = 0
    gate_lock_inflations: int = 0
    confirmed_inflations: int = 0
    box_fusions: int = 0
    carried_fusions: int = 0
    commands: int = 0
    stale_commands: int = 0
    bad_commands: int = 0
    captures: int = 0
    unmatched_captures: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class RetroactiveEstimator:
    """EKF over a bounded history of viewpoints with retroactive fusion of late observations.

    ``x0``/``cov0`` is the state at the first viewpoint (``stamp0``). ``history`` bounds how many
    viewpoints are kept (how late, in cycles, an observation may arrive and still be fused).
    ``second_order`` adds the second-order input-noise term to Eq. (3) (see
    :func:`viewplan_ros.core.motion.second_order_covariance`: without it the filter is
    overconfident); ``box_sigma``: the input box of
    :func:`viewplan_ros.core.motion_batch.box_covariance`, under which a rejected batch is tried
    again (:func:`viewplan_ros.core.ekf.update`'s ``box``; None: never).
    ``gate_lock_inflation``: the factors :func:`viewplan_ros.core.ekf.update` widens the prior by
    after a gate lock (``()``: never).
    """

    x0: FloatArray
    cov0: FloatArray
    stamp0: float
    wheelbase: float
    noise: MotionNoise
    cycle_time: float
    history: int = 8
    stamp_tolerance: float | None = None
    gate_chi2: float | None = ekf.GATE_CHI2_999
    lone_gate_chi2: float | None = ekf.LONE_GATE_CHI2
    gate_lock_inflation: tuple[float, ...] = ekf.GATE_LOCK_INFLATION
    accept_out_of_order: bool = False
    second_order: bool = True
    box_sigma: float | None = None
    counters: Counters = field(default_factory=Counters)

    def __post_init__(self) -> None:
        if self.history < 2:
            raise ValueError('history must keep at least 2 viewpoints')
        x = np.array(self.x0, dtype=float)
        cov = np.array(self.cov0, dtype=float)
        first = Viewpoint(0, float(self.stamp0), x, cov, x.copy(), cov.copy())
        self._views: deque[Viewpoint] = deque([first], maxlen=self.history)
        if self.stamp_tolerance is None:
            self.stamp_tolerance = 0.25 * self.cycle_time
        self._tolerance: float = float(self.stamp_tolerance)  # resolved, for the comparisons

    # --- queries -----------------------------------------------------------------------------

    @property
    def tolerance(self) -> float:
        """``stamp_tolerance`` as resolved (a quarter cycle when it was None) [s]."""
        return self._tolerance

    @property
    def latest(self) -> Viewpoint:
        """The newest viewpoint: its posterior is the current estimate (Fig. 9's e4)."""
        return self._views[-1]

    @property
    def viewpoints(self) -> tuple[Viewpoint, ...]:
        """The history, oldest first."""
        return tuple(self._views)

    def find(self, stamp: float) -> Viewpoint | None:
        """The viewpoint captured within the tolerance of ``stamp``, if it is in the history."""
        best = min(self._views, key=lambda v: abs(v.stamp - stamp))
        return best if abs(best.stamp - stamp) <= self._tolerance else None

    # --- inputs ------------------------------------------------------------------------------

    def apply_command(self, stamp: float, u: FloatArray, received: float | None = None) -> bool:
        """Record the command ``u`` leaving the newest viewpoint at ``stamp``; predict the next.

        The base starts a command when it reaches the viewpoint, or on receipt if it is already
        waiting there, so the next capture is predicted ``cycle_time`` after the latest of the
        command's stamp, the viewpoint's capture and ``received`` (when the command arrived, if
        known). Returns False (and counts it) for a stale or non-finite command.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (motion.INPUT_DIM,) or not np.all(np.isfinite(u)) or not np.isfinite(stamp):
            self.counters.bad_commands += 1
            return False
        last = self.latest
        previous = self._views[-2].command_stamp if len(self._views) > 1 else None
        if previous is not None and stamp <= previous:
            self.counters.stale_commands += 1
            return False
        last.command = u
        last.command_stamp = float(stamp)
        x, cov, box = self._predict(last, u)  # Eq. (1), (3)
        start = max(float(stamp), last.stamp, -np.inf if received is None else float(received))
        arrival = start + self.cycle_time
        earliest = max(float(stamp), last.stamp) + self.cycle_time
        self._views.append(
            Viewpoint(
                last.index + 1,
                arrival,
                x,
                cov,
                x.copy(),
                cov.copy(),
                earliest=earliest,
                box_source=box,
            )
        )
        self.counters.commands += 1
        return True

    def anchor(self, stamp: float) -> bool:
        """Record that a viewpoint was captured at ``stamp`` (see the module docstring).

        Returns False (counted as ``unmatched_captures``) when no viewpoint newer than the last
        anchored one has a prediction at or before ``stamp`` (plus the tolerance). For a
        command that arrived while the base waited, the prediction counts from this node's
        receipt, which may be later than the base's: the capture then matches if it is not
        before the arrival without any wait (``earliest``).
        """
        views = list(self._views)
        if np.isfinite(stamp):
            for i in range(len(views) - 1, -1, -1):
                view = views[i]
                if view.anchored:
                    break  # captures come in order: nothing older is still waiting for one
                bound = view.stamp if view.earliest is None else min(view.stamp, view.earliest)
                if bound <= stamp + self._tolerance:
                    delta = stamp - view.stamp
                    for later in views[i:]:
                        later.stamp += delta
                        if later.earliest is not None:
                            later.earliest += delta
                    view.anchored = True
                    self.counters.captures += 1
                    return True
        self.counters.unmatched_captures += 1
        return False

    def apply_observations(self, stamp: float, observations: Sequence[LandmarkObservation]) -> str:
        """Fuse the batch observed at the viewpoint captured at ``stamp``.

        Returns what happened: ``'fused'``, ``'fused_late'``, ``'empty'`` or the name of the
        counter that recorded why the batch was ignored.
        """
        if not np.isfinite(stamp) or not all(o.is_finite() for o in observations):
            return self._count('non_finite')
        if stamp < self._views[0].stamp - self._tolerance:
            return self._count('too_late')
        view = self.find(stamp)
        if view is None:
            return self._count('unmatched')
        if view.observations is not None:
            return self._count('duplicate')
        position = view.index - self._views[0].index
        newer = list(self._views)[position + 1 :]
        if not self.accept_out_of_order and any(v.observations for v in newer):
            return self._count('out_of_order')

        view.observations = tuple(observations)
        if not observations:
            # nothing to fuse; _fuse passes on what the stop before carried
            self._fuse(view, self._views[position - 1] if position > 0 else None, count=False)
            return self._count('empty')
        self._replay(position)
        return self._count('fused_late' if newer else 'fused')

    # --- internals ---------------------------------------------------------------------------

    def _predict(
        self, view: Viewpoint, u: FloatArray
    ) -> tuple[FloatArray, FloatArray, Callable[[], FloatArray] | None]:
        """The prior of the viewpoint after ``view`` by command ``u`` (Eq. 1, 3) and what
        computes its input-box widening (None for a stop, or without ``box_sigma``)."""
        return motion_batch.predict_with_box_source(
            view.x, view.cov, u, self.wheelbase, self.noise, self.second_order, self.box_sigma
        )

    def _fuse(self, view: Viewpoint, previous: Viewpoint | None, count: bool = True) -> None:
        """Posterior of ``view`` from its prior and its observations (Eq. A.5-A.7), with the
        gate-lock rule when ``previous`` (the viewpoint before it) had every observation
        gated. ``count`` adds the gate's verdicts to the counters (a re-fusion during a replay
        does not count them again)."""
        view.all_gated = False
        view.fused_count = 0
        carried = (
            previous.carry if previous is not None and ekf.is_stop(previous.command) else None
        )
        if view.observations:
            locked = previous is not None and previous.all_gated
            own = len(view.observations)
            batch = ekf.joined(view.observations, carried, float(view.prior_x[3]))
            result = ekf.update(
                view.prior_x,
                view.prior_cov,
                batch,
                self.gate_chi2,
                inflate=self.gate_lock_inflation if locked else (),
                box=view.box_source,
                lone_gate_chi2=self.lone_gate_chi2,
                lone_exempt=ekf.seen_again(view.observations, carried),
            )
            view.x, view.cov = result.x, result.cov
            view.all_gated = result.all_gated
            view.fused_count = len(result.fused)
            view.carry = ekf.Carried(batch, float(view.prior_x[3])) if not result.fused else None
            if count:
                self.counters.gated += sum(1 for i in result.gated if i < own)
                self.counters.carried_fusions += any(i >= own for i in result.fused)
                self.counters.refused += bool(result.refused)
                wide = result.inflation > 1.0
                self.counters.gate_lock_inflations += wide and not result.confirmed
                self.counters.confirmed_inflations += wide and result.confirmed
                self.counters.box_fusions += result.boxed
        else:
            view.x, view.cov = view.prior_x.copy(), view.prior_cov.copy()
            # an empty batch passes on what it was given; one not yet arrived passes nothing
            view.carry = carried if view.observations is not None else None

    def _replay(self, position: int) -> None:
        """Re-fuse the viewpoint at ``position`` and re-predict every later one (Fig. 9, e4)."""
        views = list(self._views)
        self._fuse(views[position], views[position - 1] if position > 0 else None)
        for prev, view in zip(views[position:], views[position + 1 :], strict=False):
            assert prev.command is not None  # every viewpoint but the newest has left by command
            view.predicted(*self._predict(prev, prev.command))
            # later observations are only there with accept_out_of_order
            self._fuse(view, prev, count=False)

    def _count(self, name: str) -> str:
        setattr(self.counters, name, getattr(self.counters, name) + 1)
        return name
