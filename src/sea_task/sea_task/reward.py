"""The paper's reward r = -(F_d - F)^2 / D and the per-episode tracking metrics (reward sum, MAE, overshoot).

API:

- ``step_reward(desired_force_n, force_n, divisor)``: float or numpy array.
- ``EpisodeMetrics``: steps, reward_sum, mae_n, rmse_n, max_overshoot_pct, max_abs_force_n.
- ``episode_metrics(desired_n, measured_n, amplitude_n, divisor)``: from whole arrays.
- ``MetricsAccumulator(amplitude_n, divisor)``: the same, one tick at a time, O(1) memory, for the
  100 Hz loop (``add(desired, measured)`` -> that step's reward; ``result()``).
- ``accumulated_metrics(desired_n, measured_n, amplitude_n, divisor)``: what a MetricsAccumulator fed
  these arrays step by step gives, bit for bit (its running sums, in its order), from whole arrays:
  for episodes stepped together, whose (F_d, F) are kept as arrays.

Max overshoot is the peak |F| beyond the desired amplitude in % of the amplitude:
max(0, max|F| - A) / A x 100 (so the paper's "250 % overshoot" is a 175 N peak on a 50 N sine).
Which (F_d, F) pair belongs to a step is the caller's: the trainer and the in-process env both
score step t on the measurement of tick t+1, the first one action t can have changed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

# D of the paper's eq. (2); the formulation's reward_divisor defaults to it, and the bags' analysis uses it.
REWARD_DIVISOR = 1e6


def step_reward(desired_force_n: float | np.ndarray, force_n: float | np.ndarray,
                divisor: float = REWARD_DIVISOR) -> float | np.ndarray:
    """r = -(F_d - F)^2 / D (paper eq. 2)."""
    err = desired_force_n - force_n
    return -(err * err) / divisor


@dataclass(frozen=True)
class EpisodeMetrics:
    """Tracking summary of one episode."""

    steps: int
    reward_sum: float  # sum of -(F_d - F)^2 / D
    mae_n: float  # mean |F_d - F| [N]
    rmse_n: float  # root mean square of F_d - F [N]
    max_overshoot_pct: float  # max(0, max|F| - A) / A x 100 [%]
    max_abs_force_n: float  # max |F| [N]

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _overshoot_pct(max_abs_force_n: float, amplitude_n: float) -> float:
    if amplitude_n <= 0.0:
        return 0.0
    return max(0.0, max_abs_force_n - amplitude_n) / amplitude_n * 100.0


def episode_metrics(desired_n: np.ndarray, measured_n: np.ndarray, amplitude_n: float,
                    divisor: float = REWARD_DIVISOR) -> EpisodeMetrics:
    """Metrics of one episode from its desired and measured force arrays (same length)."""
    desired = np.asarray(desired_n, dtype=np.float64).ravel()
    measured = np.asarray(measured_n, dtype=np.float64).ravel()
    if desired.shape != measured.shape:
        raise ValueError(f"desired and measured differ in length: {desired.size} vs {measured.size}")
    if desired.size == 0:
        return EpisodeMetrics(0, 0.0, math.nan, math.nan, math.nan, math.nan)
    err = desired - measured
    max_abs = float(np.max(np.abs(measured)))
    return EpisodeMetrics(
        steps=int(desired.size),
        reward_sum=float(np.sum(-(err * err) / divisor)),
        mae_n=float(np.mean(np.abs(err))),
        rmse_n=float(np.sqrt(np.mean(err * err))),
        max_overshoot_pct=_overshoot_pct(max_abs, amplitude_n),
        max_abs_force_n=max_abs,
    )


class MetricsAccumulator:
    """Episode metrics accumulated one tick at a time (no arrays kept)."""

    def __init__(self, amplitude_n: float, divisor: float = REWARD_DIVISOR) -> None:
        self.amplitude_n = amplitude_n
        self.divisor = divisor
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._n = 0
        self._reward = 0.0
        self._abs = 0.0
        self._sq = 0.0
        self._max_abs_force = 0.0

    def add(self, desired_force_n: float, force_n: float) -> float:
        """Account one step; returns its reward. Non-finite inputs raise ValueError."""
        if not (math.isfinite(desired_force_n) and math.isfinite(force_n)):
            raise ValueError(f"non-finite force in metrics: desired {desired_force_n!r}, "
                             f"measured {force_n!r}")
        err = desired_force_n - force_n
        sq = err * err
        reward = -sq / self.divisor
        self._n += 1
        self._reward += reward
        self._abs += abs(err)
        self._sq += sq
        self._max_abs_force = max(self._max_abs_force, abs(force_n))
        return reward

    @property
    def steps(self) -> int:
        return self._n

    def result(self) -> EpisodeMetrics:
        """Metrics of the steps added since the last reset (NaN tracking figures when empty)."""
        return _accumulated(self._n, self._reward, self._abs, self._sq, self._max_abs_force, self.amplitude_n)


def _accumulated(n: int, reward_sum: float, abs_sum: float, sq_sum: float, max_abs_force_n: float,
                 amplitude_n: float) -> EpisodeMetrics:
    """EpisodeMetrics from an accumulator's sums (NaN tracking figures when empty)."""
    if n == 0:
        return EpisodeMetrics(0, 0.0, math.nan, math.nan, math.nan, math.nan)
    return EpisodeMetrics(
        steps=n,
        reward_sum=reward_sum,
        mae_n=abs_sum / n,
        rmse_n=math.sqrt(sq_sum / n),
        max_overshoot_pct=_overshoot_pct(max_abs_force_n, amplitude_n),
        max_abs_force_n=max_abs_force_n,
    )


def accumulated_metrics(desired_n: np.ndarray, measured_n: np.ndarray, amplitude_n: float,
                        divisor: float = REWARD_DIVISOR) -> EpisodeMetrics:
    """``MetricsAccumulator`` fed (desired_n[t], measured_n[t]) for t = 0, 1, ...: the same metrics, bit for bit.

    The sums are running sums in step order (``np.cumsum``, not the pairwise ``np.sum`` of
    ``episode_metrics``), each term computed as ``MetricsAccumulator.add`` computes it.

    Raises:
        ValueError: a non-finite force (as ``MetricsAccumulator.add`` would).
    """
    desired = np.asarray(desired_n, dtype=np.float64).ravel()
    measured = np.asarray(measured_n, dtype=np.float64).ravel()
    if desired.shape != measured.shape:
        raise ValueError(f"desired and measured differ in length: {desired.size} vs {measured.size}")
    if desired.size == 0:
        return _accumulated(0, 0.0, 0.0, 0.0, 0.0, amplitude_n)
    finite = np.isfinite(desired) & np.isfinite(measured)
    if not finite.all():
        t = int(np.argmin(finite))
        raise ValueError(f"non-finite force in metrics at step {t}: desired {float(desired[t])!r}, "
                         f"measured {float(measured[t])!r}")
    err = desired - measured
    sq = err * err
    # The accumulator's sums start at +0.0: "+ 0.0" turns a sum of -0.0 terms into its +0.0.
    reward_sum = float(np.cumsum(-sq / divisor)[-1]) + 0.0
    return _accumulated(desired.size, reward_sum, float(np.cumsum(np.abs(err))[-1]), float(np.cumsum(sq)[-1]),
                        max(0.0, float(np.max(np.abs(measured)))), amplitude_n)
