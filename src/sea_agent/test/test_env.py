"""sea_agent.sim.env: the plant as a batched TorchRL env with the graph's observation, safety and episode rules."""

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import LIMIT_BOUNDARY, LIMIT_DISARMED, LIMIT_ESTOP, LIMIT_NONE
from sea_agent.ppo.models import make_actor_critic
from sea_agent.sim.env import EnvConfig, EnvError, SeaEnv, SeaEnvCore
from sea_common.derivatives import ForwardEuler
from sea_safety.supervisor import SafetyConfig, SensorTick, State
from sea_sim.plant import PlantParams
from sea_task.reward import step_reward
from sea_task.trajectory import SineTrajectory, training_trajectory

CFG = AgentConfig().replace(formulation={"episode_seconds": 3.0, "seed": 4})


def core(batch: int = 1, safety: SafetyConfig | None = None, seed: int = 0, cfg: AgentConfig = CFG,
         trajectory=None) -> SeaEnvCore:
    return SeaEnvCore(cfg, EnvConfig(batch_size=batch, plant=PlantParams(), safety=safety or SafetyConfig(),
                                     seed=seed), trajectory)


def test_torchrl_specs_and_rollout():
    env = SeaEnv(CFG, EnvConfig(batch_size=2, plant=PlantParams(), safety=SafetyConfig()))
    check_env_specs(env)
    env.set_seed(1)
    actor = make_actor_critic(CFG).actor
    td = env.rollout(50, actor, break_when_any_done=False)
    assert td.batch_size == (2, 50)
    assert td["next", "observation"].shape == (2, 50, 5)
    assert td["next", "reward"].shape == (2, 50, 1)
    assert td["next", "limit"][:, 0].tolist() == [LIMIT_DISARMED] * 2  # no agent command seen yet
    assert (td["next", "limit"][:, 1:] == LIMIT_NONE).any()


def test_observation_is_the_drivers_and_the_reward_the_papers():
    c = core()
    obs = c.reset()
    traj = c.trajectories[0]
    euler = ForwardEuler(max_gap_s=0.1)
    q0 = obs[0, 0]
    assert tuple(obs[0, 1:3]) == (0.0, 0.0) and obs[0, 4] == traj.force_n(0.0)
    euler.update(0.0, q0)
    rng = np.random.default_rng(0)
    for k in range(1, 150):
        s = c.step(np.array([rng.uniform(-1.5, 1.5)]))
        q = c.plant.measure().q_joint_rad[0]
        q_dot, q_ddot = euler.update(k * 0.01, q)
        assert s.obs[0, 0] == q
        assert s.obs[0, 1] == pytest.approx(q_dot, abs=1e-9) and s.obs[0, 2] == pytest.approx(q_ddot, abs=1e-6)
        assert s.obs[0, 3] == c.plant.measure().force_n[0] == s.force_n[0]
        assert s.obs[0, 4] == pytest.approx(traj.force_n(k * 0.01)) == s.desired_force_n[0]
        assert s.reward[0] == pytest.approx(step_reward(s.desired_force_n[0], s.force_n[0], 1e6))
        assert abs(s.requested_current_a[0]) <= 0.75


def test_episodes_truncate_at_the_time_limit_and_draw_their_trajectories():
    c = core()
    for episode in range(2):
        c.reset()
        assert c.episode_ids[0] == episode
        # The env's seed (0 here) is the run seed of its trajectory draws.
        expected, seed = training_trajectory(dataclasses.replace(CFG.formulation, seed=0), episode)
        assert c.trajectories[0] == expected and c.episode_seeds[0] == seed
        for k in range(CFG.formulation.steps_per_episode):
            s = c.step(np.zeros(1))
            assert s.truncated[0] == (k == CFG.formulation.steps_per_episode - 1)
            assert not s.terminated[0]


def test_learning_boundary_overrides_with_the_restoring_current():
    c = core()
    c.reset()
    seen = []
    for _ in range(800):
        s = c.step(np.array([1.0]))  # +0.75 A: swings the pendulum to q > 0
        seen.append((s.obs[0, 0], int(s.limit[0]), s.applied_current_a[0], bool(s.overridden[0])))
        if s.truncated[0] or s.terminated[0]:
            break
    boundary = [x for x in seen if x[1] == LIMIT_BOUNDARY]
    assert boundary, "the pendulum never reached the learning boundary"
    assert all(x[2] == -0.2 and x[3] for x in boundary), "restoring current of sign -q, marked overridden"
    assert not any(x[1] == LIMIT_ESTOP for x in seen), "the boundary keeps the pendulum off the e-stop"
    first = next(i for i, x in enumerate(seen) if x[1] == LIMIT_BOUNDARY)
    assert seen[first - 1][0] > 0.25 or seen[first][0] > 0.25


def test_estop_terminates_and_reset_rearms():
    c = core(safety=SafetyConfig(boundary_enabled=False))
    c.reset()
    for _ in range(1000):
        s = c.step(np.array([1.0]))
        if s.terminated[0]:
            break
    assert s.terminated[0] and not s.truncated[0] and s.safety_state[0] == State.ESTOP
    assert abs(s.obs[0, 0]) > 0.35 or abs(s.force_n[0]) > 1700
    obs = c.reset()
    assert c.safety.state[0] != State.ESTOP and abs(obs[0, 0]) < 0.01
    s = c.step(np.array([0.2]))
    assert s.limit[0] == LIMIT_ESTOP  # the tick the supervisor answered before the re-arm
    s = c.step(np.array([0.2]))
    assert s.limit[0] == LIMIT_NONE and s.applied_current_a[0] == pytest.approx(0.15)


def test_same_seed_same_episode_bit_for_bit():
    runs = []
    for seed in (7, 7, 8):
        c = core(seed=seed)
        c.reset()
        rng = np.random.default_rng(1)
        runs.append(np.stack([c.step(np.array([rng.normal()])).obs[0] for _ in range(200)]))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_batched_elements_and_partial_reset():
    c = core(batch=3, trajectory=SineTrajectory(0.2, 50.0))
    c.reset()
    for _ in range(20):
        c.step(np.array([0.3, -0.3, 0.0]))
    before = c.obs.copy()
    obs = c.reset(np.array([False, True, False]))
    assert np.array_equal(obs[[0, 2]], before[[0, 2]])
    assert c.step_in_episode.tolist() == [20, 0, 20] and c.episode_ids.tolist() == [0, 3, 2]
    s = c.step(np.array([0.3, -0.3, 0.0]))
    assert s.applied_current_a[0] > 0 > s.applied_current_a[1]


def test_torchrl_partial_reset():
    env = SeaEnv(CFG, EnvConfig(batch_size=2, plant=PlantParams(), safety=SafetyConfig()))
    td = env.reset()
    td["action"] = torch.zeros(2, 1)
    for _ in range(5):
        td = env.step(td)["next"].clone().set("action", torch.zeros(2, 1))
    td.set("_reset", torch.tensor([[True], [False]]))
    out = env.reset(td)
    assert env.core.step_in_episode.tolist() == [0, 5]
    assert out["observation"].shape == (2, 5)


def test_bad_input_and_configuration():
    c = core()
    with pytest.raises(EnvError, match="reset"):
        c.step(np.zeros(1))
    c.reset()
    with pytest.raises(EnvError, match="non-finite"):
        c.step(np.array([float("nan")]))
    with pytest.raises(EnvError, match="latency"):
        SeaEnvCore(CFG, EnvConfig(plant=PlantParams(), command_latency_s=0.02))
    with pytest.raises(EnvError, match="batch_size"):
        SeaEnvCore(CFG, EnvConfig(batch_size=0, plant=PlantParams()))


def test_command_latency_delays_the_effect():
    fast = core(seed=3)
    slow = SeaEnvCore(CFG, EnvConfig(plant=PlantParams(), safety=SafetyConfig(), seed=3,
                                     command_latency_s=0.005))
    fast.reset()
    slow.reset()
    for _ in range(3):
        a, b = fast.step(np.array([1.0])), slow.step(np.array([1.0]))
    assert a.applied_current_a[0] == b.applied_current_a[0]
    assert not np.array_equal(a.obs, b.obs)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=50, max_size=200), st.integers(0, 2**16))
def test_what_reaches_the_plant_stays_within_the_safety_limits(actions, seed):
    """Whatever the policy samples: |applied| <= 0.75 A when armed, the restoring current of sign -q
    at the boundary, zero when latched, and never above the 1.5 A clamp."""
    c = core(seed=seed)
    c.reset()
    q_before = c.obs[0, 0]
    for u in actions:
        s = c.step(np.array([u]))
        applied, limit = s.applied_current_a[0], int(s.limit[0])
        assert abs(applied) <= 1.5
        if limit in (LIMIT_NONE, 1):
            assert abs(applied) <= 0.75 + 1e-12
            assert applied == pytest.approx(np.clip(u, -1, 1) * 0.75)
        elif limit == LIMIT_BOUNDARY:
            assert applied == pytest.approx(-0.2 * np.sign(q_before))
        else:
            assert applied == 0.0
        q_before = s.obs[0, 0]
        if s.terminated[0] or s.truncated[0]:
            c.reset()
            q_before = c.obs[0, 0]


def test_desired_force_past_the_episode_end_is_the_trajectorys():
    """F_d comes from a grid computed at reset; an element stepped past its episode's end (no reset)
    still gets the trajectory's F_d."""
    c = core(batch=2, trajectory=SineTrajectory(0.3, 50.0))
    c.reset()
    steps = CFG.formulation.steps_per_episode
    for k in range(1, steps + 20):
        s = c.step(np.zeros(2))
        assert s.desired_force_n.tolist() == [float(c.trajectories[0].force_n(k * 0.01))] * 2
    assert s.truncated.all()


def test_the_supervisors_go_on_as_scalar_supervisors():
    """safety.supervisor(b) is element b as the graph's Supervisor: fed the same ticks, it decides the same."""
    c = core(batch=2, safety=SafetyConfig(boundary_enabled=False, estop_q_rad=0.05))
    c.reset()
    for _ in range(30):
        c.step(np.array([1.0, -0.5]))
    scalar = [c.safety.supervisor(b) for b in range(2)]
    for _ in range(200):
        now = c.ticks * c.dt
        answers = [sup.on_agent_command(int(c.ticks[b]), 0.75 * u, float(now[b]))
                   for b, (sup, u) in enumerate(zip(scalar, (1.0, -0.5), strict=True))]
        s = c.step(np.array([1.0, -0.5]))
        for b, sup in enumerate(scalar):
            tick = SensorTick(int(c.ticks[b]), float(c.ticks[b] * c.dt), float(s.obs[b, 0]), float(s.obs[b, 3]),
                              float(s.obs[b, 1]), float(s.obs[b, 2]))
            sup.on_tick(tick, float(c.ticks[b] * c.dt))
            assert s.safety_state[b] == sup.state
            if answers[b] is not None:
                assert (s.applied_current_a[b], s.limit[b]) == (answers[b].current_a, answers[b].limit)
    assert (s.safety_state == State.ESTOP).any()
