"""K independent PPO runs in one process: a batched in-process env, a stacked policy and the fused learner.

API:

- ``StackedEnvCore(cfgs, env_cfg=None)``: ``env.SeaEnvCore`` with one element per run: element k's
  plant noise is the stream a batch-1 plant seeded ``cfgs[k].formulation.seed`` has, and its
  trajectories are that run's own draws (``training_trajectory`` of its seed and its own episode
  index). ``element_state(k)`` / ``set_element_state(k, state)``: what stepping changes in element k
  (plant, sensors' Euler state, supervisor, counters): an element whose episode ended early is put
  back to where it ended, so a run does not depend on the runs stacked beside it.
- ``StackedPolicy(cfgs)``: the K policy networks stacked (one batched matmul per layer per step,
  each run's own observation statistics and sampling generator); ``load(k, weights)``,
  ``act(obs [K, 5], live [K]) -> (action, log_prob, loc, scale)`` (arrays [K]; finished runs draw
  nothing), ``version(k)``, ``rng_state(k)`` / ``set_rng_state(k, state)``.
- ``StackedRuns(cfgs, env_cfg=None)``: K runs' training: ``train_round()`` collects one episode per
  run (all K together: ``collect()``, each step array operations over the K runs, the episodes in one
  ``buffer.BatchEpisodeBuffer``) and then updates, in one ``fused.FusedPPO`` step over the runs whose train
  batch is complete, each run's ``learner.Learner`` (its own weights, Adam state, lr schedule, KL
  coefficient, observation statistics and shuffling generator). ``run_state(k)`` /
  ``load_run_state(k, state)``: one run's complete state at a round boundary (a checkpoint; runs may
  be regrouped on resume). ``check_stackable(cfgs)`` says why configs cannot share one stack.

Runs may differ in their seed, learning-rate schedule, KL settings, observation filter and the two
RLlib switches (``ppo.bootstrap_timeout``, ``ppo.shuffle_minibatches``); everything else is shared.
K = 1 is one run alone: a test holds K = 3 stacked runs equal to the three alone.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import BatchEpisodeBuffer, concat_episodes
from sea_agent.ppo.fused import FusedPPO
from sea_agent.ppo.learner import Learner, LearnerError, UpdateMetrics
from sea_agent.ppo.models import make_actor_critic
from sea_agent.ppo.policy import PolicyWeights
from sea_agent.sim.env import EnvConfig, SeaEnvCore, Trajectory
from sea_agent.sim.inprocess import EpisodeRecord
from sea_safety.supervisor import State, Supervisor
from sea_task.reward import accumulated_metrics
from sea_task.trajectory import training_trajectory

# PPO fields a run may set on its own; every other field must agree across a stack.
PER_RUN_PPO = frozenset({"lr_start", "lr_mid", "lr_mid_episode", "lr_end", "lr_end_episode", "lr_decay_start_episode",
                         "kl_coeff_init", "kl_target", "kl_raise_above", "kl_raise_factor", "kl_lower_below",
                         "kl_lower_factor", "obs_norm", "bootstrap_timeout", "shuffle_minibatches",
                         "learner_num_threads", "learner_nice"})
_ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "elu": nn.functional.elu}
_LOG_SQRT_2PI = float(np.log(np.sqrt(2 * np.pi)))
BOUNDARY = int(State.BOUNDARY)
_CORE_ARRAYS = ("episode_ids", "episode_seeds", "step_in_episode", "ticks", "obs", "last_cmd", "next_episodes")


def check_stackable(cfgs: Sequence[AgentConfig]) -> str | None:
    """None when the configs can share one stack; else which field differs."""
    if not cfgs:
        return "no runs"
    first = cfgs[0]
    for cfg in cfgs[1:]:
        for f in dataclasses.fields(first.formulation):
            if f.name != "seed" and getattr(cfg.formulation, f.name) != getattr(first.formulation, f.name):
                return f"formulation.{f.name} differs between runs"
        for f in dataclasses.fields(first.ppo):
            if f.name not in PER_RUN_PPO and getattr(cfg.ppo, f.name) != getattr(first.ppo, f.name):
                return f"ppo.{f.name} differs between runs"
    return None


class StackedEnvCore(SeaEnvCore):
    """One SeaEnvCore element per run, each seeded and drawn as that run alone (see the module docstring)."""

    def __init__(self, cfgs: Sequence[AgentConfig], env_cfg: EnvConfig | None = None) -> None:
        self.cfgs = list(cfgs)
        self.run_seeds = [int(c.formulation.seed) for c in cfgs]
        env_cfg = replace(env_cfg or EnvConfig(), batch_size=len(cfgs), seed=self.run_seeds[0])
        super().__init__(cfgs[0], env_cfg)

    def seed(self, seed: int) -> None:
        super().seed(seed)
        for b, s in enumerate(self.run_seeds):
            self.plant.seed_element(b, s)
        self.plant.reset()  # the draws a fresh plant's own reset takes, now from each run's stream
        self.next_episodes = np.zeros(self.b, np.int64)

    def _randomise_seed(self, b: int) -> list[int]:
        return [self.run_seeds[b], 0, 0xD0A1]  # element 0 of a batch-1 core of that run's seed

    def _draw(self, b: int) -> tuple[Trajectory, int, int]:
        episode = int(self.next_episodes[b])
        self.next_episodes[b] += 1
        form = replace(self.cfg.formulation, seed=self.run_seeds[b])
        return (*training_trajectory(form, episode), episode)

    def element_state(self, b: int) -> dict[str, Any]:
        # The supervisor and its pending command as scalar objects: the checkpoint format of the
        # per-element code, which either code resumes.
        state = {"plant": self.plant.element_state(b),
                 "core": {n: copy.deepcopy(getattr(self, n)[b]) for n in _CORE_ARRAYS},
                 "euler": self.euler.element_state(b),
                 "lists": {"supervisors": self.safety.supervisor(b), "pending": self.pending.command(b),
                           "trajectories": copy.deepcopy(self.trajectories[b])}}
        if self.base is not None:
            state["base"] = self.base.element_state(b)
        if self.randomise is not None:
            state["randomise"] = {"rng": copy.deepcopy(self.dr_rngs[b].bit_generator.state),
                                  "params": self.plant.element_params(b), "latency_steps": int(self.latency_steps[b])}
        return state

    def set_element_state(self, b: int, state: dict[str, Any]) -> None:
        self.plant.set_element_state(b, state["plant"])
        for n in _CORE_ARRAYS:
            getattr(self, n)[b] = state["core"][n]
        euler = state["euler"]
        if "_t_s" not in euler:  # a checkpoint of the first stacked runs: Euler state without its clock
            # (checkpoints are taken between rounds and every element restarts its Euler at the next
            # round's reset, so the clock only has to be a valid one)
            euler = {"_t_s": float(self.ticks[b] * self.dt), "_q_rad": euler["q"],
                     "_q_dot_rad_s": euler["q_dot"], "_n": euler["n"]}
        self.euler.set_element_state(b, euler)
        if self.base is not None:
            self.base.set_element_state(b, state["base"])
        if self.randomise is not None:
            dr = state["randomise"]
            self.dr_rngs[b].bit_generator.state = copy.deepcopy(dr["rng"])
            self.plant.set_element_params(b, dr["params"])
            self.latency_steps[b] = dr["latency_steps"]
        lists = state["lists"]
        trajectory = lists["trajectories"]
        if trajectory is not None:
            self.set_trajectory(b, copy.deepcopy(trajectory))
        self.pending = self.pending.with_command(b, lists["pending"])
        # A supervisor pickled by older code lacks the attributes added since: those take a new
        # supervisor's values (its defaults), so a study started before an update still resumes.
        saved = copy.copy(lists["supervisors"])
        fresh = Supervisor(self.safety_config)
        vars(saved).update({k: v for k, v in vars(fresh).items() if k not in vars(saved)})
        self.safety.load(b, saved)


class StackedPolicy:
    """K policy networks evaluated together on [K, 5] observations (see the module docstring)."""

    def __init__(self, cfgs: Sequence[AgentConfig]) -> None:
        self.k = len(cfgs)
        self.cfg = cfgs[0]
        p = cfgs[0].ppo
        self.act_fn = _ACTIVATIONS[p.activation]
        self.nets = [make_actor_critic(c).policy_net for c in cfgs]
        self.generators = [torch.Generator().manual_seed(int(c.formulation.seed)) for c in cfgs]
        self.versions = [0] * self.k
        f = cfgs[0].formulation
        self.limit_a = f.residual_limit_a if f.residual else f.current_limit_a  # the policy's own command
        self.obs_dim = f.obs_dim
        self._z = torch.zeros(self.k)  # each run's standard normal draw, into its own 1-element view
        self._z_views = [self._z[k:k + 1] for k in range(self.k)]
        self._z_np = self._z.numpy()
        self._restack()

    def load(self, k: int, weights: PolicyWeights) -> None:
        with torch.no_grad():
            self.nets[k].load_state_dict(dict(weights.state_dict), strict=True)
        self.versions[k] = int(weights.version)
        self._restack()

    def weights(self, k: int) -> PolicyWeights:
        return PolicyWeights(self.versions[k], {n: v.clone() for n, v in self.nets[k].state_dict().items()})

    def rng_state(self, k: int) -> torch.Tensor:
        return self.generators[k].get_state()

    def set_rng_state(self, k: int, state: torch.Tensor) -> None:
        self.generators[k].set_state(state)

    def _restack(self) -> None:
        with torch.no_grad():
            layers = [[m for m in net.body.modules() if isinstance(m, nn.Linear)] for net in self.nets]
            self.w = [torch.stack([run[i].weight.t() for run in layers]).contiguous() for i in range(len(layers[0]))]
            self.b = [torch.stack([run[i].bias.unsqueeze(0) for run in layers]) for i in range(len(layers[0]))]
            norms = [net.obs_norm for net in self.nets]
            # A run without the filter (RLlib's NoFilter) gets loc 0, scale 1, no clip: x itself.
            self.loc = torch.stack([n.loc if n.enabled else torch.zeros_like(n.loc) for n in norms])
            self.scale = torch.stack([n.scale if n.enabled else torch.ones_like(n.scale) for n in norms])
            self.clip = torch.tensor([[n.clip if n.enabled else float("inf")] for n in norms])
            self.q_limit = torch.tensor([[n.q_limit_rad] for n in norms])
            head = self.nets[0].head
            self.log_std_min, self.log_std_max = head.log_std_min, head.log_std_max
            # act's input side in numpy float32 (the same IEEE operations): q clamped to +-q_limit (the
            # other inputs unbounded), then the filter's (x - loc) / scale clamped to +-clip.
            self._obs_high = torch.cat([self.q_limit, torch.full((self.k, self.obs_dim - 1), math.inf)], 1).numpy()
            self._obs_low = -self._obs_high
            self._loc, self._scale = self.loc.numpy(), self.scale.numpy()
            self._clip_high = self.clip.numpy()
            self._clip_low = -self._clip_high

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        """The K networks at their raw observations [K, D]: (loc, log-std) [K, 1, 2] (in inference mode)."""
        x = np.array(obs, np.float32)  # a new array: the steps below work in place
        np.minimum(x, self._obs_high, out=x)
        np.maximum(x, self._obs_low, out=x)
        np.subtract(x, self._loc, out=x)
        np.divide(x, self._scale, out=x)
        np.minimum(x, self._clip_high, out=x)
        np.maximum(x, self._clip_low, out=x)
        h = torch.from_numpy(x.reshape(self.k, 1, self.obs_dim))
        last = len(self.w) - 1
        for i, (w, b) in enumerate(zip(self.w, self.b, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = self.act_fn(h)
        return h.numpy()

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """The K deterministic actions (the Gaussians' means) [K]: no draw, the generators are untouched."""
        with torch.inference_mode():
            return self._forward(obs)[:, 0, 0].astype(np.float64)

    def act(self, obs: np.ndarray, live: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample every live run's action at its observation (raw, [K, 5]); others get zeros."""
        with torch.inference_mode():
            return self.act_inference(obs, live)

    def act_inference(self, obs: np.ndarray, live: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                        np.ndarray]:
        """``act`` for a caller already in ``torch.inference_mode`` (a loop enters it once, not every step).

        Each live run draws one standard normal z from its own generator; its action is z x scale + loc,
        which is what ``torch.normal(loc, scale, generator)`` computes (the same draw, the same two
        roundings), for all K at once. The layers, exp, log and the draws are torch's; the element-wise
        arithmetic around them is numpy's float32, the same IEEE operations at a fraction of the
        per-call cost.
        """
        head = self._forward(obs)  # [K, 1, 2]: loc, log-std
        loc = head[:, 0, 0]
        scale_t = torch.from_numpy(np.maximum(np.minimum(head[:, 0, 1], self.log_std_max), self.log_std_min)).exp()
        scale = scale_t.numpy()
        every = bool(live.all())
        for k, g in enumerate(self.generators):
            if every or live[k]:
                self._z_views[k].normal_(generator=g)
        action = self._z_np * scale + loc
        if not every:
            action = np.where(live, action, np.float32(0.0))
        log_prob = -((action - loc) ** 2) / (2 * scale**2) - scale_t.log().numpy() - _LOG_SQRT_2PI
        return action.astype(np.float64), log_prob, loc, scale


class StackedRuns:
    """K runs trained together (see the module docstring)."""

    def __init__(self, cfgs: Sequence[AgentConfig], env_cfg: EnvConfig | None = None) -> None:
        reason = check_stackable(cfgs)
        if reason is not None:
            raise ValueError(f"these runs cannot share one stack: {reason}")
        self.cfgs = list(cfgs)
        self.k = len(cfgs)
        self.learners = [Learner(c, fused=True) for c in cfgs]
        self.env = StackedEnvCore(cfgs, env_cfg)
        self.policy = StackedPolicy(cfgs)
        for k, learner in enumerate(self.learners):
            self.policy.load(k, learner.policy_weights())
        steps = cfgs[0].formulation.steps_per_episode
        self.buffer = BatchEpisodeBuffer(self.k, steps, self.env.obs_dim)
        self._forces_n = np.zeros((steps, 2, self.k))  # (F_d, F) per step, for the episode metrics
        self.pending: list[list[TensorDict]] = [[] for _ in range(self.k)]  # episodes of an unfilled batch
        self.rounds = 0

    # ---- collection --------------------------------------------------------------------------------
    def collect(self) -> list[EpisodeRecord]:
        """One episode of every run, stepped together; returns their records (with batches).

        Each step is array operations over the K runs: their policies, plants, supervisors, F_d,
        buffer rows and metrics. A run whose episode ended idles (action 0, rows ignored) until the
        last one ends, and is then put back to where its episode ended.
        """
        env, k_all = self.env, self.k
        form = self.cfgs[0].formulation
        t0 = time.perf_counter()
        obs = env.reset()
        trajectories = list(env.trajectories)
        versions = np.array(self.policy.versions, np.int64)
        buf = self.buffer
        buf.clear()
        live = np.ones(k_all, bool)
        ended: list[dict[str, Any] | None] = [None] * k_all
        terminated = np.zeros(k_all, bool)
        boundary_hits = np.zeros(k_all, np.int64)  # entries into BOUNDARY per run
        in_boundary = np.zeros(k_all, bool)
        forces = self._forces_n
        act = self.policy.act_inference
        with torch.inference_mode():  # entered once for the episode, not at every step
            while True:
                action, log_prob, loc, scale = act(obs, live)  # 0 for the runs that ended
                s = env.step(action)
                t = buf.add(obs, action, log_prob, loc, scale, versions, s.reward, s.obs, s.requested_current_a,
                            s.applied_current_a, s.limit, s.overridden)
                if t == len(forces):
                    forces = self._forces_n = np.concatenate([forces, np.zeros_like(forces)])
                forces[t, 0], forces[t, 1] = s.desired_force_n, s.force_n
                inside = s.safety_state == BOUNDARY
                boundary_hits += inside & ~in_boundary & live
                in_boundary = inside
                done = (s.terminated | s.truncated) & live
                if np.count_nonzero(done):
                    for k in np.flatnonzero(done).tolist():
                        terminated[k] = s.terminated[k]
                        buf.finish(k, terminated=bool(terminated[k]), truncated=not terminated[k])
                        ended[k] = env.element_state(k)
                    live &= ~done
                    if not live.any():
                        break
                obs = s.obs
        for k, state in enumerate(ended):
            if state is not None:  # undo the steps it idled through while others finished
                env.set_element_state(k, state)
        wall = (time.perf_counter() - t0) / k_all
        records = []
        for k in range(k_all):
            n = int(buf.lengths[k])
            metrics = accumulated_metrics(forces[:n, 0, k], forces[:n, 1, k], form.force_amplitude_n,
                                          form.reward_divisor)
            records.append(EpisodeRecord(
                episode=int(env.episode_ids[k]), seed=int(env.episode_seeds[k]), trajectory=trajectories[k].label,
                frequency_hz=float(trajectories[k].start_frequency_hz), policy_version=int(versions[k]),
                metrics=metrics, terminated=bool(terminated[k]), overridden_steps=buf.overridden_steps(k),
                wall_time_s=wall, batch=buf.to_tensordict(k), boundary_hits=int(boundary_hits[k])))
        return records

    # ---- learning ----------------------------------------------------------------------------------
    def update(self, batches: dict[int, tuple[TensorDict, int]]) -> dict[int, UpdateMetrics]:
        """One stacked update of the runs in ``batches`` (run -> (batch, episodes))."""
        runs = sorted(batches)
        if not runs:
            return {}
        learners = [self.learners[k] for k in runs]
        jobs = [lr.begin_update(*batches[k]) for lr, k in zip(learners, runs, strict=True)]
        fused = FusedPPO(self.cfgs[runs[0]].ppo, [(lr.models.policy_net, lr.models.value_net) for lr in learners],
                         [lr.optimizer for lr in learners])
        try:
            results = fused.update([j.data for j in jobs], [j.lr for j in jobs], [j.kl_used for j in jobs],
                                   [lr.generator for lr in learners],
                                   shuffle=[lr.cfg.ppo.shuffle_minibatches for lr in learners])
            fused.export()
            for lr in learners:
                lr.check_weights()
        except Exception as exc:
            for lr, job in zip(learners, jobs, strict=True):
                lr._restore(job.backup)
            if isinstance(exc, FloatingPointError):
                raise LearnerError(str(exc)) from exc
            raise
        out = {}
        for k, lr, job, res in zip(runs, learners, jobs, results, strict=True):
            out[k] = lr.end_update(job, lr.warm_up_critic(job, res))
            self.policy.load(k, lr.policy_weights())
        return out

    def train_round(self) -> list[EpisodeRecord]:
        """Collect one episode per run, then update every run whose train batch is complete."""
        records = self.collect()
        ready: dict[int, tuple[TensorDict, int]] = {}
        for k, rec in enumerate(records):
            assert rec.batch is not None
            self.pending[k].append(rec.batch)
            rec.batch = None
            if sum(b.numel() for b in self.pending[k]) >= self.cfgs[k].ppo.train_batch_size:
                eps = self.pending[k]
                self.pending[k] = []
                ready[k] = (concat_episodes(eps) if len(eps) > 1 else eps[0], len(eps))
        t0 = time.perf_counter()
        metrics = self.update(ready)
        per_run_s = (time.perf_counter() - t0) / max(len(ready), 1)
        for k, m in metrics.items():
            records[k].update = dataclasses.replace(m, update_time_s=per_run_s)
        self.rounds += 1
        return records

    # ---- state -------------------------------------------------------------------------------------
    def run_state(self, k: int) -> dict[str, Any]:
        """Run k's complete state at a round boundary (learner, sampling generator, its env element)."""
        return {"learner": self.learners[k].state_dict(),
                "obs_norm": copy.deepcopy(self.learners[k].models.obs_norm.state_dict()),
                "policy_rng": self.policy.rng_state(k).clone(), "env": self.env.element_state(k),
                "pending": [b.clone() for b in self.pending[k]], "rounds": self.rounds}

    def load_run_state(self, k: int, state: dict[str, Any]) -> None:
        learner = self.learners[k]
        learner.load_state_dict(state["learner"])
        learner.models.obs_norm.load_state_dict(state["obs_norm"])
        self.policy.load(k, learner.policy_weights())
        self.policy.set_rng_state(k, state["policy_rng"])
        self.env.set_element_state(k, state["env"])
        self.pending[k] = list(state["pending"])
        self.rounds = int(state["rounds"])
