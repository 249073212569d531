"""Run a 100 Hz force controller against the simulated LLC without ROS (tests, the PID plot, benches).

Timing follows docs/architecture.md: the controller sees the sensors of each tick datagram
(seq % 4 == 0), its command answers that tick, travels with the LLC's command latency and is applied
at the next LLC cycle; the LLC's protections (e-stop, watchdog) act as on the stand.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sea_common import llc_protocol as proto
from sea_sim.llc import LlcConfig, SimulatedLlc
from sea_sim.plant import PlantParams

__all__ = ["TrackingResult", "run_tracking", "sine_force"]

CONTROL_PERIOD_S = 0.01
CYCLES_PER_TICK = 4


@dataclass(frozen=True)
class TrackingResult:
    """Per-tick traces of one run (arrays of equal length) and how it ended."""

    time_s: np.ndarray
    force_desired_n: np.ndarray
    force_measured_n: np.ndarray
    force_true_n: np.ndarray
    q_true_rad: np.ndarray
    q_measured_rad: np.ndarray
    current_cmd_a: np.ndarray
    estop: bool  # the LLC's e-stop latched during the run
    estop_time_s: float  # LLC time of the trip (nan if none)
    max_abs_force_true_n: float  # over every LLC cycle, not only ticks

    def mae_n(self, skip_s: float = 0.0) -> float:
        """Mean absolute error of the measured force [N], from skip_s on."""
        sel = self.time_s >= skip_s
        return float(np.mean(np.abs(self.force_desired_n[sel] - self.force_measured_n[sel])))


def sine_force(amplitude_n: float, frequency_hz: float) -> Callable[[float], float]:
    """F_d(t) = A sin(2 pi f t), the paper's training trajectory."""
    w = 2.0 * math.pi * frequency_hz
    return lambda t: amplitude_n * math.sin(w * t)


def run_tracking(
    controller: Callable[[float, float], float],
    desired: Callable[[float], float],
    duration_s: float,
    params: PlantParams | None = None,
    config: LlcConfig | None = None,
    stop_on_estop: bool = True,
) -> TrackingResult:
    """Close the loop for duration_s of LLC time.

    Args:
        controller: (force_desired_n, force_measured_n) -> current command [A], once per tick.
        desired: desired force [N] as a function of LLC time [s].
        duration_s: run length [s].
        params: plant parameters (default: PlantParams()).
        config: LLC settings (default: LlcConfig()).
        stop_on_estop: end the run when the LLC's e-stop latches.
    """
    llc = SimulatedLlc(params if params is not None else PlantParams(), config)
    n_ticks = round(duration_s / CONTROL_PERIOD_S)
    cols = {k: np.full(n_ticks, np.nan) for k in ("t", "fd", "fm", "ft", "q", "qm", "u")}
    cmd_seq = 0
    fmax = 0.0
    estop_t = math.nan
    n = 0
    for k in range(n_ticks):
        for c in range(CYCLES_PER_TICK):
            out = llc.begin_cycle()
            if llc.estop_latched and math.isnan(estop_t):
                estop_t = out.state.llc_time_s
            if c == 0:
                s = out.state
                fd = desired(s.llc_time_s)
                u = float(controller(fd, s.force_n)) if not out.lost else math.nan
                if math.isfinite(u):
                    llc.receive_command(proto.CommandDatagram(cmd_seq, s.seq, u, proto.CMD_ENABLE))
                    cmd_seq += 1
                truth = llc.truth()
                cols["t"][k], cols["fd"][k], cols["fm"][k] = s.llc_time_s, fd, s.force_n
                cols["ft"][k], cols["q"][k], cols["qm"][k] = truth.force_true_n[0], truth.q_true_rad[0], s.q_joint_rad
                cols["u"][k] = u
                n = k + 1
            llc.end_cycle()
            fmax = max(fmax, abs(float(llc.plant.force_true_n()[0])))
        if stop_on_estop and llc.estop_latched:
            break
    return TrackingResult(
        time_s=cols["t"][:n], force_desired_n=cols["fd"][:n], force_measured_n=cols["fm"][:n],
        force_true_n=cols["ft"][:n], q_true_rad=cols["q"][:n], q_measured_rad=cols["qm"][:n],
        current_cmd_a=cols["u"][:n], estop=not math.isnan(estop_t), estop_time_s=estop_t,
        max_abs_force_true_n=fmax,
    )
