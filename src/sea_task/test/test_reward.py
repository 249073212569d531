"""sea_task.reward: the paper's reward and the episode metrics, whole-array and per tick."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_task.reward import MetricsAccumulator, accumulated_metrics, episode_metrics, step_reward


def test_step_reward_is_minus_squared_error_over_d():
    assert step_reward(50.0, 40.0, 1e6) == pytest.approx(-1e-4)
    assert step_reward(10.0, 10.0) == 0.0
    np.testing.assert_allclose(step_reward(np.array([0.0, 100.0]), np.array([1000.0, 0.0])), [-1.0, -0.01])
    # A full 60 s episode of zero force against a 50 N sine: sum = 6000 x 1250 / 1e6 = -7.5.
    t = np.arange(1, 6001) * 0.01
    desired = 50 * np.sin(2 * np.pi * 0.1 * t)
    assert step_reward(desired, 0 * desired).sum() == pytest.approx(-7.5, rel=1e-3)


def test_episode_metrics_by_hand():
    desired = np.array([0.0, 50.0, 0.0, -50.0])
    measured = np.array([10.0, 175.0, 0.0, -40.0])
    m = episode_metrics(desired, measured, amplitude_n=50.0)
    assert m.steps == 4
    assert m.mae_n == pytest.approx((10 + 125 + 0 + 10) / 4)
    assert m.rmse_n == pytest.approx(math.sqrt((100 + 125**2 + 0 + 100) / 4))
    assert m.reward_sum == pytest.approx(-(100 + 125**2 + 100) / 1e6)
    assert m.max_overshoot_pct == pytest.approx(250.0)  # the paper's "250 %": a 175 N peak on 50 N
    assert m.max_abs_force_n == 175.0


def test_no_overshoot_inside_the_amplitude():
    m = episode_metrics(np.array([50.0, -50.0]), np.array([49.0, -20.0]), amplitude_n=50.0)
    assert m.max_overshoot_pct == 0.0


def test_empty_and_mismatched():
    assert episode_metrics(np.array([]), np.array([]), 50.0).steps == 0
    with pytest.raises(ValueError, match="differ in length"):
        episode_metrics(np.zeros(3), np.zeros(4), 50.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)), min_size=1, max_size=80))
def test_accumulator_equals_array_metrics(pairs):
    acc = MetricsAccumulator(50.0, 1e6)
    rewards = [acc.add(d, f) for d, f in pairs]
    d = np.array([p[0] for p in pairs])
    f = np.array([p[1] for p in pairs])
    a, b = acc.result(), episode_metrics(d, f, 50.0, 1e6)
    assert a.steps == b.steps
    for name in ("reward_sum", "mae_n", "rmse_n", "max_overshoot_pct", "max_abs_force_n"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-9, abs=1e-9), name
    np.testing.assert_allclose(rewards, step_reward(d, f, 1e6), rtol=1e-12)


def test_accumulator_reset_and_bad_input():
    acc = MetricsAccumulator(50.0)
    acc.add(0.0, 10.0)
    acc.reset()
    assert acc.steps == 0 and math.isnan(acc.result().mae_n)
    with pytest.raises(ValueError, match="non-finite"):
        acc.add(float("nan"), 0.0)
    assert acc.steps == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)), max_size=120),
       st.floats(1.0, 100.0), st.floats(1.0, 1e7))
def test_accumulated_metrics_equal_the_accumulator_bit_for_bit(pairs, amplitude_n, divisor):
    acc = MetricsAccumulator(amplitude_n, divisor)
    for d, f in pairs:
        acc.add(d, f)
    whole = accumulated_metrics(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]),
                                amplitude_n, divisor)
    # repr compares bits (-0.0 vs 0.0 too); NaN (empty episode) equals NaN there
    assert repr(whole) == repr(acc.result())


def test_accumulated_metrics_refuse_what_the_accumulator_refuses():
    with pytest.raises(ValueError, match="differ in length"):
        accumulated_metrics(np.zeros(3), np.zeros(4), 50.0)
    with pytest.raises(ValueError, match="non-finite force in metrics at step 2"):
        accumulated_metrics(np.array([0.0, 1.0, np.inf]), np.zeros(3), 50.0)
    with pytest.raises(ValueError, match="non-finite"):
        accumulated_metrics(np.zeros(2), np.array([0.0, np.nan]), 50.0)
