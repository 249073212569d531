"""sea_common.eta: the ETA from the recent episodes' pace, the duration formatter, the progress on /diagnostics."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_common.eta import (
    ETA_WINDOW,
    NO_ETA,
    PROGRESS_KEYS,
    STAND_TIME,
    WALL,
    EtaError,
    EtaEstimator,
    format_duration,
    progress_status,
    read_progress,
)

INTERVALS_S = st.lists(st.floats(0.5, 7200.0, allow_nan=False), min_size=1, max_size=25)


def estimator_after(intervals_s: list[float], total: int | None, first_done: int = 0,
                    window: int = ETA_WINDOW) -> EtaEstimator:
    """An estimator fed one counted episode at t = 0, then one after each interval."""
    eta = EtaEstimator(total, window)
    t_s, done = 1000.0, first_done
    eta.episode_done(done, t_s)
    for interval_s in intervals_s:
        t_s, done = t_s + interval_s, done + 1
        eta.episode_done(done, t_s)
    return eta


@pytest.mark.parametrize(("seconds", "text"), [
    (0.0, "0 s"), (0.4, "0 s"), (42.0, "42 s"), (59.4, "59 s"), (59.6, "1 min 00 s"), (245.0, "4 min 05 s"),
    (3599.4, "59 min 59 s"), (3599.6, "1 h 00 min"), (3 * 3600 + 12 * 60, "3 h 12 min"),
    (3 * 3600 + 12 * 60 + 40, "3 h 13 min"), (86_399.0, "1 d 00 h"), (33 * 3600, "1 d 09 h"),
    (30 * 86_400 + 5 * 3600, "30 d 05 h"), (math.inf, NO_ETA), (math.nan, NO_ETA),
])
def test_durations_are_written_in_two_units_at_most(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text


def test_a_negative_duration_is_refused_by_name() -> None:
    with pytest.raises(EtaError, match="seconds must be >= 0"):
        format_duration(-1.0)


@given(st.integers(1, 400), st.integers(0, 23))
def test_whole_days_and_hours_are_written_as_such(days: int, hours: int) -> None:
    assert format_duration(days * 86_400 + hours * 3600) == f"{days} d {hours:02d} h"


@given(st.integers(1, 23), st.integers(0, 59))
def test_whole_hours_and_minutes_are_written_as_such(hours: int, minutes: int) -> None:
    assert format_duration(hours * 3600 + minutes * 60) == f"{hours} h {minutes:02d} min"


@given(st.integers(1, 59), st.integers(0, 59))
def test_whole_minutes_and_seconds_are_written_as_such(minutes: int, seconds: int) -> None:
    assert format_duration(minutes * 60 + seconds) == f"{minutes} min {seconds:02d} s"


@pytest.mark.parametrize("total", [2048, None])
def test_before_two_counted_episodes_there_is_no_eta(total: int | None) -> None:
    eta = EtaEstimator(total)
    expected = f"ETA {NO_ETA}" if total else ""
    assert eta.eta_s() is None and eta.describe(WALL) == expected
    eta.episode_done(12, 500.0)
    assert eta.eta_s() is None and eta.describe(WALL) == expected
    eta.episode_done(12, 600.0)  # the same count again (an episode not learned from): still one point
    assert eta.eta_s() is None and eta.describe(WALL) == expected
    eta.episode_done(13, 640.0)
    assert (eta.eta_s() is not None) == bool(total)


@pytest.mark.parametrize("total", [None, 0])
def test_a_run_without_an_episode_limit_has_no_eta(total: int | None) -> None:
    eta = estimator_after([60.0] * 5, total)
    assert eta.total is None and eta.eta_s() is None and eta.describe(STAND_TIME) == ""
    assert eta.seconds_per_episode() == pytest.approx(60.0)  # the pace is known all the same


def test_the_eta_is_the_episodes_left_times_the_mean_interval_with_the_clock_named() -> None:
    # 12 done of 2048, 58.7 s per episode (episode, settle and the update the next start waited for).
    eta = estimator_after([58.7] * 12, 2048)
    assert eta.seconds_per_episode() == pytest.approx(58.7)
    assert eta.eta_s() == pytest.approx((2048 - 12) * 58.7)
    assert eta.describe(STAND_TIME) == "ETA 1 d 09 h (stand time)"
    assert eta.describe(WALL) == "ETA 1 d 09 h (wall)"


def test_only_the_last_window_of_intervals_counts() -> None:
    # A slow start (an hour's pause for a re-arm among 100 s episodes), then a steady 20 s pace.
    eta = estimator_after([100.0, 3600.0, 100.0] + [20.0] * ETA_WINDOW, 100)
    assert eta.seconds_per_episode() == pytest.approx(20.0)
    eta = estimator_after([100.0, 3600.0, 100.0] + [20.0] * (ETA_WINDOW - 1), 100)
    assert eta.seconds_per_episode() == pytest.approx((100.0 + 20.0 * (ETA_WINDOW - 1)) / ETA_WINDOW)


def test_the_eta_counts_down_between_episodes_and_ends_at_zero() -> None:
    eta = estimator_after([30.0, 30.0], 10)  # 2 done at t = 1060 s: 8 left x 30 s
    assert eta.eta_s(1060.0) == pytest.approx(240.0)
    assert eta.eta_s(1100.0) == pytest.approx(200.0)
    assert eta.eta_s(5000.0) == 0.0  # late, not negative
    done = estimator_after([30.0] * 10, 10)
    assert done.eta_s(9999.0) == 0.0 and done.describe(WALL) == "ETA 0 s (wall)"


def test_counts_that_skip_are_paced_per_episode_and_a_count_taken_back_starts_over() -> None:
    eta = EtaEstimator(100)
    eta.episode_done(10, 0.0)
    eta.episode_done(13, 90.0)  # three counted in 90 s (a resumed run's numbering)
    assert eta.seconds_per_episode() == pytest.approx(30.0)
    eta.episode_done(12, 120.0)  # one taken back (its bag never confirmed): the window starts again here
    assert eta.done == 12 and eta.eta_s() is None
    eta.episode_done(13, 170.0)
    assert eta.seconds_per_episode() == pytest.approx(50.0)


@settings(max_examples=200, deadline=None)
@given(INTERVALS_S, st.integers(0, 500), st.integers(1, 5000), st.integers(0, 5000))
def test_more_episodes_left_never_means_less_time_left(intervals_s: list[float], first_done: int, total: int,
                                                       more: int) -> None:
    short = estimator_after(intervals_s, total, first_done)
    long = estimator_after(intervals_s, total + more, first_done)
    assert long.eta_s() >= short.eta_s() >= 0.0
    now_s = 1000.0 + sum(intervals_s) + 17.0
    assert long.eta_s(now_s) >= short.eta_s(now_s) >= 0.0


@settings(max_examples=100, deadline=None)
@given(INTERVALS_S, st.integers(0, 500), st.integers(1, 5000), st.floats(0.0, 1e6))
def test_the_eta_never_grows_while_no_episode_ends(intervals_s: list[float], first_done: int, total: int,
                                                   later_s: float) -> None:
    eta = estimator_after(intervals_s, total, first_done)
    now_s = 1000.0 + sum(intervals_s)
    assert 0.0 <= eta.eta_s(now_s + later_s) <= eta.eta_s(now_s)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"total": -1}, "total must be >= 0"), ({"total": 10, "window": 0}, "window must be >= 1"),
])
def test_bad_arguments_are_refused_by_name(kwargs: dict, message: str) -> None:
    with pytest.raises(EtaError, match=message):
        EtaEstimator(**kwargs)
    with pytest.raises(EtaError, match="t_s must be finite"):
        EtaEstimator(10).episode_done(1, math.nan)


def test_the_progress_entry_round_trips_through_diagnostics_values() -> None:
    eta = estimator_after([58.7] * 12, 2048)
    status = progress_status("trainer: progress", "run-7", 12, eta, STAND_TIME)
    values = {kv.key: kv.value for kv in status.values}
    assert [kv.key for kv in status.values] == list(PROGRESS_KEYS)
    assert status.name == "trainer: progress" and status.hardware_id == "sea"
    assert status.message == "12/2048 episodes, ETA 1 d 09 h (stand time)"
    assert read_progress(values) == {"run_id": "run-7", "done": 12, "total": 2048, "eta": "1 d 09 h",
                                     "eta_s": pytest.approx((2048 - 12) * 58.7, abs=0.5), "clock": STAND_TIME}
    early = read_progress({kv.key: kv.value for kv in progress_status("t", "r", 0, EtaEstimator(5), WALL).values})
    assert early == {"run_id": "r", "done": 0, "total": 5, "eta": NO_ETA, "eta_s": None, "clock": WALL}


def test_other_diagnostics_entries_are_not_progress() -> None:
    assert read_progress({"ticks": "100", "misses": "0"}) is None
    assert read_progress({}) is None
