"""Per-episode step storage: what the policy sampled, what the safety layer applied, as a TorchRL TensorDict.

API:

- ``EpisodeBuffer(capacity_steps)``:
    - ``add(obs, output, reward, next_obs, applied_current_a=None, limit=LIMIT_NONE, overridden=None)``
      records step t: ``obs`` the raw observation the policy acted on, ``output`` its
      ``policy.PolicyOutput``, ``reward``/``next_obs`` from the next tick's measurement, and what reached
      the motor (``/current_cmd``: current and ``limit`` code). Returns the step index.
    - ``finish(terminated=..., truncated=...)``: flags of the last step. E-stop -> terminated (no
      bootstrap); time limit -> truncated (the learner bootstraps from V(next_obs)).
    - ``to_tensordict()`` -> TensorDict [T] (keys below), ``clear()``, ``len()``, ``overridden_steps``.
- ``BatchEpisodeBuffer(batch_size, capacity_steps)``: B episodes that start together (stacked runs),
  each step of all B written at once: ``add(...)`` with arrays [B], ``finish(b, terminated=...,
  truncated=...)``, ``to_tensordict(b)`` (the TensorDict an ``EpisodeBuffer`` gives for those steps),
  ``overridden_steps(b)``.
- ``LIMIT_*``: mirror of ``sea_msgs/CurrentCommand`` LIMIT_* (kept ROS-free; a test pins them).
- ``OVERRIDE_LIMITS``: limit codes that mean "the action that reached the motor is not the policy's".
- ``is_overridden(limit, requested_a, applied_a)``; ``overridden_mask(limit, requested_a, applied_a)``
  of arrays.
- ``learn_mask(td, override_handling)``: the policy-loss mask of a batch.

TensorDict keys: observation [T,5] f32, action [T,1] (the unclipped normalised sample),
sample_log_prob [T], loc [T,1], scale [T,1], requested_current_a [T], applied_current_a [T],
limit [T] u8, overridden [T] bool, policy_version [T] i64, and under "next": observation, reward [T,1],
done/terminated/truncated [T,1] bool.

Overridden steps (the documented choice, ``ppo.override_handling``):
- "mask" (default): a step where safety replaced or changed the command (learning-boundary restoring
  current, hard clamp, zero on stale/invalid/e-stop/shutoff/disarmed, or an applied current that
  differs from the request) is removed from the policy loss (surrogate, KL and entropy terms are
  means over the unmasked steps only), because the sampled action did not act on the plant and its
  advantage says nothing about it. It stays in the data for GAE and the value loss: its reward and
  next state are real, and the critic must learn what happens beyond the boundary.
- "keep": learn from every step as if the sampled action had been applied (RLlib's behaviour).
The policy's own clip to +-current_limit_a is not an override: that is part of the action
distribution ("unsquashed, clipped to the bounds"), and the log-prob is of the unclipped sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from sea_agent.ppo.models import ACTION_KEY, LOC_KEY, LOG_PROB_KEY, OBS_DIM, OBS_KEY, SCALE_KEY
from sea_agent.ppo.policy import PolicyOutput

# sea_msgs/CurrentCommand LIMIT_* (mirrored so that the learning core does not import ROS messages).
LIMIT_NONE = 0
LIMIT_SATURATION = 1
LIMIT_BOUNDARY = 2
LIMIT_ESTOP = 3
LIMIT_SHUTOFF = 4
LIMIT_STALE = 5
LIMIT_INVALID = 6
LIMIT_CLAMP = 7
LIMIT_DISARMED = 8

OVERRIDE_LIMITS = frozenset({LIMIT_BOUNDARY, LIMIT_ESTOP, LIMIT_SHUTOFF, LIMIT_STALE, LIMIT_INVALID,
                             LIMIT_CLAMP, LIMIT_DISARMED})
_IS_OVERRIDE = np.isin(np.arange(256), sorted(OVERRIDE_LIMITS))  # by uint8 limit code
APPLIED_TOLERANCE_A = 1e-6  # float32 round trip of the command through messages and the driver


class BufferError(ValueError):
    """A step or episode handed to the buffer is inconsistent; the message says what."""


def is_overridden(limit: int, requested_a: float, applied_a: float | None) -> bool:
    """True when safety changed the policy's command (limit code or a different applied current)."""
    if limit in OVERRIDE_LIMITS:
        return True
    return applied_a is not None and abs(applied_a - requested_a) > APPLIED_TOLERANCE_A


def overridden_mask(limit: np.ndarray, requested_a: np.ndarray, applied_a: np.ndarray) -> np.ndarray:
    """``is_overridden`` element by element: limit codes (uint8) and currents of shape (B,)."""
    return _IS_OVERRIDE[limit] | (np.abs(applied_a - requested_a) > APPLIED_TOLERANCE_A)


def learn_mask(td: TensorDict, override_handling: str) -> torch.Tensor:
    """Bool [T]: which steps enter the policy loss under ``override_handling`` ("mask" or "keep")."""
    overridden = td.get("overridden")
    if override_handling == "mask":
        return ~overridden
    if override_handling == "keep":
        return torch.ones_like(overridden)
    raise ValueError(f"unknown override_handling {override_handling!r} (mask or keep)")


class EpisodeBuffer:
    """Preallocated arrays for one episode's steps (grows if an episode runs long)."""

    def __init__(self, capacity_steps: int = 6000, obs_dim: int = OBS_DIM) -> None:
        if capacity_steps < 1:
            raise ValueError(f"capacity must be >= 1 step, got {capacity_steps}")
        self.obs_dim = int(obs_dim)
        self._alloc(int(capacity_steps))
        self._n = 0
        self._finished = False

    def _alloc(self, cap: int) -> None:
        self._cap = cap
        self.obs = np.zeros((cap, self.obs_dim), np.float32)
        self.next_obs = np.zeros((cap, self.obs_dim), np.float32)
        self.action = np.zeros(cap, np.float32)
        self.log_prob = np.zeros(cap, np.float32)
        self.loc = np.zeros(cap, np.float32)
        self.scale = np.ones(cap, np.float32)
        self.reward = np.zeros(cap, np.float32)
        self.requested = np.zeros(cap, np.float32)
        self.applied = np.zeros(cap, np.float32)
        self.limit = np.zeros(cap, np.uint8)
        self.overridden = np.zeros(cap, bool)
        self.version = np.zeros(cap, np.int64)
        self.terminated = np.zeros(cap, bool)
        self.truncated = np.zeros(cap, bool)

    def _grow(self) -> None:
        old = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        self._alloc(self._cap * 2)
        for k, v in old.items():
            getattr(self, k)[: len(v)] = v

    def __len__(self) -> int:
        return self._n

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def overridden_steps(self) -> int:
        return int(self.overridden[: self._n].sum())

    def clear(self) -> None:
        """Forget all steps (arrays are reused)."""
        self._n = 0
        self._finished = False
        self.terminated[:] = False
        self.truncated[:] = False

    def add(self, obs: Sequence[float] | np.ndarray, output: PolicyOutput, reward: float,
            next_obs: Sequence[float] | np.ndarray, applied_current_a: float | None = None,
            limit: int = LIMIT_NONE, overridden: bool | None = None) -> int:
        """Record one step; see the module docstring. Raises BufferError on non-finite data."""
        if self._finished:
            raise BufferError("episode already finished: clear() the buffer before adding steps")
        if not math.isfinite(reward):
            raise BufferError(f"non-finite reward {reward!r}")
        if applied_current_a is not None and not math.isfinite(applied_current_a):
            raise BufferError(f"non-finite applied current {applied_current_a!r}")
        if self._n == self._cap:
            self._grow()
        i = self._n
        self.obs[i] = obs
        self.next_obs[i] = next_obs
        if not (np.isfinite(self.obs[i]).all() and np.isfinite(self.next_obs[i]).all()):
            raise BufferError(f"non-finite observation at step {i}: {list(obs)} -> {list(next_obs)}")
        self.action[i] = output.action
        self.log_prob[i] = output.log_prob
        self.loc[i] = output.loc
        self.scale[i] = output.scale
        self.version[i] = output.policy_version
        self.reward[i] = reward
        self.requested[i] = output.current_a
        self.applied[i] = output.current_a if applied_current_a is None else applied_current_a
        self.limit[i] = limit
        self.overridden[i] = (is_overridden(limit, output.current_a, applied_current_a)
                              if overridden is None else overridden)
        self._n += 1
        return i

    def finish(self, *, terminated: bool, truncated: bool) -> None:
        """Close the episode: flags of its last step (exactly one of them True)."""
        if self._n == 0:
            raise BufferError("cannot finish an empty episode")
        if terminated == truncated:
            raise BufferError(f"an episode ends either terminated or truncated, got terminated={terminated}, "
                              f"truncated={truncated}")
        self.terminated[self._n - 1] = terminated
        self.truncated[self._n - 1] = truncated
        self._finished = True

    def to_tensordict(self) -> TensorDict:
        """The finished episode as a TensorDict [T] (copies: the buffer can be reused at once)."""
        if not self._finished:
            raise BufferError("finish() the episode first (terminated or truncated)")
        n = self._n
        return _episode_tensordict({name: getattr(self, name)[:n] for name in _STEP_ARRAYS})


# The per-step arrays of both buffers, by attribute name.
_STEP_ARRAYS = ("obs", "next_obs", "action", "log_prob", "loc", "scale", "reward", "requested", "applied", "limit",
                "overridden", "version", "terminated", "truncated")


def _episode_tensordict(steps: dict[str, np.ndarray]) -> TensorDict:
    """One episode's TensorDict [T] from its per-step arrays (views of length T; copied here)."""

    def t(name: str) -> torch.Tensor:
        return torch.from_numpy(steps[name].copy())

    terminated = t("terminated").unsqueeze(-1)
    truncated = t("truncated").unsqueeze(-1)
    return TensorDict(
        {
            OBS_KEY: t("obs"),
            ACTION_KEY: t("action").unsqueeze(-1),
            LOG_PROB_KEY: t("log_prob"),
            LOC_KEY: t("loc").unsqueeze(-1),
            SCALE_KEY: t("scale").unsqueeze(-1),
            "requested_current_a": t("requested"),
            "applied_current_a": t("applied"),
            "limit": t("limit"),
            "overridden": t("overridden"),
            "policy_version": t("version"),
            "next": {
                OBS_KEY: t("next_obs"),
                "reward": t("reward").unsqueeze(-1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[len(steps["obs"])],
    )


class BatchEpisodeBuffer:
    """B episodes stepped together, in time-major arrays [T, B]: step t of all B in one write per field.

    The episodes start together (``clear``); element b's ends at ``finish(b)`` with the last step
    added, and the rows written for it after that are ignored. The checks ``EpisodeBuffer.add`` makes
    step by step (finite reward, applied current and observations, as stored) are made at ``finish``.
    """

    def __init__(self, batch_size: int, capacity_steps: int = 6000, obs_dim: int = OBS_DIM) -> None:
        if batch_size < 1 or capacity_steps < 1:
            raise ValueError(f"batch size and capacity must be >= 1, got {batch_size}, {capacity_steps}")
        self.batch_size = int(batch_size)
        self.obs_dim = int(obs_dim)
        self._alloc(int(capacity_steps))
        self.clear()

    def _alloc(self, cap: int) -> None:
        b = self.batch_size
        self._cap = cap
        self.obs = np.zeros((cap, b, self.obs_dim), np.float32)
        self.next_obs = np.zeros((cap, b, self.obs_dim), np.float32)
        self.action = np.zeros((cap, b), np.float32)
        self.log_prob = np.zeros((cap, b), np.float32)
        self.loc = np.zeros((cap, b), np.float32)
        self.scale = np.ones((cap, b), np.float32)
        self.reward = np.zeros((cap, b), np.float32)
        self.requested = np.zeros((cap, b), np.float32)
        self.applied = np.zeros((cap, b), np.float32)
        self.limit = np.zeros((cap, b), np.uint8)
        self.overridden = np.zeros((cap, b), bool)
        self.version = np.zeros((cap, b), np.int64)
        self.terminated = np.zeros((cap, b), bool)
        self.truncated = np.zeros((cap, b), bool)

    def _grow(self) -> None:
        old = {name: getattr(self, name) for name in _STEP_ARRAYS}
        self._alloc(self._cap * 2)
        for name, v in old.items():
            getattr(self, name)[: len(v)] = v

    def clear(self) -> None:
        """Every element starts a new episode (arrays are reused)."""
        self._t = 0
        self.lengths = np.zeros(self.batch_size, np.int64)  # steps of each finished episode
        self.finished = np.zeros(self.batch_size, bool)
        self.terminated[:] = False
        self.truncated[:] = False

    def __len__(self) -> int:
        """Steps added (rows written) since ``clear``."""
        return self._t

    def overridden_steps(self, b: int) -> int:
        """Overridden steps of element b's finished episode."""
        return int(self.overridden[: self.lengths[b], b].sum())

    def add(self, obs: np.ndarray, action: np.ndarray, log_prob: np.ndarray, loc: np.ndarray, scale: np.ndarray,
            policy_version: np.ndarray, reward: np.ndarray, next_obs: np.ndarray, requested_current_a: np.ndarray,
            applied_current_a: np.ndarray, limit: np.ndarray, overridden: np.ndarray) -> int:
        """Record step t of every element (arrays [B], observations [B, 5]); returns t.

        As ``EpisodeBuffer.add`` with ``output`` = (requested_current_a, action, log_prob, loc, scale,
        policy_version): the values are stored as float32 (limit uint8, version int64).
        """
        if self._t == self._cap:
            self._grow()
        t = self._t
        self.obs[t] = obs
        self.next_obs[t] = next_obs
        self.action[t] = action
        self.log_prob[t] = log_prob
        self.loc[t] = loc
        self.scale[t] = scale
        self.version[t] = policy_version
        self.reward[t] = reward
        self.requested[t] = requested_current_a
        self.applied[t] = applied_current_a
        self.limit[t] = limit
        self.overridden[t] = overridden
        self._t += 1
        return t

    def finish(self, b: int, *, terminated: bool, truncated: bool) -> None:
        """Close element b's episode with the last step added: its flags (exactly one of them True)."""
        n = self._t
        if n == 0:
            raise BufferError("cannot finish an empty episode")
        if self.finished[b]:
            raise BufferError(f"element {b}'s episode is already finished: clear() the buffer first")
        if terminated == truncated:
            raise BufferError(f"an episode ends either terminated or truncated, got terminated={terminated}, "
                              f"truncated={truncated}")
        bad = ~np.isfinite(self.reward[:n, b])
        bad |= ~np.isfinite(self.applied[:n, b])
        bad |= ~(np.isfinite(self.obs[:n, b]).all(axis=1) & np.isfinite(self.next_obs[:n, b]).all(axis=1))
        if bad.any():
            i = int(np.argmax(bad))
            raise BufferError(f"non-finite data at step {i} of element {b}: reward {self.reward[i, b]!r}, applied "
                              f"current {self.applied[i, b]!r}, observation {self.obs[i, b].tolist()} -> "
                              f"{self.next_obs[i, b].tolist()}")
        self.terminated[n - 1, b] = terminated
        self.truncated[n - 1, b] = truncated
        self.lengths[b] = n
        self.finished[b] = True

    def to_tensordict(self, b: int) -> TensorDict:
        """Element b's finished episode as a TensorDict [T] (copies: the buffer can be reused at once)."""
        if not self.finished[b]:
            raise BufferError(f"finish() element {b}'s episode first (terminated or truncated)")
        n = int(self.lengths[b])
        return _episode_tensordict({name: getattr(self, name)[:n, b] for name in _STEP_ARRAYS})


def concat_episodes(episodes: Sequence[TensorDict]) -> TensorDict:
    """Several finished episodes as one batch [sum T] (GAE stops at each episode's done flag)."""
    if not episodes:
        raise BufferError("no episodes to concatenate")
    for i, ep in enumerate(episodes):
        if not bool(ep.get(("next", "done"))[-1]):
            raise BufferError(f"episode {i} of the batch does not end with done")
    return torch.cat(list(episodes), dim=0)
