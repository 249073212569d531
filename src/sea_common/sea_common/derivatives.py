"""q_dot and q_ddot by forward Euler on timestamped samples: the driver's and the in-process env's, one definition.

The driver differences the LLC's joint angle at each 100 Hz tick on the LLC's own timestamps; the
in-process env (sea_agent.sim.env) does the same on a batch of simulated stands, so the policy sees the
same observation in both. No ROS, numpy only.
"""

from __future__ import annotations

import math

import numpy as np


class ForwardEuler:
    """Forward Euler on one sample per tick, for ``batch_size`` independent signals.

    The first sample gives q_dot = q_ddot = 0, the second q_ddot = 0: no value is invented before
    there are samples to difference. A gap longer than ``max_gap_s`` or a clock that does not
    advance restarts the sequence (counted in ``restarts``), because a difference across it says
    nothing about velocity.
    """

    def __init__(self, max_gap_s: float = math.inf, batch_size: int = 1) -> None:
        self._max_gap_s = max_gap_s
        self._t_s = np.zeros(batch_size)
        self._q_rad = np.zeros(batch_size)
        self._q_dot_rad_s = np.zeros(batch_size)
        self._n = np.zeros(batch_size, np.int64)  # samples since the last (re)start, capped at 2
        self.restarts = 0

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the history of the masked signals (all if None): their next sample is a first one."""
        if mask is None:
            self._n[:] = 0
        else:
            self._n[np.asarray(mask, bool)] = 0

    _STATE = ("_t_s", "_q_rad", "_q_dot_rad_s", "_n")

    def element_state(self, b: int) -> dict[str, float]:
        """Element b's state (to put it back later with set_element_state: stacked runs' early ends)."""
        return {name: getattr(self, name)[b].item() for name in self._STATE}

    def set_element_state(self, b: int, state: dict[str, float]) -> None:
        for name in self._STATE:
            getattr(self, name)[b] = state[name]

    def update_batch(self, t_s: np.ndarray | float, q_rad: np.ndarray,
                     mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(q_dot [rad/s], q_ddot [rad/s^2]) per signal for samples (t_s, q_rad); only masked ones are taken in."""
        shape = self._n.shape
        t = np.broadcast_to(np.asarray(t_s, np.float64), shape)
        q = np.asarray(q_rad, np.float64).reshape(shape)
        take = np.ones(shape, bool) if mask is None else np.asarray(mask, bool).reshape(shape)
        dt = t - self._t_s
        seen = self._n >= 1
        ok = seen & (dt > 0.0) & (dt <= self._max_gap_s)
        dt_ok = np.where(ok, dt, 1.0)  # no division by a zero or negative step on the rows not used
        q_dot = np.where(ok, (q - self._q_rad) / dt_ok, 0.0)
        q_ddot = np.where(ok & (self._n >= 2), (q_dot - self._q_dot_rad_s) / dt_ok, 0.0)
        self.restarts += int(np.count_nonzero(seen & ~ok & take))
        self._n = np.where(take, np.where(ok, np.minimum(self._n + 1, 2), 1), self._n)
        self._t_s = np.where(take, t, self._t_s)
        self._q_rad = np.where(take, q, self._q_rad)
        self._q_dot_rad_s = np.where(take, q_dot, self._q_dot_rad_s)
        return q_dot, q_ddot

    def update(self, t_s: float, q_rad: float) -> tuple[float, float]:
        """(q_dot [rad/s], q_ddot [rad/s^2]) for one sample of a single signal (batch_size 1)."""
        q_dot, q_ddot = self.update_batch(t_s, np.array([q_rad]))
        return float(q_dot[0]), float(q_ddot[0])
