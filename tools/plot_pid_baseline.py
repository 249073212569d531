"""The paper's PID baseline tracking 50 N sinusoids on the simulator: docs/img/pid_baseline.png and the MAEs.

Usage (from the repository root, after ``source install/setup.bash``)::

    python tools/plot_pid_baseline.py                      # writes docs/img/pid_baseline.png
    python tools/plot_pid_baseline.py --seed 3 --out /tmp/pid.png

Runs the PID (Kp 0.02 A/N, Ki 0.002 A/(N s), 1 Hz error filter, +-0.75 A) through the simulated LLC
(sea_sim.closed_loop: tick timing, latency, the LLC's protections) for one 60 s episode at 0.05,
0.15 and 0.35 Hz, plots 0.05 and 0.35 Hz, and prints the mean absolute force error of each episode.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from sea_agent.control.pid import PidController
from sea_sim.closed_loop import TrackingResult, run_tracking, sine_force
from sea_sim.llc import LlcConfig

FREQUENCIES_HZ = (0.05, 0.15, 0.35)
PLOTTED_HZ = (0.05, 0.35)
AMPLITUDE_N = 50.0


def run(frequency_hz: float, seconds: float, seed: int) -> TrackingResult:
    return run_tracking(PidController().step, sine_force(AMPLITUDE_N, frequency_hz), seconds,
                        config=LlcConfig(seed=seed))


def plot(results: dict[float, TrackingResult], out: Path) -> None:
    fig, axes = plt.subplots(len(PLOTTED_HZ), 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
    for ax, f in zip(axes, PLOTTED_HZ, strict=True):
        r = results[f]
        ax.plot(r.time_s, r.force_desired_n, color="black", lw=1.2, label="desired $F_d$")
        ax.plot(r.time_s, r.force_measured_n, color="tab:blue", lw=0.5, alpha=0.85,
                label="measured $F$ (sensor, 100 Hz)")
        ax.set_ylabel("force [N]")
        ax.set_title(f"{f:.2f} Hz: MAE {r.mae_n():.1f} N, max |q| {abs(r.q_true_rad).max():.2f} rad", fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_ylim(-90, 90)
        q_ax = ax.twinx()
        q_ax.plot(r.time_s, r.q_true_rad, color="tab:gray", lw=0.6, alpha=0.7)
        q_ax.set_ylabel("q [rad] (gray)", color="tab:gray")
        q_ax.set_ylim(-0.35, 0.35)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Paper's PID (Kp 0.02, Ki 0.002, 1 Hz error filter, +-0.75 A) on sea_sim, 50 N sinusoids",
                 fontsize=11)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="episode length [s] (paper: 60)")
    ap.add_argument("--seed", type=int, default=0, help="plant and packet-loss seed")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "img" /
                    "pid_baseline.png")
    args = ap.parse_args(argv)
    results = {f: run(f, args.seconds, args.seed) for f in FREQUENCIES_HZ}
    plot(results, args.out)
    print(f"PID baseline, {args.seconds:g} s episodes, seed {args.seed}: mean absolute force error")
    for f, r in results.items():
        note = "  (e-stop!)" if r.estop else ""
        print(f"  {f:.2f} Hz: MAE {r.mae_n():6.2f} N   max |F| {r.max_abs_force_true_n:6.1f} N   "
              f"max |q| {abs(r.q_true_rad).max():.3f} rad{note}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
