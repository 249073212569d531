"""sea_common.latency and .deadline: percentiles in flat memory, deadline misses per window and in total."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sea_common.deadline import AnswerTimer, DeadlineMonitor, StartupBacklog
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


@given(st.lists(st.lists(st.floats(min_value=0.0, max_value=0.2), max_size=50), min_size=1, max_size=6))
def test_the_totals_cover_every_window_since_start(windows: list[list[float]]) -> None:
    """A night's figures from the reports alone: the total percentiles and max are over all windows."""
    monitor = DeadlineMonitor(0.03)
    everything: list[float] = []
    for window in windows:
        for x in window:
            monitor.add(x)
        everything += window
        report = monitor.report()
    assert report.total_ticks == len(everything)
    if not everything:
        assert math.isnan(report.total_max_ms) and math.isnan(report.total_p99_ms)
        return
    assert report.total_max_ms == pytest.approx(max(everything) * 1e3)
    reference = LatencyStats()
    for x in everything:
        reference.add(x)
    assert report.total_p99_ms == pytest.approx(reference.percentile_s(99) * 1e3)
    assert report.total_p50_ms <= report.total_p99_ms <= report.total_max_ms + 1e-9
    assert report.values()["total_latency_max_ms"] == report.total_max_ms


@given(st.lists(st.one_of(st.floats(min_value=-1.0, max_value=10.0), st.just(math.nan)), max_size=120),
       st.integers(min_value=0, max_value=60))
def test_the_startup_backlog_skips_only_old_ticks_before_the_first_answer_and_never_too_many(
        ages_s: list[float], max_skips: int) -> None:
    backlog = StartupBacklog(backlog_age_s=0.02, max_skips=max_skips)
    skipped = [backlog.skip(age) for age in ages_s]
    assert sum(skipped) <= max_skips
    answered = [i for i, s in enumerate(skipped) if not s]
    if answered:
        first = answered[0]
        assert all(ages_s[i] > 0.02 for i in range(first))  # only stale ticks before it
        assert not any(skipped[first:])  # after the first answer: every tick answered
    else:
        assert all(age > 0.02 for age in ages_s) and len(ages_s) <= max_skips


def test_a_fresh_first_tick_is_answered_and_a_backlog_is_not() -> None:
    backlog = StartupBacklog()
    assert [backlog.skip(a) for a in (0.1, 0.09, 0.08, 0.005, 0.5)] == [True, True, True, False, False]


def test_the_answer_timer_times_late_and_early_answers_and_forgets_old_ticks() -> None:
    timer = AnswerTimer(DeadlineMonitor(0.03), kept=4)
    for seq in range(10):
        timer.tick(seq, 1.0 + 0.01 * seq)
    timer.answer(9, 1.092)  # 2 ms after tick 9
    timer.answer(7, 1.110)  # 40 ms after tick 7: kept, a miss
    timer.answer(2, 1.200)  # tick 2 is beyond the newest 4: held as early, never timed
    timer.answer(11, 1.112)  # before tick 11 (stamp 1.11): 2 ms once it comes
    timer.tick(10, 1.10)
    timer.tick(11, 1.11)
    report = timer.monitor.report()
    assert report.ticks == 3 and report.misses == 1
    assert report.max_ms == pytest.approx(40.0)
