"""Collection per run-episode: K stacked runs stepped as one batch against one run stepped alone.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_collect.py                  # K = 4, 3 interleaved rounds, one thread
    python bench/bench_collect.py --k 1 2 4 8      # the K sweep
    python bench/bench_collect.py --profile        # also the hottest functions of one stacked round

Paper preset, 60 s episodes (6,000 steps), the untrained policy. Stacked: ``StackedRuns(cfgs).collect()``
(every step array operations over the K runs: policy, plant, supervisors, F_d, buffer rows, metrics),
divided by K. Alone: ``inprocess.run_episode`` of one run (per step: ``FastPolicy.act``, one
supervisor, ``EpisodeBuffer.add``, ``MetricsAccumulator.add``), the in-process trainer's path. The two
alternate in one process, one round each per repeat, after a warm-up round of each (numba kernels,
allocations). Figures are medians of thread-CPU time (the machine is shared; wall time includes what
the OS gave to others).

The last line: ``collection per run-episode: alone A s, stacked K=k B s (ratio A/B R x)``, one stacked
figure per K.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode
from sea_agent.sim.stacked import StackedRuns


def thread_cpu_s(fn: Callable[[], object]) -> float:
    c0 = time.thread_time()
    fn()
    return time.thread_time() - c0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--k", type=int, nargs="+", default=[4], help="stacked run counts (default 4)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds per K (default 3)")
    parser.add_argument("--profile", action="store_true", help="profile one stacked round of the largest K")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    args = parser.parse_args(argv)
    if min(args.k) < 1 or args.repeats < 1:
        parser.error("--k and --repeats take positive integers")
    torch.set_num_threads(1)

    cfg = AgentConfig().replace(formulation={"seed": 1})
    core = SeaEnvCore(cfg, EnvConfig(seed=1))
    policy = FastPolicy(cfg, seed=1)
    buffer = EpisodeBuffer(cfg.formulation.steps_per_episode)
    alone = lambda: run_episode(core, policy, buffer)  # noqa: E731
    alone()
    stacks = {k: StackedRuns([cfg.replace(formulation={"seed": s + 1}) for s in range(k)]) for k in args.k}
    for runs in stacks.values():
        runs.collect()

    alone_s: list[float] = []
    stacked_s: dict[int, list[float]] = {k: [] for k in args.k}
    for r in range(args.repeats):
        alone_s.append(thread_cpu_s(alone))
        for k, runs in stacks.items():
            stacked_s[k].append(thread_cpu_s(runs.collect) / k)
        print(f"round {r + 1}: alone {alone_s[-1]:.3f} s, "
              + ", ".join(f"K={k} {v[-1]:.3f} s" for k, v in stacked_s.items()), flush=True)

    a = statistics.median(alone_s)
    parts = [f"stacked K={k} {statistics.median(v):.3f} s (ratio {a / statistics.median(v):.2f} x)"
             for k, v in stacked_s.items()]
    print(f"collection per run-episode: alone {a:.3f} s, " + ", ".join(parts), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "what": "collection per 60 s run-episode, thread CPU [s], medians", "repeats": args.repeats,
            "alone_s": alone_s, "stacked_s": {str(k): v for k, v in stacked_s.items()},
            "alone_median_s": a, "stacked_median_s": {str(k): statistics.median(v) for k, v in stacked_s.items()},
        }, indent=2) + "\n")

    if args.profile:
        profiler = cProfile.Profile()
        profiler.enable()
        stacks[max(args.k)].collect()
        profiler.disable()
        pstats.Stats(profiler).sort_stats("tottime").print_stats(20)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
