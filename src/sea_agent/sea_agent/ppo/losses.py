"""The PPO loss: TorchRL's ClipPPOLoss pieces plus RLlib's adaptive KL penalty and value clipping.

API:

- ``SeaPPOLoss(actor, critic, ppo)``: a ``torchrl.objectives.ClipPPOLoss`` whose ``forward`` combines
  its pieces (``_log_weight``, ``_clip_bounds``, ``_get_entropy``, ``loss_critic``) with
    - an adaptive KL penalty ``kl_coeff x mean KL(pi_old || pi_new)`` (analytic, between the stored
      Gaussian of the behaviour policy and the current one, as RLlib's PPO loss has it);
    - RLlib's value clipping: the squared error clamped at ``vf_clip_param`` (mode "rllib"), or
      TorchRL's (clip V around the old V, mode "ppo2"), or none;
    - a policy-loss mask (``learn_mask`` key, bool [B]): surrogate, KL and entropy are means over
      the unmasked steps; the value loss uses every step (see buffer.py for why).
  Input keys: observation, action, sample_log_prob, loc, scale (old Gaussian), advantage [B,1],
  value_target [B,1], state_value [B,1] (ppo2 mode), learn_mask [B] (optional). Output (scalars):
  loss_objective, loss_kl, loss_critic, loss_entropy (sum them for the total), entropy, kl,
  approx_kl, clip_fraction, explained_variance, kl_coeff.
  ``kl_coeff`` is a buffer; set it per update from the controller.
- ``AdaptiveKLController``: RLlib's ``update_kl``: after an update, coefficient x1.5 when the mean KL
  > 2 x target, x0.5 when < target / 2 (factors and thresholds from the config).
- ``make_loss(models, ppo)``: the loss of either preset.

The "torchrl" preset runs through the same class with the KL term off and TorchRL's defaults; a
test checks that it then equals ``ClipPPOLoss.forward`` itself.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch.distributions import Independent, Normal, kl_divergence
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.utils import distance_loss

from sea_agent.config import PPOConfig
from sea_agent.ppo.models import LOC_KEY, SCALE_KEY, ActorCritic

MASK_KEY = "learn_mask"


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of x [B] over mask [B] (0 when the mask is empty); plain mean without a mask."""
    if mask is None:
        return x.mean()
    # where, not multiply: a masked step may hold inf/NaN (e.g. an extreme ratio) and nan * 0 = nan.
    return torch.where(mask, x, torch.zeros_like(x)).sum() / mask.sum().clamp_min(1)


def standardize(x: torch.Tensor, mask: torch.Tensor | None, unbiased: bool, eps: float) -> torch.Tensor:
    """(x - mean) / max(std, eps) over the masked entries of x [B, 1] (all without a mask).

    RLlib standardises a train batch with the population std and eps 1e-4
    (``unbiased=False``); TorchRL's ClipPPOLoss a minibatch with the sample std and eps = float32
    resolution (``unbiased=True``); both are reproduced exactly when the mask is all True.
    """
    flat = x.squeeze(-1)
    m = torch.ones_like(flat, dtype=torch.bool) if mask is None else mask
    n = m.sum().clamp_min(1)
    mu = torch.where(m, flat, torch.zeros_like(flat)).sum() / n
    sq = torch.where(m, (flat - mu) ** 2, torch.zeros_like(flat)).sum()
    var = sq / (n - 1).clamp_min(1) if unbiased else sq / n
    return (x - mu) / var.sqrt().clamp_min(eps)


class AdaptiveKLController:
    """The KL coefficient, adapted once per update as RLlib's PPO does."""

    def __init__(self, init: float, target: float, raise_above: float = 2.0, raise_factor: float = 1.5,
                 lower_below: float = 0.5, lower_factor: float = 0.5) -> None:
        self.coeff = float(init)
        self.target = float(target)
        self.raise_above = raise_above
        self.raise_factor = raise_factor
        self.lower_below = lower_below
        self.lower_factor = lower_factor

    @classmethod
    def from_config(cls, ppo: PPOConfig) -> AdaptiveKLController:
        return cls(ppo.kl_coeff_init, ppo.kl_target, ppo.kl_raise_above, ppo.kl_raise_factor,
                   ppo.kl_lower_below, ppo.kl_lower_factor)

    def update(self, sampled_kl: float) -> float:
        """Adapt to the update's mean KL; returns the new coefficient. Non-finite KL leaves it."""
        if sampled_kl > self.raise_above * self.target:
            self.coeff *= self.raise_factor
        elif sampled_kl < self.lower_below * self.target:
            self.coeff *= self.lower_factor
        return self.coeff


class SeaPPOLoss(ClipPPOLoss):
    """Clipped surrogate + adaptive-KL penalty + value loss (clipped as configured), with a policy mask."""

    def __init__(self, actor: torch.nn.Module, critic: torch.nn.Module, ppo: PPOConfig) -> None:
        super().__init__(
            actor,
            critic,
            clip_epsilon=ppo.clip_epsilon,
            entropy_bonus=True,
            entropy_coeff=ppo.entropy_coeff,
            critic_coeff=ppo.value_loss_coeff,
            loss_critic_type=ppo.value_loss_type,
            normalize_advantage=False,  # done here, over the unmasked steps (see forward)
            clip_value=ppo.value_clip if ppo.value_clip_mode == "ppo2" else None,
            functional=False,  # the networks' own parameters: one optimiser, plain state_dicts
            reduction="mean",
        )
        self.use_kl_penalty = ppo.use_kl_penalty
        self.value_clip_mode = ppo.value_clip_mode
        self.rllib_value_clip = float(ppo.value_clip)
        self.minibatch_advantage_norm = ppo.advantage_norm == "minibatch"
        self.register_buffer("kl_coeff", torch.tensor(float(ppo.kl_coeff_init)))
        self.set_keys(value="state_value", advantage="advantage", value_target="value_target")

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        td = tensordict.clone(False)
        mask = td.get(MASK_KEY, None)
        # The behaviour policy's Gaussian; read first: running the actor below overwrites loc/scale.
        old = Independent(Normal(td.get(LOC_KEY), td.get(SCALE_KEY)), 1)
        advantage = td.get(self.tensor_keys.advantage)
        if self.minibatch_advantage_norm and advantage.numel() > 1:
            advantage = standardize(advantage, mask, unbiased=True, eps=torch.finfo(torch.float).resolution)

        # -- clipped surrogate: TorchRL's log-weight and clip bounds --------------------------------
        log_weight, dist, kl_approx, _ = self._log_weight(td, adv_shape=advantage.shape[:-1])
        gain1 = log_weight.exp() * advantage
        log_weight_clip = log_weight.clamp(*self._clip_bounds)
        gain2 = log_weight_clip.exp() * advantage
        surrogate = torch.minimum(gain1, gain2).squeeze(-1)
        clipped = (log_weight_clip != log_weight).squeeze(-1).to(log_weight.dtype)

        # -- KL(pi_old || pi_new), analytic, as RLlib's loss computes it ---------------------------
        kl = kl_divergence(old, dist)
        kl_mean = masked_mean(kl, mask)

        entropy = self._get_entropy(dist, adv_shape=advantage.shape[:-1]).squeeze(-1)
        entropy_mean = masked_mean(entropy, mask)

        loss_critic, explained_variance = self._value_loss(td)
        out = TensorDict(
            {
                "loss_objective": -masked_mean(surrogate, mask),
                "loss_kl": (self.kl_coeff * kl_mean) if self.use_kl_penalty else torch.zeros(()),
                "loss_critic": loss_critic,
                "loss_entropy": -self.entropy_coeff * entropy_mean,
                "entropy": entropy_mean.detach(),
                "kl": kl_mean.detach(),
                "approx_kl": masked_mean(kl_approx.squeeze(-1), mask).detach(),
                "clip_fraction": masked_mean(clipped, mask).detach(),
                "explained_variance": explained_variance,
                "kl_coeff": self.kl_coeff.detach().clone(),
            },
            batch_size=[],
        )
        return out

    def _value_loss(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """(value_loss_coeff x mean value loss, explained variance) in the configured clip mode."""
        target = td.get(self.tensor_keys.value_target)
        if self.value_clip_mode == "rllib":
            value = self.critic_network(td.select(*self.critic_network.in_keys)).get(self.tensor_keys.value)
            # RLlib: vf_loss = clamp((V - target)^2, 0, vf_clip_param), then mean.
            loss = distance_loss(target, value, loss_function=self.loss_critic_type)
            loss = loss.clamp(0.0, self.rllib_value_clip).mean()
            with torch.no_grad():
                eps = torch.finfo(target.dtype).eps
                ev = 1.0 - torch.var(target - value, correction=0) / (torch.var(target, correction=0) + eps)
            return self.critic_coeff * loss, ev.detach()
        loss, _, ev = self.loss_critic(td)
        return loss.mean(), (ev.detach().reshape(()) if ev is not None else torch.full((), float("nan")))


def make_loss(models: ActorCritic, ppo: PPOConfig) -> SeaPPOLoss:
    """The loss for the config's preset and options."""
    return SeaPPOLoss(models.actor, models.critic, ppo)
