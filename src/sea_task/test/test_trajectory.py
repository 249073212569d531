"""sea_task.trajectory: the per-episode sine, the chirp, seeded draws, the evaluate option parser."""

import math

import numpy as np
import pytest

from sea_task.formulation import FormulationConfig
from sea_task.trajectory import (
    ChirpTrajectory,
    SineTrajectory,
    TrajectoryError,
    episode_seed,
    force_on_grid_n,
    parse_trajectory,
    training_trajectory,
)


def test_sine_values():
    s = SineTrajectory(0.1, 50.0)
    assert s.force_n(0.0) == 0.0
    assert s.force_n(2.5) == pytest.approx(50.0)  # quarter period
    assert s.force_n(7.5) == pytest.approx(-50.0)
    t = np.array([0.0, 2.5, 5.0])
    np.testing.assert_allclose(s.force_n(t), [0.0, 50.0, 0.0], atol=1e-9)
    assert s.label == "sine 0.10 Hz" and s.start_frequency_hz == 0.1
    assert s.frequency_at_hz(3.0) == 0.1


def test_chirp_frequency_and_phase():
    c = ChirpTrajectory(0.05, 0.35, 60.0, 50.0)
    assert c.frequency_at_hz(0.0) == pytest.approx(0.05)
    assert c.frequency_at_hz(30.0) == pytest.approx(0.20)
    assert c.frequency_at_hz(60.0) == pytest.approx(0.35)
    assert c.frequency_at_hz(90.0) == pytest.approx(0.35)  # held after the sweep
    # The phase is the integral of the frequency: 2 pi (f0 T + (f1 - f0) T / 2) at T.
    assert c.phase_rad(60.0) == pytest.approx(2 * math.pi * (0.05 * 60 + 0.15 * 60))
    # Continuous at the end of the sweep.
    assert c.force_n(60.0 - 1e-6) == pytest.approx(c.force_n(60.0 + 1e-6), abs=1e-3)
    t = np.linspace(0, 60, 6001)
    f = c.force_n(t)
    assert np.max(np.abs(f)) <= 50.0 + 1e-9 and np.max(f) > 49.9
    assert c.label == "chirp 0.05-0.35 Hz"


def test_instantaneous_frequency_matches_numerical_derivative_of_phase():
    c = ChirpTrajectory(0.05, 0.35, 60.0)
    t = np.linspace(1, 59, 50)
    dphi = (c.phase_rad(t + 1e-5) - c.phase_rad(t - 1e-5)) / 2e-5
    np.testing.assert_allclose(dphi / (2 * np.pi), c.frequency_at_hz(t), rtol=1e-6)


def test_episode_seed_is_a_pure_function():
    assert episode_seed(0, 5) == episode_seed(0, 5)
    seeds = {episode_seed(0, e) for e in range(1000)}
    assert len(seeds) == 1000
    assert episode_seed(1, 5) != episode_seed(0, 5)
    with pytest.raises(ValueError):
        episode_seed(-1, 0)


def test_training_frequencies_uniform_in_range_and_reproducible():
    f = FormulationConfig(seed=11)
    freqs = np.array([training_trajectory(f, e)[0].frequency_hz for e in range(2000)])
    assert freqs.min() >= 0.05 and freqs.max() <= 0.35
    # Uniform: each of 6 equal bins holds 1/6 of the draws within a generous tolerance.
    counts, _ = np.histogram(freqs, bins=6, range=(0.05, 0.35))
    assert np.all(np.abs(counts - 2000 / 6) < 80)
    again = [training_trajectory(f, e)[0].frequency_hz for e in range(10)]
    np.testing.assert_array_equal(freqs[:10], again)
    traj, seed = training_trajectory(f, 3)
    assert seed == episode_seed(11, 3) and traj.amplitude_n == 50.0


def test_fixed_kinds():
    traj, seed = training_trajectory(FormulationConfig(trajectory="sine", sine_frequency_hz=0.2), 9)
    assert traj == SineTrajectory(0.2, 50.0) and seed == 0
    chirp, _ = training_trajectory(FormulationConfig(trajectory="chirp", episode_seconds=30.0), 0)
    assert chirp == ChirpTrajectory(0.05, 0.35, 30.0, 50.0)


@pytest.mark.parametrize("spec, expected", [
    ("sine 0.1", SineTrajectory(0.1, 50.0)),
    (["sine", "0.35"], SineTrajectory(0.35, 50.0)),
    ("chirp", ChirpTrajectory(0.05, 0.35, 60.0, 50.0)),
    ("CHIRP", ChirpTrajectory(0.05, 0.35, 60.0, 50.0)),
])
def test_parse_trajectory(spec, expected):
    assert parse_trajectory(spec, FormulationConfig()) == expected


@pytest.mark.parametrize("spec, match", [
    ("", "empty"), ("sine", "one frequency"), ("sine fast", "not a number"), ("sine -1", "positive"),
    ("sine nan", "positive"), ("chirp 0.1", "no arguments"), ("square 1", "unknown"),
])
def test_parse_trajectory_errors(spec, match):
    with pytest.raises(TrajectoryError, match=match):
        parse_trajectory(spec, FormulationConfig())


@pytest.mark.parametrize("trajectory", [SineTrajectory(0.1, 50.0), SineTrajectory(0.3173, 42.5),
                                        ChirpTrajectory(0.05, 0.35, 60.0, 50.0), ChirpTrajectory(0.1, 0.2, 1.5, 3.0)])
def test_force_on_grid_is_force_n_point_by_point_bit_for_bit(trajectory):
    """An episode's F_d on the 10 ms grid at once equals force_n(k x dt) one point at a time (past a
    chirp's end too)."""
    grid = force_on_grid_n(trajectory, 0.01, 6000)
    assert grid.shape == (6001,) and grid[0] == trajectory.force_n(0.0)
    assert grid.tolist() == [float(trajectory.force_n(k * 0.01)) for k in range(6001)]
    assert grid.tolist() == [float(trajectory.force_n(np.int64(k) * 0.01)) for k in range(6001)]  # the env's t


def test_force_on_grid_of_any_trajectory():
    class Ramp:
        label, start_frequency_hz = "ramp", 0.0

        def force_n(self, t_s: float) -> float:
            return 10.0 * t_s

        def frequency_at_hz(self, t_s: float) -> float:
            return 0.0

    assert force_on_grid_n(Ramp(), 0.5, 4).tolist() == [0.0, 5.0, 10.0, 15.0, 20.0]


def test_sine_phase():
    s = SineTrajectory(0.25, 50.0)
    assert s.phase_rad(1.0) == 2.0 * math.pi * 0.25
    assert s.force_n(1.0) == 50.0 * math.sin(s.phase_rad(1.0))
