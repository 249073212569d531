"""sea_agent.sim.stacked: K runs stacked in one process end where the same runs alone end."""

import copy

import numpy as np
import pytest
import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import EpisodeBuffer, is_overridden
from sea_agent.ppo.policy import PolicyOutput
from sea_agent.sim.env import CoreStep, EnvConfig, SeaEnvCore
from sea_agent.sim.stacked import _CORE_ARRAYS, StackedEnvCore, StackedPolicy, StackedRuns, check_stackable
from sea_safety.supervisor import SafetyConfig, SensorTick, State, Supervisor
from sea_sim.plant import PlantParams
from sea_task.reward import MetricsAccumulator, step_reward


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


# ---- today's per-element path, kept here as the reference the batched one must equal ----------------
class PerElementCore(StackedEnvCore):
    """StackedEnvCore stepped as before the batching: one scalar Supervisor, trajectory and tick per element."""

    def seed(self, seed: int) -> None:
        super().seed(seed)
        self.supervisors = [Supervisor(self.safety_config) for _ in range(self.b)]
        self.pending = [None] * self.b

    def _tick(self, b: int, q: float, force: float, q_dot: float, q_ddot: float) -> None:
        now = self.ticks[b] * self.dt
        self.pending[b] = self.supervisors[b].on_tick(SensorTick(int(self.ticks[b]), now, q, force, q_dot, q_ddot),
                                                      now)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        m = np.ones(self.b, bool) if mask is None else np.asarray(mask, bool)
        self.plant.reset(m, 0.0)
        self.euler.reset(m)
        meas = self.plant.measure()
        q, force = meas.q_joint_rad, meas.force_n
        q_dot, q_ddot = self.euler.update_batch(self.ticks * self.dt, q, m)
        for b in np.flatnonzero(m):
            traj, seed, self.episode_ids[b] = self._draw(b)
            self.trajectories[b] = traj
            self.episode_seeds[b] = seed
            self.step_in_episode[b] = 0
            self.ticks[b] += 1
            self.last_cmd[b] = 0.0
            self._tick(b, float(q[b]), float(force[b]), float(q_dot[b]), float(q_ddot[b]))
            if self.supervisors[b].state in (State.ESTOP, State.SHUTOFF):
                self.supervisors[b].rearm(True, True, "in-process env reset", self.ticks[b] * self.dt)
            self.obs[b] = (q[b], q_dot[b], q_ddot[b], force[b], float(traj.force_n(0.0)))
        return self.obs.copy()

    def step(self, action: np.ndarray) -> CoreStep:
        u = np.asarray(action, np.float64)
        requested = np.clip(u, -1.0, 1.0) * self.cfg.formulation.current_limit_a
        applied, limit, enabled = np.zeros(self.b), np.zeros(self.b, np.uint8), np.ones(self.b, bool)
        for b in range(self.b):
            answer = self.supervisors[b].on_agent_command(int(self.ticks[b]), float(requested[b]),
                                                          self.ticks[b] * self.dt)
            cmd = self.pending[b] if self.pending[b] is not None else answer
            applied[b], limit[b], enabled[b] = cmd.current_a, int(cmd.limit), cmd.motor_enable
            self.pending[b] = None
        self.plant.step(applied, self.dt, enabled)
        self.last_cmd = applied.copy()
        meas = self.plant.measure()
        q, force = meas.q_joint_rad, meas.force_n
        q_dot, q_ddot = self.euler.update_batch(self.ticks * self.dt, q)
        self.step_in_episode += 1
        self.ticks += 1
        desired = np.array([float(self.trajectories[b].force_n(self.step_in_episode[b] * self.dt))
                            for b in range(self.b)])
        states = np.zeros(self.b, np.uint8)
        for b in range(self.b):
            self._tick(b, float(q[b]), float(force[b]), float(q_dot[b]), float(q_ddot[b]))
            states[b] = int(self.supervisors[b].state)
        self.obs = np.stack([q, q_dot, q_ddot, force, desired], axis=1)
        terminated = states == int(State.ESTOP)
        truncated = (self.step_in_episode >= self.cfg.formulation.steps_per_episode) & ~terminated
        overridden = np.array([is_overridden(int(limit[b]), float(requested[b]), float(applied[b]))
                               for b in range(self.b)])
        return CoreStep(self.obs.copy(), np.asarray(step_reward(desired, force, self.cfg.formulation.reward_divisor)),
                        terminated, truncated, requested, applied, limit, overridden, states, desired, force.copy())

    def element_state(self, b: int) -> dict:
        return {"plant": self.plant.element_state(b), "euler": self.euler.element_state(b),
                "core": {n: copy.deepcopy(getattr(self, n)[b]) for n in _CORE_ARRAYS},
                "lists": {n: copy.deepcopy(getattr(self, n)[b]) for n in ("supervisors", "pending", "trajectories")}}

    def set_element_state(self, b: int, state: dict) -> None:
        self.plant.set_element_state(b, state["plant"])
        self.euler.set_element_state(b, state["euler"])
        for n in _CORE_ARRAYS:
            getattr(self, n)[b] = state["core"][n]
        for n, v in state["lists"].items():
            getattr(self, n)[b] = copy.deepcopy(v)


@torch.inference_mode()
def per_element_act(policy: StackedPolicy, obs: np.ndarray, live: np.ndarray) -> tuple:
    """StackedPolicy.act as before the batching: torch throughout, one torch.normal per live run."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    q = torch.maximum(torch.minimum(x[:, :1], policy.q_limit), -policy.q_limit)
    x = torch.cat([q, x[:, 1:]], 1)
    h = torch.maximum(torch.minimum((x - policy.loc) / policy.scale, policy.clip), -policy.clip).unsqueeze(1)
    for i, (w, b) in enumerate(zip(policy.w, policy.b, strict=True)):
        h = torch.baddbmm(b, h, w)
        if i < len(policy.w) - 1:
            h = policy.act_fn(h)
    loc, scale = h[:, 0, 0], h[:, 0, 1].clamp(policy.log_std_min, policy.log_std_max).exp()
    action = torch.zeros(policy.k)
    for k in np.flatnonzero(live):
        action[k] = torch.normal(loc[k:k + 1], scale[k:k + 1], generator=policy.generators[k])[0]
    log_prob = -((action - loc) ** 2) / (2 * scale**2) - scale.log() - float(np.log(np.sqrt(2 * np.pi)))
    return action.numpy().astype(np.float64), log_prob.numpy(), loc.numpy(), scale.numpy()


def per_element_collect(runs: StackedRuns, env: PerElementCore) -> list[tuple]:
    """StackedRuns.collect as before the batching: an EpisodeBuffer and a MetricsAccumulator per run."""
    form = runs.cfgs[0].formulation
    obs = env.reset()
    trajectories = list(env.trajectories)
    versions = list(runs.policy.versions)
    accs = [MetricsAccumulator(form.force_amplitude_n, form.reward_divisor) for _ in range(runs.k)]
    buffers = [EpisodeBuffer(form.steps_per_episode) for _ in range(runs.k)]
    live = np.ones(runs.k, bool)
    ended: list = [None] * runs.k
    overridden, terminated = [0] * runs.k, [False] * runs.k
    while live.any():
        action, log_prob, loc, scale = per_element_act(runs.policy, obs, live)
        s = env.step(np.where(live, action, 0.0))
        for k in np.flatnonzero(live):
            a = float(action[k])
            out = PolicyOutput(min(max(a, -1.0), 1.0) * runs.policy.limit_a, a, float(log_prob[k]), float(loc[k]),
                               float(scale[k]), versions[k], False)
            buffers[k].add(obs[k], out, float(s.reward[k]), s.obs[k], float(s.applied_current_a[k]), int(s.limit[k]))
            accs[k].add(float(s.desired_force_n[k]), float(s.force_n[k]))
            overridden[k] += int(s.overridden[k])
            if s.terminated[k] or s.truncated[k]:
                terminated[k] = bool(s.terminated[k])
                buffers[k].finish(terminated=terminated[k], truncated=not terminated[k])
                live[k] = False
                ended[k] = env.element_state(k)
        obs = s.obs
    for k, state in enumerate(ended):
        env.set_element_state(k, state)
    return [(int(env.episode_ids[k]), int(env.episode_seeds[k]), trajectories[k].label, versions[k],
             accs[k].result(), terminated[k], overridden[k], buffers[k].to_tensordict()) for k in range(runs.k)]


@pytest.mark.parametrize("seeds, safety", [
    ((11, 12, 13), SafetyConfig()),
    ((21, 22, 23, 24), SafetyConfig(boundary_enabled=False, estop_q_rad=0.02)),  # e-stops at different steps
    ((5, 6), SafetyConfig(agent_timeout_s=0.005, boundary_rad=0.03, boundary_hysteresis_rad=0.01)),
    ((7,), SafetyConfig(current_limit_a=0.3, saturation_enabled=False, boundary_rad=0.05,
                        boundary_hysteresis_rad=0.02)),
])
def test_batched_collection_equals_the_per_element_path(seeds, safety):
    """Same trajectories, rewards, batches and records, bit for bit, episode after episode."""
    cfgs = [cfg(s) for s in seeds]
    batched = StackedRuns(cfgs, EnvConfig(plant=PlantParams(), safety=safety))
    reference = StackedRuns(cfgs, EnvConfig(plant=PlantParams(), safety=safety))
    reference_env = PerElementCore(cfgs, EnvConfig(plant=PlantParams(), safety=safety))
    early = 0
    for _ in range(3):
        got, want = batched.collect(), per_element_collect(reference, reference_env)
        for rec, (episode, seed, label, version, metrics, terminated, overridden, batch) in zip(got, want,
                                                                                               strict=True):
            assert (rec.episode, rec.seed, rec.trajectory, rec.policy_version) == (episode, seed, label, version)
            assert rec.metrics == metrics and rec.terminated == terminated and rec.overridden_steps == overridden
            assert list(rec.batch.keys(True, True)) == list(batch.keys(True, True))
            for key in batch.keys(True, True):
                assert rec.batch[key].dtype == batch[key].dtype and torch.equal(rec.batch[key], batch[key]), key
            early += rec.metrics.steps < cfgs[0].formulation.steps_per_episode
    assert early > 0 or not safety.estop_q_rad < 0.1, "the e-stop case must end some episodes early"
    for a, b in zip(batched.policy.generators, reference.policy.generators, strict=True):
        assert torch.equal(a.get_state(), b.get_state())
    for k in range(len(seeds)):  # and each element ends where the per-element one ends
        got_state, want_state = batched.env.element_state(k), reference_env.element_state(k)
        for part in ("plant", "euler"):
            for name, value in want_state[part].items():
                assert np.array_equal(got_state[part][name], value), (k, part, name)
        assert {n: np.asarray(v).tolist() for n, v in got_state["core"].items() if n != "next_episodes"} == \
            {n: np.asarray(v).tolist() for n, v in want_state["core"].items() if n != "next_episodes"}
        assert got_state["lists"]["pending"] == want_state["lists"]["pending"]
        assert got_state["lists"]["supervisors"].status().state == want_state["lists"]["supervisors"].status().state
