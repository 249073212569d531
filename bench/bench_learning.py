"""Learning benchmark: an in-process PPO run on the simulated plant, MAE on 0.1 Hz and the chirp vs PID.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_learning.py                    # 300 episodes of 60 s, paper preset
    python bench/bench_learning.py --episodes 50 --preset torchrl --no-async

The run uses the trainer's own pieces (FastPolicy per step, the supervisor's decisions, EpisodeBuffer,
the learner process swapping weights in at episode boundaries) on ``sea_agent.sim.env.SeaEnvCore`` with
the plant and safety parameters of config/sim.yaml and config/safety.yaml. Training episodes draw
their frequency uniformly from [0.05, 0.35] Hz (the paper's formulation). Every ``--eval-every``
episodes the deterministic policy (the Gaussian's mean) runs the 0.1 Hz, 50 N sine on its own plant
seed; at the end it runs the 0.1 Hz sine and the 50 N linear chirp 0.05 -> 0.35 Hz, and so does the
paper's PID (Kp 0.02, Ki 0.002, Kd 0, 1 Hz error filter, +-0.75 A) through the same safety layer.
Writes the learning curve to docs/img/learning_curve.png and the figures to --json after every
evaluation (a run stopped early still leaves its curve), and the final checkpoint to --run-dir.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from sea_agent.config import load_agent_config, to_flat_dict
from sea_agent.control.baselines import pid_controller
from sea_agent.control.pid import PidController
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.metrics import progress_line
from sea_agent.ppo.policy import configure_torch_threads
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import EpisodeRecord, InProcessTrainer, run_controller_episode
from sea_task.trajectory import SineTrajectory, chirp_for

EVAL_SEED = 777_000  # plant noise seed of the evaluation episodes (never a training seed)


def summary(rec: EpisodeRecord) -> dict[str, float]:
    m = rec.metrics
    return {"mae_n": m.mae_n, "rmse_n": m.rmse_n, "max_overshoot_pct": m.max_overshoot_pct,
            "reward": m.reward_sum, "overridden_steps": rec.overridden_steps, "terminated": rec.terminated}


def error_by_frequency(rec: EpisodeRecord, chirp, bins: np.ndarray) -> list[float]:
    t = np.arange(1, len(rec.desired_n) + 1) * 0.01
    f = chirp.frequency_at_hz(t)
    err = np.abs(rec.desired_n - rec.force_n)
    which = np.clip(np.digitize(f, bins) - 1, 0, len(bins) - 2)  # the end frequency joins the last bin
    return [float(err[which == i].mean()) if np.any(which == i) else float("nan") for i in range(len(bins) - 1)]


def plot(path: Path, curve: dict, final: dict, traces: dict, chirp, bins: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 8.5))
    ep = np.array(curve["episode"])
    reward = np.array(curve["reward"])
    a = ax[0, 0]
    a.plot(ep, reward, color="0.75", lw=0.8, label="episode reward")
    if len(reward) >= 10:
        k = min(25, len(reward) // 3)
        a.plot(ep[k - 1:], np.convolve(reward, np.ones(k) / k, mode="valid"), color="C0", lw=2,
               label=f"{k}-episode mean")
    a.set(xlabel="training episode", ylabel="episode reward (sum of -(F_d-F)^2/1e6)",
          title="Learning curve (random 0.05-0.35 Hz sine per episode)")
    a.legend()
    a = ax[0, 1]
    a.plot(ep, curve["mae_n"], color="0.8", lw=0.8, label="training episodes (stochastic policy)")
    a.plot(curve["eval_episode"], curve["eval_mae_n"], "o-", color="C0", label="PPO, deterministic, 0.1 Hz")
    a.axhline(final["pid"]["sine_0.1"]["mae_n"], color="C3", ls="--", label="PID (paper gains), 0.1 Hz")
    a.plot(curve["eval_episode"], curve["eval_chirp_mae_n"], "^-", color="C2", label="PPO, deterministic, chirp")
    a.axhline(final["pid"]["chirp"]["mae_n"], color="C1", ls=":", label="PID, chirp")
    a.set(xlabel="training episode", ylabel="MAE [N]", title="Tracking error: 50 N, 0.1 Hz sine and chirp")
    a.set_ylim(bottom=0)
    a.legend()
    a = ax[1, 0]
    t = np.arange(1, len(traces["pid"].desired_n) + 1) * 0.01
    a.plot(t, traces["pid"].desired_n, color="k", lw=1.2, label="F_d (chirp 0.05->0.35 Hz)")
    a.plot(t, traces["ppo"].force_n, color="C0", lw=0.9, label="PPO")
    a.plot(t, traces["pid"].force_n, color="C3", lw=0.9, alpha=0.8, label="PID")
    a.set(xlabel="time [s]", ylabel="force [N]", title="Chirp tracking after training")
    a.legend(loc="upper left")
    a = ax[1, 1]
    centers = 0.5 * (bins[:-1] + bins[1:])
    a.plot(centers, final["ppo"]["chirp_error_by_frequency_n"], "o-", color="C0", label="PPO")
    a.plot(centers, final["pid"]["chirp_error_by_frequency_n"], "s-", color="C3", label="PID")
    a.set(xlabel="chirp frequency [Hz]", ylabel="mean |F_d - F| [N]", title="Chirp error by frequency")
    a.set_ylim(bottom=0)
    a.legend()
    fig.suptitle(f"sea_agent PPO ({curve['preset']} preset) on the simulated SEA: {len(ep)} episodes of "
                 f"{curve['episode_seconds']:g} s" + ("" if final["complete"] else " (run in progress)"))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fix_obs_scale(trainer: InProcessTrainer, scale: list[float]) -> None:
    """The networks see obs / scale (q saturated first), statistics never updated: a fixed input scaling."""
    import torch

    norm = trainer.learner.models.obs_norm
    norm.enabled = True
    norm.loc.zero_()
    norm.scale.copy_(torch.tensor(scale, dtype=norm.scale.dtype))
    norm.update = lambda obs: None  # this instance only: the fixed scale stays
    trainer.policy.load(trainer.learner.policy_weights())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--episode-seconds", type=float, default=None, help="default: the config's (60 s)")
    parser.add_argument("--preset", choices=("paper", "torchrl"), default=None)
    parser.add_argument("--config", type=Path, default=None, help="agent YAML (default config/agent.yaml)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--eval-every", type=int, default=25)
    parser.add_argument("--no-async", action="store_true", help="update in-process (strictly on-policy)")
    parser.add_argument("--plot", type=Path, default=Path("docs/img/learning_curve.png"))
    parser.add_argument("--json", type=Path, default=Path("bench/results/learning.json"))
    parser.add_argument("--run-dir", type=Path, default=Path("runs/bench_learning"))
    parser.add_argument("--fixed-obs-scale", metavar="Q,QD,QDD,F,FD", help="divide the observation by these fixed "
                        "scales instead of the running filter's statistics (a probe of why NoFilter does not "
                        "learn; with --no-async)")
    args = parser.parse_args(argv)
    fixed_scale = None
    if args.fixed_obs_scale is not None:
        try:
            fixed_scale = [float(x) for x in args.fixed_obs_scale.split(",")]
        except ValueError:
            parser.error(f"--fixed-obs-scale: not numbers: {args.fixed_obs_scale!r}")
        if len(fixed_scale) != 5 or not all(x > 0 for x in fixed_scale):
            parser.error("--fixed-obs-scale: five positive scales (q, q_dot, q_ddot, F, F_d)")
        if not args.no_async:
            parser.error("--fixed-obs-scale goes with --no-async (the learner in this process)")

    configure_torch_threads(1)
    overrides: dict[str, object] = {}
    if args.preset:
        overrides["ppo.preset"] = args.preset
    if args.seed is not None:
        overrides["formulation.seed"] = args.seed
    if args.episode_seconds is not None:
        overrides["formulation.episode_seconds"] = args.episode_seconds
    cfg = load_agent_config(args.config, overrides=overrides)
    form = cfg.formulation
    sine = SineTrajectory(0.1, form.force_amplitude_n)
    chirp = chirp_for(form, duration_s=60.0)
    bins = np.linspace(form.chirp_start_hz, form.chirp_end_hz, 7)

    def eval_core(trajectory, seconds: float = 60.0) -> SeaEnvCore:
        c = cfg.replace(formulation={"episode_seconds": seconds})
        return SeaEnvCore(c, EnvConfig(seed=EVAL_SEED), trajectory)

    # ---- the PID baseline, through the same plant and safety layer ----------------------------
    pid_sine = run_controller_episode(eval_core(sine), pid_controller(PidController()), keep_trace=True)
    pid_chirp = run_controller_episode(eval_core(chirp), pid_controller(PidController()), keep_trace=True)
    print(f"PID: 0.1 Hz MAE {pid_sine.metrics.mae_n:.1f} N, chirp MAE {pid_chirp.metrics.mae_n:.1f} N", flush=True)

    # ---- training ------------------------------------------------------------------------------
    trainer = InProcessTrainer(cfg, EnvConfig(), asynchronous=not args.no_async)
    if fixed_scale is not None:
        fix_obs_scale(trainer, fixed_scale)
    curve: dict[str, list] = {"episode": [], "reward": [], "mae_n": [], "max_overshoot_pct": [], "kl": [],
                              "entropy": [], "lr": [], "update_time_s": [], "wall_time_s": [],
                              "frequency_hz": [], "eval_episode": [], "eval_mae_n": [],
                              "eval_overshoot_pct": [], "eval_chirp_mae_n": [], "preset": cfg.ppo.preset,
                              "episode_seconds": form.episode_seconds}
    untrained = trainer.evaluate(sine, seed=EVAL_SEED, episode_seconds=60.0)
    untrained_chirp = trainer.evaluate(chirp, seed=EVAL_SEED, episode_seconds=60.0)
    curve["eval_episode"].append(0)
    curve["eval_mae_n"].append(untrained.metrics.mae_n)
    curve["eval_overshoot_pct"].append(untrained.metrics.max_overshoot_pct)
    curve["eval_chirp_mae_n"].append(untrained_chirp.metrics.mae_n)
    print(f"untrained PPO (deterministic): 0.1 Hz MAE {untrained.metrics.mae_n:.1f} N", flush=True)
    def report(done: int, train_s: float) -> dict:
        """Evaluate the current policy, write the figures and the plot (after every eval point)."""
        ppo_sine = trainer.evaluate(sine, seed=EVAL_SEED, episode_seconds=60.0)
        ppo_chirp = trainer.evaluate(chirp, seed=EVAL_SEED, episode_seconds=60.0)
        curve["eval_episode"].append(done)
        curve["eval_mae_n"].append(ppo_sine.metrics.mae_n)
        curve["eval_overshoot_pct"].append(ppo_sine.metrics.max_overshoot_pct)
        curve["eval_chirp_mae_n"].append(ppo_chirp.metrics.mae_n)
        final = {
            "ppo": {"sine_0.1": summary(ppo_sine), "chirp": summary(ppo_chirp),
                    "chirp_error_by_frequency_n": error_by_frequency(ppo_chirp, chirp, bins)},
            "pid": {"sine_0.1": summary(pid_sine), "chirp": summary(pid_chirp),
                    "chirp_error_by_frequency_n": error_by_frequency(pid_chirp, chirp, bins)},
            "untrained_ppo": {"sine_0.1": summary(untrained)},
            "frequency_bins_hz": bins.tolist(),
            "episodes_done": done, "episodes": args.episodes, "complete": done == args.episodes,
            "episode_seconds": form.episode_seconds, "preset": cfg.ppo.preset,
            "asynchronous": not args.no_async, "training_wall_s": train_s,
            "mean_update_time_s": (float(np.mean([u.update_time_s for u in trainer.updates]))
                                   if trainer.updates else float("nan")),
            "updates": len(trainer.updates),
        }
        print(f"after {done} episodes ({train_s / 60:.1f} min): 0.1 Hz MAE PPO {ppo_sine.metrics.mae_n:.1f} N "
              f"vs PID {pid_sine.metrics.mae_n:.1f} N (untrained {untrained.metrics.mae_n:.1f} N); chirp MAE "
              f"PPO {ppo_chirp.metrics.mae_n:.1f} N vs PID {pid_chirp.metrics.mae_n:.1f} N", flush=True)
        plot(args.plot, curve, final, {"ppo": ppo_chirp, "pid": pid_chirp}, chirp, bins)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"final": final, "curve": curve, "config": to_flat_dict(cfg)}, indent=1))
        return final

    t_start = time.perf_counter()
    for i in range(1, args.episodes + 1):
        rec = trainer.train_episode()
        u = trainer.updates[-1] if trainer.updates else None
        curve["episode"].append(i)
        curve["reward"].append(rec.metrics.reward_sum)
        curve["mae_n"].append(rec.metrics.mae_n)
        curve["max_overshoot_pct"].append(rec.metrics.max_overshoot_pct)
        curve["frequency_hz"].append(rec.frequency_hz)
        curve["wall_time_s"].append(rec.wall_time_s)
        for key in ("kl", "entropy", "lr", "update_time_s"):
            curve[key].append(getattr(u, key) if u is not None else float("nan"))
        print(progress_line(i, rec.metrics, u, f"{rec.trajectory} | {time.perf_counter() - t_start:.0f} s"),
              flush=True)
        if i % args.eval_every == 0 or i == args.episodes:
            if i == args.episodes:
                trainer.finish()  # the last episode's update too
            report(i, time.perf_counter() - t_start)

    if trainer.async_learner is not None:
        state = trainer.async_learner.state_dict()
    else:
        state = trainer.learner.state_dict()
    path = ckpt.save(args.run_dir / "checkpoints", ckpt.TrainerState(
        learner=state, policy_rng=trainer.policy.rng_state(), next_episode=int(trainer.core.next_episode),
        completed=args.episodes, run_id=args.run_dir.name, config=to_flat_dict(cfg)))
    print(f"plot {args.plot}, figures {args.json}, checkpoint {path}", flush=True)
    trainer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
