"""The batch-1 SeaEnvCore as a gymnasium Env, for peers such as Stable-Baselines3 (bench/bench_peer.py).

API:

- ``SeaGymEnv(cfg=None, env_cfg=None, trajectory=None)``: ``gymnasium.Env`` over a batch-1
  ``SeaEnvCore`` (``env_cfg.batch_size`` must be 1).
    - ``observation_space``: Box(-inf, inf, (5,), float64): (q [rad], q_dot [rad/s], q_ddot [rad/s^2],
      F [N], F_d [N]), raw, exactly the core's observation (the network's q saturation and
      normalisation are the learner's business, as in ours).
    - ``action_space``: Box(-1, 1, (1,), float32): the normalised action u; the core clips it and
      scales it by ``formulation.current_limit_a`` (an unclipped sample outside [-1, 1] is accepted
      and clipped, as the core does for ours).
    - ``reset(seed=None, options=None) -> (obs, info)``: ``seed`` re-seeds the core (plant noise and
      trajectory draws) and restarts its episode index at 0, so episode k after ``reset(seed=s)`` has
      the trajectory and plant noise of episode k of our trainer with ``formulation.seed = s``
      (``InProcessTrainer``); without a seed the next episode of the running index. info:
      ``trajectory`` (label), ``frequency_hz``, ``episode_index``, ``episode_seed``, ``force_n``,
      ``desired_force_n``.
    - ``step(action) -> (obs, reward, terminated, truncated, info)``: one 10 ms control period;
      terminated = e-stop on the new tick, truncated = the episode's last step (time limit). info:
      ``force_n``, ``desired_force_n`` (the pair the reward is of), ``requested_current_a``,
      ``applied_current_a``, ``limit``, ``overridden``, ``safety_state``.
    - ``core``: the ``SeaEnvCore`` itself.

gymnasium is imported here only, so the rest of sea_agent runs without it (a benchmark dependency).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sea_agent.config import AgentConfig
from sea_agent.sim.env import EnvConfig, EnvError, SeaEnvCore, Trajectory


class SeaGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """gymnasium view of a batch-1 ``SeaEnvCore`` (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(self, cfg: AgentConfig | None = None, env_cfg: EnvConfig | None = None,
                 trajectory: Trajectory | None = None) -> None:
        env_cfg = env_cfg or EnvConfig()
        if env_cfg.batch_size != 1:
            raise EnvError(f"SeaGymEnv wraps one plant: env_cfg.batch_size must be 1, got {env_cfg.batch_size}")
        self.core = SeaEnvCore(cfg or AgentConfig(), env_cfg, trajectory)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._episode_over = True  # reset() first

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)  # seeds self.np_random (unused by the core, kept for gymnasium's contract)
        if seed is not None:
            self.core.seed(int(seed))
        obs = self.core.reset()[0].copy()
        self._episode_over = False
        traj = self.core.trajectories[0]
        info = {"trajectory": traj.label, "frequency_hz": float(traj.start_frequency_hz),
                "episode_index": int(self.core.episode_ids[0]), "episode_seed": int(self.core.episode_seeds[0]),
                "force_n": float(obs[3]), "desired_force_n": float(obs[4])}
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode_over:
            raise EnvError("SeaGymEnv.step after the episode ended: call reset() first")
        u = np.asarray(action, dtype=np.float64).reshape(-1)
        if u.shape != (1,):
            raise EnvError(f"SeaGymEnv takes one action value, got shape {np.shape(action)}")
        s = self.core.step(u)
        terminated, truncated = bool(s.terminated[0]), bool(s.truncated[0])
        self._episode_over = terminated or truncated
        info = {"force_n": float(s.force_n[0]), "desired_force_n": float(s.desired_force_n[0]),
                "requested_current_a": float(s.requested_current_a[0]),
                "applied_current_a": float(s.applied_current_a[0]), "limit": int(s.limit[0]),
                "overridden": bool(s.overridden[0]), "safety_state": int(s.safety_state[0])}
        return s.obs[0].copy(), float(s.reward[0]), terminated, truncated, info
