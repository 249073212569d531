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
    total_p50_ms: float  # since start, from the same 50 us histogram
    total_p99_ms: float
    total_max_ms: float

    def values(self) -> dict[str, int | float]:
        """The figures by name, as /diagnostics carries them (key: value)."""
        return {"ticks": self.ticks, "deadline_misses": self.misses, "latency_p50_ms": self.p50_ms,
                "latency_p99_ms": self.p99_ms, "latency_max_ms": self.max_ms, "total_ticks": self.total_ticks,
                "total_deadline_misses": self.total_misses, "total_latency_p50_ms": self.total_p50_ms,
                "total_latency_p99_ms": self.total_p99_ms, "total_latency_max_ms": self.total_max_ms}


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
        self._total = LatencyStats()  # a whole night's percentiles in the same flat histogram
        self.total_ticks = 0
        self.total_misses = 0

    def add(self, latency_s: float) -> bool:
        """Record one answered tick; True when it missed the deadline."""
        if not (math.isfinite(latency_s) and latency_s >= 0.0):
            return False
        self._window.add(latency_s)
        self._total.add(latency_s)
        self.total_ticks += 1
        missed = latency_s > self.deadline_s
        if missed:
            self._window_misses += 1
            self.total_misses += 1
        return missed

    def report(self) -> DeadlineReport:
        """The window since the last report (then a new window begins)."""
        w, t = self._window, self._total
        out = DeadlineReport(w.count, self._window_misses, w.percentile_s(50) * 1e3, w.percentile_s(99) * 1e3,
                             w.max_s * 1e3 if w.count else math.nan, self.total_ticks, self.total_misses,
                             t.percentile_s(50) * 1e3, t.percentile_s(99) * 1e3,
                             t.max_s * 1e3 if t.count else math.nan)
        self._window = LatencyStats()
        self._window_misses = 0
        return out


class AnswerTimer:
    """Times answers heard by a node other than the answering one: the answered tick's stamp to the answer's
    arrival here, into a DeadlineMonitor. Keeps the stamps of the newest ``kept`` ticks (a late answer
    names an older one), and times an answer heard before its tick when the tick comes.
    """

    def __init__(self, monitor: DeadlineMonitor, kept: int = 16) -> None:
        self.monitor = monitor
        self._kept = kept
        self._stamps_s: dict[int, float] = {}  # llc_seq -> tick stamp
        self._early_s: dict[int, float] = {}  # llc_seq -> arrival of an answer heard before its tick

    def tick(self, llc_seq: int, stamp_s: float) -> None:
        self._keep(self._stamps_s, llc_seq, stamp_s)
        early_s = self._early_s.pop(llc_seq, None)
        if early_s is not None:
            self.monitor.add(early_s - stamp_s)

    def answer(self, llc_seq: int, now_s: float) -> None:
        stamp_s = self._stamps_s.get(llc_seq)
        if stamp_s is None:
            self._keep(self._early_s, llc_seq, now_s)
        else:
            self.monitor.add(now_s - stamp_s)

    def _keep(self, table: dict[int, float], llc_seq: int, value_s: float) -> None:
        table[llc_seq] = value_s
        while len(table) > self._kept:
            del table[next(iter(table))]  # the oldest (dicts keep insertion order)


class StartupBacklog:
    """Which ticks of a control loop's start to leave unanswered: the backlog that queued while it warmed up.

    A node's first ticks queue while its process warms up (first callbacks, first publishes); answering
    each in turn arms the supervisor on answers 100 ms late (seen: 8 at every start of the trainer). A tick
    older than ``backlog_age_s`` when first seen is skipped (two ticks: a newer one is queued behind it),
    until the first fresh one; then never again. At most ``max_skips``, so that an agent whose clock is
    apart from the driver's still answers after a moment.
    """

    def __init__(self, backlog_age_s: float = 0.02, max_skips: int = 50) -> None:
        self.backlog_age_s = backlog_age_s
        self._skips_left = max_skips

    def skip(self, tick_age_s: float) -> bool:
        """Whether to leave this tick (``tick_age_s``: now minus its stamp) unanswered."""
        if self._skips_left <= 0:
            return False
        if tick_age_s > self.backlog_age_s:  # NaN (a stamp from nowhere) is answered
            self._skips_left -= 1
            return True
        self._skips_left = 0
        return False


def deadline_status(name: str, report: DeadlineReport, deadline_s: float, what: str = "ticks answered"):
    """A /diagnostics entry (diagnostic_msgs/DiagnosticStatus) for one report: WARN when the window missed.

    ``what`` names what was timed, for the message ("ticks answered", "agent answers heard").
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # ROS only here: the monitor is plain Python

    status = DiagnosticStatus(name=name, hardware_id="sea")
    if report.misses:
        status.level = DiagnosticStatus.WARN
        status.message = f"{report.misses} of {report.ticks} {what} later than {deadline_s * 1e3:.0f} ms"
    else:
        status.level = DiagnosticStatus.OK
        status.message = f"{report.ticks} {what} in time"
    status.values = [KeyValue(key=k, value=f"{v:.3f}" if isinstance(v, float) else str(v))
                     for k, v in report.values().items()]
    return status
