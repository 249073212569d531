"""Desired-force trajectories F_d(t): the per-episode random sine of training and the evaluation chirp.

API:

- ``Trajectory`` (protocol): ``force_n(t_s)`` (float or numpy array of seconds since the episode
  start -> newtons), ``frequency_at_hz(t_s)`` (instantaneous frequency), ``label`` ("sine 0.10 Hz"),
  ``start_frequency_hz`` (for EpisodeEvent.frequency_hz).
- ``SineTrajectory(frequency_hz, amplitude_n)``: F_d = A sin(2 pi f t) (starts at 0 N, the rest
  state).
- ``ChirpTrajectory(start_hz, end_hz, duration_s, amplitude_n)``: linear chirp,
  F_d = A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))); the frequency is held at f1 after T.
- ``force_on_grid_n(trajectory, dt_s, steps)``: F_d at t = k dt_s for k = 0..steps as one array, bit
  for bit what ``force_n(k * dt_s)`` gives point by point (an episode's F_d on the control grid).
- ``episode_seed(run_seed, episode)``: the uint32 seed of an episode's draw, a pure function of
  (run seed, episode index), so a resumed run draws exactly what the original would have.
- ``training_trajectory(formulation, episode)``: the episode's F_d as the formulation says
  (random_sine: frequency uniform in [freq_min_hz, freq_max_hz] from ``episode_seed``).
- ``parse_trajectory("sine 0.1" | "chirp", formulation)``: the evaluate node's ``--trajectory``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sea_task.formulation import FormulationConfig


class TrajectoryError(ValueError):
    """A trajectory specification is malformed; the message says what is accepted."""


@runtime_checkable
class Trajectory(Protocol):
    """A desired force as a function of time since the episode start."""

    @property
    def label(self) -> str:
        """Human-readable name, e.g. "sine 0.10 Hz"."""
        ...

    @property
    def start_frequency_hz(self) -> float:
        """Frequency at t = 0 [Hz]."""
        ...

    def force_n(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Desired force [N] at t_s seconds."""
        ...

    def frequency_at_hz(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Instantaneous frequency [Hz] at t_s seconds."""
        ...


@dataclass(frozen=True)
class SineTrajectory:
    """F_d(t) = amplitude_n sin(2 pi frequency_hz t)."""

    frequency_hz: float
    amplitude_n: float = 50.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0.0):
            raise TrajectoryError(f"sine frequency must be a positive finite number of Hz, got "
                                  f"{self.frequency_hz!r}")
        if not (math.isfinite(self.amplitude_n) and self.amplitude_n >= 0.0):
            raise TrajectoryError(f"amplitude must be finite and >= 0 N, got {self.amplitude_n!r}")

    @property
    def label(self) -> str:
        return f"sine {self.frequency_hz:.2f} Hz"

    @property
    def start_frequency_hz(self) -> float:
        return self.frequency_hz

    def phase_rad(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """2 pi f t."""
        return 2.0 * math.pi * self.frequency_hz * t_s

    def force_n(self, t_s: float | np.ndarray) -> float | np.ndarray:
        phase = self.phase_rad(t_s)
        if isinstance(phase, np.ndarray):
            return self.amplitude_n * np.sin(phase)
        return self.amplitude_n * math.sin(phase)

    def frequency_at_hz(self, t_s: float | np.ndarray) -> float | np.ndarray:
        if isinstance(t_s, np.ndarray):
            return np.full(t_s.shape, self.frequency_hz)
        return self.frequency_hz


@dataclass(frozen=True)
class ChirpTrajectory:
    """Linear chirp from start_hz to end_hz over duration_s, then held at end_hz."""

    start_hz: float = 0.05
    end_hz: float = 0.35
    duration_s: float = 60.0
    amplitude_n: float = 50.0

    def __post_init__(self) -> None:
        for name in ("start_hz", "end_hz", "duration_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise TrajectoryError(f"chirp {name} must be positive and finite, got {value!r}")
        if not (math.isfinite(self.amplitude_n) and self.amplitude_n >= 0.0):
            raise TrajectoryError(f"amplitude must be finite and >= 0 N, got {self.amplitude_n!r}")

    @property
    def label(self) -> str:
        return f"chirp {self.start_hz:.2f}-{self.end_hz:.2f} Hz"

    @property
    def start_frequency_hz(self) -> float:
        return self.start_hz

    @property
    def _rate_hz_s(self) -> float:
        return (self.end_hz - self.start_hz) / self.duration_s

    def phase_rad(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """2 pi times the integral of the frequency; continuous at duration_s."""
        t = np.asarray(t_s, dtype=float)
        tc = np.minimum(t, self.duration_s)
        cycles = self.start_hz * tc + 0.5 * self._rate_hz_s * tc * tc
        cycles = cycles + self.end_hz * np.maximum(t - self.duration_s, 0.0)
        out = 2.0 * np.pi * cycles
        return out if isinstance(t_s, np.ndarray) else float(out)

    def force_n(self, t_s: float | np.ndarray) -> float | np.ndarray:
        phase = self.phase_rad(t_s)
        if isinstance(phase, np.ndarray):
            return self.amplitude_n * np.sin(phase)
        return self.amplitude_n * math.sin(phase)

    def frequency_at_hz(self, t_s: float | np.ndarray) -> float | np.ndarray:
        t = np.asarray(t_s, dtype=float)
        f = self.start_hz + self._rate_hz_s * np.clip(t, 0.0, self.duration_s)
        return f if isinstance(t_s, np.ndarray) else float(f)


def force_on_grid_n(trajectory: Trajectory, dt_s: float, steps: int) -> np.ndarray:
    """F_d at t = k dt_s for k = 0..steps (steps + 1 values), equal bit for bit to ``force_n(k * dt_s)``.

    The phases come from numpy (the same IEEE operations, element by element, as for one point) and
    the sines from ``math.sin``: numpy's own sin may differ from the C library's in the last bit, and
    F_d must be the one the point-by-point path gives. A trajectory without ``phase_rad`` and
    ``amplitude_n`` is evaluated point by point.
    """
    t_s = np.arange(steps + 1) * dt_s
    phase_rad = getattr(trajectory, "phase_rad", None)
    amplitude_n = getattr(trajectory, "amplitude_n", None)
    if phase_rad is None or amplitude_n is None:
        return np.array([float(trajectory.force_n(float(t))) for t in t_s])
    return amplitude_n * np.fromiter(map(math.sin, phase_rad(t_s)), np.float64, steps + 1)


def episode_seed(run_seed: int, episode: int) -> int:
    """uint32 seed of episode ``episode``'s trajectory draw, from (run seed, episode index) only."""
    if run_seed < 0 or episode < 0:
        raise ValueError(f"seed and episode must be >= 0, got {run_seed}, {episode}")
    return int(np.random.SeedSequence([run_seed, episode, 0x5EA]).generate_state(1, dtype=np.uint32)[0])


def draw_frequency_hz(formulation: FormulationConfig, seed: int) -> float:
    """Frequency uniform in [freq_min_hz, freq_max_hz] from a uint32 seed."""
    rng = np.random.default_rng(seed)
    return float(rng.uniform(formulation.freq_min_hz, formulation.freq_max_hz))


def training_trajectory(formulation: FormulationConfig, episode: int) -> tuple[SineTrajectory |
                                                                              ChirpTrajectory, int]:
    """The F_d of a training episode and the seed it was drawn from (0 when nothing is drawn)."""
    amp = formulation.force_amplitude_n
    if formulation.trajectory == "random_sine":
        seed = episode_seed(formulation.seed, episode)
        return SineTrajectory(draw_frequency_hz(formulation, seed), amp), seed
    if formulation.trajectory == "sine":
        return SineTrajectory(formulation.sine_frequency_hz, amp), 0
    if formulation.trajectory == "chirp":
        return chirp_for(formulation), 0
    raise TrajectoryError(f"unknown trajectory kind {formulation.trajectory!r}")


def chirp_for(formulation: FormulationConfig, duration_s: float | None = None) -> ChirpTrajectory:
    """The paper's evaluation chirp with the formulation's amplitude, over one episode by default."""
    return ChirpTrajectory(formulation.chirp_start_hz, formulation.chirp_end_hz,
                           duration_s if duration_s is not None else formulation.episode_seconds,
                           formulation.force_amplitude_n)


def parse_trajectory(spec: str | Sequence[str], formulation: FormulationConfig,
                     duration_s: float | None = None) -> SineTrajectory | ChirpTrajectory:
    """``"sine 0.1"`` / ``["sine", "0.1"]`` / ``"chirp"`` -> a trajectory with the formulation's amplitude."""
    words = spec.split() if isinstance(spec, str) else [str(w) for w in spec]
    if not words:
        raise TrajectoryError("empty trajectory: use 'sine FREQ_HZ' or 'chirp'")
    kind = words[0].lower()
    if kind == "sine":
        if len(words) != 2:
            raise TrajectoryError(f"'sine' takes one frequency in Hz, e.g. 'sine 0.1'; "
                                  f"got {' '.join(words)!r}")
        try:
            freq = float(words[1])
        except ValueError as exc:
            raise TrajectoryError(f"sine frequency {words[1]!r} is not a number of Hz") from exc
        return SineTrajectory(freq, formulation.force_amplitude_n)
    if kind == "chirp":
        if len(words) != 1:
            raise TrajectoryError(f"'chirp' takes no arguments (0.05 -> 0.35 Hz from the config); got "
                                  f"{' '.join(words)!r}")
        return chirp_for(formulation, duration_s)
    raise TrajectoryError(f"unknown trajectory {words[0]!r}: use 'sine FREQ_HZ' or 'chirp'")


_LABEL = re.compile(r"\s*(sine|chirp)\s+([0-9.]+)(?:\s*-\s*([0-9.]+))?\s*Hz\s*$")


def trajectory_from_label(label: str, duration_s: float,
                          amplitude_n: float = 50.0) -> SineTrajectory | ChirpTrajectory:
    """The trajectory a ``label`` names ("sine 0.10 Hz", "chirp 0.05-0.35 Hz"), as episodes record it.

    The inverse of ``Trajectory.label``: bags and their analysis rebuild F_d(t) from it. A chirp's
    sweep lasts ``duration_s``.

    Raises:
        TrajectoryError: the label is neither form.
    """
    m = _LABEL.match(label)
    if not m:
        raise TrajectoryError(f"trajectory {label!r}: expected 'sine F Hz' or 'chirp F0-F1 Hz'")
    f0_hz = float(m.group(2))
    if m.group(1) == "sine":
        return SineTrajectory(f0_hz, amplitude_n)
    return ChirpTrajectory(f0_hz, float(m.group(3) or f0_hz), duration_s, amplitude_n)
