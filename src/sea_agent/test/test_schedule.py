"""sea_agent.ppo.schedule: the paper's piecewise-linear learning-rate decay over episodes."""

import itertools

import pytest

from sea_agent.config import PPOConfig
from sea_agent.ppo.schedule import LrSchedule


@pytest.mark.parametrize("episode, lr", [
    (0, 5e-5),
    (640, 2.75e-5),  # half way from 5e-5 to 5e-6
    (1280, 5e-6),
    (1664, 2.55e-6),  # half way from 5e-6 to 1e-7
    (2048, 1e-7),
    (5000, 1e-7),  # held after the last knot
])
def test_paper_schedule(episode, lr):
    assert LrSchedule.from_config(PPOConfig())(episode) == pytest.approx(lr, rel=1e-12)


def test_monotone_and_continuous():
    s = LrSchedule.from_config(PPOConfig())
    values = [s(e) for e in range(0, 2100)]
    assert all(b <= a for a, b in itertools.pairwise(values))
    assert s(1279.999) == pytest.approx(s(1280), rel=1e-4)  # slope 3.5e-8 per episode


def test_before_the_first_knot_and_one_knot():
    assert LrSchedule([(10, 1e-3), (20, 0.0)])(0) == 1e-3
    assert LrSchedule([(0, 3e-4)])(123) == 3e-4


@pytest.mark.parametrize("knots", [[], [(0, 1e-3), (0, 1e-4)], [(5, 1e-3), (2, 1e-4)], [(0, -1.0)],
                                   [(0, float("nan"))]])
def test_bad_knots(knots):
    with pytest.raises(ValueError):
        LrSchedule(knots)
