"""Plant speed on one core: steps per second and the multiple of real time (goal: >= 200x).

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_plant.py                   # 5 runs of each case, a table
    python bench/bench_plant.py --runs 9 --seconds 20 --json bench/results/plant.json

Cases, each timed over ``--seconds`` of simulated time per run:

- ``plant 10 ms``: ``SeaPlant(batch 1).step(u, 0.01)``, one 100 Hz control period (200 internal steps
  of 50 us): what an in-process environment pays per agent step.
- ``llc cycle``: ``SimulatedLlc.cycle()``, one 2.5 ms LLC cycle with its protections and state
  datagram (no sockets): what the sea_sim node's loop pays per cycle.
- ``plant 10 ms, batch 64``: 64 plants stepped together (multiple of real time per plant and summed).
- ``pid closed loop``: the paper's PID through the LLC stand-in (``sea_sim.closed_loop``).

The process is pinned to one CPU (``--cpu``). Timing on a shared machine is noisy: percentiles over
the runs are printed; run on an otherwise idle machine for figures to quote.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sea_sim.llc import LlcConfig, SimulatedLlc
from sea_sim.plant import PlantParams, SeaPlant

GOAL_X = 200.0


def _rate(fn: Callable[[], None], calls: int) -> tuple[float, float]:
    """Calls per second of fn over `calls` calls: (per wall second, per CPU second of this process).

    On a shared machine the CPU-time rate is what one core delivers; the wall rate includes the time
    other processes held the core.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(calls):
        fn()
    return calls / (time.perf_counter() - t0), calls / max(time.process_time() - c0, 1e-9)


def case_plant(params: PlantParams, batch: int) -> tuple[Callable[[], None], float]:
    plant = SeaPlant(params, batch_size=batch, seed=0)
    u = np.linspace(-0.1, 0.1, batch) if batch > 1 else 0.05
    return (lambda: plant.step(u, 0.01)), 0.01


def case_llc(params: PlantParams) -> tuple[Callable[[], None], float]:
    from sea_common import llc_protocol as proto

    llc = SimulatedLlc(params, LlcConfig(command_loss_prob=0.0, state_loss_prob=0.0))
    seq = [0]

    def cycle() -> None:
        out = llc.begin_cycle()
        if out.is_tick:
            llc.receive_command(proto.CommandDatagram(seq[0], out.state.seq, 0.05, proto.CMD_ENABLE))
            seq[0] += 1
        out.state.pack()
        llc.end_cycle()

    return cycle, llc.config.cycle_s


def case_pid(params: PlantParams, seconds: float) -> tuple[float, float]:
    """Multiples of real time (wall, CPU) of one PID episode through the LLC."""
    from sea_agent.control.pid import PidController
    from sea_sim.closed_loop import run_tracking, sine_force

    t0, c0 = time.perf_counter(), time.process_time()
    run_tracking(PidController().step, sine_force(50.0, 0.15), seconds, params=params)
    return seconds / (time.perf_counter() - t0), seconds / max(time.process_time() - c0, 1e-9)


def _summary(name: str, batch: int, dt: float, x_wall: list[float], x_cpu: list[float]) -> dict[str, object]:
    return {
        "case": name, "batch": batch, "sim_s_per_call": dt,
        "calls_per_cpu_s_p50": statistics.median(x_cpu) / dt,
        "x_realtime_cpu_p10": float(np.percentile(x_cpu, 10)), "x_realtime_cpu_p50": statistics.median(x_cpu),
        "x_realtime_cpu_p90": float(np.percentile(x_cpu, 90)),
        "x_realtime_wall_p10": float(np.percentile(x_wall, 10)), "x_realtime_wall_p50": statistics.median(x_wall),
        "x_realtime_summed_cpu_p50": statistics.median(x_cpu) * batch,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs per case")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--cpu", type=int, default=0, help="CPU to pin to (-1: no pinning)")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    params = PlantParams()
    results: list[dict[str, object]] = []

    cases: list[tuple[str, Callable[[], None], float, int]] = []
    fn, dt = case_plant(params, 1)
    cases.append(("plant 10 ms", fn, dt, 1))
    fn, dt = case_llc(params)
    cases.append(("llc cycle", fn, dt, 1))
    fn, dt = case_plant(params, 64)
    cases.append(("plant 10 ms, batch 64", fn, dt, 64))
    for name, fn, dt, batch in cases:
        calls = max(1, round(args.seconds / dt))
        _rate(fn, min(calls, 200))  # warm-up: JIT cache load, allocations
        runs = [_rate(fn, calls) for _ in range(args.runs)]
        results.append(_summary(name, batch, dt, [w * dt for w, _ in runs], [c * dt for _, c in runs]))
    case_pid(params, 1.0)  # warm-up
    pid = [case_pid(params, args.seconds) for _ in range(args.runs)]
    results.append(_summary("pid closed loop", 1, 0.01, [w for w, _ in pid], [c for _, c in pid]))

    print(f"sea_sim plant benchmark: {args.runs} runs x {args.seconds:g} s simulated, "
          f"internal step {params.integration_step_s * 1e6:g} us, cpu {args.cpu}")
    print("x RT: simulated seconds per second; 'cpu' per CPU second of this process (one core), 'wall' per")
    print("wall second (includes other processes on the core); 'all': summed over the batch.")
    head = (f"{'case':<24}{'calls/cpu-s':>12}{'cpu p10':>9}{'cpu p50':>9}{'cpu p90':>9}"
            f"{'wall p10':>10}{'wall p50':>10}{'cpu all':>9}")
    print(head)
    print("-" * len(head))
    for r in results:
        print(f"{r['case']:<24}{r['calls_per_cpu_s_p50']:>12,.0f}{r['x_realtime_cpu_p10']:>9.0f}"
              f"{r['x_realtime_cpu_p50']:>9.0f}{r['x_realtime_cpu_p90']:>9.0f}{r['x_realtime_wall_p10']:>10.0f}"
              f"{r['x_realtime_wall_p50']:>10.0f}{r['x_realtime_summed_cpu_p50']:>9.0f}")
    worst = min(float(r["x_realtime_cpu_p10"]) for r in results[:2])
    print(f"goal >= {GOAL_X:.0f}x real time (batch 1, cpu p10 of 'plant 10 ms' and 'llc cycle'): "
          f"{'met' if worst >= GOAL_X else 'NOT met'} ({worst:.0f}x)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
