"""A control loop's answer deadline: how long each tick took to be answered, and how often too long."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sea_common.latency import LatencyStats


@dataclass(frozen=True)
class DeadlineReport:
    """A window of ticks, for /diagnostics."""

    ticks: int
    misses: int  # answered later than the deadline
    p50_ms: float
    p99_ms: float
    max_ms: float
    total_ticks: int  # since start
    total_misses: int


class DeadlineMonitor:
    """Tick stamp -> answer latency, per reporting window and in total.

    The latency is the time from the tick's stamp (the driver's arrival time of the LLC datagram: ROS
    time, the wall clock on a stand) to the answer leaving the node. A tick answered later than
    ``deadline_s`` is a miss: the supervisor declares the agent stale after 30 ms of unanswered ticks,
    so a miss is the warning before a STALE. Non-finite or negative latencies (a clock jump, a stamp
    from another clock) count as neither.
    """

    def __init__(self, deadline_s: float) -> None:
        if not (math.isfinite(deadline_s) and deadline_s > 0.0):
            raise ValueError(f"deadline must be a positive number of seconds, got {deadline_s!r}")
        self.deadline_s = deadline_s
        self._window = LatencyStats()
        self._window_misses = 0
        self.total_ticks = 0
        self.total_misses = 0

    def add(self, latency_s: float) -> bool:
        """Record one answered tick; True when it missed the deadline."""
        if not (math.isfinite(latency_s) and latency_s >= 0.0):
            return False
        self._window.add(latency_s)
        self.total_ticks += 1
        missed = latency_s > self.deadline_s
        if missed:
            self._window_misses += 1
            self.total_misses += 1
        return missed

    def report(self) -> DeadlineReport:
        """The window since the last report (then a new window begins)."""
        w = self._window
        out = DeadlineReport(w.count, self._window_misses, w.percentile_s(50) * 1e3, w.percentile_s(99) * 1e3,
                             w.max_s * 1e3 if w.count else math.nan, self.total_ticks, self.total_misses)
        self._window = LatencyStats()
        self._window_misses = 0
        return out
