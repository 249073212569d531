"""Domain randomisation in the in-process environment: each reset draws the element's own stand."""

from __future__ import annotations

import numpy as np
import pytest

from sea_agent.config import AgentConfig
from sea_agent.sim.env import EnvConfig, EnvError, SeaEnvCore
from sea_agent.sim.stacked import StackedEnvCore, StackedRuns
from sea_sim.plant import PlantParams
from sea_sim.randomise import STAND_RANGES, ParamRanges


def cfg(seed: int = 1) -> AgentConfig:
    return AgentConfig().replace(formulation={"episode_seconds": 0.5, "seed": seed},
                                 ppo={"hidden_units": 32, "num_epochs": 2, "minibatch_size": 32,
                                      "train_batch_size": 50})


def ranges(mapping=None) -> ParamRanges:
    return ParamRanges.from_mapping(STAND_RANGES if mapping is None else mapping, PlantParams())


def run(core: SeaEnvCore, steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = [core.reset().copy()]
    for _ in range(steps):
        out.append(core.step(rng.uniform(-0.5, 0.5, core.b)).obs.copy())
    return np.array(out)


def test_every_reset_draws_each_element_its_own_stand():
    core = SeaEnvCore(cfg(), EnvConfig(batch_size=3, plant=PlantParams(), randomise=ranges()))
    core.reset()
    first = [core.plant.element_params(b) for b in range(3)]
    assert len({p.pendulum_mass_kg for p in first}) == 3
    seen_latencies = set(core.latency_steps.tolist())
    core.reset(np.array([False, True, False]))
    again = [core.plant.element_params(b) for b in range(3)]
    assert again[0] == first[0] and again[2] == first[2] and again[1] != first[1]
    for _ in range(20):
        core.reset()
        assert all(0 <= s <= 60 for s in core.latency_steps)  # 0-3 ms in 50 us plant steps
        seen_latencies.update(core.latency_steps.tolist())
        for b in range(3):
            p = core.plant.element_params(b)
            assert 0.16 <= p.lever_arm_m <= 0.20
    assert len(seen_latencies) > 10  # drawn per element and reset, not fixed


def test_a_range_pinned_to_one_value_is_that_fixed_stand():
    stand = PlantParams(pendulum_mass_kg=27.0, lever_arm_m=0.2, friction_stiction_n=95.0)
    pinned = ranges({"pendulum_mass_kg": [27.0, 27.0], "lever_arm_m": [0.2, 0.2],
                     "friction_stiction_n": [95.0, 95.0], "command_latency_s": [0.002, 0.002]})
    a = SeaEnvCore(cfg(), EnvConfig(batch_size=2, plant=PlantParams(), randomise=pinned, seed=5))
    b = SeaEnvCore(cfg(), EnvConfig(batch_size=2, plant=stand, command_latency_s=0.002, seed=5))
    assert np.array_equal(run(a, 120), run(b, 120))


def test_the_drawn_encoder_offset_is_in_the_first_observation():
    offset = ranges({"encoder_offset_rad": [0.05, 0.05]})
    a = SeaEnvCore(cfg(), EnvConfig(plant=PlantParams(), randomise=offset, seed=2))
    b = SeaEnvCore(cfg(), EnvConfig(plant=PlantParams(), seed=2))
    q_a, q_b = a.reset()[0, 0], b.reset()[0, 0]
    assert q_a - q_b == pytest.approx(0.05, abs=2e-4)  # within the encoder's quantisation
    for _ in range(30):
        s = a.step(np.zeros(1))
    assert s.obs[0, 0] > 0.04  # the offset stays over the episode


def test_a_stacked_randomised_element_is_the_batch1_core_of_its_seed():
    cfgs = [cfg(21), cfg(22)]
    env_cfg = EnvConfig(plant=PlantParams(), randomise=ranges())
    stacked = StackedEnvCore(cfgs, env_cfg)
    alone = SeaEnvCore(cfgs[1], EnvConfig(plant=PlantParams(), randomise=ranges(), seed=22))
    for _ in range(3):  # three episodes: three draws
        obs_s, obs_a = stacked.reset(), alone.reset()
        assert stacked.plant.element_params(1) == alone.plant.element_params(0)
        assert np.array_equal(obs_s[1], obs_a[0])
        for _ in range(40):
            u = np.array([0.2, -0.3])
            assert np.array_equal(stacked.step(u).obs[1], alone.step(u[1:]).obs[0])
    saved = stacked.element_state(0)
    stacked.reset()
    stacked.set_element_state(0, saved)
    ref = stacked.plant.element_params(0)
    stacked.reset(np.array([True, False]))
    stacked.set_element_state(0, saved)
    assert stacked.plant.element_params(0) == ref
    first = stacked.dr_rngs[0].random()
    stacked.set_element_state(0, saved)
    assert stacked.dr_rngs[0].random() == first  # the draws resume where the state was taken


def test_randomised_runs_train_stacked():
    runs = StackedRuns([cfg(31), cfg(32)], EnvConfig(plant=PlantParams(), randomise=ranges()))
    recs = runs.train_round()
    assert all(r.update is not None for r in recs)


def test_a_randomise_base_with_another_integration_step_is_refused():
    other = ParamRanges.from_mapping({"pendulum_mass_kg": [20.0, 25.0]},
                                     PlantParams(integration_step_s=1e-4))
    with pytest.raises(EnvError, match="integration_step_s"):
        SeaEnvCore(cfg(), EnvConfig(plant=PlantParams(), randomise=other))
