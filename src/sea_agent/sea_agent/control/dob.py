"""Disturbance-observer (DOB) + PID force control: nominal ARX model, Butterworth Q-filter, plain Python.

The plant is taken as F = P_n (u + d): P_n the identified nominal current -> force model, d an
input-equivalent disturbance (stiction, backlash, everything the model does not hold). With the
discrete ARX model

    F[k] = -a_1 F[k-1] - ... - a_na F[k-na] + b_1 u[k-1] + ... + b_nb u[k-nb]

(one tick of delay: a command acts over the next control period), the input that the model says
produced F[k] is computable at tick k for tick k-1:

    u_model[k-1] = (F[k] + sum a_i F[k-i] - sum_{j>=2} b_j u_model[k-j]) / b_1,

a recursion on its own past values (B^-1 runs as a filter, hence a minimum-phase B), and
d[k-1] = u_model[k-1] - u[k-1]. Its estimate is d filtered by Q, a unity-gain Butterworth low-pass
(order >= the model's relative degree, here the one-tick delay; bilinear with pre-warping at the
control rate). The command is u[k] = sat(u_pid[k] - d_hat[k]). The inverse needs a minimum-phase
numerator (the roots of b_1 z^(nb-1) + ... + b_nb inside the unit circle): ``NominalModel`` checks it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sea_agent.control.pid import PidBatch, PidController, PidGains


class DobError(ValueError):
    """An unusable nominal model or Q-filter setting; the message names it."""


@dataclass(frozen=True)
class NominalModel:
    """Discrete ARX current -> force model at the control rate (see the module docstring)."""

    a: tuple[float, ...]  # a_1..a_na of the denominator 1 + a_1 z^-1 + ...
    b: tuple[float, ...]  # b_1..b_nb of the numerator b_1 z^-1 + b_2 z^-2 + ... [N/A]
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", tuple(float(x) for x in self.a))
        object.__setattr__(self, "b", tuple(float(x) for x in self.b))
        if not self.b or not all(math.isfinite(x) for x in (*self.a, *self.b)):
            raise DobError(f"nominal model: needs finite coefficients and at least b_1, got a={self.a}, b={self.b}")
        if abs(self.b[0]) < 1e-9:
            raise DobError("nominal model: b_1 is zero; the DOB inverts through it")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise DobError(f"nominal model: dt_s must be positive, got {self.dt_s!r}")

    @property
    def relative_degree(self) -> int:
        """Ticks of delay from current to force (1: b_1 is the first non-zero coefficient)."""
        return 1

    @property
    def dc_gain_n_per_a(self) -> float:
        """Static gain B(1)/A(1) [N/A] (inf for a pure integrator)."""
        den = 1.0 + sum(self.a)
        return math.inf if abs(den) < 1e-12 else sum(self.b) / den

    def numerator_zeros(self) -> np.ndarray:
        return np.roots(self.b) if len(self.b) > 1 else np.zeros(0)

    def poles(self) -> np.ndarray:
        return np.roots([1.0, *self.a]) if self.a else np.zeros(0)

    @property
    def minimum_phase(self) -> bool:
        return bool(np.all(np.abs(self.numerator_zeros()) < 1.0))

    def simulate(self, u: np.ndarray, f0: Sequence[float] = ()) -> np.ndarray:
        """Free-run response to inputs u (the first max(na, nb) outputs from f0, else zero)."""
        u = np.asarray(u, float)
        na, nb = len(self.a), len(self.b)
        n0 = max(na, nb)
        y = np.zeros(len(u))
        y[:min(n0, len(f0))] = np.asarray(f0, float)[:min(n0, len(u))]
        for k in range(n0, len(u)):
            acc = 0.0
            for i in range(na):
                acc -= self.a[i] * y[k - 1 - i]
            for j in range(nb):
                acc += self.b[j] * u[k - 1 - j]
            y[k] = acc
        return y

    def as_dict(self) -> dict[str, Any]:
        return {"a": list(self.a), "b": list(self.b), "dt_s": self.dt_s}

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> NominalModel:
        try:
            return cls(tuple(d["a"]), tuple(d["b"]), float(d.get("dt_s", 0.01)))
        except (KeyError, TypeError) as exc:
            raise DobError(f"nominal model: expected keys a, b (lists) and dt_s, got {dict(d)!r}") from exc


def butterworth_lowpass(order: int, cutoff_hz: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital Butterworth low-pass (b, a), a[0] = 1, unity DC gain: analog prototype, pre-warped bilinear."""
    if order < 1:
        raise DobError(f"Q-filter order must be >= 1, got {order}")
    nyquist_hz = 0.5 / dt_s
    if not (0.0 < cutoff_hz < nyquist_hz):
        raise DobError(f"Q-filter cut-off {cutoff_hz!r} Hz must be in (0, {nyquist_hz:g}) Hz")
    wc = 2.0 / dt_s * math.tan(math.pi * cutoff_hz * dt_s)  # pre-warped analog cut-off [rad/s]
    k = np.arange(1, order + 1)
    poles_s = wc * np.exp(1j * math.pi * (2 * k + order - 1) / (2 * order))
    c = 2.0 / dt_s
    poles_z = (c + poles_s) / (c - poles_s)
    a = np.real(np.poly(poles_z))
    b = np.real(np.poly(-np.ones(order)))  # all zeros at z = -1 (s = infinity)
    b *= a.sum() / b.sum()  # unity gain at z = 1
    return b, a


class IirFilter:
    """Direct-form II transposed IIR filter, one sample per call."""

    def __init__(self, b: np.ndarray, a: np.ndarray) -> None:
        a = np.asarray(a, float)
        self.b = np.asarray(b, float) / a[0]
        self.a = a / a[0]
        n = max(len(self.a), len(self.b))
        self.b = np.pad(self.b, (0, n - len(self.b)))
        self.a = np.pad(self.a, (0, n - len(self.a)))
        self._z = np.zeros(n - 1)

    def reset(self, value: float = 0.0) -> None:
        """Steady state at a constant input ``value`` (unity-DC filters: output = value)."""
        self._z[:] = 0.0
        if value != 0.0:
            for _ in range(2000):  # settles any stable low-order filter
                self.step(value)

    def step(self, x: float) -> float:
        z = self._z
        y = self.b[0] * x + (z[0] if len(z) else 0.0)
        for i in range(len(z) - 1):
            z[i] = self.b[i + 1] * x - self.a[i + 1] * y + z[i + 1]
        if len(z):
            z[-1] = self.b[-1] * x - self.a[-1] * y
        return float(y)


@dataclass(frozen=True)
class DobSettings:
    """The DOB's own settings (the outer loop is a PidGains)."""

    model: NominalModel
    q_cutoff_hz: float = 2.0  # Q-filter cut-off [Hz]
    q_order: int = 2  # Butterworth order (>= model.relative_degree)
    disturbance_limit_a: float = 0.75  # |d_hat| bound [A]: no wind-up while the output saturates
    extra: dict[str, Any] = field(default_factory=dict)  # provenance (fit report), not used here

    def __post_init__(self) -> None:
        if self.q_order < self.model.relative_degree:
            raise DobError(f"Q-filter order {self.q_order} is below the model's relative degree "
                           f"{self.model.relative_degree}: Q P_n^-1 would not be causal")
        if not self.model.minimum_phase:
            raise DobError(f"nominal model has numerator zeros {self.model.numerator_zeros()} outside the unit "
                           "circle: its inverse is unstable; identify a lower-order numerator (--nb 1)")
        butterworth_lowpass(self.q_order, self.q_cutoff_hz, self.model.dt_s)  # validates the cut-off


class DobController:
    """PID on the force error plus the DOB's disturbance compensation; ``step(desired, measured)``."""

    def __init__(self, gains: PidGains, settings: DobSettings) -> None:
        self.gains = gains
        self.settings = settings
        self.pid = PidController(gains)
        self._q = IirFilter(*butterworth_lowpass(settings.q_order, settings.q_cutoff_hz, gains.dt_s))
        m = settings.model
        self._f: deque[float] = deque(maxlen=len(m.a) + 1)  # F[k], F[k-1], ...
        self._u_prev = 0.0  # u[k-1]: the last command
        self._u_model: deque[float] = deque(maxlen=max(len(m.b) - 1, 1))  # u_model[k-2], u_model[k-3], ...
        self._ticks = 0
        self.reset()

    def reset(self) -> None:
        self.pid.reset()
        self._q.reset()
        self._f.clear()
        self._u_model.clear()
        self._u_prev = 0.0
        self._ticks = 0
        self.disturbance_a = 0.0

    def step(self, force_desired_n: float, force_measured_n: float) -> float:
        """One control period: the current command [A] within +-output_limit_a (0 A on non-finite input)."""
        if not (math.isfinite(force_desired_n) and math.isfinite(force_measured_n)):
            return 0.0
        m = self.settings.model
        u_pid = self.pid.step(force_desired_n, force_measured_n)
        self._f.appendleft(force_measured_n)
        self._ticks += 1
        if len(self._f) == self._f.maxlen and self._ticks > 1:
            acc = self._f[0] + sum(m.a[i] * self._f[i + 1] for i in range(len(m.a)))
            # b_(j+1) u_model[k-1-j]; until that history fills, the last command stands in for it
            acc -= sum(m.b[j] * (self._u_model[j - 1] if j - 1 < len(self._u_model) else self._u_prev)
                       for j in range(1, len(m.b)))
            u_model = acc / m.b[0]
            self._u_model.appendleft(u_model)
            lim = self.settings.disturbance_limit_a
            self.disturbance_a = min(max(self._q.step(u_model - self._u_prev), -lim), lim)
        limit = self.gains.output_limit_a
        out = min(max(u_pid - self.disturbance_a, -limit), limit)
        self._u_prev = out
        return out


class DobBatch:
    """``DobController`` for B elements as arrays, the residual formulation's DOB base.

    ``step(force_desired_n, force_measured_n) -> current [A] (B,)`` is ``DobController.step`` element by
    element when ``applied`` is not called (a test holds them equal). As a residual's
    base, ``applied(applied_a, residual_a)`` tells it the total current that reached the motor (base +
    residual, after the supervisor): the observer takes that as the known input of the last tick, so the
    residual's effect on the force is explained by the model and not estimated as a disturbance and
    cancelled. The PID inside gets ``PidBatch``'s anti-windup from its part of what was applied.
    """

    def __init__(self, gains: PidGains, settings: DobSettings, batch_size: int) -> None:
        if batch_size < 1:
            raise DobError(f"batch_size must be >= 1, got {batch_size}")
        self.gains = gains
        self.settings = settings
        self.b = int(batch_size)
        self.pid = PidBatch(gains, self.b)
        m = settings.model
        self._a = np.asarray(m.a, np.float64)
        self._b = np.asarray(m.b, np.float64)
        qb, qa = butterworth_lowpass(settings.q_order, settings.q_cutoff_hz, gains.dt_s)
        n = max(len(qa), len(qb))
        self._qb = np.pad(np.asarray(qb, np.float64) / qa[0], (0, n - len(qb)))
        self._qa = np.pad(np.asarray(qa, np.float64) / qa[0], (0, n - len(qa)))
        self.f_hist_n = np.zeros((self.b, len(m.a) + 1))  # F[k], F[k-1], ... (newest first)
        self.n_f = np.zeros(self.b, np.int64)  # how many of f_hist_n are filled
        self.u_model_a = np.zeros((self.b, max(len(m.b) - 1, 1)))  # u_model[k-2], u_model[k-3], ...
        self.n_u_model = np.zeros(self.b, np.int64)
        self.u_prev_a = np.zeros(self.b)  # the last tick's input as the observer takes it
        self.ticks = np.zeros(self.b, np.int64)
        self.q_state = np.zeros((self.b, n - 1))
        self.disturbance_a = np.zeros(self.b)
        self.output_a = np.zeros(self.b)

    _ARRAYS = ("f_hist_n", "n_f", "u_model_a", "n_u_model", "u_prev_a", "ticks", "q_state", "disturbance_a",
               "output_a")

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the state of the masked elements (all if None): a new episode."""
        m = slice(None) if mask is None else np.asarray(mask, bool)
        self.pid.reset(mask)
        for name in self._ARRAYS:
            getattr(self, name)[m] = 0

    def element_state(self, b: int) -> dict[str, Any]:
        return {"pid": self.pid.element_state(b), **{name: getattr(self, name)[b].tolist() for name in self._ARRAYS}}

    def set_element_state(self, b: int, state: dict[str, Any]) -> None:
        self.pid.set_element_state(b, state["pid"])
        for name in self._ARRAYS:
            getattr(self, name)[b] = state[name]

    def step(self, force_desired_n: np.ndarray, force_measured_n: np.ndarray,
             mask: np.ndarray | None = None) -> np.ndarray:
        """One control period of the masked elements (all if None; the others keep state and output).

        A non-finite input gives 0 A for that element and leaves its observer untouched.
        """
        fd = np.asarray(force_desired_n, np.float64)
        fm = np.asarray(force_measured_n, np.float64)
        if mask is not None:
            m = np.asarray(mask, bool)
            return self.step(fd, fm) if m.all() else self._masked(fd, fm, m)
        ok = np.isfinite(fd) & np.isfinite(fm)
        u_pid = self.pid.step(fd, fm)
        self.f_hist_n = np.where(ok[:, None], np.concatenate([np.where(ok, fm, 0.0)[:, None],
                                                              self.f_hist_n[:, :-1]], axis=1), self.f_hist_n)
        self.n_f = np.where(ok, np.minimum(self.n_f + 1, self.f_hist_n.shape[1]), self.n_f)
        self.ticks = np.where(ok, self.ticks + 1, self.ticks)
        observe = ok & (self.n_f == self.f_hist_n.shape[1]) & (self.ticks > 1)
        if observe.any():
            # Elementwise in the scalar code's order (a matrix product's rounding would depend on B).
            ar = np.zeros(self.b)
            for i, a_i in enumerate(self._a):
                ar = ar + a_i * self.f_hist_n[:, i + 1]
            acc = self.f_hist_n[:, 0] + ar
            br = np.zeros(self.b)
            for j in range(1, len(self._b)):  # until the model's input history fills, the last input stands in
                past = np.where(self.n_u_model > j - 1, self.u_model_a[:, j - 1], self.u_prev_a)
                br = br + self._b[j] * past
            acc = acc - br
            u_model = acc / self._b[0]
            shifted = np.concatenate([u_model[:, None], self.u_model_a[:, :-1]], axis=1)
            self.u_model_a = np.where(observe[:, None], shifted, self.u_model_a)
            self.n_u_model = np.where(observe, np.minimum(self.n_u_model + 1, self.u_model_a.shape[1]),
                                      self.n_u_model)
            q = self._q_step(u_model - self.u_prev_a, observe)
            lim = self.settings.disturbance_limit_a
            self.disturbance_a = np.where(observe, np.clip(q, -lim, lim), self.disturbance_a)
        limit = self.gains.output_limit_a
        self.output_a = np.where(ok, np.clip(u_pid - self.disturbance_a, -limit, limit), 0.0)
        self.u_prev_a = np.where(ok, self.output_a, self.u_prev_a)  # until applied() says otherwise
        return self.output_a.copy()

    def _masked(self, fd: np.ndarray, fm: np.ndarray, m: np.ndarray) -> np.ndarray:
        before = {name: getattr(self, name).copy() for name in self._ARRAYS}
        pid_before = {name: getattr(self.pid, name).copy() for name in self.pid.STATE}
        out = self.step(fd, fm)
        for name, old in before.items():
            new = getattr(self, name)
            setattr(self, name, np.where(m.reshape((-1,) + (1,) * (new.ndim - 1)), new, old))
        for name, old in pid_before.items():
            setattr(self.pid, name, np.where(m, getattr(self.pid, name), old))
        return np.where(m, out, before["output_a"])

    def _q_step(self, x: np.ndarray, active: np.ndarray) -> np.ndarray:
        """The Q-filter's direct-form II transposed step on the active elements."""
        z, b, a = self.q_state, self._qb, self._qa
        y = b[0] * x + (z[:, 0] if z.shape[1] else 0.0)
        new = z.copy()
        for i in range(z.shape[1] - 1):
            new[:, i] = b[i + 1] * x - a[i + 1] * y + z[:, i + 1]
        if z.shape[1]:
            new[:, -1] = b[-1] * x - a[-1] * y
        self.q_state = np.where(active[:, None], new, z)
        return y

    def applied(self, applied_a: np.ndarray, residual_a: np.ndarray | float = 0.0) -> None:
        """What reached the motor (B,) of the last total request, and the residual in it (see the class)."""
        applied = np.asarray(applied_a, np.float64)
        self.u_prev_a = applied.copy()
        # The PID's part: what of the base reached the motor, plus the compensation the DOB subtracted.
        self.pid.applied(applied - np.asarray(residual_a, np.float64) + self.disturbance_a)
