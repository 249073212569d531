"""Evaluation conditions shared by tune-pid and compare: plant seeds, encoder offset, perturbed plants.

API:

- ``EvalCore(cfg, env_cfg, trajectory, encoder_offset_rad=0.0)``: ``SeaEnvCore`` (batch 1) that
  puts a fixed joint-encoder offset on the plant at every reset (the paper's encoder slip: the
  supervisor's limits and the policy's q are off by it) and counts the episode's entries into the
  learning boundary (``boundary_hits``).
- ``perturbed_plant(base, seed, spread=0.2)``: stiction/Coulomb friction, the series and chain
  stiffness and the three backlashes each scaled by a factor drawn uniformly in [1 - spread,
  1 + spread] from ``seed`` (one draw per plant seed, so the 95 % interval covers the spread).
- ``Outcome``: one episode's MAE, overshoot, e-stop, boundary hits, error per frequency bin;
  ``trace_outcome(form, trajectory, desired_n, force_n, ...)``: one from its (F_d, F) pairs (the in-process
  loop's, or a bag's: ``sea_lab.graph_compare``).
- ``run_baseline(cfg, controller_factory, trajectory, seed, ...)`` / ``run_policy(...)``: one episode
  through ``sea_agent.sim.inprocess`` (the learner's own loop, supervisor and plant) -> ``Outcome``.
- ``training_sines(cfg, n)``: n frequencies spread evenly over the training range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sea_agent.config import AgentConfig
from sea_agent.control.baselines import Controller
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore, Trajectory
from sea_agent.sim.inprocess import EpisodeRecord, run_controller_episode, run_episode
from sea_safety.supervisor import State
from sea_sim.plant import PlantParams
from sea_task.formulation import FormulationConfig
from sea_task.reward import episode_metrics
from sea_task.trajectory import SineTrajectory

# Plant fields the "perturbed plant" condition scales (issue 12: stiction, stiffness, backlash).
PERTURBED_FIELDS = ("friction_stiction_n", "friction_coulomb_n", "beam_stiffness_n_per_m",
                    "chain_stiffness_n_per_m", "nut_backlash_m", "joint_backlash_m", "belt_backlash_rad")



class EvalCore(SeaEnvCore):
    """A batch-1 SeaEnvCore with a fixed encoder offset at reset and a count of boundary entries."""

    def __init__(self, cfg: AgentConfig, env_cfg: EnvConfig, trajectory: Trajectory,
                 encoder_offset_rad: float = 0.0) -> None:
        self.encoder_offset_rad = float(encoder_offset_rad)
        self.boundary_hits = 0
        self.boundary_steps = 0
        self._in_boundary = False
        super().__init__(cfg, env_cfg, trajectory)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        obs = super().reset(mask)
        self.boundary_hits = 0
        self.boundary_steps = 0
        self._in_boundary = False
        if self.encoder_offset_rad != 0.0:
            # The reset sample was read before the offset existed; shift it as the encoder would.
            self.plant.set_encoder_offset(self.encoder_offset_rad)
            self.obs[:, 0] += self.encoder_offset_rad
            obs = self.obs.copy()
        return obs

    def step(self, action: np.ndarray | float):  # type: ignore[override]
        s = super().step(action)
        inside = int(s.safety_state[0]) == int(State.BOUNDARY)
        if inside:
            self.boundary_steps += 1
            if not self._in_boundary:
                self.boundary_hits += 1
        self._in_boundary = inside
        return s


def perturbed_plant(base: PlantParams, seed: int, spread: float = 0.2) -> PlantParams:
    """``base`` with each of PERTURBED_FIELDS scaled by U[1 - spread, 1 + spread] (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xBA5E]))
    factors = {name: float(rng.uniform(1.0 - spread, 1.0 + spread)) for name in PERTURBED_FIELDS}
    values = {name: getattr(base, name) * f for name, f in factors.items()}
    # Breakaway friction must stay at least the Coulomb level (PlantParams checks it).
    values["friction_stiction_n"] = max(values["friction_stiction_n"], values["friction_coulomb_n"])
    return replace(base, **values)


@dataclass(frozen=True)
class Outcome:
    """One controller x trajectory x plant episode, scored."""

    mae_n: float
    rmse_n: float
    max_overshoot_pct: float
    max_abs_force_n: float
    estop: bool
    boundary_hits: int
    boundary_steps: int
    steps: int
    hf_error_rms_n: float  # RMS of the force error above HF_CUTOFF_HZ: sustained oscillation
    desired_n: np.ndarray | None = None
    force_n: np.ndarray | None = None
    frequency_hz: np.ndarray | None = None  # F_d's instantaneous frequency per step


HF_CUTOFF_HZ = 2.0  # well above the 0.35 Hz training band; the force noise alone is ~1.4 N RMS here


def high_frequency_rms(error_n: np.ndarray, dt_s: float, cutoff_hz: float = HF_CUTOFF_HZ) -> float:
    """RMS of the part of a signal above cutoff_hz (FFT mask after removing the mean)."""
    if len(error_n) < 8:
        return 0.0
    x = np.asarray(error_n, float) - float(np.mean(error_n))
    spec = np.fft.rfft(x)
    freqs = np.fft.rfftfreq(len(x), dt_s)
    spec[freqs < cutoff_hz] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spec, len(x)) ** 2)))


def trace_outcome(form: FormulationConfig, trajectory: Trajectory, desired_n: np.ndarray, force_n: np.ndarray,
                  estop: bool, boundary_hits: int, boundary_steps: int, first_step: int = 1,
                  keep_trace: bool = False) -> Outcome:
    """An Outcome from one episode's scored (F_d, F) pairs, step ``first_step`` on.

    The one scoring of compare, whatever ran the episode: the in-process loop scores step t on tick
    t + 1 (``first_step`` 1), a bag holds ticks 0 .. N - 1 with their F_d (``sea_lab.graph_compare``,
    ``first_step`` 0). Metrics: ``reward.episode_metrics`` with the formulation's amplitude and D.
    """
    desired = np.asarray(desired_n, float)
    force = np.asarray(force_n, float)
    dt = form.dt_s
    m = episode_metrics(desired, force, form.force_amplitude_n, form.reward_divisor)
    t = np.arange(first_step, first_step + len(desired)) * dt
    freq = np.asarray(trajectory.frequency_at_hz(t), float)
    return Outcome(mae_n=m.mae_n, rmse_n=m.rmse_n, max_overshoot_pct=m.max_overshoot_pct,
                   max_abs_force_n=m.max_abs_force_n, estop=bool(estop), boundary_hits=int(boundary_hits),
                   boundary_steps=int(boundary_steps), steps=m.steps,
                   hf_error_rms_n=high_frequency_rms(desired - force, dt),
                   desired_n=desired if keep_trace else None, force_n=force if keep_trace else None,
                   frequency_hz=freq if keep_trace else None)


def _outcome(rec: EpisodeRecord, core: EvalCore, trajectory: Trajectory, keep_trace: bool) -> Outcome:
    return trace_outcome(core.cfg.formulation, trajectory, rec.desired_n, rec.force_n, rec.terminated,
                         core.boundary_hits, core.boundary_steps, keep_trace=keep_trace)


def _core(cfg: AgentConfig, trajectory: Trajectory, seed: int, seconds: float, plant: PlantParams | None,
          encoder_offset_rad: float) -> EvalCore:
    c = cfg.replace(formulation={"episode_seconds": seconds})
    return EvalCore(c, EnvConfig(plant=plant, seed=seed), trajectory, encoder_offset_rad)


def run_baseline(cfg: AgentConfig, controller: Controller, trajectory: Trajectory, seed: int,
                 seconds: float = 60.0, plant: PlantParams | None = None, encoder_offset_rad: float = 0.0,
                 keep_trace: bool = False) -> Outcome:
    """A fixed controller (obs -> current [A], already reset) for one episode."""
    core = _core(cfg, trajectory, seed, seconds, plant, encoder_offset_rad)
    rec = run_controller_episode(core, controller, keep_trace=True)
    return _outcome(rec, core, trajectory, keep_trace)


def run_policy(cfg: AgentConfig, policy: FastPolicy, trajectory: Trajectory, seed: int,
               seconds: float = 60.0, plant: PlantParams | None = None, encoder_offset_rad: float = 0.0,
               keep_trace: bool = False) -> Outcome:
    """The deterministic policy (the Gaussian's mean) for one episode."""
    core = _core(cfg, trajectory, seed, seconds, plant, encoder_offset_rad)
    rec = run_episode(core, policy, None, deterministic=True, keep_trace=True)
    return _outcome(rec, core, trajectory, keep_trace)


def training_sines(cfg: AgentConfig, n: int) -> list[SineTrajectory]:
    """n sines evenly over [freq_min_hz, freq_max_hz] (both ends included when n >= 2)."""
    f = cfg.formulation
    if n < 1:
        raise ValueError(f"need at least one training frequency, got {n}")
    freqs = [0.5 * (f.freq_min_hz + f.freq_max_hz)] if n == 1 else list(np.linspace(f.freq_min_hz,
                                                                                      f.freq_max_hz, n))
    return [SineTrajectory(float(x), f.force_amplitude_n) for x in freqs]


def mean_ci95(values: list[float] | np.ndarray) -> tuple[float, float]:
    """(mean, half-width of the 95 % t interval); half-width nan for fewer than 2 values."""
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    if len(v) == 0:
        return math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(_t975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


def _t975(dof: int) -> float:
    """Student's t 97.5 % quantile (two-sided 95 %); the normal's 1.96 beyond 30 degrees of freedom."""
    return _T975[dof - 1] if dof <= len(_T975) else 1.96
