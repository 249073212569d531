"""The learning-rate schedule as a function of the episode index (paper Table I: piecewise linear).

API:

- ``LrSchedule(knots)``: piecewise-linear through ``knots`` [(episode, lr), ...], constant before the
  first and after the last knot; ``schedule(episode)`` -> lr.
- ``LrSchedule.from_config(ppo)``: the paper's 5e-5 -> 5e-6 linear over 1,280 episodes, then
  -> 1e-7 by episode 2,048 (or whatever the PPOConfig says); with ``ppo.lr_decay_start_episode`` = D
  > 0, lr_start is held until D and the same decay follows shifted by D (the paper's lr_beta: D = 500).

The episode index is the number of learning episodes already consumed by earlier updates, so the
update after the first episode uses lr(0). RLlib schedules on sampled timesteps; the paper states
its schedule in episodes, and with fixed-length episodes the two are the same line.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence

from sea_agent.config import PPOConfig


class LrSchedule:
    """Piecewise-linear learning rate over episodes."""

    def __init__(self, knots: Sequence[tuple[float, float]]) -> None:
        if not knots:
            raise ValueError("an lr schedule needs at least one (episode, lr) knot")
        episodes = [float(e) for e, _ in knots]
        if any(b <= a for a, b in itertools.pairwise(episodes)):
            raise ValueError(f"lr schedule episodes must increase strictly, got {episodes}")
        lrs = [float(lr) for _, lr in knots]
        if any(not math.isfinite(lr) or lr < 0.0 for lr in lrs):
            raise ValueError(f"lr schedule values must be finite and >= 0, got {lrs}")
        self.episodes = episodes
        self.lrs = lrs

    @classmethod
    def from_config(cls, ppo: PPOConfig) -> LrSchedule:
        """The schedule of a PPOConfig: (0, lr_start), (lr_mid_episode, lr_mid), (lr_end_episode, lr_end)."""
        hold = ppo.lr_decay_start_episode
        if hold <= 0:
            return cls([(0, ppo.lr_start), (ppo.lr_mid_episode, ppo.lr_mid), (ppo.lr_end_episode, ppo.lr_end)])
        # The paper's lr_beta: lr_start held, then the same decay shifted by ``hold`` episodes.
        return cls([(0, ppo.lr_start), (hold, ppo.lr_start), (hold + ppo.lr_mid_episode, ppo.lr_mid),
                    (hold + ppo.lr_end_episode, ppo.lr_end)])

    def __call__(self, episode: float) -> float:
        """Learning rate for the update that follows ``episode`` consumed episodes."""
        if episode <= self.episodes[0]:
            return self.lrs[0]
        if episode >= self.episodes[-1]:
            return self.lrs[-1]
        i = bisect.bisect_right(self.episodes, episode)
        e0, e1 = self.episodes[i - 1], self.episodes[i]
        l0, l1 = self.lrs[i - 1], self.lrs[i]
        return l0 + (l1 - l0) * (episode - e0) / (e1 - e0)

    def __repr__(self) -> str:
        return f"LrSchedule({list(zip(self.episodes, self.lrs, strict=True))})"
