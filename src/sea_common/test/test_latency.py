"""sea_common.latency and .deadline: percentiles in flat memory, deadline misses per window and in total."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sea_common.deadline import DeadlineMonitor
from sea_common.latency import LatencyStats


def test_latency_percentiles() -> None:
    stats = LatencyStats()
    assert math.isnan(stats.percentile_s(50))
    for i in range(100):
        stats.add(0.001 * (i + 1))  # 1..100 ms
    assert stats.percentile_s(50) == pytest.approx(0.050, abs=1.01 * LatencyStats.BIN_S)
    assert stats.percentile_s(99) == pytest.approx(0.099, abs=1.01 * LatencyStats.BIN_S)
    assert stats.max_s == pytest.approx(0.1)


@given(st.lists(st.one_of(st.floats(min_value=-1.0, max_value=1.0), st.sampled_from([math.nan, math.inf])),
                max_size=200),
       st.floats(min_value=1e-4, max_value=0.1))
def test_deadline_counts_misses_exactly_and_windows_reset(latencies: list[float], deadline_s: float) -> None:
    monitor = DeadlineMonitor(deadline_s)
    valid = [x for x in latencies if math.isfinite(x) and x >= 0.0]
    flags = [monitor.add(x) for x in latencies]
    assert sum(flags) == sum(1 for x in valid if x > deadline_s)
    report = monitor.report()
    assert report.ticks == len(valid) == report.total_ticks
    assert report.misses == sum(flags) == report.total_misses
    if valid:
        assert report.max_ms == pytest.approx(max(valid) * 1e3)
        assert report.p50_ms <= report.p99_ms <= report.max_ms + 1e-9
    again = monitor.report()
    assert again.ticks == 0 and again.misses == 0 and again.total_ticks == len(valid)


@pytest.mark.parametrize("bad", [0.0, -0.01, math.nan, math.inf])
def test_a_bad_deadline_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="deadline"):
        DeadlineMonitor(bad)
