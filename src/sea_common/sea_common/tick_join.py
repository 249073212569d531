"""The stamp join of the driver's three sensor topics into one tick: the supervisor's and the agent's, one definition.

The driver publishes /joint_states, /sea/force and /sea/joint_derivatives for each 100 Hz tick with
one header stamp (sea_common.topics; docs/architecture.md "Timing: one control tick"). A reader
acts on a tick once all three of its parts are in. No ROS here: the nodes feed stamps and values.

Where q_dot comes from: /sea/joint_derivatives, not /joint_states.velocity (the driver writes the
same number into both). The derivatives message carries the tick's llc_seq and both derivatives of
one Euler sample, and it is ours: /joint_states is the standard message that other publishers (a
real stand's joint_state_broadcaster, a bag played back) may fill without velocities, or with the
velocity of another estimator. So /joint_states gives q only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Stamps going back by more than this mean the LLC or the clock restarted: start the join afresh [ns].
CLOCK_JUMP_BACK_NS = 1_000_000_000
# Incomplete ticks kept at most (32 ticks = 320 ms at 100 Hz): a reader busy for a moment still
# completes every tick, and a part lost for good costs one tick and bounded memory.
MAX_PENDING = 32


@dataclass(frozen=True, slots=True)
class JoinedTick:
    """The sensors of one control tick, as the driver published them (one stamp for all three topics)."""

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
    q_rad: float | None = None  # from /joint_states
    force: tuple[int, float] | None = None  # llc_seq, force_n
    derivatives: tuple[int, float, float] | None = None  # llc_seq, q_dot_rad_s, q_ddot_rad_s2


class TickJoin:
    """Joins the three topics of a tick by their common header stamp; each ``add_*`` returns a tick or None.

    A tick is emitted once, as soon as its three parts are in, and ticks come out in stamp order:
    parts of a tick not newer than the newest emitted one can no longer complete and are dropped
    (``dropped_late``), as are incomplete ticks older than a completed one or pushed out of the
    ``max_pending`` window (``dropped_incomplete``). Stamps going back by more than
    ``clock_jump_back_ns`` reset the join (``resets``): the LLC or the clock restarted.
    """

    def __init__(self, max_pending: int = MAX_PENDING, clock_jump_back_ns: int = CLOCK_JUMP_BACK_NS) -> None:
        self._pending: dict[int, _Partial] = {}
        self._max_pending = max_pending
        self._clock_jump_back_ns = clock_jump_back_ns
        self._newest_ns: int | None = None  # stamp of the newest emitted tick
        self.emitted = 0
        self.dropped_late = 0
        self.dropped_incomplete = 0
        self.resets = 0

    @property
    def dropped(self) -> int:
        """Parts and ticks that never made a tick."""
        return self.dropped_late + self.dropped_incomplete

    @property
    def pending(self) -> int:
        """Incomplete ticks waiting for their other parts."""
        return len(self._pending)

    def add_joint_state(self, stamp_ns: int, q_rad: float) -> JoinedTick | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.q_rad = q_rad
        return self._complete(stamp_ns, part)

    def add_force(self, stamp_ns: int, llc_seq: int, force_n: float) -> JoinedTick | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.force = (llc_seq, force_n)
        return self._complete(stamp_ns, part)

    def add_derivatives(self, stamp_ns: int, llc_seq: int, q_dot_rad_s: float,
                        q_ddot_rad_s2: float) -> JoinedTick | None:
        part = self._part(stamp_ns)
        if part is None:
            return None
        part.derivatives = (llc_seq, q_dot_rad_s, q_ddot_rad_s2)
        return self._complete(stamp_ns, part)

    def _part(self, stamp_ns: int) -> _Partial | None:
        newest = self._newest_ns
        if newest is not None and stamp_ns <= newest:
            if stamp_ns >= newest - self._clock_jump_back_ns:
                self.dropped_late += 1
                return None
            self.dropped_incomplete += len(self._pending)
            self._pending.clear()
            self._newest_ns = None
            self.resets += 1
        part = self._pending.get(stamp_ns)
        if part is None:
            if len(self._pending) >= self._max_pending:
                del self._pending[min(self._pending)]
                self.dropped_incomplete += 1
            part = self._pending[stamp_ns] = _Partial()
        return part

    def _complete(self, stamp_ns: int, part: _Partial) -> JoinedTick | None:
        if part.q_rad is None or part.force is None or part.derivatives is None:
            return None
        del self._pending[stamp_ns]
        older = [s for s in self._pending if s < stamp_ns]
        for s in older:
            del self._pending[s]
        self.dropped_incomplete += len(older)
        self._newest_ns = stamp_ns
        self.emitted += 1
        seq, force_n = part.force
        _, q_dot, q_ddot = part.derivatives
        return JoinedTick(seq, stamp_ns, part.q_rad, q_dot, q_ddot, force_n)
