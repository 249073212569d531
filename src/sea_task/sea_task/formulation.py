"""The paper's learning problem as a typed configuration: control rate, episode, F_d(t), reward, limits.

``FormulationConfig`` is the ``formulation.*`` section of config/agent.yaml (``sea_agent.config.AgentConfig``
composes it with PPO's). Every field carries ``metadata["doc"]``, its unit and its valid range
(``sea_common.params.param``).
"""

from __future__ import annotations

from dataclasses import dataclass

from sea_common.params import param
from sea_task.reward import REWARD_DIVISOR

_p = param


@dataclass(frozen=True)
class FormulationConfig:
    """The learning problem, exactly the paper's (Sec. II-D and IV); each number a parameter."""

    control_rate_hz: float = _p(100.0, "Policy query rate; paper Sec. IV: the policy is queried at 100 Hz",
                                "Hz", 1.0, 1000.0)
    episode_seconds: float = _p(60.0, "Episode length; paper Sec. IV: an episode lasts one minute",
                                "s", 0.05, 3600.0)
    force_amplitude_n: float = _p(50.0, "Amplitude of the desired force F_d; paper Sec. IV: 50 N",
                                  "N", 0.0, 1500.0)
    freq_min_hz: float = _p(0.05, "Lowest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz",
                            "Hz", 0.001, 10.0)
    freq_max_hz: float = _p(0.35, "Highest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz",
                            "Hz", 0.001, 10.0)
    trajectory: str = _p("random_sine", "Training F_d: random_sine (paper: frequency drawn uniformly per "
                         "episode), sine (fixed sine_frequency_hz) or chirp", "",
                         choices=("random_sine", "sine", "chirp"))
    sine_frequency_hz: float = _p(0.1, "Frequency for trajectory=sine; paper Fig. 5a evaluates 0.1 Hz",
                                  "Hz", 0.001, 10.0)
    chirp_start_hz: float = _p(0.05, "Chirp start frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz",
                               "Hz", 0.001, 10.0)
    chirp_end_hz: float = _p(0.35, "Chirp end frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz",
                             "Hz", 0.001, 10.0)
    reward_divisor: float = _p(REWARD_DIVISOR, "D in r = -(F_d - F)^2 / D; paper eq. (2): D = 1e6 (episode reward "
                               "in [-30, 0])", "N^2", 1e-6, 1e15)
    current_limit_a: float = _p(0.75, "Saturation of the commanded current; paper Sec. II-D: +-0.75 A",
                                "A", 0.01, 1.5)
    obs_q_limit_rad: float = _p(0.25, "q is saturated to +-this in the observation; paper Sec. II-D: "
                                "+-0.25 rad", "rad", 0.01, 3.2)
    seed: int = _p(0, "Run seed: network init, action sampling, per-episode trajectory draws (ours)",
                   "", 0, 2**31 - 1)
    residual_base: str = _p("none", "Residual learning: the command is this base controller's plus the policy's "
                            "bounded residual, and the observation gets the base's command (none: the paper's "
                            "formulation; tuned-pid: config/pid_tuned.yaml's PID; dob: config/pid_dob.yaml's "
                            "DOB + PID, the residual added after its compensation) (ours)", "",
                            choices=("none", "tuned-pid", "dob"))
    residual_limit_a: float = _p(0.25, "Bound of the residual: the policy's action +-1 maps to +-this, added to "
                                 "the base's command before the current limit (ours)", "A", 0.001, 1.5)

    @property
    def steps_per_episode(self) -> int:
        """Derived: control steps per episode, round(episode_seconds x control_rate_hz)."""
        return max(1, round(self.episode_seconds * self.control_rate_hz))

    @property
    def residual(self) -> bool:
        """Derived: the policy's command is a residual on a base controller (residual_base != none)."""
        return self.residual_base != "none"

    @property
    def obs_dim(self) -> int:
        """Derived: observation width, q, q_dot, q_ddot, F, F_d, and with a residual the base's command [A]."""
        return 6 if self.residual else 5

    @property
    def dt_s(self) -> float:
        """Derived: control period, 1 / control_rate_hz [s]."""
        return 1.0 / self.control_rate_hz
