"""The sea_sim plant as a batched TorchRL environment, with the graph's observation, safety and episode rules.

API:

- ``EnvConfig``: batch size, plant and safety parameters (default: config/sim.yaml and
  config/safety.yaml, as the graph's nodes read them), command latency, seed.
- ``SeaEnvCore(cfg, env_cfg, trajectory=None)``: numpy, batched, no TensorDict (the fast path the
  in-process trainer uses, step for step what the graph does):
    - ``reset(mask=None) -> obs [B, 5]``: plant at rest at q = 0, a new episode per reset element
      (F_d from ``trajectory.training_trajectory`` of a running episode index, or the fixed
      ``trajectory``); a latched e-stop is re-armed (the operator's job on the stand).
    - ``step(action [B]) -> CoreStep``: action = normalised policy sample u; request =
      clip(u, -1, 1) x current_limit_a; the supervisor (the graph's own state machine,
      ``sea_safety.supervisor.Supervisor``, here for all B as its batched twin
      ``sea_safety.supervisor_batch.SupervisorBatch``) decides what reaches the motor; the plant runs
      one control period; the sensors are read, q_dot and q_ddot by forward Euler
      (``sea_common.derivatives``, the driver's); reward -(F_d - F)^2 / D on that new measurement;
      e-stop -> terminated; the episode's last step -> truncated.
    - ``trajectories``, ``episode_ids``, ``step_in_episode``: per element; ``safety``: the B supervisors
      (``safety.state``, ``safety.supervisor(b)``: element b's as a scalar ``Supervisor``).
    - Every step is array operations over the B elements; F_d of each episode is computed once, at its
      reset, on the control grid (``sea_task.trajectory.force_on_grid_n``).
- ``SeaEnv(cfg, env_cfg, trajectory=None)``: ``torchrl.envs.EnvBase`` around the core, batch
  [B], explicit specs, ``set_seed``. Keys: action [B,1]; observation [B,5]; under "next" also
  reward [B,1], done/terminated/truncated [B,1], applied_current_a, requested_current_a, limit,
  overridden, safety_state, desired_force_n, force_n [B].

Order of one control tick (docs/architecture.md), for element b at tick k: the observation of tick
k is out; the agent's request for tick k goes to the supervisor (or the supervisor already answered
tick k itself when not ARMED); the command acts for the next 10 ms (after ``command_latency_s`` of
the previous command); tick k+1 is measured and fed to the supervisor, which may enter BOUNDARY
or ESTOP on it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from sea_agent.config import AgentConfig
from sea_agent.control.dob import DobSettings
from sea_agent.control.pid import PidGains
from sea_agent.control.residual import ResidualBaseSpec, residual_base
from sea_agent.ppo.buffer import LIMIT_STALE, overridden_mask
from sea_common.derivatives import ForwardEuler
from sea_common.packages import config_file
from sea_safety.supervisor import SafetyConfig, State
from sea_safety.supervisor_batch import SupervisorBatch
from sea_sim.plant import PlantParams, SeaPlant, load_plant_params
from sea_sim.randomise import ParamRanges
from sea_task.reward import step_reward
from sea_task.trajectory import ChirpTrajectory, SineTrajectory, force_on_grid_n, training_trajectory

Trajectory = SineTrajectory | ChirpTrajectory


class EnvError(ValueError):
    """Bad environment configuration or input; the message says what."""


def load_safety_config(path: str | Path | None = None) -> SafetyConfig:
    """SafetyConfig from ``sea_safety: ros__parameters:`` of config/safety.yaml (defaults if absent)."""
    import yaml

    file = Path(path) if path is not None else config_file("safety.yaml")
    if path is None and not file.is_file():
        return SafetyConfig()
    doc = yaml.safe_load(file.read_text()) or {}
    node = doc.get("sea_safety") if isinstance(doc, Mapping) else None
    if not isinstance(node, Mapping) or not isinstance(node.get("ros__parameters"), Mapping):
        if path is not None:
            raise EnvError(f"{file}: no 'sea_safety: ros__parameters:' section")
        return SafetyConfig()
    return SafetyConfig.from_mapping(node["ros__parameters"])


def load_plant(path: str | Path | None = None) -> PlantParams:
    """PlantParams of config/sim.yaml (the file's defaults equal PlantParams', a sea_sim test says)."""
    import yaml

    file = Path(path) if path is not None else config_file("sim.yaml")
    if path is None:
        doc = yaml.safe_load(file.read_text()) if file.is_file() else None
        if not (isinstance(doc, Mapping) and isinstance(doc.get("sea_sim"), Mapping)):
            return PlantParams()  # no sim.yaml section yet: the documented defaults
    return load_plant_params(file)


@dataclass(frozen=True)
class EnvConfig:
    """How the in-process environment is built (the formulation comes from AgentConfig)."""

    batch_size: int = 1  # independent plants stepped together
    plant: PlantParams | None = None  # None: config/sim.yaml
    safety: SafetyConfig | None = None  # None: config/safety.yaml
    command_latency_s: float = 0.0  # the previous command holds this long into each period [s]
    seed: int | None = None  # plant noise and trajectory-draw seed; None: formulation.seed
    # The residual base's PID gains and, for the dob base, its DOB; None: config/pid_tuned.yaml for
    # tuned-pid, config/pid_dob.yaml for dob.
    base_gains: PidGains | None = None
    base_dob: DobSettings | None = None
    # Domain randomisation: every reset draws the element's plant (and, where the ranges name them, its
    # command latency and encoder offset) from these ranges; None: the fixed plant and latency above.
    randomise: ParamRanges | None = None


@dataclass(frozen=True)
class CoreStep:
    """One step of every element, arrays of shape (B,) (obs: (B, 5))."""

    obs: np.ndarray  # observation of the new tick
    reward: np.ndarray
    terminated: np.ndarray  # e-stop on the new tick
    truncated: np.ndarray  # last step of the episode
    requested_current_a: np.ndarray  # clip(u) x limit: what the agent asked for
    applied_current_a: np.ndarray  # what the supervisor let through (reached the plant)
    limit: np.ndarray  # CurrentCommand.LIMIT_* of that command
    overridden: np.ndarray  # buffer.is_overridden(limit, requested, applied)
    safety_state: np.ndarray  # supervisor state after the new tick
    desired_force_n: np.ndarray  # F_d at the new tick
    force_n: np.ndarray  # measured F at the new tick


class SeaEnvCore:
    """Batched plant + supervisor + Euler + reward, in numpy (see the module docstring)."""

    def __init__(self, cfg: AgentConfig, env_cfg: EnvConfig | None = None,
                 trajectory: Trajectory | None = None) -> None:
        env_cfg = env_cfg or EnvConfig()
        if env_cfg.batch_size < 1:
            raise EnvError(f"batch_size must be >= 1, got {env_cfg.batch_size}")
        self.cfg = cfg
        self.env_cfg = env_cfg
        f = cfg.formulation
        self.b = env_cfg.batch_size
        self.dt = f.dt_s
        self.plant_params = env_cfg.plant or load_plant()
        self.safety_config = env_cfg.safety or load_safety_config()
        step = self.plant_params.integration_step_s
        if abs(self.dt / step - round(self.dt / step)) > 1e-6:
            raise EnvError(f"control period {self.dt} s is not a multiple of the plant step {step} s")
        lat = env_cfg.command_latency_s
        if lat < 0 or lat >= self.dt or abs(lat / step - round(lat / step)) > 1e-6:
            raise EnvError(f"command_latency_s {lat} must be a multiple of {step} s in [0, {self.dt})")
        self.randomise = env_cfg.randomise
        if self.randomise is not None and self.randomise.base.integration_step_s != step:
            raise EnvError(f"randomise: its base plant's integration_step_s {self.randomise.base.integration_step_s} "
                           f"differs from the plant's {step}")
        self.fixed_trajectory = trajectory
        self.obs_dim = f.obs_dim
        self.base_spec: ResidualBaseSpec | None = None
        if f.residual:
            self.base_spec = residual_base(f.residual_base, f.current_limit_a, self.dt, env_cfg.base_gains,
                                           env_cfg.base_dob)
        self.seed(env_cfg.seed if env_cfg.seed is not None else f.seed)

    # ---- set-up ----------------------------------------------------------------------------------
    def seed(self, seed: int) -> None:
        """Rebuild plant and supervisors with a new seed; episode indices restart at 0."""
        self.run_seed = int(seed)
        self.plant = SeaPlant(self.plant_params, self.b, self.run_seed)
        self.safety = SupervisorBatch(self.safety_config, self.b)
        self.euler = ForwardEuler(batch_size=self.b)  # fixed 10 ms ticks: no gaps to restart on
        self.next_episode = 0
        self.episode_ids = np.full(self.b, -1, np.int64)
        self.episode_seeds = np.zeros(self.b, np.int64)
        self.step_in_episode = np.zeros(self.b, np.int64)
        self.ticks = np.zeros(self.b, np.int64)  # ticks since construction: LLC seq and clock
        self.trajectories: list[Trajectory | None] = [None] * self.b
        steps = self.cfg.formulation.steps_per_episode
        self.desired_grid_n = np.zeros((self.b, steps + 1))  # F_d of each element's episode at k x dt
        self.obs = np.zeros((self.b, self.obs_dim))
        # The residual's base controller: its command for the open tick is the observation's last column.
        self.base = self.base_spec.batch(self.b) if self.base_spec is not None else None
        self.pending = self.safety.no_command  # the supervisor's own answer to the open tick
        self._started = False  # every element has had a reset
        self.last_cmd = np.zeros(self.b)
        self._rows = np.arange(self.b)
        step = self.plant_params.integration_step_s
        self.latency_steps = np.full(self.b, round(self.env_cfg.command_latency_s / step), np.int64)
        self.dr_rngs = ([np.random.default_rng(self._randomise_seed(b)) for b in range(self.b)]
                        if self.randomise is not None else [])

    def _randomise_seed(self, b: int) -> list[int]:
        """Seed of element b's randomisation draws (a stacked core gives each run its own seed's)."""
        return [self.run_seed, b, 0xD0A1]

    def _draw_plants(self, m: np.ndarray) -> None:
        """New plant parameters (and latency, encoder offset) for the masked elements, before their reset."""
        assert self.randomise is not None
        for b in np.flatnonzero(m).tolist():
            d = self.randomise.draw(self.dr_rngs[b])
            self.plant.set_element_params(b, d.params)
            if d.command_latency_steps is not None:
                self.latency_steps[b] = d.command_latency_steps
            if d.encoder_offset_rad is not None:
                self.plant.set_encoder_offset(d.encoder_offset_rad, self._rows == b)

    def set_trajectory(self, b: int, trajectory: Trajectory) -> None:
        """Element b follows ``trajectory`` from its episode start (F_d on the control grid)."""
        self.trajectories[b] = trajectory
        steps = self.desired_grid_n.shape[1] - 1
        self.desired_grid_n[b] = force_on_grid_n(trajectory, self.dt, steps)

    def _desired(self) -> np.ndarray:
        """F_d of every element at its step_in_episode (beyond the grid: point by point)."""
        k = self.step_in_episode
        last = self.desired_grid_n.shape[1] - 1
        if np.count_nonzero(k > last):  # an episode stepped past its length (no reset): rare
            out = self.desired_grid_n[self._rows, np.minimum(k, last)]
            for b in np.flatnonzero(k > last).tolist():
                out[b] = float(self.trajectories[b].force_n(k[b] * self.dt))
            return out
        return self.desired_grid_n[self._rows, k]

    def _trajectory_for(self, episode: int) -> tuple[Trajectory, int]:
        if self.fixed_trajectory is not None:
            return self.fixed_trajectory, 0
        form = self.cfg.formulation
        if form.seed != self.run_seed:
            form = replace(form, seed=self.run_seed)
        return training_trajectory(form, episode)

    def _draw(self, b: int) -> tuple[Trajectory, int, int]:
        """(trajectory, its seed, episode index) of element b's next episode: one running index for all."""
        episode = self.next_episode
        self.next_episode += 1
        return (*self._trajectory_for(episode), episode)

    # ---- episode ----------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Start a new episode on the masked elements (all if None); returns the observations [B, 5]."""
        m = np.ones(self.b, bool) if mask is None else np.asarray(mask, bool).reshape(self.b)
        if not m.any():
            return self.obs.copy()
        if self.randomise is not None:
            self._draw_plants(m)
            keep_offset = self.randomise.encoder_offset_rad is not None
            self.plant.reset(m, 0.0, clear_encoder_offset=not keep_offset)
        else:
            self.plant.reset(m, 0.0)
        self.euler.reset(m)
        meas = self.plant.measure()
        q, force = meas.q_joint_rad, meas.force_n
        q_dot, q_ddot = self.euler.update_batch(self.ticks * self.dt, q, m)
        for b in np.flatnonzero(m).tolist():
            traj, seed, self.episode_ids[b] = self._draw(b)
            self.set_trajectory(b, traj)
            self.episode_seeds[b] = seed
        self.step_in_episode[m] = 0
        self.ticks[m] += 1
        self.last_cmd[m] = 0.0
        now = self.ticks * self.dt
        answer = self.safety.on_tick(self.ticks, now, q, force, q_dot, q_ddot, now, m)
        self.pending = self.pending.merged(answer, m)
        latched = m & ((self.safety.state == State.ESTOP) | (self.safety.state == State.SHUTOFF))
        if latched.any():
            self.safety.rearm("in-process env reset", now, latched)
        columns = [q, q_dot, q_ddot, force, self.desired_grid_n[:, 0]]
        if self.base is not None:
            self.base.reset(m)
            columns.append(self.base.step(self.desired_grid_n[:, 0], force, m))
        self.obs[m] = np.stack(columns, axis=1)[m]
        return self.obs.copy()

    def step(self, action: np.ndarray | float) -> CoreStep:
        """Advance every element one control period with the policy's normalised actions [B]."""
        u = np.asarray(action, dtype=np.float64)
        if u.shape != (self.b,):
            u = np.broadcast_to(u.reshape(-1), (self.b,))
        if not np.isfinite(u).all():
            raise EnvError("non-finite action: the policy must not send it (the graph's supervisor "
                           "would zero it)")
        if not self._started and np.any(self.episode_ids < 0):
            raise EnvError("reset() before step()")
        self._started = True
        form = self.cfg.formulation
        clipped = np.minimum(np.maximum(u, -1.0), 1.0)
        if self.base is not None:
            residual = clipped * form.residual_limit_a
            requested = np.clip(self.base.output_a + residual, -form.current_limit_a, form.current_limit_a)
        else:
            requested = clipped * form.current_limit_a
        # The agent answers every tick; when not ARMED the supervisor has already answered it itself
        # (``pending``) and only takes note of the agent (as in the graph).
        now = self.ticks * self.dt
        answer = self.safety.on_agent_command(self.ticks, requested, now)
        pending = self.pending
        if pending is self.safety.no_command and np.count_nonzero(answer.answered) == self.b:
            applied, limit, enabled = answer.current_a, answer.limit, answer.motor_enable
        else:
            own = pending.answered
            applied = np.where(own, pending.current_a, answer.current_a)
            limit = np.where(own, pending.limit, answer.limit)
            enabled = np.where(own, pending.motor_enable, answer.motor_enable)
            unanswered = ~(own | answer.answered)
            if np.count_nonzero(unanswered):  # cannot happen with one answer per tick; zero is the safe reading
                applied[unanswered], limit[unanswered], enabled[unanswered] = 0.0, LIMIT_STALE, True
        self.pending = self.safety.no_command
        if np.count_nonzero(self.latency_steps):
            self.plant.step_delayed(self.last_cmd, applied, self.latency_steps, self.dt, enabled)
        else:
            self.plant.step(applied, self.dt, enabled)
        self.last_cmd = applied.copy()
        if self.base is not None:
            self.base.applied(applied, residual)
        meas = self.plant.measure()
        q, force = meas.q_joint_rad, meas.force_n
        q_dot, q_ddot = self.euler.update_batch(now, q)
        self.step_in_episode += 1
        self.ticks += 1
        desired = self._desired()
        now = self.ticks * self.dt
        self.pending = self.safety.on_tick(self.ticks, now, q, force, q_dot, q_ddot, now)
        states = self.safety.state.copy()
        obs = self.obs
        obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3], obs[:, 4] = q, q_dot, q_ddot, force, desired
        if self.base is not None:
            obs[:, 5] = self.base.step(desired, force)
        terminated = states == State.ESTOP
        truncated = (self.step_in_episode >= self.cfg.formulation.steps_per_episode) & ~terminated
        return CoreStep(
            obs=obs.copy(),
            reward=np.asarray(step_reward(desired, force, self.cfg.formulation.reward_divisor)),
            terminated=terminated, truncated=truncated, requested_current_a=requested,
            applied_current_a=applied, limit=limit, overridden=overridden_mask(limit, requested, applied),
            safety_state=states, desired_force_n=desired, force_n=force)


class SeaEnv(EnvBase):
    """TorchRL EnvBase over ``SeaEnvCore`` (see the module docstring)."""

    def __init__(self, cfg: AgentConfig, env_cfg: EnvConfig | None = None,
                 trajectory: Trajectory | None = None, device: str | torch.device = "cpu") -> None:
        env_cfg = env_cfg or EnvConfig()
        super().__init__(device=device, batch_size=torch.Size([env_cfg.batch_size]))
        self.core = SeaEnvCore(cfg, env_cfg, trajectory)
        b = env_cfg.batch_size
        f32 = torch.float32
        self.observation_spec = Composite(
            observation=Unbounded((b, self.core.obs_dim), dtype=f32),
            requested_current_a=Unbounded((b,), dtype=f32),
            applied_current_a=Unbounded((b,), dtype=f32),
            limit=Categorical(9, (b,), dtype=torch.uint8),
            overridden=Binary(shape=(b,), dtype=torch.bool),
            safety_state=Categorical(6, (b,), dtype=torch.uint8),
            desired_force_n=Unbounded((b,), dtype=f32),
            force_n=Unbounded((b,), dtype=f32),
            shape=(b,),
        )
        self.action_spec = Unbounded((b, 1), dtype=f32)
        self.reward_spec = Unbounded((b, 1), dtype=f32)
        self.done_spec = Composite(
            done=Categorical(2, (b, 1), dtype=torch.bool),
            terminated=Categorical(2, (b, 1), dtype=torch.bool),
            truncated=Categorical(2, (b, 1), dtype=torch.bool),
            shape=(b,),
        )

    def _obs_td(self, obs: np.ndarray, extra: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        out = {"observation": torch.as_tensor(obs, dtype=torch.float32)}
        for key, spec in self.observation_spec.items():
            if key != "observation":
                out[key] = torch.as_tensor(np.asarray(extra[key]), dtype=spec.dtype)
        return out

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict:
            mask = tensordict.get("_reset").reshape(self.batch_size).cpu().numpy()
        obs = self.core.reset(mask)
        b = self.core.b
        zeros = np.zeros(b)
        extra = {"requested_current_a": zeros, "applied_current_a": zeros, "limit": np.zeros(b, np.uint8),
                 "overridden": np.zeros(b, bool),
                 "safety_state": self.core.safety.state.copy(),
                 "desired_force_n": obs[:, 4], "force_n": obs[:, 3]}
        false = torch.zeros((b, 1), dtype=torch.bool)
        return TensorDict({**self._obs_td(obs, extra), "done": false, "terminated": false.clone(),
                           "truncated": false.clone()}, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(self.core.b).detach().cpu().numpy()
        s = self.core.step(action)
        extra = {"requested_current_a": s.requested_current_a, "applied_current_a": s.applied_current_a,
                 "limit": s.limit, "overridden": s.overridden, "safety_state": s.safety_state,
                 "desired_force_n": s.desired_force_n, "force_n": s.force_n}
        term = torch.as_tensor(s.terminated).reshape(-1, 1)
        trunc = torch.as_tensor(s.truncated).reshape(-1, 1)
        return TensorDict({**self._obs_td(s.obs, extra),
                           "reward": torch.as_tensor(s.reward, dtype=torch.float32).reshape(-1, 1),
                           "done": term | trunc, "terminated": term, "truncated": trunc},
                          batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self.core.seed(0 if seed is None else int(seed))

