"""Seeded message faults for reliability tests: drop, delay, duplicate, reorder, NaN (no ROS).

The ``fault_relay`` node (:mod:`viewplan_ros.nodes.fault_relay_node`) sits between the detector and
the localizer and asks a :class:`FaultInjector` what to do with each detection batch. Every
batch gets exactly one fate, drawn in this order from one seeded generator:

* ``drop`` (probability): never forwarded;
* ``nan`` (probability): forwarded at once with one field of one point set to NaN (a batch
  without points cannot carry a NaN and is forwarded unchanged, counted ``passed``);
* ``dup`` (probability): forwarded twice at once;
* ``reorder`` (probability): held back and forwarded right after the next batch that is sent
  at once (or, if none comes, ``max(1, delay)`` cycles later), so the two reach the reader
  swapped;
* ``delay_prob`` (probability, used when ``delay`` >= 1): held for ``d`` cycles, ``d`` drawn
  uniformly from 1..``delay``, then forwarded;
* otherwise ``passed``: forwarded at once.

One fate per batch keeps the accounting exact: every forwarded copy is one message the reader
must count once, and the number of NaN batches the reader rejects must equal ``nan``.
:meth:`FaultInjector.counters` reports ``received``, each fate, ``forwarded`` (copies sent,
duplicates included) and ``held`` (delayed or reordered batches not yet sent).

A spec is written ``drop=0.3,delay=2,delay_prob=0.3,dup=0.1,reorder=0.1,nan=0.05``
(:func:`parse_spec`); keys left out are 0 (``delay_prob`` defaults to 0.3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Generic, TypeVar

import numpy as np

T = TypeVar('T')

FATES = ('dropped', 'nan', 'duplicated', 'reordered', 'delayed', 'passed')


@dataclass(frozen=True)
class FaultSpec:
    """Fault probabilities per batch and the longest delay in cycles."""

    drop: float = 0.0
    delay: int = 0  # longest delay [cycles]; 0: no delays
    delay_prob: float = 0.3
    dup: float = 0.0
    reorder: float = 0.0
    nan: float = 0.0

    def __post_init__(self) -> None:
        for name in ('drop', 'delay_prob', 'dup', 'reorder', 'nan'):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f'{name}: a probability must lie in [0, 1], got {v!r}')
        if not (isinstance(self.delay, int) and 0 <= self.delay <= 100):
            raise ValueError(f'delay: cycles must be an integer in 0..100, got {self.delay!r}')
        total = self.drop + self.nan + self.dup + self.reorder
        if total > 1.0 + 1e-12:
            raise ValueError(
                f'drop + nan + dup + reorder must not exceed 1 (one fate per batch), got {total:g}'
            )

    @property
    def active(self) -> bool:
        """Whether any fault can happen."""
        return any((self.drop, self.nan, self.dup, self.reorder)) or (
            self.delay > 0 and self.delay_prob > 0
        )

    def as_text(self) -> str:
        """The spec as ``key=value,...`` (every key), parseable by :func:`parse_spec`."""
        return ','.join(f'{f.name}={getattr(self, f.name)!r}' for f in fields(self))


def parse_spec(text: str) -> FaultSpec:
    """``drop=0.3,delay=2,...`` -> :class:`FaultSpec`; ValueError names the bad item."""
    known = {f.name: f.type for f in fields(FaultSpec)}
    values: dict[str, float | int] = {}
    for item in (t.strip() for t in text.split(',')):
        if not item:
            continue
        key, sep, raw = item.partition('=')
        key = key.strip()
        if not sep:
            raise ValueError(f'{item!r}: expected KEY=VALUE')
        if key not in known:
            raise ValueError(f'{key!r}: unknown fault (expected one of {", ".join(known)})')
        if key in values:
            raise ValueError(f'{key!r}: given twice')
        try:
            values[key] = int(raw) if key == 'delay' else float(raw)
        except ValueError:
            kind = 'an integer' if key == 'delay' else 'a number'
            raise ValueError(f'{key}={raw.strip()!r}: expected {kind}') from None
    return FaultSpec(**values)  # type: ignore[arg-type]  # keys and types from fields(FaultSpec)


@dataclass
class _Held(Generic[T]):
    item: T
    release: float  # time [s] at which it is sent at the latest
    after_next: bool  # reorder: sent right after the next batch


@dataclass
class FaultInjector(Generic[T]):
    """Decides each batch's fate; holds delayed and reordered batches until they are due.

    ``cycle_time`` converts delays in cycles into seconds of the caller's clock. ``corrupt``
    makes the NaN variant of an item (given the generator), or returns None when the item has
    nothing to corrupt (no points).
    """

    spec: FaultSpec
    cycle_time: float
    seed: int = 0
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_time) and self.cycle_time > 0):
            raise ValueError(f'cycle_time must be positive, got {self.cycle_time!r}')
        self.rng = np.random.default_rng(self.seed)
        self.counts = {'received': 0, **dict.fromkeys(FATES, 0), 'forwarded': 0}
        self._held: list[_Held[T]] = []

    def on_message(
        self,
        item: T,
        now: float,
        corrupt: Callable[[T, np.random.Generator], T | None] | None = None,
    ) -> list[T]:
        """A batch arrived at ``now``: the items to send now, in order."""
        self.counts['received'] += 1
        s = self.spec
        r = float(self.rng.random())
        out: list[T] = []
        if r < s.drop:
            self.counts['dropped'] += 1
        elif r < s.drop + s.nan:
            bad = corrupt(item, self.rng) if corrupt is not None else None
            if bad is None:
                self.counts['passed'] += 1
                out.append(item)
            else:
                self.counts['nan'] += 1
                out.append(bad)
        elif r < s.drop + s.nan + s.dup:
            self.counts['duplicated'] += 1
            out += [item, item]
        elif r < s.drop + s.nan + s.dup + s.reorder:
            self.counts['reordered'] += 1
            wait = max(1, s.delay) * self.cycle_time
            # sent after the next batch (below, on its arrival), or after `wait` at the latest
            self._held.append(_Held(item, now + wait, after_next=True))
            return self.tick(now)
        elif s.delay > 0 and float(self.rng.random()) < s.delay_prob:
            self.counts['delayed'] += 1
            cycles = int(self.rng.integers(1, s.delay + 1))
            self._held.append(_Held(item, now + cycles * self.cycle_time, after_next=False))
        else:
            self.counts['passed'] += 1
            out.append(item)
        if out:
            # batches held for reordering go right after the first batch sent after them
            waiting = [h for h in self._held if h.after_next]
            for h in waiting:
                self._held.remove(h)
            out += [h.item for h in waiting]
        out += self.due(now)
        self.counts['forwarded'] += len(out)
        return out

    def due(self, now: float) -> list[T]:
        """Held items whose time has come, oldest release first (not counted: see :meth:`tick`)."""
        ready = [h for h in self._held if h.release <= now]
        for h in ready:
            self._held.remove(h)
        return [h.item for h in sorted(ready, key=lambda h: h.release)]

    def tick(self, now: float) -> list[T]:
        """The held items due at ``now``, counted as forwarded."""
        out = self.due(now)
        self.counts['forwarded'] += len(out)
        return out

    def counters(self) -> dict[str, int]:
        """Every counter: ``received``, each fate, ``forwarded`` and ``held``."""
        return {**self.counts, 'held': len(self._held)}


def with_nan(
    data: bytes,
    points: int,
    point_step: int,
    offsets: dict[str, tuple[int, str]],
    rng: np.random.Generator,
) -> tuple[bytes, int, str] | None:
    """A copy of packed point records with one float field of one point set to NaN.

    ``offsets`` maps each float field that may be corrupted to ``(offset, numpy dtype)`` (e.g.
    ``'<f8'``). Returns ``(data, point index, field)``, or None without points or fields.
    """
    if points <= 0 or not offsets or len(data) < points * point_step:
        return None
    index = int(rng.integers(points))
    name = sorted(offsets)[int(rng.integers(len(offsets)))]
    offset, dtype = offsets[name]
    buf = bytearray(data)
    start = index * point_step + offset
    nan = np.array([np.nan], dtype=dtype).tobytes()
    buf[start : start + len(nan)] = nan
    return bytes(buf), index, name
