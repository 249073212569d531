"""Latency statistics with flat memory: the driver's datagram turnaround, the agent's answer to each tick."""

from __future__ import annotations

import math


class LatencyStats:
    """Latencies in a fixed histogram (50 us bins to 100 ms), so memory stays flat over a night."""

    BIN_S = 50e-6
    N_BINS = 2000  # 0 .. 100 ms; beyond goes to the last bin (and max is kept exactly)

    def __init__(self) -> None:
        self._hist = [0] * self.N_BINS
        self.count = 0
        self.max_s = 0.0
        self.sum_s = 0.0

    def add(self, latency_s: float) -> None:
        index = min(int(max(latency_s, 0.0) / self.BIN_S), self.N_BINS - 1)
        self._hist[index] += 1
        self.count += 1
        self.sum_s += latency_s
        self.max_s = max(self.max_s, latency_s)

    def percentile_s(self, pct: float) -> float:
        """Upper edge of the bin holding the pct-th percentile (NaN when empty)."""
        if self.count == 0:
            return math.nan
        rank = math.ceil(pct / 100.0 * self.count)
        seen = 0
        for index, n in enumerate(self._hist):
            seen += n
            if seen >= rank:
                return min((index + 1) * self.BIN_S, self.max_s)
        return self.max_s

    def summary_ms(self) -> dict[str, float]:
        mean = self.sum_s / self.count if self.count else math.nan
        return {
            "count": float(self.count),
            "mean_ms": mean * 1e3,
            "p50_ms": self.percentile_s(50) * 1e3,
            "p99_ms": self.percentile_s(99) * 1e3,
            "max_ms": self.max_s * 1e3 if self.count else math.nan,
        }
