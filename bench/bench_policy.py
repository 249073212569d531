"""Policy and learner costs: per-step inference p50/p99, update time per episode, learner memory growth.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_policy.py                      # all three parts, paper preset, 60 s episodes
    python bench/bench_policy.py --memory-updates 10 100 --json bench/results/policy.json
    python bench/bench_policy.py --skip inference updates --memory-episode-seconds 10   # growth only

1. Per-step compute of ``FastPolicy.act`` (the bare network on a (1, 5) tensor, one torch thread,
   as the trainer runs it) against TorchRL's ``ProbabilisticActor`` TensorDict path. Goal: p99 < 1 ms.
   Wall time (what the loop waits, including time the OS gave the core to other processes) and the
   calling thread's CPU time (the compute itself) are both reported.
2. Update time of one complete episode (6,000 steps, 30 epochs x minibatch 128 = 1,410 Adam steps)
   in-process on one thread, and through the ``AsyncLearner`` process (submit -> result).
3. Resident memory (VmRSS) of the learner process after 10 and 100 updates (no growth expected).
Timing on a shared 2-core machine is noisy: run it on an otherwise idle machine for figures.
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
import torch
from tensordict import TensorDict

from sea_agent.config import AgentConfig, load_agent_config
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.learner import AsyncLearner, Learner
from sea_agent.ppo.models import make_actor_critic
from sea_agent.ppo.policy import FastPolicy, PolicyWeights, configure_torch_threads
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode

SCALES = np.array([0.1, 0.5, 5.0, 80.0, 35.0])


def percentiles_us(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "n": int(a.size)}


def bench_inference(cfg: AgentConfig, n: int) -> dict[str, dict[str, float]]:
    ac = make_actor_critic(cfg)
    ac.obs_norm.update(torch.randn(1000, 5) * torch.tensor(SCALES, dtype=torch.float32))
    policy = FastPolicy(cfg, PolicyWeights(1, ac.policy_state_dict()))
    rng = np.random.default_rng(0)
    obs = [(rng.normal(size=5) * SCALES).tolist() for _ in range(n)]
    out: dict[str, dict[str, float]] = {}

    def timed(name: str, call: Callable[[list[float]], object], inputs: list[list[float]]) -> None:
        wall, cpu = [], []
        for o in inputs[:200]:  # warm-up
            call(o)
        for o in inputs:
            t0, c0 = time.perf_counter(), time.thread_time()
            call(o)
            c1, t1 = time.thread_time(), time.perf_counter()
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
        out[name] = percentiles_us(wall)
        out[name + "_thread_cpu"] = percentiles_us(cpu)

    timed("fast_sample", lambda o: policy.act(o), obs)
    timed("fast_deterministic", lambda o: policy.act(o, deterministic=True), obs)

    def tensordict_path(o: list[float]) -> None:
        with torch.no_grad():
            td = ac.actor(TensorDict({"observation": torch.tensor([o], dtype=torch.float32)}, [1]))
            td["action"].item()

    timed("torchrl_tensordict_actor", tensordict_path, obs[: max(n // 10, 400)])
    return out


def episode_batch(cfg: AgentConfig, seed: int) -> TensorDict:
    core = SeaEnvCore(cfg, EnvConfig(seed=seed))
    return run_episode(core, FastPolicy(cfg, seed=seed), EpisodeBuffer(cfg.formulation.steps_per_episode)).batch


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_updates(cfg: AgentConfig, batches: list[TensorDict], repeats: int) -> dict[str, float]:
    learner = Learner(cfg)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        learner.update(batches[i % len(batches)])
        times.append(time.perf_counter() - t0)
    return {"in_process_mean_s": statistics.mean(times), "in_process_min_s": min(times),
            "grad_steps": learner.cfg.ppo.num_epochs * -(-batches[0].numel() // cfg.ppo.minibatch_size)}


def bench_async(cfg: AgentConfig, batches: list[TensorDict], checkpoints: list[int]) -> dict[str, float]:
    out: dict[str, float] = {}
    with AsyncLearner(cfg) as learner:
        out["rss_mb_at_start"] = rss_mb(learner.pid)
        times = []
        for i in range(1, max(checkpoints) + 1):
            t0 = time.perf_counter()
            learner.submit(batches[i % len(batches)])
            learner.wait(timeout_s=3600)
            times.append(time.perf_counter() - t0)
            if i in checkpoints:
                out[f"rss_mb_after_{i}_updates"] = rss_mb(learner.pid)
                print(f"  {i} updates: learner RSS {out[f'rss_mb_after_{i}_updates']:.1f} MB, "
                      f"last update {times[-1]:.2f} s", flush=True)
        out["async_update_mean_s"] = statistics.mean(times)
        out["async_update_p50_s"] = float(np.percentile(times, 50))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=None, help="agent YAML (default config/agent.yaml)")
    parser.add_argument("--steps", type=int, default=20000, help="inference calls to time")
    parser.add_argument("--update-repeats", type=int, default=3, help="in-process updates to time")
    parser.add_argument("--memory-updates", type=int, nargs="+", default=[10, 100],
                        help="report learner RSS after these numbers of updates")
    parser.add_argument("--skip", choices=("inference", "updates", "memory"), nargs="*", default=[])
    parser.add_argument("--memory-episode-seconds", type=float, default=None,
                        help="episode length for the memory part (default: the config's, 60 s)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)

    configure_torch_threads(1)
    cfg = load_agent_config(args.config)
    results: dict[str, object] = {"machine": {"cpus": os.cpu_count(), "torch": torch.__version__,
                                              "torch_threads": torch.get_num_threads()},
                                  "preset": cfg.ppo.preset, "steps_per_episode": cfg.formulation.steps_per_episode}
    if "inference" not in args.skip:
        inf = bench_inference(cfg, args.steps)
        results["inference"] = inf
        for name, r in inf.items():
            print(f"{name:36s} p50 {r['p50_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  max {r['max_us']:8.1f} us "
                  f"(n={r['n']})", flush=True)
    batches = None
    if "updates" not in args.skip or ("memory" not in args.skip and args.memory_episode_seconds is None):
        t0 = time.perf_counter()
        batches = [episode_batch(cfg, seed) for seed in range(2)]
        print(f"collected 2 episodes of {batches[0].numel()} steps in {time.perf_counter() - t0:.1f} s", flush=True)
    if "updates" not in args.skip:
        up = bench_updates(cfg, batches, args.update_repeats)
        results["update"] = up
        print(f"update of one episode in-process: mean {up['in_process_mean_s']:.2f} s, min "
              f"{up['in_process_min_s']:.2f} s ({up['grad_steps']} Adam steps)", flush=True)
    if "memory" not in args.skip:
        mem_cfg, mem_batches = cfg, batches
        if args.memory_episode_seconds is not None:
            mem_cfg = cfg.replace(formulation={"episode_seconds": args.memory_episode_seconds})
            mem_batches = [episode_batch(mem_cfg, seed) for seed in range(2)]
        results["memory_episode_steps"] = mem_batches[0].numel()
        mem = bench_async(mem_cfg, mem_batches, sorted(args.memory_updates))
        results["learner_process"] = mem
        print(f"learner process: update {mem['async_update_mean_s']:.2f} s mean; RSS start "
              f"{mem['rss_mb_at_start']:.1f} MB, " + ", ".join(
                  f"{k.split('_')[3]} updates {v:.1f} MB" for k, v in mem.items() if k.startswith("rss_mb_after")),
              flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
