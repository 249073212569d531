"""The residual formulation on the DOB + PID base: the batched DOB, where the residual goes in, and the env."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_agent.config import AgentConfig
from sea_agent.control.dob import DobBatch, DobController, DobSettings, NominalModel
from sea_agent.control.pid import PidGains
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import InProcessTrainer
from sea_sim.plant import PlantParams

GAINS = PidGains(kp_a_per_n=0.02, ki_a_per_n_s=0.002, error_filter_hz=1.0)
MODEL = NominalModel(a=(-0.19, -0.08, -0.71), b=(80.0, -74.6))
DOB = DobSettings(MODEL, q_cutoff_hz=10.0, q_order=2)
LIMIT_A = 0.75
RESIDUAL_A = 0.25


def dob_cfg(seed: int = 3, seconds: float = 2.0) -> AgentConfig:
    return AgentConfig().replace(
        formulation={"episode_seconds": seconds, "seed": seed, "residual_base": "dob",
                     "residual_limit_a": RESIDUAL_A},
        ppo={"hidden_units": 32, "num_epochs": 2, "minibatch_size": 64, "train_batch_size": 150,
             "init_log_std": -1.6})


def env_cfg(seed: int | None = None) -> EnvConfig:
    return EnvConfig(plant=PlantParams(), seed=seed, base_gains=GAINS, base_dob=DOB)


finite_force = st.floats(-300.0, 300.0, allow_nan=False)
force = st.one_of(finite_force, st.just(math.nan))


@settings(max_examples=60, deadline=None)
@given(model=st.sampled_from([MODEL, NominalModel(a=(-0.9,), b=(50.0,)), NominalModel(a=(-0.5, -0.3), b=(60.0, 20.0))]),
       cutoff_hz=st.floats(0.5, 40.0), order=st.integers(1, 3),
       inputs=st.lists(st.tuples(force, finite_force, force, finite_force), min_size=1, max_size=80))
def test_the_batched_dob_is_the_scalar_dob_element_by_element(model, cutoff_hz, order, inputs):
    settings_ = DobSettings(model, q_cutoff_hz=cutoff_hz, q_order=order)
    scalar = [DobController(GAINS, settings_), DobController(GAINS, settings_)]
    batch = DobBatch(GAINS, settings_, 2)
    for fd0, fm0, fd1, fm1 in inputs:
        out = batch.step(np.array([fd0, fd1]), np.array([fm0, fm1]))
        ref = [scalar[0].step(fd0, fm0), scalar[1].step(fd1, fm1)]
        assert out.tolist() == pytest.approx(ref, abs=1e-9)
        assert batch.disturbance_a.tolist() == pytest.approx([s.disturbance_a for s in scalar], abs=1e-9)


def test_a_masked_step_leaves_the_other_elements_alone():
    batch = DobBatch(GAINS, DOB, 3)
    for k in range(10):
        batch.step(np.full(3, 20.0), np.full(3, 2.0 * k))
    before = batch.element_state(0), batch.element_state(2)
    out_before = batch.output_a.copy()
    out = batch.step(np.full(3, 40.0), np.full(3, 30.0), mask=np.array([False, True, False]))
    assert (batch.element_state(0), batch.element_state(2)) == before
    assert out[1] != out_before[1] and out[0] == out_before[0] and out[2] == out_before[2]


def _run_on_the_nominal_model(tell_the_observer: bool, residual_a: float = 0.1, ticks: int = 300) -> DobBatch:
    """The DOB on a plant that is exactly its nominal model, a constant residual on top of its command."""
    base = DobBatch(GAINS, DOB, 1)
    u_hist, f_hist = [0.0] * len(MODEL.b), [0.0] * len(MODEL.a)
    for _ in range(ticks):
        f = (-sum(a * y for a, y in zip(MODEL.a, f_hist, strict=True))
             + sum(b * u for b, u in zip(MODEL.b, u_hist, strict=True)))
        f_hist = [f, *f_hist[:-1]]
        out = float(base.step(np.array([0.0]), np.array([f]))[0])
        total = out + residual_a
        u_hist = [total, *u_hist[:-1]]
        if tell_the_observer:
            base.applied(np.array([total]), np.array([residual_a]))
        else:  # the observer takes its own output for the input: the residual looks like a disturbance
            base.applied(np.array([out]), np.array([0.0]))
    return base


def test_the_residual_is_a_known_input_to_the_observer_not_a_disturbance():
    told = _run_on_the_nominal_model(True)
    assert abs(told.disturbance_a[0]) < 1e-6  # the model explains every force: nothing to cancel
    untold = _run_on_the_nominal_model(False)
    assert untold.disturbance_a[0] == pytest.approx(0.1, abs=0.01)  # it would cancel the residual


def test_the_env_builds_the_dob_base_and_its_observation():
    core = SeaEnvCore(dob_cfg(), env_cfg(5))
    assert isinstance(core.base, DobBatch) and core.base.settings == DOB
    obs = core.reset()
    for _ in range(50):
        s = core.step(np.zeros(1))  # no residual: the base alone drives the plant
        assert s.requested_current_a[0] == pytest.approx(obs[0, 5], abs=1e-12)
        obs = s.obs
    assert np.isfinite(obs).all() and core.base.ticks[0] == 51


def test_a_dob_residual_run_trains_in_process():
    cfg = dob_cfg(seed=4)
    with InProcessTrainer(cfg, env_cfg()) as trainer:
        recs = trainer.train(2)
    assert [r.update is not None for r in recs] == [True, True]
    assert trainer.learner.models.policy_net.body[0].weight.shape[1] == 6
