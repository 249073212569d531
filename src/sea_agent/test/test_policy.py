"""sea_agent.ppo.models and sea_agent.ppo.policy: the networks, obs normalisation, fast inference = TorchRL actor."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from sea_agent.config import AgentConfig
from sea_agent.ppo.models import RunningObsNorm, action_to_current_a, gaussian_kl, make_actor_critic
from sea_agent.ppo.policy import FastPolicy, PolicyError, PolicyWeights

SCALES = torch.tensor([0.1, 0.5, 5.0, 80.0, 35.0])


def trained_like(cfg: AgentConfig, seed: int = 0):
    """Models with non-trivial statistics and weights (as after some learning)."""
    ac = make_actor_critic(cfg, seed=seed)
    g = torch.Generator().manual_seed(seed)
    ac.obs_norm.update(torch.randn(500, 5, generator=g) * SCALES)
    with torch.no_grad():
        for p in ac.policy_net.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return ac


def test_shapes_and_separate_networks():
    ac = make_actor_critic(AgentConfig())
    td = ac.actor(TensorDict({"observation": torch.randn(7, 5)}, [7]))
    assert td["action"].shape == (7, 1) and td["sample_log_prob"].shape == (7,)
    assert td["loc"].shape == (7, 1) and td["scale"].shape == (7, 1)
    assert ac.critic(td)["state_value"].shape == (7, 1)
    policy_params = {id(p) for p in ac.policy_net.parameters()}
    assert not policy_params & {id(p) for p in ac.value_net.parameters()}
    linears = [m for m in ac.policy_net.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [256, 256, 2]
    assert all(isinstance(m, torch.nn.Tanh) for m in ac.policy_net.body if not isinstance(m, torch.nn.Linear))


def test_rllib_normc_init_and_initial_policy():
    ac = make_actor_critic(AgentConfig())
    linears = [m for m in ac.policy_net.modules() if isinstance(m, torch.nn.Linear)]
    norms = linears[0].weight.norm(dim=1)
    torch.testing.assert_close(norms, torch.ones_like(norms))
    torch.testing.assert_close(linears[-1].weight.norm(dim=1), torch.full((2,), 0.01))
    # So the first policy is ~N(0, 1) in normalised units (one full current limit of exploration).
    loc, scale = ac.policy_net(torch.randn(100, 5))
    assert loc.abs().max() < 0.1 and (scale - 1).abs().max() < 0.1


def test_same_seed_same_weights():
    a = make_actor_critic(AgentConfig(), seed=4).policy_state_dict()
    b = make_actor_critic(AgentConfig(), seed=4).policy_state_dict()
    c = make_actor_critic(AgentConfig(), seed=5).policy_state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_obs_norm_matches_numpy_and_is_frozen_between_updates():
    norm = RunningObsNorm(5, clip=10.0)
    rng = np.random.default_rng(0)
    chunks = [rng.normal(size=(n, 5)) * [0.1, 0.5, 5, 80, 35] + [0.01, 0, 0, 20, 0] for n in (300, 1, 700)]
    x_before = torch.tensor(chunks[0][:3], dtype=torch.float32)
    out0 = norm(x_before)
    # No statistics yet: identity (loc 0, scale 1) within the clip.
    torch.testing.assert_close(out0, x_before.clamp(-10.0, 10.0))
    for c in chunks:
        norm.update(c)
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(norm.loc.numpy(), allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.scale.numpy(), allx.std(0, ddof=1), rtol=1e-5)
    y1 = norm(x_before)
    y2 = norm(x_before)  # forward does not move the statistics
    torch.testing.assert_close(y1, y2)
    assert norm.count.item() == 1001
    with pytest.raises(ValueError, match="non-finite"):
        norm.update(np.full((2, 5), np.nan))


def test_q_is_saturated_and_obs_clipped():
    norm = RunningObsNorm(5, clip=3.0, enabled=False, q_limit_rad=0.25)
    x = torch.tensor([[0.4, 1.0, 2.0, 3.0, 4.0], [-0.9, 0, 0, 0, 0]])
    out = norm(x)
    assert out[0, 0] == 0.25 and out[1, 0] == -0.25 and out[0, 4] == 4.0
    on = RunningObsNorm(5, clip=3.0, enabled=True)
    on.update(torch.randn(100, 5))
    assert on(torch.full((1, 5), 1e6)).max() == 3.0


@pytest.mark.parametrize("preset", ["paper", "torchrl"])
def test_fast_policy_equals_torchrl_actor(preset):
    cfg = AgentConfig().replace(ppo={"preset": preset} if preset == "paper" else {"init": "orthogonal"})
    ac = trained_like(cfg, seed=2)
    fp = FastPolicy(cfg, PolicyWeights(9, ac.policy_state_dict()), seed=123)
    rng = np.random.default_rng(1)
    torch.manual_seed(123)  # the actor samples from the global generator, seeded alike
    for _ in range(50):
        obs = (rng.normal(size=5) * SCALES.numpy()).tolist()
        out = fp.act(obs)
        td = ac.actor(TensorDict({"observation": torch.tensor([obs], dtype=torch.float32)}, [1]))
        assert out.loc == td["loc"].item() and out.scale == td["scale"].item()
        assert out.action == td["action"].item(), "same seed, same sample"
        assert out.log_prob == td["sample_log_prob"].item(), "bit-identical log-prob"
        assert out.policy_version == 9
        assert out.current_a == action_to_current_a(out.action, 0.75)


def test_log_prob_of_a_stored_sample_matches_torch_normal():
    cfg = AgentConfig()
    fp = FastPolicy(cfg, seed=0)
    out = fp.act([0.1, 0.0, 0.0, 10.0, 20.0])
    ref = torch.distributions.Normal(torch.tensor(out.loc), torch.tensor(out.scale)).log_prob(
        torch.tensor(out.action))
    assert out.log_prob == pytest.approx(ref.item(), rel=1e-6)


def test_deterministic_mode_is_the_mean():
    cfg = AgentConfig()
    ac = trained_like(cfg)
    fp = FastPolicy(cfg, PolicyWeights(1, ac.policy_state_dict()))
    obs = [0.05, 0.1, -1.0, 30.0, 40.0]
    a, b = fp.act(obs, deterministic=True), fp.act(obs, deterministic=True)
    assert a == b and a.deterministic and a.action == a.loc
    loc, _ = ac.policy_net(torch.tensor([obs]))
    assert a.loc == loc.item()


def test_current_is_clipped_and_the_sample_is_not():
    cfg = AgentConfig()
    fp = FastPolicy(cfg, seed=0)
    outs = [fp.act([0.0, 0.0, 0.0, 0.0, 0.0]) for _ in range(300)]
    assert all(abs(o.current_a) <= 0.75 for o in outs)
    assert any(abs(o.action) > 1.0 for o in outs)  # std ~1: some samples beyond the bounds
    big = [o for o in outs if abs(o.action) > 1.0]
    assert all(o.current_a == math.copysign(0.75, o.action) for o in big)


def test_rng_state_round_trip_reproduces_samples():
    fp = FastPolicy(AgentConfig(), seed=5)
    state = fp.rng_state()
    a = [fp.act([0.0] * 5).action for _ in range(5)]
    fp.set_rng_state(state)
    assert [fp.act([0.0] * 5).action for _ in range(5)] == a


@pytest.mark.parametrize("obs", [[0.0] * 4, [0.0, 0.0, 0.0, float("nan"), 0.0], [float("inf")] * 5])
def test_bad_observations_are_refused(obs):
    with pytest.raises(PolicyError):
        FastPolicy(AgentConfig()).act(obs)


def test_corrupt_weights_are_refused_at_inference():
    cfg = AgentConfig()
    sd = make_actor_critic(cfg).policy_state_dict()
    sd["body.4.bias"] = torch.full_like(sd["body.4.bias"], float("nan"))
    fp = FastPolicy(cfg, PolicyWeights(1, sd))
    with pytest.raises(PolicyError, match="non-finite"):
        fp.act([0.0] * 5)


def test_load_is_strict():
    fp = FastPolicy(AgentConfig())
    with pytest.raises(RuntimeError):
        fp.load(PolicyWeights(1, {"nonsense": torch.zeros(1)}))


def test_gaussian_kl_matches_torch():
    p = torch.distributions.Normal(torch.tensor([[0.3]]), torch.tensor([[0.7]]))
    q = torch.distributions.Normal(torch.tensor([[-0.2]]), torch.tensor([[1.3]]))
    ref = torch.distributions.kl_divergence(p, q).sum(-1)
    torch.testing.assert_close(gaussian_kl(p.loc, p.scale, q.loc, q.scale), ref)
