"""Receive-rate statistics of a topic, as `ros2 topic hz` computes and prints them (no rclpy)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

DEFAULT_WINDOW_SIZE = 10000
PRINT_PERIOD_NS = 1_000_000_000  # ros2cli prints once per second of the measuring clock


@dataclass(frozen=True)
class HzStats:
    """Statistics over the current window of inter-arrival intervals."""

    rate_hz: float
    min_s: float
    max_s: float
    std_dev_s: float
    window: int

    def format(self) -> str:
        """The two lines ros2cli prints."""
        return (f"average rate: {self.rate_hz:.3f}\n\tmin: {self.min_s:.3f}s max: {self.max_s:.3f}s "
                f"std dev: {self.std_dev_s:.5f}s window: {self.window}")


class HzMeter:
    """Inter-arrival intervals of received messages, stamped by the caller's clock at receipt.

    Like ros2cli's ROSTopicHz: a time of 0 (simulated time not started yet) is ignored, a clock
    that jumps backwards resets the window, and `report()` gives new statistics at most once per
    second of the same clock.
    """

    def __init__(self, window_size: int = DEFAULT_WINDOW_SIZE) -> None:
        """Args:
        window_size: Number of most recent intervals the statistics cover (> 0).
        """
        if window_size <= 0:
            raise ValueError(f"window_size must be a positive integer, got {window_size}")
        self.window_size = window_size
        self._intervals_ns: deque[int] = deque(maxlen=window_size)
        self._t0_ns = -1
        self._tn_ns = 0
        self._last_printed_ns = 0
        self.resets = 0

    def add(self, now_ns: int) -> str | None:
        """Record one message received at now_ns; returns a notice if the counters were reset."""
        if now_ns == 0:
            if self._intervals_ns:
                self._intervals_ns.clear()
                return "time has reset, resetting counters"
            return None
        notice = None
        if self._t0_ns < 0 or self._t0_ns > now_ns or now_ns < self._tn_ns:
            if self._t0_ns >= 0:
                self.resets += 1
                notice = "time has reset, resetting counters"
            self._t0_ns = now_ns
            self._intervals_ns.clear()
            self._last_printed_ns = 0
        else:
            self._intervals_ns.append(now_ns - self._tn_ns)
        self._tn_ns = now_ns
        return notice

    def stats(self) -> HzStats | None:
        """Statistics of the window now; None before the second message."""
        if not self._intervals_ns:
            return None
        n = len(self._intervals_ns)
        mean = sum(self._intervals_ns) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in self._intervals_ns) / n)
        return HzStats(rate_hz=1e9 / mean if mean > 0 else 0.0, min_s=min(self._intervals_ns) * 1e-9,
                       max_s=max(self._intervals_ns) * 1e-9, std_dev_s=std * 1e-9, window=n)

    def report(self) -> HzStats | None:
        """New statistics if a second (of the measuring clock) has passed since the last ones."""
        if not self._intervals_ns:
            return None
        if self._last_printed_ns == 0:
            # ros2cli waits a full second after the first intervals before the first line.
            self._last_printed_ns = self._tn_ns
            return None
        if self._tn_ns < self._last_printed_ns + PRINT_PERIOD_NS:
            return None
        self._last_printed_ns = self._tn_ns
        return self.stats()
