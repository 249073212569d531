"""The fused PPO update against today's TorchRL path, and stacked runs: update time per 60 s episode, one thread.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_fused.py                       # A/B (5 interleaved pairs) and K = 1, 2, 4, 8
    python bench/bench_fused.py --pairs 3 --stack 1 4 --json bench/results/fused.json

1. Interleaved A/B in one process: ``Learner(fused=False)`` (TensorDict, ClipPPOLoss, torch Adam) and
   ``Learner(fused=True)`` alternate on the same batch (one 60 s paper-preset episode: 6,000 steps,
   30 epochs x 47 minibatches = 1,410 Adam steps); medians of wall and thread-CPU time and their
   ratio. Goal: fused <= 3.0 s.
2. K stacked runs (``StackedRuns.update``: one fused update of K runs, each its own batch): time per
   run at K = 1, 2, 4, 8, K = 1 interleaved as the baseline each time. Goal at K = 4: <= 2.2 s per run.
The machine is shared: thread-CPU time is the steadier figure; wall time includes what the OS gave
to other processes.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.learner import Learner
from sea_agent.ppo.policy import FastPolicy, configure_torch_threads
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode
from sea_agent.sim.stacked import StackedRuns


def episode_batch(cfg: AgentConfig, seed: int):
    core = SeaEnvCore(cfg, EnvConfig(seed=seed))
    return run_episode(core, FastPolicy(cfg, seed=seed), EpisodeBuffer(cfg.formulation.steps_per_episode)).batch


def timed(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.thread_time()
    fn()
    return time.perf_counter() - t0, time.thread_time() - c0


def bench_ab(cfg: AgentConfig, batch, pairs: int) -> dict[str, float]:
    ref, fused = Learner(cfg, fused=False), Learner(cfg, fused=True)
    walls: dict[str, list[float]] = {"torchrl": [], "fused": []}
    cpus: dict[str, list[float]] = {"torchrl": [], "fused": []}
    for i in range(pairs):
        order = (("torchrl", ref), ("fused", fused)) if i % 2 == 0 else (("fused", fused), ("torchrl", ref))
        for name, learner in order:
            w, c = timed(lambda learner=learner: learner.update(batch))
            walls[name].append(w)
            cpus[name].append(c)
        print(f"  pair {i + 1}: torchrl {walls['torchrl'][-1]:.2f} s ({cpus['torchrl'][-1]:.2f} s CPU) | fused "
              f"{walls['fused'][-1]:.2f} s ({cpus['fused'][-1]:.2f} s CPU)", flush=True)
    out = {f"{name}_{kind}_median_s": statistics.median(v) for name, d in (("wall", walls), ("cpu", cpus))
           for kind, v in d.items()}
    out = {f"{k.split('_')[1]}_{k.split('_')[0]}_median_s": v for k, v in out.items()}
    out["ratio_wall"] = out["torchrl_wall_median_s"] / out["fused_wall_median_s"]
    out["ratio_cpu"] = out["torchrl_cpu_median_s"] / out["fused_cpu_median_s"]
    return out


def bench_stack(cfg: AgentConfig, batches: list, ks: list[int], repeats: int) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    one = StackedRuns([cfg.replace(formulation={"seed": 1})])
    for k in ks:
        cfgs = [cfg.replace(formulation={"seed": s + 1}) for s in range(k)]
        runs = StackedRuns(cfgs)
        per_run: list[float] = []
        per_run_cpu: list[float] = []
        base: list[float] = []
        for _ in range(repeats):
            w, c = timed(lambda runs=runs, k=k: runs.update({i: (batches[i % len(batches)], 1) for i in range(k)}))
            per_run.append(w / k)
            per_run_cpu.append(c / k)
            base.append(timed(lambda: one.update({0: (batches[0], 1)}))[1])
        out[f"K={k}"] = {"per_run_wall_median_s": statistics.median(per_run),
                         "per_run_cpu_median_s": statistics.median(per_run_cpu),
                         "k1_cpu_median_s_interleaved": statistics.median(base)}
        print(f"  K={k}: {out[f'K={k}']['per_run_cpu_median_s']:.2f} s CPU per run "
              f"({out[f'K={k}']['per_run_wall_median_s']:.2f} s wall); K=1 interleaved "
              f"{out[f'K={k}']['k1_cpu_median_s_interleaved']:.2f} s CPU", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5, help="interleaved A/B pairs (default 5)")
    parser.add_argument("--stack", type=int, nargs="*", default=[1, 2, 4, 8], help="K values (default 1 2 4 8)")
    parser.add_argument("--stack-repeats", type=int, default=3, help="updates timed per K (default 3)")
    parser.add_argument("--skip-ab", action="store_true", help="only the stacked part")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    if args.pairs < 1 or args.stack_repeats < 1 or any(k < 1 for k in args.stack):
        print("bench_fused: --pairs, --stack-repeats and every K must be >= 1", file=sys.stderr)
        return 2
    configure_torch_threads(1)
    cfg = AgentConfig()
    batches = [episode_batch(cfg, s) for s in range(2)]
    results: dict[str, object] = {"torch": torch.__version__, "threads": torch.get_num_threads(),
                                  "steps": batches[0].numel()}
    if not args.skip_ab:
        print("A/B, one 60 s episode, paper preset, one thread:", flush=True)
        ab = bench_ab(cfg, batches[0], args.pairs)
        results["ab"] = ab
        print(f"median: torchrl {ab['torchrl_wall_median_s']:.2f} s wall / {ab['torchrl_cpu_median_s']:.2f} s CPU, "
              f"fused {ab['fused_wall_median_s']:.2f} s wall / {ab['fused_cpu_median_s']:.2f} s CPU; ratio "
              f"{ab['ratio_wall']:.2f}x wall, {ab['ratio_cpu']:.2f}x CPU", flush=True)
    if args.stack:
        print("stacked runs, per-run update time:", flush=True)
        results["stack"] = bench_stack(cfg, batches, args.stack, args.stack_repeats)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
