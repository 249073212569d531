"""sea_agent.sim.stacked: K runs stacked in one process end where the same runs alone end."""

import numpy as np
import pytest
import torch

from sea_agent.config import AgentConfig
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.stacked import StackedEnvCore, StackedRuns, check_stackable
from sea_sim.plant import PlantParams


def cfg(seed: int, **ppo) -> AgentConfig:
    return AgentConfig().replace(formulation={"episode_seconds": 2.0, "seed": seed},
                                 ppo={"hidden_units": 32, "num_epochs": 3, "minibatch_size": 64,
                                      "train_batch_size": 150, **ppo})


def env_cfg() -> EnvConfig:
    return EnvConfig(plant=PlantParams())


def test_k3_stacked_runs_equal_three_runs_alone_after_two_updates():
    cfgs = [cfg(11), cfg(12, lr_start=1e-4, obs_norm="none"), cfg(13, shuffle_minibatches=False)]
    stacked = StackedRuns(cfgs, env_cfg())
    alone = [StackedRuns([c], env_cfg()) for c in cfgs]
    for _ in range(2):
        recs = stacked.train_round()
        for k, run in enumerate(alone):
            (rec,) = run.train_round()
            assert rec.metrics.reward_sum == pytest.approx(recs[k].metrics.reward_sum, rel=1e-4)
            assert rec.trajectory == recs[k].trajectory
    assert len({r.frequency_hz for r in recs}) == 3  # each run drew its own trajectory
    for k, run in enumerate(alone):
        a, b = run.learners[0], stacked.learners[k]
        assert a.version == b.version == 2
        for x, y in zip(a.params, b.params, strict=True):
            assert torch.allclose(x, y, rtol=1e-5, atol=1e-6), k
        assert a.kl_coeff == pytest.approx(b.kl_coeff)
        assert torch.equal(a.models.obs_norm.count, b.models.obs_norm.count)
    # The runs learned different things (different seeds and settings).
    assert not torch.allclose(stacked.learners[0].params[0], stacked.learners[2].params[0])


def test_stacked_env_element_is_the_batch1_env_of_its_seed():
    cfgs = [cfg(21), cfg(22)]
    stacked = StackedEnvCore(cfgs, env_cfg())
    alone = SeaEnvCore(cfgs[1], EnvConfig(plant=PlantParams(), seed=22))
    obs_s, obs_a = stacked.reset(), alone.reset()
    assert np.array_equal(obs_s[1], obs_a[0])
    rng = np.random.default_rng(0)
    for _ in range(50):
        u = rng.normal(size=2)
        s, a = stacked.step(u), alone.step(u[1:])
        assert np.array_equal(s.obs[1], a.obs[0])
    # An element put back to a saved state steps on as if nothing happened in between.
    saved = stacked.element_state(0)
    ref = [stacked.step(np.zeros(2)).obs[0].copy() for _ in range(5)]
    stacked.set_element_state(0, saved)
    again = [stacked.step(np.zeros(2)).obs[0].copy() for _ in range(5)]
    assert np.array_equal(np.array(ref), np.array(again))


def test_unstackable_configs_are_named():
    assert check_stackable([cfg(1), cfg(2, num_epochs=4)]) == "ppo.num_epochs differs between runs"
    assert check_stackable([cfg(1), cfg(2, lr_start=1e-3)]) is None
    with pytest.raises(ValueError, match="hidden_units"):
        StackedRuns([cfg(1), cfg(2, hidden_units=16)], env_cfg())


def test_a_checkpoint_of_the_first_stacked_code_resumes_like_a_current_one():
    """Studies run for hours: a checkpoint written before an update (Euler state without its clock,
    supervisors pickled before attributes were added) must resume, and exactly as a current one."""
    import copy

    run = StackedRuns([cfg(21)], env_cfg())
    run.train_round()
    state = run.run_state(0)
    legacy = copy.deepcopy(state)
    euler = legacy["env"]["euler"]
    legacy["env"]["euler"] = {"q": euler["_q_rad"], "q_dot": euler["_q_dot_rad_s"], "n": euler["_n"]}
    sup = legacy["env"]["lists"]["supervisors"]
    added = [k for k in vars(sup) if k.startswith("_agents")]
    assert added, "the test needs an attribute newer than the first stacked code"
    for k in added:
        delattr(sup, k)
    resumed = []
    for s in (state, legacy):
        r = StackedRuns([cfg(21)], env_cfg())
        r.load_run_state(0, s)
        (rec,) = r.train_round()
        resumed.append((rec.metrics.reward_sum, [p.clone() for p in r.learners[0].params]))
    assert resumed[0][0] == resumed[1][0]
    for x, y in zip(resumed[0][1], resumed[1][1], strict=True):
        assert torch.equal(x, y)
