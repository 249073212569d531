"""The paper's PID baseline on the force error (Section IV-B): plain Python, no ROS.

u = Kp e_f + Ki integral(e_f) + Kd d(e_f)/dt, where e_f is the force error F_d - F after a
first-order low-pass filter (1 Hz in the paper: it "improved the stability"; higher cut-offs
oscillated). The output is saturated at +-0.75 A, the agent's own limit. Anti-windup by conditional
integration: while the output is saturated, the integral only moves back toward the unsaturated
region (the paper's integral term otherwise wound up against the ball screw's stiction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sea_common.params import check_fields, param

__all__ = ["PidBatch", "PidController", "PidError", "PidGains"]


class PidError(ValueError):
    """An invalid PID setting; the message names it."""


@dataclass(frozen=True)
class PidGains:
    """PID settings; the defaults are the paper's. The gains are the pid node's ``pid.*`` parameters."""

    kp_a_per_n: float = param(0.02, "Proportional gain; paper Sec. IV-B: Kp = 0.02", "A/N", 0.0, 10.0)
    ki_a_per_n_s: float = param(0.002, "Integral gain; paper Sec. IV-B: Ki = 0.002", "A/(N s)", 0.0, 10.0)
    kd_a_s_per_n: float = param(0.0, "Derivative gain; paper Sec. IV-B: Kd = 0 (no effect found)", "A s/N",
                                0.0, 10.0)
    error_filter_hz: float = param(1.0, "First-order low-pass on the force error; paper: 1 Hz (0 = none)", "Hz",
                                   0.0, 50.0)
    # Not parameters: the pid node takes them from the formulation (current limit, control rate).
    output_limit_a: float = 0.75  # output saturation [A]
    dt_s: float = 0.01  # control period [s] (100 Hz)

    def __post_init__(self) -> None:
        check_fields(self, PidError)
        for name in ("output_limit_a", "dt_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0.0:
                raise PidError(f"PID setting '{name}': must be a positive finite number, got {value!r}")


class PidController:
    """Discrete PID on the low-pass-filtered force error, saturated, with anti-windup.

    Call ``step`` once per control period with the desired and the measured force.
    """

    def __init__(self, gains: PidGains | None = None) -> None:
        self.gains = gains if gains is not None else PidGains()
        g = self.gains
        # Exact discretisation of the first-order filter: e_f += alpha (e - e_f).
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * g.error_filter_hz * g.dt_s) if g.error_filter_hz > 0 else 1.0
        self.reset()

    def reset(self) -> None:
        """Forget the filter, integral and derivative state (a new episode)."""
        self._error_f = 0.0
        self._integral = 0.0
        self._prev_error_f: float | None = None
        self._output = 0.0
        self.saturated = False

    @property
    def filtered_error_n(self) -> float:
        return self._error_f

    @property
    def integral_n_s(self) -> float:
        return self._integral

    @property
    def output_a(self) -> float:
        """The last output [A]."""
        return self._output

    def step(self, force_desired_n: float, force_measured_n: float) -> float:
        """One control period: the current command [A] within +-output_limit_a.

        A non-finite input gives 0 A and leaves the state untouched (a safe output, not a crash).
        """
        if not (math.isfinite(force_desired_n) and math.isfinite(force_measured_n)):
            self._output = 0.0
            self.saturated = False
            return 0.0
        g = self.gains
        error = force_desired_n - force_measured_n
        self._error_f += self._alpha * (error - self._error_f)
        derivative = 0.0
        if self._prev_error_f is not None and g.kd_a_s_per_n > 0.0:
            derivative = (self._error_f - self._prev_error_f) / g.dt_s
        self._prev_error_f = self._error_f
        candidate = self._integral + self._error_f * g.dt_s
        unsat = g.kp_a_per_n * self._error_f + g.ki_a_per_n_s * candidate + g.kd_a_s_per_n * derivative
        limit = g.output_limit_a
        if abs(unsat) <= limit or (unsat > limit and self._error_f < 0.0) or (unsat < -limit and self._error_f > 0.0):
            # Integrate only while unsaturated, or when integrating drives the output back inside.
            self._integral = candidate
        out = g.kp_a_per_n * self._error_f + g.ki_a_per_n_s * self._integral + g.kd_a_s_per_n * derivative
        self.saturated = abs(out) > limit
        self._output = min(max(out, -limit), limit)
        return self._output


class PidBatch:
    """``PidController`` for B elements as arrays (one gain set), plus anti-windup from the applied current.

    ``step(force_desired_n, force_measured_n) -> current [A] (B,)`` is ``PidController.step`` element by
    element (a test holds them equal). ``applied(applied_a, residual_a)`` tells it what of its command
    reached the motor: where that differs from its output (the supervisor or a downstream limit clamped the total),
    this tick's integration is undone if it pushed the integral further the same way, so the integral does
    not wind up against a limit the PID cannot see.
    """

    STATE = ("error_f_n", "integral_n_s", "prev_error_f_n", "has_prev", "output_a", "_integral_before")

    def __init__(self, gains: PidGains | None, batch_size: int) -> None:
        if batch_size < 1:
            raise PidError(f"batch_size must be >= 1, got {batch_size}")
        self.gains = gains if gains is not None else PidGains()
        g = self.gains
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * g.error_filter_hz * g.dt_s) if g.error_filter_hz > 0 else 1.0
        self.b = int(batch_size)
        self.error_f_n = np.zeros(self.b)
        self.integral_n_s = np.zeros(self.b)
        self.prev_error_f_n = np.zeros(self.b)
        self.has_prev = np.zeros(self.b, bool)
        self.output_a = np.zeros(self.b)
        self._integral_before = np.zeros(self.b)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the state of the masked elements (all if None): a new episode."""
        m = slice(None) if mask is None else np.asarray(mask, bool)
        for name in self.STATE:
            getattr(self, name)[m] = 0

    def element_state(self, b: int) -> dict[str, float]:
        return {name: getattr(self, name)[b].item() for name in self.STATE}

    def set_element_state(self, b: int, state: dict[str, float]) -> None:
        for name in self.STATE:
            getattr(self, name)[b] = state[name]

    def step(self, force_desired_n: np.ndarray, force_measured_n: np.ndarray,
             mask: np.ndarray | None = None) -> np.ndarray:
        """One control period of the masked elements (all if None; the others keep state and output).

        A non-finite input gives 0 A for that element and leaves its state untouched.
        """
        g = self.gains
        fd = np.asarray(force_desired_n, np.float64)
        fm = np.asarray(force_measured_n, np.float64)
        if mask is not None:
            m = np.asarray(mask, bool)
            before = {name: getattr(self, name).copy() for name in self.STATE}
            out = self.step(fd, fm)
            for name, old in before.items():
                setattr(self, name, np.where(m, getattr(self, name), old))
            return np.where(m, out, before["output_a"])
        ok = np.isfinite(fd) & np.isfinite(fm)
        error = np.where(ok, fd - fm, 0.0)
        error_f = np.where(ok, self.error_f_n + self._alpha * (error - self.error_f_n), self.error_f_n)
        derivative = np.zeros(self.b)
        if g.kd_a_s_per_n > 0.0:
            derivative = np.where(self.has_prev, (error_f - self.prev_error_f_n) / g.dt_s, 0.0)
        candidate = self.integral_n_s + error_f * g.dt_s
        unsat = g.kp_a_per_n * error_f + g.ki_a_per_n_s * candidate + g.kd_a_s_per_n * derivative
        limit = g.output_limit_a
        integrate = ok & ((np.abs(unsat) <= limit) | ((unsat > limit) & (error_f < 0.0))
                          | ((unsat < -limit) & (error_f > 0.0)))
        self._integral_before = self.integral_n_s.copy()
        self.integral_n_s = np.where(integrate, candidate, self.integral_n_s)
        out = g.kp_a_per_n * error_f + g.ki_a_per_n_s * self.integral_n_s + g.kd_a_s_per_n * derivative
        self.error_f_n = error_f
        self.prev_error_f_n = np.where(ok, error_f, self.prev_error_f_n)
        self.has_prev |= ok
        self.output_a = np.where(ok, np.clip(out, -limit, limit), 0.0)
        return self.output_a.copy()

    def applied(self, applied_a: np.ndarray, residual_a: np.ndarray | float = 0.0) -> None:
        """Anti-windup from what reached the motor (B,) of a total request that held ``residual_a`` on top
        of this PID's command: the base's part is applied - residual (see the class docstring)."""
        base_applied_a = np.asarray(applied_a, np.float64) - np.asarray(residual_a, np.float64)
        clamped_by = self.output_a - base_applied_a  # > 0: the motor got less
        pushed = self.integral_n_s - self._integral_before  # this tick's integration
        undo = ((clamped_by > 1e-6) & (pushed > 0.0)) | ((clamped_by < -1e-6) & (pushed < 0.0))
        self.integral_n_s = np.where(undo, self._integral_before, self.integral_n_s)
