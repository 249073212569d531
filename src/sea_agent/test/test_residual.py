"""The residual formulation: PPO's bounded command on the tuned PID, its base and its safety at the start."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_agent.config import AgentConfig
from sea_agent.control.dob import DobSettings, NominalModel
from sea_agent.control.pid import PidBatch, PidController, PidGains
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import InProcessTrainer, run_episode
from sea_agent.sim.stacked import StackedEnvCore, StackedRuns
from sea_sim.plant import PlantParams

GAINS = PidGains(kp_a_per_n=0.012, ki_a_per_n_s=0.004, kd_a_s_per_n=2e-4, error_filter_hz=2.0)
DOB_SETTINGS = DobSettings(NominalModel(a=(-0.19, -0.08, -0.71), b=(80.0, -74.6)), q_cutoff_hz=10.0, q_order=2)
BASES = ("tuned-pid", "dob")
LIMIT_A = 0.75
RESIDUAL_A = 0.25


def residual_cfg(seed: int = 3, seconds: float = 2.0, base: str = "tuned-pid", **ppo) -> AgentConfig:
    return AgentConfig().replace(
        formulation={"episode_seconds": seconds, "seed": seed, "residual_base": base,
                     "residual_limit_a": RESIDUAL_A},
        ppo={"hidden_units": 32, "num_epochs": 2, "minibatch_size": 64, "train_batch_size": 150,
             "init_log_std": -1.6, **ppo})


def env_cfg(seed: int | None = None) -> EnvConfig:
    """The tuned-pid base with GAINS; a dob run takes DOB_SETTINGS on the same PID."""
    return EnvConfig(plant=PlantParams(), seed=seed, base_gains=GAINS, base_dob=DOB_SETTINGS)


finite_force = st.floats(-300.0, 300.0, allow_nan=False)
force = st.one_of(finite_force, st.just(math.nan))


@settings(max_examples=60, deadline=None)
@given(gains=st.builds(PidGains, kp_a_per_n=st.floats(0.0, 0.1), ki_a_per_n_s=st.floats(0.0, 0.05),
                       kd_a_s_per_n=st.floats(0.0, 1e-3), error_filter_hz=st.floats(0.0, 20.0)),
       inputs=st.lists(st.tuples(force, finite_force, force, finite_force), min_size=1, max_size=60))
def test_the_batched_pid_is_the_scalar_pid_element_by_element(gains, inputs):
    scalar = [PidController(gains), PidController(gains)]
    batch = PidBatch(gains, 2)
    for fd0, fm0, fd1, fm1 in inputs:
        out = batch.step(np.array([fd0, fd1]), np.array([fm0, fm1]))
        batch.applied(out)  # nothing clamped it: the anti-windup must not change anything
        ref = [scalar[0].step(fd0, fm0), scalar[1].step(fd1, fm1)]
        assert out.tolist() == ref
        assert batch.integral_n_s.tolist() == [scalar[0].integral_n_s, scalar[1].integral_n_s]


def test_a_masked_step_leaves_the_other_elements_alone():
    batch = PidBatch(GAINS, 3)
    batch.step(np.full(3, 20.0), np.zeros(3))
    before = {name: getattr(batch, name).copy() for name in PidBatch.STATE}
    out = batch.step(np.full(3, 40.0), np.zeros(3), mask=np.array([False, True, False]))
    for name in PidBatch.STATE:
        assert getattr(batch, name)[0] == before[name][0] and getattr(batch, name)[2] == before[name][2], name
    assert out[1] != before["output_a"][1] and out[0] == before["output_a"][0]


def test_the_integral_does_not_wind_up_against_a_clamp_it_cannot_see():
    """The supervisor lets nothing through (e.g. an override) while the error stays: no wind-up."""
    free, clamped = PidBatch(GAINS, 1), PidBatch(GAINS, 1)
    for _ in range(500):
        free.step(np.array([30.0]), np.array([0.0]))
        free.applied(free.output_a)
        clamped.step(np.array([30.0]), np.array([0.0]))
        clamped.applied(np.zeros(1))
    assert free.integral_n_s[0] > 100 * max(clamped.integral_n_s[0], 1e-9)
    assert clamped.integral_n_s[0] == pytest.approx(0.0, abs=1e-12)
    # Released, it answers with its proportional part only, not a wound-up integral.
    out = clamped.step(np.array([30.0]), np.array([0.0]))
    assert out[0] < free.output_a[0]


def test_the_residual_observation_carries_the_base_command():
    cfg = residual_cfg()
    core = SeaEnvCore(cfg, env_cfg(5))
    obs = core.reset()
    assert obs.shape == (1, 6) and core.obs_dim == 6
    pid = PidController(GAINS.__class__(**{**GAINS.__dict__, "output_limit_a": LIMIT_A}))
    integral_before = pid.integral_n_s
    assert obs[0, 5] == pid.step(obs[0, 4], obs[0, 3])
    clamped = 0
    for _ in range(60):
        s = core.step(np.zeros(1))  # no residual: the base alone drives the plant
        assert s.requested_current_a[0] == pytest.approx(obs[0, 5], abs=1e-12)
        short = s.requested_current_a[0] - s.applied_current_a[0]  # the supervisor held part of it back
        if (short > 1e-6 and pid.integral_n_s > integral_before) or \
                (short < -1e-6 and pid.integral_n_s < integral_before):
            pid._integral = integral_before  # the anti-windup rule: that tick's integration is undone
            clamped += 1
        integral_before = pid.integral_n_s
        assert s.obs[0, 5] == pid.step(s.obs[0, 4], s.obs[0, 3])
        obs = s.obs
    assert clamped == 1  # the first tick: the supervisor arms on it (DISARMED, 0 A applied)


@pytest.mark.parametrize("base", BASES)
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(50, 300))
def test_at_the_start_the_residual_policy_stays_within_the_bases_bounds(base, seed, steps):
    """Untrained policy, sampled as in training: the total is base + at most residual_limit_a, within +-limit."""
    cfg = residual_cfg(seed=seed % 1000 + 1, base=base)
    core = SeaEnvCore(cfg, env_cfg(seed))
    policy = FastPolicy(cfg, seed=seed)
    obs = core.reset()[0]
    for _ in range(steps):
        base_a = obs[5]
        out = policy.act(obs)
        assert abs(out.current_a) <= RESIDUAL_A
        s = core.step(np.array([out.action]))
        requested = s.requested_current_a[0]
        assert abs(requested - base_a) <= RESIDUAL_A + 1e-12
        assert abs(requested) <= LIMIT_A + 1e-12
        assert abs(s.applied_current_a[0]) <= LIMIT_A + 1e-12
        # The initial spread is small: the mean residual is within 0.05 A of the base.
        assert abs(out.loc) * RESIDUAL_A <= 0.05
        if s.terminated[0] or s.truncated[0]:
            obs = core.reset()[0]
        else:
            obs = s.obs[0]


def test_a_residual_run_trains_in_process_and_masks_only_what_safety_changed():
    cfg = residual_cfg(seed=4)
    with InProcessTrainer(cfg, EnvConfig(plant=PlantParams(), base_gains=GAINS)) as trainer:
        recs = trainer.train(2)
    assert [r.update is not None for r in recs] == [True, True]
    assert trainer.learner.version == 2
    first = trainer.learner.models.policy_net.body[0].weight
    assert first.shape[1] == 6
    # The total differs from the residual alone at every step: the learner's mask must compare totals.
    rec = run_episode(trainer.core, trainer.policy, EpisodeBuffer(cfg.formulation.steps_per_episode, 6))
    overridden = rec.batch.get("overridden")
    assert int(overridden.sum()) < overridden.numel() // 10  # what safety changed, not every step


@pytest.mark.parametrize("base", BASES)
def test_stacked_residual_runs_equal_the_runs_alone(base):
    cfgs = [residual_cfg(seed=31, base=base), residual_cfg(seed=32, base=base)]
    stacked = StackedRuns(cfgs, env_cfg())
    alone = [StackedRuns([c], env_cfg()) for c in cfgs]
    for _ in range(2):
        recs = stacked.train_round()
        for k, run in enumerate(alone):
            (rec,) = run.train_round()
            assert rec.metrics.reward_sum == pytest.approx(recs[k].metrics.reward_sum, rel=1e-4)
    for k, run in enumerate(alone):
        for x, y in zip(run.learners[0].params, stacked.learners[k].params, strict=True):
            assert torch.allclose(x, y, rtol=1e-5, atol=1e-6), k


@pytest.mark.parametrize("base", BASES)
def test_a_stacked_element_resumes_with_its_base_state(base):
    core = StackedEnvCore([residual_cfg(seed=41, base=base), residual_cfg(seed=42, base=base)], env_cfg())
    core.reset()
    for _ in range(40):
        core.step(np.full(2, 0.3))
    saved = core.element_state(1)
    ref = [core.step(np.zeros(2)).obs[1].copy() for _ in range(10)]
    core.set_element_state(1, saved)
    again = [core.step(np.zeros(2)).obs[1].copy() for _ in range(10)]
    assert np.array_equal(np.array(ref), np.array(again))
