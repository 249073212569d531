"""sea_agent.ppo.fused: the fused loss, its gradients and whole updates equal the TorchRL ClipPPOLoss path."""

import pytest
import torch

from sea_agent.config import AgentConfig, PPOConfig
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.fused import FusedPPO, RunData
from sea_agent.ppo.learner import Learner
from sea_agent.ppo.losses import MASK_KEY, make_loss
from sea_agent.ppo.models import make_actor_critic
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode
from sea_sim.plant import PlantParams

PRESETS = {"paper": PPOConfig.paper, "torchrl": PPOConfig.torchrl}


def small(preset: str, **ppo) -> AgentConfig:
    return AgentConfig(ppo=PRESETS[preset]()).replace(
        formulation={"episode_seconds": 2.0, "seed": 3},
        ppo={"hidden_units": 32, "num_epochs": 3, "minibatch_size": 64, **ppo})


def episode(cfg: AgentConfig, seed: int = 0):
    core = SeaEnvCore(cfg, EnvConfig(plant=PlantParams(), seed=seed))
    return run_episode(core, FastPolicy(cfg, seed=seed), EpisodeBuffer(cfg.formulation.steps_per_episode)).batch


def random_minibatch(cfg: AgentConfig, n: int = 96, seed: int = 0):
    """A TensorDict minibatch as SeaPPOLoss reads it (random, with a partial learn mask)."""
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 5, generator=g) * torch.tensor([0.1, 0.5, 5.0, 40.0, 30.0])
    loc = torch.randn(n, 1, generator=g) * 0.3
    scale = torch.rand(n, 1, generator=g) * 0.8 + 0.3
    action = loc + scale * torch.randn(n, 1, generator=g)
    logp = torch.distributions.Normal(loc, scale).log_prob(action).squeeze(-1)
    td = TensorDict({"observation": obs, "action": action, "sample_log_prob": logp, "loc": loc, "scale": scale,
                     "advantage": torch.randn(n, 1, generator=g), "value_target": torch.randn(n, 1, generator=g),
                     MASK_KEY: torch.rand(n, generator=g) > 0.2}, [n])
    return td


@pytest.mark.parametrize("preset", ["paper", "torchrl"])
def test_loss_terms_and_gradients_equal_sea_ppo_loss(preset):
    cfg = small(preset)
    models = make_actor_critic(cfg, seed=5)
    # Perturb the nets off their init so that ratios, clipping and the value loss are all non-trivial.
    with torch.no_grad():
        for p in list(models.policy_net.parameters()) + list(models.value_net.parameters()):
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())) * 0.2)
    loss = make_loss(models, cfg.ppo)
    loss.kl_coeff.fill_(0.7)
    td = random_minibatch(cfg)
    ref = loss(td)
    ref_total = ref["loss_objective"] + ref["loss_critic"] + ref["loss_kl"] + ref["loss_entropy"]
    params = list(models.policy_net.parameters()) + list(models.value_net.parameters())
    ref_grads = torch.autograd.grad(ref_total, params)
    assert 0.0 < float(ref["clip_fraction"]) < 1.0  # the clipped branch is exercised

    opt = torch.optim.Adam(params)
    fused = FusedPPO(cfg.ppo, [(models.policy_net, models.value_net)], [opt])
    mask = td[MASK_KEY].unsqueeze(0)
    x = models.obs_norm(td["observation"]).unsqueeze(0)
    terms = fused.loss_terms(x, td["action"].T, td["sample_log_prob"].unsqueeze(0), td["loc"].T, td["scale"].T,
                             td["advantage"].T, td["value_target"].T, mask, torch.ones_like(mask),
                             torch.tensor([0.7]))
    for key in ("loss_objective", "loss_critic", "loss_kl", "loss_entropy", "entropy", "kl", "approx_kl",
                "clip_fraction", "explained_variance"):
        assert float(terms[key][0].detach()) == pytest.approx(float(ref[key]), rel=1e-4, abs=1e-6), key
    total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_kl"] + terms["loss_entropy"]
    total.sum().backward()  # the autograd gradient of the whole fused graph
    autograd = [FusedPPO._from_view(view, p).clone() for p, view in zip(params, fused.grad_views[0], strict=True)]
    fused.step_grads(x, td["action"].T, td["sample_log_prob"].unsqueeze(0), td["loc"].T, td["scale"].T,
                     td["advantage"].T, td["value_target"].T, mask, torch.ones_like(mask), torch.tensor([0.7]))
    for (i, p), g_ref, g_auto, view in zip(enumerate(params), ref_grads, autograd, fused.grad_views[0], strict=True):
        g = FusedPPO._from_view(view, p)  # the written-out backward of the update's steps
        assert torch.allclose(g_auto, g_ref, rtol=1e-4, atol=1e-6), f"autograd gradient of parameter {i}"
        assert torch.allclose(g, g_ref, rtol=1e-4, atol=1e-6), f"gradient of parameter {i}"


@pytest.mark.parametrize("preset", ["paper", "torchrl"])
def test_updates_equal_the_torchrl_path(preset):
    """Two whole updates (GAE, standardisation, epochs, Adam, KL rule) on a batch with overridden steps."""
    cfg = small(preset)
    batch = episode(cfg)
    batch["overridden"][::7] = True
    ref, fast = Learner(cfg, fused=False), Learner(cfg, fused=True)
    for _ in range(2):
        m_ref, m_fast = ref.update(batch), fast.update(batch)
    for a, b in zip(ref.params, fast.params, strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
    assert not torch.equal(ref.params[0], make_actor_critic(cfg).policy_net.body[0].weight)  # it learned
    for key in ("loss_policy", "loss_value", "kl", "entropy", "approx_kl", "explained_variance"):
        assert getattr(m_fast, key) == pytest.approx(getattr(m_ref, key), rel=1e-3, abs=1e-6), key
    assert (m_fast.grad_steps, m_fast.kl_coeff, m_fast.clip_fraction) == pytest.approx(
        (m_ref.grad_steps, m_ref.kl_coeff, m_ref.clip_fraction), abs=1e-6)
    s_ref, s_fast = ref.state_dict()["optimizer"]["state"], fast.state_dict()["optimizer"]["state"]
    assert s_ref.keys() == s_fast.keys()
    for i in s_ref:
        assert float(s_ref[i]["step"]) == float(s_fast[i]["step"])
        for key in ("exp_avg", "exp_avg_sq"):
            assert torch.allclose(s_ref[i][key], s_fast[i][key], rtol=1e-3, atol=1e-9), (i, key)


@pytest.mark.parametrize("switch", [{"shuffle_minibatches": False}, {"bootstrap_timeout": False},
                                    {"max_grad_norm": 0.05}, {"lr_decay_start_episode": 1, "lr_start": 2e-4}])
def test_rllib_switches_equal_on_both_paths_and_change_the_update(switch):
    """The RLlib switches (and grad clipping, a delayed decay) on both paths: equal, and they matter."""
    cfg = small("paper", **switch)
    batch = episode(cfg)
    ref, fast, ours = Learner(cfg, fused=False), Learner(cfg, fused=True), Learner(small("paper"), fused=True)
    ref.update(batch), fast.update(batch), ours.update(batch)
    for a, b in zip(ref.params, fast.params, strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
    assert not all(torch.allclose(a, c, rtol=1e-4, atol=1e-6) for a, c in zip(ref.params, ours.params, strict=True))


def test_stacked_runs_equal_runs_alone():
    """Three runs in one FusedPPO (own lr, KL coefficient, generator, batch length) = each alone."""
    cfg = small("paper")
    runs = [make_actor_critic(cfg, seed=s) for s in (1, 2, 3)]
    alone = [make_actor_critic(cfg, seed=s) for s in (1, 2, 3)]
    lengths = (200, 200, 150)  # one run's episode ended early (an e-stop)
    g = torch.Generator().manual_seed(0)
    data = []
    for n in lengths:
        loc = torch.randn(n, generator=g) * 0.3
        scale = torch.rand(n, generator=g) + 0.3
        action = loc + scale * torch.randn(n, generator=g)
        done = torch.zeros(n, dtype=torch.bool)
        done[-1] = True
        data.append(RunData(obs=torch.randn(n, 5, generator=g), next_obs=torch.randn(n, 5, generator=g),
                            action=action, log_prob=torch.distributions.Normal(loc, scale).log_prob(action),
                            loc=loc, scale=scale, reward=-torch.rand(n, generator=g), done=done,
                            terminated=torch.zeros(n, dtype=torch.bool), learn_mask=torch.rand(n, generator=g) > 0.1))
    lrs, kls = (5e-5, 1e-4, 3e-5), (0.2, 0.3, 0.1)

    def opt(m):
        return torch.optim.Adam(list(m.policy_net.parameters()) + list(m.value_net.parameters()))

    opts = [opt(m) for m in runs]
    stacked = FusedPPO(cfg.ppo, [(m.policy_net, m.value_net) for m in runs], opts)
    res = stacked.update(data, lrs, kls, [torch.Generator().manual_seed(10 + i) for i in range(3)])
    stacked.export()
    for i, m in enumerate(alone):
        one = FusedPPO(cfg.ppo, [(m.policy_net, m.value_net)], [opt(m)])
        (r,) = one.update([data[i]], [lrs[i]], [kls[i]], [torch.Generator().manual_seed(10 + i)])
        one.export()
        assert r["grad_steps"] == res[i]["grad_steps"] == 3 * -(-lengths[i] // 64)
        assert r["kl"] == pytest.approx(res[i]["kl"], rel=1e-4)
        for a, b in zip(m.policy_net.parameters(), runs[i].policy_net.parameters(), strict=True):
            assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)
        for a, b in zip(m.value_net.parameters(), runs[i].value_net.parameters(), strict=True):
            assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)
