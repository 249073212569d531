"""In-process PPO training and evaluation on the simulated plant: the trainer's code path without ROS.

API:

- ``run_episode(core, policy, buffer=None, deterministic=False, keep_trace=False) -> EpisodeRecord``:
  one episode on a ``SeaEnvCore`` with batch size 1, step by step as the trainer node does it:
  ``FastPolicy.act`` on the raw observation, the supervisor's decision, ``EpisodeBuffer.add`` with
  what was applied, ``MetricsAccumulator.add`` on the new measurement; e-stop -> terminated,
  time limit -> truncated.
- ``run_controller_episode(core, controller, keep_trace=False)``: the same loop for any
  ``controller(obs) -> current_a`` (e.g. the PID baseline: ``pid_controller(PidController())``), so
  PPO and PID are scored by the same code on the same plant, safety layer and trajectory.
- ``InProcessTrainer(cfg, env_cfg=None, asynchronous=False)``: ``train_episode()``, ``train(n)``,
  ``evaluate(trajectory)``, ``close()``; ``learner`` (a ``Learner``, sync mode) or ``async_learner``.
  The update runs after each complete train batch (``ppo.train_batch_size`` steps in complete
  episodes: one 60 s episode); in asynchronous mode it runs in the learner process while the next
  episode is collected and its weights are swapped in at the episode boundary after that.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from tensordict import TensorDict

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import EpisodeBuffer, concat_episodes
from sea_agent.ppo.learner import AsyncLearner, Learner, UpdateMetrics
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore, Trajectory
from sea_task.reward import EpisodeMetrics, MetricsAccumulator


@dataclass
class EpisodeRecord:
    """One episode's outcome (and, when kept, its data and force trace)."""

    episode: int  # env episode index
    seed: int  # trajectory draw seed (0: fixed trajectory)
    trajectory: str  # label, e.g. "sine 0.10 Hz"
    frequency_hz: float  # start frequency
    policy_version: int
    metrics: EpisodeMetrics
    terminated: bool
    overridden_steps: int
    wall_time_s: float
    batch: TensorDict | None = None
    desired_n: np.ndarray | None = None
    force_n: np.ndarray | None = None
    current_a: np.ndarray | None = None
    update: UpdateMetrics | None = field(default=None)  # the update this episode's batch fed
    boundary_hits: int = 0  # entries into the supervisor's BOUNDARY state (stacked collection counts them)


def run_episode(core: SeaEnvCore, policy: FastPolicy, buffer: EpisodeBuffer | None = None,
                deterministic: bool = False, keep_trace: bool = False) -> EpisodeRecord:
    """Run one episode on element 0 of a batch-1 core; see the module docstring."""
    if core.b != 1:
        raise ValueError(f"run_episode drives a batch-1 core, got batch size {core.b}")
    t0 = time.perf_counter()
    form = core.cfg.formulation
    obs = core.reset()[0]
    traj = core.trajectories[0]
    acc = MetricsAccumulator(form.force_amplitude_n, form.reward_divisor)
    if buffer is not None:
        buffer.clear()
    trace: list[tuple[float, float, float]] = []
    overridden = 0
    terminated = False
    version = policy.version
    while True:
        out = policy.act(obs, deterministic=deterministic)
        s = core.step(out.action)
        next_obs = s.obs[0]
        if buffer is not None:
            buffer.add(obs, out, float(s.reward[0]), next_obs, float(s.applied_current_a[0]), int(s.limit[0]),
                       overridden=bool(s.overridden[0]))
        acc.add(float(s.desired_force_n[0]), float(s.force_n[0]))
        overridden += int(s.overridden[0])
        if keep_trace:
            trace.append((float(s.desired_force_n[0]), float(s.force_n[0]), float(s.applied_current_a[0])))
        obs = next_obs
        if s.terminated[0] or s.truncated[0]:
            terminated = bool(s.terminated[0])
            if buffer is not None:
                buffer.finish(terminated=terminated, truncated=not terminated)
            break
    arr = np.asarray(trace) if keep_trace else None
    return EpisodeRecord(
        episode=int(core.episode_ids[0]), seed=int(core.episode_seeds[0]), trajectory=traj.label,
        frequency_hz=float(traj.start_frequency_hz), policy_version=version, metrics=acc.result(),
        terminated=terminated, overridden_steps=overridden, wall_time_s=time.perf_counter() - t0,
        batch=buffer.to_tensordict() if buffer is not None else None,
        desired_n=arr[:, 0] if arr is not None else None, force_n=arr[:, 1] if arr is not None else None,
        current_a=arr[:, 2] if arr is not None else None)


def run_controller_episode(core: SeaEnvCore, controller: Callable[[np.ndarray], float],
                           keep_trace: bool = False) -> EpisodeRecord:
    """One episode of a fixed controller (obs -> current [A]) through the same safety layer."""
    if core.b != 1:
        raise ValueError(f"run_controller_episode drives a batch-1 core, got batch size {core.b}")
    t0 = time.perf_counter()
    form = core.cfg.formulation
    obs = core.reset()[0]
    traj = core.trajectories[0]
    acc = MetricsAccumulator(form.force_amplitude_n, form.reward_divisor)
    trace: list[tuple[float, float, float]] = []
    overridden = 0
    while True:
        current_a = float(controller(obs))
        s = core.step(np.array([current_a / form.current_limit_a]))
        acc.add(float(s.desired_force_n[0]), float(s.force_n[0]))
        overridden += int(s.overridden[0])
        if keep_trace:
            trace.append((float(s.desired_force_n[0]), float(s.force_n[0]), float(s.applied_current_a[0])))
        obs = s.obs[0]
        if s.terminated[0] or s.truncated[0]:
            break
    arr = np.asarray(trace) if keep_trace else None
    return EpisodeRecord(
        episode=int(core.episode_ids[0]), seed=int(core.episode_seeds[0]), trajectory=traj.label,
        frequency_hz=float(traj.start_frequency_hz), policy_version=0, metrics=acc.result(),
        terminated=bool(s.terminated[0]), overridden_steps=overridden, wall_time_s=time.perf_counter() - t0,
        desired_n=arr[:, 0] if arr is not None else None, force_n=arr[:, 1] if arr is not None else None,
        current_a=arr[:, 2] if arr is not None else None)


class InProcessTrainer:
    """PPO on the in-process plant with the trainer's pieces (FastPolicy, EpisodeBuffer, Learner)."""

    def __init__(self, cfg: AgentConfig, env_cfg: EnvConfig | None = None, asynchronous: bool = False,
                 trajectory: Trajectory | None = None, core: SeaEnvCore | None = None) -> None:
        self.cfg = cfg
        # ``core``: a batch-1 core of the caller's (e.g. one that counts boundary entries), else built here.
        self.core = core if core is not None else SeaEnvCore(cfg, env_cfg or EnvConfig(), trajectory)
        self.buffer = EpisodeBuffer(cfg.formulation.steps_per_episode, cfg.formulation.obs_dim)
        self.asynchronous = asynchronous
        self.learner: Learner | None = None
        self.async_learner: AsyncLearner | None = None
        if asynchronous:
            self.async_learner = AsyncLearner(cfg)
            weights = self.async_learner.initial_weights
        else:
            self.learner = Learner(cfg)
            weights = self.learner.policy_weights()
        self.policy = FastPolicy(cfg, weights)
        self._pending: list[EpisodeRecord] = []  # episodes of the batch being filled
        self._in_flight: list[EpisodeRecord] = []  # episodes whose update runs in the learner process
        self.updates: list[UpdateMetrics] = []

    def _batch_ready(self) -> bool:
        steps = sum(r.metrics.steps for r in self._pending)
        return steps >= self.cfg.ppo.train_batch_size

    def _take_batch(self) -> tuple[TensorDict, list[EpisodeRecord]]:
        records, self._pending = self._pending, []
        batch = concat_episodes([r.batch for r in records]) if len(records) > 1 else records[0].batch
        for r in records:
            r.batch = None  # the learner owns the data now
        return batch, records

    def train_episode(self) -> EpisodeRecord:
        """Collect one episode; update when a train batch is complete (async: start the update)."""
        rec = run_episode(self.core, self.policy, self.buffer)
        self._pending.append(rec)
        if self.async_learner is not None:
            if self.async_learner.busy:  # episode boundary: swap in the weights of the last update
                result = self.async_learner.wait()
                self.policy.load(result.weights)
                self._attach(result.metrics)
            if self._batch_ready():
                batch, self._in_flight = self._take_batch()
                self.async_learner.submit(batch, episodes=len(self._in_flight))
        elif self._batch_ready():
            assert self.learner is not None
            batch, records = self._take_batch()
            metrics = self.learner.update(batch, episodes=len(records))
            self.policy.load(self.learner.policy_weights())
            self._in_flight = records
            self._attach(metrics)
        return rec

    def _attach(self, metrics: UpdateMetrics) -> None:
        self.updates.append(metrics)
        for r in self._in_flight:
            r.update = metrics
        self._in_flight = []

    def finish(self) -> None:
        """Wait for an update still in flight and load its weights (async mode)."""
        if self.async_learner is not None and self.async_learner.busy:
            result = self.async_learner.wait()
            self.policy.load(result.weights)
            self._attach(result.metrics)

    def train(self, episodes: int,
              on_episode: Callable[[EpisodeRecord], None] | None = None) -> list[EpisodeRecord]:
        """Train for ``episodes`` episodes; ``on_episode(record)`` after each (e.g. a progress line)."""
        out = []
        for _ in range(episodes):
            rec = self.train_episode()
            out.append(rec)
            if on_episode is not None:
                on_episode(rec)
        self.finish()
        return out

    def evaluate(self, trajectory: Trajectory, seed: int = 12345, keep_trace: bool = True,
                 episode_seconds: float | None = None, deterministic: bool = True) -> EpisodeRecord:
        """The current policy on a fixed trajectory, no learning, its own plant (and sampling) seed.

        ``deterministic``: the Gaussian's mean (evaluation proper); else sampled as in training, from
        a generator of its own so that the training run's samples are not disturbed.
        """
        cfg = self.cfg
        if episode_seconds is not None:
            cfg = cfg.replace(formulation={"episode_seconds": episode_seconds})
        env_cfg = EnvConfig(batch_size=1, plant=self.core.plant_params, safety=self.core.safety_config,
                            command_latency_s=self.core.env_cfg.command_latency_s, seed=seed,
                            base_gains=self.core.env_cfg.base_gains, base_dob=self.core.env_cfg.base_dob)
        core = SeaEnvCore(cfg, env_cfg, trajectory)
        policy = FastPolicy(self.cfg, self.policy.weights(), seed=seed)
        return run_episode(core, policy, None, deterministic=deterministic, keep_trace=keep_trace)

    def close(self) -> None:
        if self.async_learner is not None:
            self.async_learner.close()

    def __enter__(self) -> InProcessTrainer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
