"""Fast per-step policy inference for the 100 Hz loop: the bare network on a (1, 5) tensor, no TensorDict.

API:

- ``PolicyWeights(version, state_dict)``: what the learner hands over after an update (the policy
  network's weights and its observation statistics) and what the trainer swaps in at an episode
  boundary.
- ``FastPolicy(cfg, weights=None, seed=None)``:
    - ``act(obs, deterministic=False) -> PolicyOutput``; ``obs`` is any 5-sequence
      (q_rad, q_dot_rad_s, q_ddot_rad_s2, force_n, desired_force_n), raw: the network itself
      saturates q to +-obs_q_limit_rad (as the paper's observation is) and normalises.
    - ``load(weights)``: swap weights (call between episodes only: the statistics freeze per episode).
    - ``version``, ``rng_state()``/``set_rng_state()`` (for checkpoints: bit-exact resumption).
- ``PolicyOutput``: ``current_a`` (the policy's command, clipped to +-current_limit_a; for a residual
  policy its residual, clipped to +-formulation.residual_limit_a, which the env adds to the base's), ``action``
  (the normalised Gaussian sample u, unclipped: keep it for the log-prob), ``log_prob``, ``loc``,
  ``scale``, ``policy_version``, ``deterministic``; ``requested_current_a`` = ``current_a``.
- ``observation_vector(...)`` builds the 5-vector in the right order; ``configure_torch_threads(n)``.

Numbers: ``act`` returns the same loc, scale, log-prob and (with the same seed) the same sample as
TorchRL's ``ProbabilisticActor`` from ``models.make_actor_critic`` (tested). Sampling uses a private
``torch.Generator`` (seeded), so nothing else in the process perturbs it.
Call ``configure_torch_threads(1)`` once in the node process: intra-op threads only cost on a
(1, 5) input, and the 2 cores are shared with the rest of the graph.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo.models import PolicyNet, make_actor_critic

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


class PolicyError(RuntimeError):
    """Policy inference got bad input or produced a non-finite output; the message says which."""


@dataclass(frozen=True)
class PolicyWeights:
    """A versioned snapshot of the policy network (weights + observation statistics)."""

    version: int
    state_dict: Mapping[str, torch.Tensor]


@dataclass(frozen=True, slots=True)
class PolicyOutput:
    """One step's decision."""

    current_a: float  # motor command: clip(action, -1, 1) x current_limit_a [A]
    action: float  # normalised Gaussian sample (unclipped), what log_prob is of
    log_prob: float  # log pi(action | obs)
    loc: float  # Gaussian mean (normalised units)
    scale: float  # Gaussian standard deviation (normalised units)
    policy_version: int  # version of the weights that produced it
    deterministic: bool  # True: action = loc (evaluation)

    @property
    def requested_current_a(self) -> float:
        """What the agent asks for on /agent/current_cmd (the clipped command) [A]."""
        return self.current_a


def configure_torch_threads(num_threads: int = 1) -> None:
    """Set torch's intra-op (and, if still possible, inter-op) thread counts for this process."""
    torch.set_num_threads(num_threads)
    # Inter-op threads can be set once per process, before any parallel work: later calls fail.
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(num_threads)


def observation_vector(q_rad: float, q_dot_rad_s: float, q_ddot_rad_s2: float, force_n: float,
                       desired_force_n: float) -> tuple[float, float, float, float, float]:
    """The observation in the network's order (paper Sec. II-D)."""
    return (q_rad, q_dot_rad_s, q_ddot_rad_s2, force_n, desired_force_n)


class FastPolicy:
    """The policy network for per-step inference under ``torch.inference_mode``.

    Args:
        cfg: agent config (network shape, current limit, q saturation).
        weights: initial weights; default: a freshly initialised policy (version 0) from the seed.
        seed: sampling seed; default ``cfg.formulation.seed``.
    """

    def __init__(self, cfg: AgentConfig, weights: PolicyWeights | None = None,
                 seed: int | None = None) -> None:
        self.cfg = cfg
        f = cfg.formulation
        self.current_limit_a = f.residual_limit_a if f.residual else f.current_limit_a
        self.obs_dim = f.obs_dim
        net = make_actor_critic(cfg).policy_net
        net.eval()
        for param in net.parameters():
            param.requires_grad_(False)
        self._net: PolicyNet = net
        self._version = 0
        self._gen = torch.Generator().manual_seed(cfg.formulation.seed if seed is None else seed)
        if weights is not None:
            self.load(weights)

    @property
    def version(self) -> int:
        """Version of the weights in use (0: initial, +1 per learner update)."""
        return self._version

    @property
    def net(self) -> PolicyNet:
        """The network itself (read-only use: tests, export)."""
        return self._net

    def load(self, weights: PolicyWeights) -> None:
        """Swap in new weights and statistics (strict: every key must match)."""
        with torch.no_grad():
            self._net.load_state_dict(dict(weights.state_dict), strict=True)
        self._version = int(weights.version)

    def weights(self) -> PolicyWeights:
        """Copy of the weights in use."""
        return PolicyWeights(self._version, {k: v.clone() for k, v in self._net.state_dict().items()})

    def rng_state(self) -> torch.Tensor:
        """State of the sampling generator (checkpoint it to resume bit for bit)."""
        return self._gen.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self._gen.set_state(state)

    def prepare(self, obs: Sequence[float] | np.ndarray) -> torch.Tensor:
        """The (1, 5) input tensor of an observation; raises PolicyError on bad input."""
        values = [float(v) for v in obs]
        if len(values) != self.obs_dim:
            raise PolicyError(f"observation must have {self.obs_dim} values, got {len(values)}")
        for v in values:
            if not math.isfinite(v):
                raise PolicyError(f"non-finite observation {values}: the agent must not act on it")
        return torch.tensor([values], dtype=torch.float32)

    def act(self, obs: Sequence[float] | np.ndarray, deterministic: bool = False) -> PolicyOutput:
        """Sample (or, deterministic, take the mean of) the policy at one observation."""
        with torch.inference_mode():
            x = self.prepare(obs)
            loc, scale = self._net(x)
            loc_f = loc.item()
            scale_f = scale.item()
            if not (math.isfinite(loc_f) and math.isfinite(scale_f)):
                raise PolicyError(f"policy v{self._version} produced a non-finite output (loc {loc_f}, "
                                  f"scale {scale_f}): its weights are corrupt")
            if deterministic:
                action = loc
            else:
                # Normal.sample does exactly this: torch.normal(loc, scale) under no_grad.
                action = torch.normal(loc, scale, generator=self._gen)
            # torch's Normal.log_prob, op for op (bit-identical to the TorchRL actor's).
            var = scale**2
            lp = -((action - loc) ** 2) / (2 * var) - scale.log() - _LOG_SQRT_2PI
            a = action.item()
            log_prob = lp.item()
        lim = self.current_limit_a
        current = lim if a > 1.0 else (-lim if a < -1.0 else a * lim)
        return PolicyOutput(current, a, log_prob, loc_f, scale_f, self._version, deterministic)
