"""The trainer's learning: finished episodes to the learner process, its updates back into the policy."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

from tensordict import TensorDict

from sea_agent.config import AgentConfig
from sea_agent.nodes.control_node import EpisodeData, StepRecord
from sea_agent.nodes.episode import Outcome
from sea_agent.ppo.buffer import BufferError as EpisodeBufferError
from sea_agent.ppo.buffer import EpisodeBuffer, is_overridden
from sea_agent.ppo.learner import AsyncLearner, UpdateMetrics, UpdateResult
from sea_agent.ppo.policy import FastPolicy
from sea_task.reward import step_reward


class LearnerFeed:
    """The episode buffer -> batches -> the AsyncLearner, and the updates' weights into the policy.

    Each completed step goes into the episode buffer; a finished episode becomes a batch, queued for the
    learner process. One update runs at a time, beside the next episode; episodes that come faster wait
    in the queue (their stored behaviour log-probs keep the importance ratio right despite the lag). New
    weights go into the policy only at an episode boundary (``episode_started``).
    """

    def __init__(self, cfg: AgentConfig, policy: FastPolicy, steps_per_episode: int, *,
                 learner_state: dict[str, Any] | None, weights_only: bool, queued: list[TensorDict],
                 max_queued: int, timeout_s: float, logger: Any) -> None:
        self.policy = policy  # the policy the trainer acts with
        self.learner = AsyncLearner(cfg, state=learner_state, weights_only=weights_only)
        policy.load(self.learner.initial_weights)
        self.buffer = EpisodeBuffer(steps_per_episode + 1, cfg.formulation.obs_dim)
        self.batches: deque[TensorDict] = deque(queued)  # finished episodes waiting for the learner
        self.pending: UpdateResult | None = None  # the newest update, swapped in at the next episode's start
        self.last_update: dict[str, float] = {}  # the newest update's metrics
        self.max_queued = max_queued
        self.timeout_s = timeout_s  # the longest wait for the learner (end of the run, the way out)
        self._reward_divisor = cfg.formulation.reward_divisor
        self._holding = False  # the next episode is waiting for the learner (logged once per wait)
        self._logger = logger

    # ---- episodes in -------------------------------------------------------------------------------
    def episode_started(self, episode: EpisodeData) -> None:
        """A new episode: an empty buffer, and the newest update's weights (only here, at a boundary)."""
        self.buffer.clear()
        if self.pending is not None:
            self.policy.load(self.pending.weights)
            self.pending = None
        episode.policy_version = self.policy.version

    def add_step(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                 reward: float | None) -> None:
        """A completed step into the buffer (next_obs None: cut by the supervisor, the terminal step's own
        measurement stands in)."""
        if step.extra is None:
            return
        if next_obs is None:
            next_obs = step.obs
            reward = float(step_reward(step.desired_force_n, step.sample.force_n, self._reward_divisor))
        applied_a, limit = episode.applied_for(step)
        try:
            # Overridden compares the total request (with a residual: base + residual) with what was applied.
            self.buffer.add(step.obs, step.extra, float(reward), next_obs, applied_a, limit,
                            overridden=is_overridden(limit, step.requested_a, applied_a))
        except EpisodeBufferError as exc:
            self._logger.error(f"episode {episode.index}: step dropped from learning: {exc}")

    def batch_of(self, episode: EpisodeData) -> TensorDict | None:
        """The ended episode's batch (a copy: the next episode reuses the buffer); None if it is not learned
        from (aborted, no steps, a broken buffer)."""
        if episode.outcome is Outcome.ABORTED or len(self.buffer) == 0:
            return None
        try:
            self.buffer.finish(terminated=episode.outcome is Outcome.TERMINATED,
                               truncated=episode.outcome is Outcome.TRUNCATED)
            return self.buffer.to_tensordict()
        except EpisodeBufferError as exc:
            self._logger.error(f"episode {episode.index} not learned from: {exc}")
            return None

    def learn(self, batch: TensorDict) -> None:
        """Queue a batch for the learner (LearnerError: the learner process failed)."""
        self.batches.append(batch)
        self.submit_next()

    def submit_next(self) -> None:
        """The oldest queued batch to the learner if it is idle (one update in flight at a time)."""
        if self.batches and not self.learner.busy:
            self.learner.submit(self.batches.popleft())

    def hold(self, in_episode: bool) -> bool:
        """Whether the next episode must wait: max_queued finished episodes wait for the learner.

        Asked on the tick that may end the running episode, before that episode is queued: while the
        learner is busy, its batch will wait, so it counts (else max_queued + 1 could wait).
        """
        ending = in_episode and self.learner.busy
        held = len(self.batches) + ending >= self.max_queued
        if held and not in_episode and not self._holding:
            n = len(self.batches)
            self._logger.info(f"next episode waits for the learner ({n} finished episode{'s' * (n != 1)} "
                              "queued, one update running)")
        self._holding = held and not in_episode
        return held

    # ---- updates out ---------------------------------------------------------------------------------
    def poll(self) -> UpdateResult | None:
        """A finished update, if one came."""
        return self.learner.poll()

    def wait(self) -> UpdateResult:
        """The update in flight, waited for (at most timeout_s)."""
        return self.learner.wait(self.timeout_s)

    def took(self, result: UpdateResult) -> UpdateMetrics:
        """A finished update: its weights wait for the next episode; returns its metrics."""
        self.pending = result
        self.last_update = result.metrics.as_dict()
        return result.metrics

    def drain(self, handle: Callable[[UpdateResult], None]) -> None:
        """Learn from every finished episode still queued (end of the run), ``handle`` given each update."""
        while self.batches or self.learner.busy:
            self.submit_next()
            handle(self.wait())

    @property
    def busy(self) -> bool:
        """An update runs."""
        return self.learner.busy

    @property
    def drained(self) -> bool:
        """Nothing queued and no update running."""
        return not self.batches and not self.learner.busy

    def alive(self) -> bool:
        return self.learner.alive()

    def close(self) -> None:
        self.learner.close()
