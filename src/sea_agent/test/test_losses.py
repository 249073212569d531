"""sea_agent.ppo.losses: the paper-preset loss against a hand computation, the KL rule, TorchRL parity, the mask."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss

from sea_agent.config import PPOConfig
from sea_agent.ppo.losses import AdaptiveKLController, SeaPPOLoss, standardize


class TinyPolicy(nn.Module):
    """loc = theta * x0, scale = exp(log_std): a policy whose numbers a hand can follow."""

    def __init__(self, theta: float = 0.5, log_std: float = -0.2) -> None:
        super().__init__()
        self.theta = nn.Parameter(torch.tensor(theta))
        self.log_std = nn.Parameter(torch.tensor(log_std))

    def forward(self, obs):
        loc = self.theta * obs[..., :1]
        return loc, self.log_std.exp().expand_as(loc)


class TinyValue(nn.Module):
    def __init__(self, w: float = 0.3, b: float = -0.1) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor(w))
        self.b = nn.Parameter(torch.tensor(b))

    def forward(self, obs):
        return self.w * obs[..., :1] + self.b


def tiny_models(theta=0.5, log_std=-0.2):
    actor = ProbabilisticActor(
        TensorDictModule(TinyPolicy(theta, log_std), in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=IndependentNormal, distribution_kwargs={"tanh_loc": False},
        return_log_prob=True, log_prob_key="sample_log_prob")
    critic = ValueOperator(TinyValue(), in_keys=["observation"])
    return actor, critic


X0 = np.array([1.0, -1.0, 2.0, 0.5, 3.0])
ACTION = np.array([1.4, 1.0, 0.3, 0.25, 0.9])
OLD_LOC = np.array([0.4, 1.0, 1.2, 0.2, 1.0])
OLD_SCALE = np.array([1.0, 0.5, 1.2, 0.9, 1.1])
ADV = np.array([1.0, -2.0, 0.5, 3.0, -1.0])
TARGET = np.array([0.5, 5.0, -4.0, 1.0, 0.0])
MASK = np.array([True, True, True, True, False])


def normal_logp(a, mu, sd):
    return -((a - mu) ** 2) / (2 * sd**2) - np.log(sd) - 0.5 * np.log(2 * np.pi)


def batch(mask=True) -> TensorDict:
    obs = np.zeros((5, 5))
    obs[:, 0] = X0
    f = torch.float32
    td = TensorDict({
        "observation": torch.tensor(obs, dtype=f),
        "action": torch.tensor(ACTION, dtype=f).unsqueeze(-1),
        "sample_log_prob": torch.tensor(normal_logp(ACTION, OLD_LOC, OLD_SCALE), dtype=f),
        "loc": torch.tensor(OLD_LOC, dtype=f).unsqueeze(-1),
        "scale": torch.tensor(OLD_SCALE, dtype=f).unsqueeze(-1),
        "advantage": torch.tensor(ADV, dtype=f).unsqueeze(-1),
        "value_target": torch.tensor(TARGET, dtype=f).unsqueeze(-1),
    }, [5])
    if mask:
        td.set("learn_mask", torch.tensor(MASK))
    return td


def test_paper_loss_equals_hand_computation():
    ppo = PPOConfig.paper()  # clip 0.3, kl 0.2, value clip 10 (rllib), vf coeff 1, entropy 0
    actor, critic = tiny_models()
    loss = SeaPPOLoss(actor, critic, ppo)
    out = loss(batch())

    # By hand (float64): new Gaussian, ratio, clipped surrogate over the unmasked steps.
    mu, sd = 0.5 * X0, math.exp(-0.2)
    ratio = np.exp(normal_logp(ACTION, mu, sd) - normal_logp(ACTION, OLD_LOC, OLD_SCALE))
    clipped = np.clip(ratio, 0.7, 1.3)
    assert (ratio[MASK] > 1.3).any() and (ratio[MASK] < 0.7).any(), "the batch must exercise both clips"
    surrogate = np.minimum(ratio * ADV, clipped * ADV)
    loss_objective = -surrogate[MASK].mean()
    kl = np.log(sd / OLD_SCALE) + (OLD_SCALE**2 + (OLD_LOC - mu) ** 2) / (2 * sd**2) - 0.5
    kl_mean = kl[MASK].mean()
    value = 0.3 * X0 - 0.1
    vf = np.minimum((value - TARGET) ** 2, 10.0)  # RLlib: clamp the squared error at vf_clip_param
    assert ((value - TARGET) ** 2 > 10.0).sum() == 2, "the batch must exercise the value clip"
    entropy = 0.5 + 0.5 * math.log(2 * math.pi) + math.log(sd)
    clip_fraction = ((ratio < 0.7) | (ratio > 1.3))[MASK].mean()
    approx_kl = (normal_logp(ACTION, OLD_LOC, OLD_SCALE) - normal_logp(ACTION, mu, sd))[MASK].mean()

    assert out["loss_objective"].item() == pytest.approx(loss_objective, rel=1e-5)
    assert out["kl"].item() == pytest.approx(kl_mean, rel=1e-5)
    assert out["loss_kl"].item() == pytest.approx(0.2 * kl_mean, rel=1e-5)
    assert out["loss_critic"].item() == pytest.approx(vf.mean(), rel=1e-5)
    assert out["loss_entropy"].item() == 0.0
    assert out["entropy"].item() == pytest.approx(entropy, rel=1e-5)
    assert out["clip_fraction"].item() == pytest.approx(clip_fraction)
    assert out["approx_kl"].item() == pytest.approx(approx_kl, rel=1e-4)
    resid = TARGET - value
    assert out["explained_variance"].item() == pytest.approx(1 - resid.var() / TARGET.var(), rel=1e-5)


def test_gradient_of_the_total_matches_finite_differences():
    ppo = PPOConfig.paper()
    actor, critic = tiny_models()
    loss = SeaPPOLoss(actor, critic, ppo)
    td = batch()

    def total() -> torch.Tensor:
        out = loss(td)
        return out["loss_objective"] + out["loss_kl"] + out["loss_critic"] + out["loss_entropy"]

    theta = actor.module[0].module.theta
    t = total()
    t.backward()
    grad = theta.grad.item()
    eps = 1e-3
    with torch.no_grad():
        theta += eps
        up = total().item()
        theta -= 2 * eps
        down = total().item()
        theta += eps
    assert grad == pytest.approx((up - down) / (2 * eps), rel=2e-2, abs=1e-4)


def test_masked_steps_do_not_reach_the_policy_gradient():
    """The documented override choice: a masked step's action and log-prob change nothing."""
    ppo = PPOConfig.paper()
    grads = []
    for garbage in (0.0, 25.0):
        actor, critic = tiny_models()
        loss = SeaPPOLoss(actor, critic, ppo)
        td = batch()
        td["action"][4] = garbage  # the overridden step: safety applied something else
        out = loss(td)
        (out["loss_objective"] + out["loss_kl"] + out["loss_critic"]).backward()
        grads.append((actor.module[0].module.theta.grad.clone(), out["loss_objective"].detach()))
    assert torch.equal(grads[0][0], grads[1][0]) and torch.equal(grads[0][1], grads[1][1])
    # Without the mask the same change moves the policy loss: the mask is what removes it.
    a, c = tiny_models()
    unmasked = SeaPPOLoss(a, c, ppo)
    td0, td1 = batch(mask=False), batch(mask=False)
    td1["action"][4] = 25.0
    assert unmasked(td0)["loss_objective"].item() != unmasked(td1)["loss_objective"].item()


def test_the_value_loss_keeps_masked_steps():
    actor, critic = tiny_models()
    loss = SeaPPOLoss(actor, critic, PPOConfig.paper())
    masked, unmasked = loss(batch(mask=True)), loss(batch(mask=False))
    assert masked["loss_critic"].item() == unmasked["loss_critic"].item()


def test_torchrl_preset_equals_clip_ppo_loss():
    ppo = PPOConfig.torchrl()
    actor, critic = tiny_models()
    ours = SeaPPOLoss(actor, critic, ppo)
    theirs = ClipPPOLoss(actor, critic, clip_epsilon=ppo.clip_epsilon, entropy_coeff=ppo.entropy_coeff,
                         critic_coeff=ppo.value_loss_coeff, loss_critic_type="l2", normalize_advantage=True,
                         functional=False)
    theirs.set_keys(value="state_value")
    a, b = ours(batch(mask=False)), theirs(batch(mask=False))
    assert a["loss_kl"].item() == 0.0
    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction"):
        assert a[key].item() == pytest.approx(b[key].item(), rel=1e-5), key


def test_ppo2_value_clip_mode_is_torchrls():
    ppo = PPOConfig.torchrl()
    import dataclasses

    ppo = dataclasses.replace(ppo, value_clip_mode="ppo2", value_clip=0.2)
    actor, critic = tiny_models()
    ours = SeaPPOLoss(actor, critic, ppo)
    theirs = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, critic_coeff=0.25,
                         loss_critic_type="l2", normalize_advantage=True, clip_value=0.2, functional=False)
    theirs.set_keys(value="state_value")
    td = batch(mask=False)
    td.set("state_value", torch.zeros(5, 1))
    assert ours(td)["loss_critic"].item() == pytest.approx(theirs(td)["loss_critic"].item(), rel=1e-6)


@pytest.mark.parametrize("kl, expected", [(0.03, 0.3), (0.02, 0.2), (0.0051, 0.2), (0.004, 0.1), (0.0, 0.1)])
def test_adaptive_kl_rule_is_rllibs(kl, expected):
    c = AdaptiveKLController(0.2, 0.01)
    assert c.update(kl) == pytest.approx(expected)


def test_adaptive_kl_coefficient_is_used_by_the_loss():
    actor, critic = tiny_models()
    loss = SeaPPOLoss(actor, critic, PPOConfig.paper())
    first = loss(batch())["loss_kl"].item()
    loss.kl_coeff.fill_(0.4)
    assert loss(batch())["loss_kl"].item() == pytest.approx(2 * first, rel=1e-6)


def test_standardize_variants():
    x = torch.tensor([[1.0], [2.0], [3.0], [100.0]])
    m = torch.tensor([True, True, True, False])
    out = standardize(x, m, unbiased=False, eps=1e-4)
    ref = (np.array([1, 2, 3, 100.0]) - 2.0) / np.std([1, 2, 3.0])
    np.testing.assert_allclose(out.squeeze(-1).numpy(), ref, rtol=1e-6)
    unb = standardize(x, None, unbiased=True, eps=1e-6)
    torch.testing.assert_close(unb, (x - x.mean()) / x.std())
    const = standardize(torch.ones(3, 1), None, unbiased=False, eps=1e-4)
    assert torch.isfinite(const).all()
