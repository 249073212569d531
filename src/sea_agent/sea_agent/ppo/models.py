"""The PPO networks: a Gaussian policy with state-dependent log-std and a value net, separate, with obs norm.

API:

- TensorDict keys: ``OBS_KEY`` ("observation", shape [..., 5]: q, q_dot, q_ddot, F, F_d),
  ``ACTION_KEY`` ("action", [..., 1]: the normalised Gaussian sample u, unclipped),
  ``LOG_PROB_KEY`` ("sample_log_prob", [...]), ``LOC_KEY``/``SCALE_KEY`` ("loc"/"scale", [..., 1]),
  ``VALUE_KEY`` ("state_value", [..., 1]).
- ``RunningObsNorm``: the observation pre-processing shared by both nets: q saturated to
  +-obs_q_limit_rad (paper Sec. II-D), then running mean/std (Welford, float64) of all
  observations of past episodes; ``forward`` applies the frozen statistics (clip at
  +-obs_norm_clip); ``update(obs)`` folds an episode in (call it at an episode boundary only). Its
  buffers are in the policy's state_dict, so checkpoints and weight swaps carry them. Callers pass
  raw observations everywhere (policy, buffer, learner).
- ``PolicyNet``: obs -> (loc, scale); ``ValueNet``: obs -> V. [256, 256] tanh each (from the config),
  each its own weights; both hold the same ``RunningObsNorm`` instance.
- ``ActorCritic`` (from ``make_actor_critic(cfg)``): ``policy_net``, ``value_net``, ``obs_norm``, and
  TorchRL's ``actor`` (``ProbabilisticActor``, ``IndependentNormal``) and ``critic``
  (``ValueOperator``) wrapping those same modules (no copies).
- ``action_to_current_a(u, current_limit_a)``: the motor command, clip(u, -1, 1) x limit.

Action convention (RLlib's ``normalize_actions``, which the paper ran with): the Gaussian lives in
normalised units where +-1 is +-current_limit_a; the sample is not squashed, the command is the
sample clipped to the bounds ("unsquashed and clipped"), and the unclipped sample is what the
log-probability and the PPO ratio are computed on. So a freshly initialised policy (log-std ~ 0)
explores with a standard deviation of one full current limit, as RLlib's did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Unbounded
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

from sea_agent.config import AgentConfig

OBS_KEY = "observation"
ACTION_KEY = "action"
LOG_PROB_KEY = "sample_log_prob"
LOC_KEY = "loc"
SCALE_KEY = "scale"
VALUE_KEY = "state_value"
OBS_DIM = 5  # the paper's observation; a residual formulation adds the base's command (formulation.obs_dim)
ACTION_DIM = 1
OBS_NAMES = ("q_rad", "q_dot_rad_s", "q_ddot_rad_s2", "force_n", "desired_force_n")

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class RunningObsNorm(nn.Module):
    """q saturation, then normalisation with running statistics frozen between explicit updates.

    ``forward(x) = clamp((sat(x) - loc) / scale, -clip, clip)``, ``sat`` clamping x[..., 0] (q) to
    +-q_limit_rad, with ``loc``/``scale`` recomputed from the accumulated count/mean/M2 only in
    ``update``. With ``enabled=False`` only the saturation is applied (RLlib's NoFilter) and
    ``update`` does nothing.
    """

    def __init__(self, dim: int = OBS_DIM, clip: float = 10.0, enabled: bool = True,
                 q_limit_rad: float = math.inf, min_std: float = 1e-6) -> None:
        super().__init__()
        self.dim = dim
        self.clip = float(clip)
        self.enabled = enabled
        self.q_limit_rad = float(q_limit_rad)
        self.min_std = min_std
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("loc", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    def saturate(self, obs: torch.Tensor) -> torch.Tensor:
        """The observation with q clamped to +-q_limit_rad (a new tensor when it changes anything)."""
        if math.isinf(self.q_limit_rad):
            return obs
        q = obs[..., :1].clamp(-self.q_limit_rad, self.q_limit_rad)
        return torch.cat([q, obs[..., 1:]], dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = self.saturate(obs)
        if not self.enabled:
            return obs
        return ((obs - self.loc) / self.scale).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, obs: torch.Tensor | np.ndarray) -> None:
        """Fold a batch of raw observations [N, dim] into the statistics (Chan et al. parallel Welford)."""
        if not self.enabled:
            return
        x = self.saturate(torch.as_tensor(obs, dtype=torch.float64).reshape(-1, self.dim))
        if x.shape[0] == 0:
            return
        if not torch.isfinite(x).all():
            raise ValueError("observation statistics: non-finite values in the batch")
        n_b = float(x.shape[0])
        mean_b = x.mean(0)
        m2_b = ((x - mean_b) ** 2).sum(0)
        n_a = float(self.count)
        n = n_a + n_b
        delta = mean_b - self.mean
        self.mean += delta * (n_b / n)
        self.m2 += m2_b + delta * delta * (n_a * n_b / n)
        self.count.fill_(n)
        self._refresh()

    def _refresh(self) -> None:
        n = float(self.count)
        if n < 2:
            return
        std = (self.m2 / (n - 1)).sqrt().clamp_min(self.min_std)
        self.loc.copy_(self.mean.to(self.loc.dtype))
        self.scale.copy_(std.to(self.scale.dtype))


class GaussianHead(nn.Module):
    """Splits [..., 2] into loc and scale = exp(clamp(log_std, min, max)) (RLlib DiagGaussian + bounds)."""

    def __init__(self, log_std_min: float, log_std_max: float) -> None:
        super().__init__()
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)

    def forward(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_std = out.chunk(2, dim=-1)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


class PolicyNet(nn.Module):
    """obs [..., 5] -> (loc [..., 1], scale [..., 1]); the bare network the 100 Hz loop calls."""

    def __init__(self, obs_norm: RunningObsNorm, body: nn.Module, head: GaussianHead) -> None:
        super().__init__()
        self.obs_norm = obs_norm
        self.body = body
        self.head = head

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.body(self.obs_norm(obs)))


class ValueNet(nn.Module):
    """obs [..., 5] -> V [..., 1]."""

    def __init__(self, obs_norm: RunningObsNorm, body: nn.Module) -> None:
        super().__init__()
        self.obs_norm = obs_norm
        self.body = body

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.obs_norm(obs))


@dataclass
class ActorCritic:
    """The two networks and their TorchRL wrappers (which share the networks' parameters)."""

    policy_net: PolicyNet
    value_net: ValueNet
    obs_norm: RunningObsNorm
    actor: ProbabilisticActor
    critic: ValueOperator

    def policy_state_dict(self) -> dict[str, torch.Tensor]:
        """Detached copy of the policy's weights and normalisation statistics (what inference needs)."""
        return {k: v.detach().clone() for k, v in self.policy_net.state_dict().items()}


def _normc_(weight: torch.Tensor, std: float, generator: torch.Generator) -> None:
    """RLlib's normc_initializer: N(0, 1) rows rescaled to norm ``std``."""
    with torch.no_grad():
        weight.normal_(0.0, 1.0, generator=generator)
        weight.mul_(std / weight.pow(2).sum(1, keepdim=True).sqrt())


def _init_mlp(mlp: nn.Module, scheme: str, out_gain: float, generator: torch.Generator) -> None:
    linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        gain = out_gain if i == len(linears) - 1 else 1.0
        if scheme == "normc":
            _normc_(layer.weight, gain, generator)
        elif scheme == "orthogonal":
            nn.init.orthogonal_(layer.weight, gain, generator=generator)
        else:
            raise ValueError(f"unknown init scheme {scheme!r}")
        nn.init.zeros_(layer.bias)


def make_actor_critic(cfg: AgentConfig, seed: int | None = None) -> ActorCritic:
    """Build policy and value networks and their TorchRL wrappers from the config.

    Args:
        cfg: the agent config (network sizes, activation, init, log-std bounds, obs norm).
        seed: init seed; default ``cfg.formulation.seed``. Same seed -> same weights, bit for bit.
    """
    p = cfg.ppo
    gen = torch.Generator().manual_seed(cfg.formulation.seed if seed is None else seed)
    obs_dim = cfg.formulation.obs_dim
    obs_norm = RunningObsNorm(obs_dim, clip=p.obs_norm_clip, enabled=p.obs_norm == "running",
                              q_limit_rad=cfg.formulation.obs_q_limit_rad)
    act = _ACTIVATIONS[p.activation]
    policy_body = MLP(in_features=obs_dim, out_features=2 * ACTION_DIM, num_cells=list(p.hidden_sizes),
                      activation_class=act)
    value_body = MLP(in_features=obs_dim, out_features=1, num_cells=list(p.hidden_sizes),
                     activation_class=act)
    # RLlib: normc(1.0) hidden layers, normc(0.01) for the action logits and the value output, so
    # the first policy is ~N(0, 1) and the first value ~0. TorchRL sota: orthogonal, policy gain 1.0,
    # value output 0.01.
    _init_mlp(policy_body, p.init, 0.01 if p.init == "normc" else 1.0, gen)
    _init_mlp(value_body, p.init, 0.01, gen)
    with torch.no_grad():  # the log-std output unit's bias sets the initial exploration
        [m for m in policy_body.modules() if isinstance(m, nn.Linear)][-1].bias[ACTION_DIM:] = p.init_log_std
    policy_net = PolicyNet(obs_norm, policy_body, GaussianHead(p.log_std_min, p.log_std_max))
    value_net = ValueNet(obs_norm, value_body)

    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=[OBS_KEY], out_keys=[LOC_KEY, SCALE_KEY]),
        in_keys=[LOC_KEY, SCALE_KEY],
        out_keys=[ACTION_KEY],
        spec=Unbounded(shape=(ACTION_DIM,)),
        distribution_class=IndependentNormal,
        distribution_kwargs={"tanh_loc": False},
        return_log_prob=True,
        log_prob_key=LOG_PROB_KEY,
        default_interaction_type=ExplorationType.RANDOM,
    )
    critic = ValueOperator(value_net, in_keys=[OBS_KEY], out_keys=[VALUE_KEY])
    return ActorCritic(policy_net, value_net, obs_norm, actor, critic)


def action_to_current_a(action: float, current_limit_a: float) -> float:
    """Motor command of a normalised action: clip(u, -1, 1) x current_limit_a [A]."""
    if action > 1.0:
        return current_limit_a
    if action < -1.0:
        return -current_limit_a
    return action * current_limit_a


def gaussian_kl(loc_p: torch.Tensor, scale_p: torch.Tensor, loc_q: torch.Tensor,
                scale_q: torch.Tensor) -> torch.Tensor:
    """KL(N_p || N_q) of diagonal Gaussians, summed over the last dim."""
    var_ratio = (scale_p / scale_q).pow(2)
    t1 = ((loc_p - loc_q) / scale_q).pow(2)
    return (0.5 * (var_ratio + t1 - 1 - var_ratio.log())).sum(-1)
