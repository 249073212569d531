"""Assemble the agent's observation from the driver's three sensor topics, matched by stamp."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SensorSample:
    """One control tick of sensor data, as the driver published it (one stamp for all three topics)."""

    llc_seq: int
    stamp_ns: int
    q_rad: float
    q_dot_rad_s: float
    q_ddot_rad_s2: float
    force_n: float

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.q_rad, self.q_dot_rad_s, self.q_ddot_rad_s2, self.force_n))


@dataclass
class _Partial:
    joint: tuple[float, float] | None = None  # q_rad, q_dot_rad_s from /joint_states
    force: tuple[int, float] | None = None  # llc_seq, force_n
    derivatives: tuple[int, float] | None = None  # llc_seq, q_ddot_rad_s2


class ObservationAssembler:
    """Matches /joint_states, the force topic and the derivatives topic by header stamp.

    A sample is emitted once, as soon as its three parts are in. Parts older than the
    newest emitted sample can no longer complete and are dropped (counted), so a lost
    message costs one tick, never a stall or unbounded memory.
    """

    def __init__(self, max_pending: int = 32) -> None:
        self._pending: dict[int, _Partial] = {}
        self._max_pending = max_pending
        self._last_emitted_ns = -1
        self.emitted = 0
        self.dropped_incomplete = 0
        self.dropped_late = 0

    def add_joint_state(self, stamp_ns: int, q_rad: float, q_dot_rad_s: float) -> SensorSample | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.joint = (q_rad, q_dot_rad_s)
        return self._complete(stamp_ns, part)

    def add_force(self, stamp_ns: int, llc_seq: int, force_n: float) -> SensorSample | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.force = (llc_seq, force_n)
        return self._complete(stamp_ns, part)

    def add_derivatives(self, stamp_ns: int, llc_seq: int, q_ddot_rad_s2: float) -> SensorSample | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.derivatives = (llc_seq, q_ddot_rad_s2)
        return self._complete(stamp_ns, part)

    def _part(self, stamp_ns: int) -> _Partial | None:
        if stamp_ns <= self._last_emitted_ns:
            self.dropped_late += 1
            return None
        part = self._pending.get(stamp_ns)
        if part is None:
            if len(self._pending) >= self._max_pending:
                oldest = min(self._pending)
                del self._pending[oldest]
                self.dropped_incomplete += 1
            part = self._pending[stamp_ns] = _Partial()
        return part

    def _complete(self, stamp_ns: int, part: _Partial) -> SensorSample | None:
        if part.joint is None or part.force is None or part.derivatives is None:
            return None
        del self._pending[stamp_ns]
        stale = [s for s in self._pending if s < stamp_ns]
        for s in stale:
            del self._pending[s]
        self.dropped_incomplete += len(stale)
        self._last_emitted_ns = stamp_ns
        self.emitted += 1
        q_rad, q_dot_rad_s = part.joint
        seq, force_n = part.force
        _, q_ddot = part.derivatives
        return SensorSample(seq, stamp_ns, q_rad, q_dot_rad_s, q_ddot, force_n)
