"""`ros2 run sea_agent evaluate --checkpoint CKPT --trajectory {sine FREQ | chirp}`: a saved policy, no learning.

Also what evaluate and pid (pid_node) share: ``EvaluationNode``, a fixed trajectory, no learning, the
same metrics and trace files, and ``main_for``, their command line.
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rclpy.utilities import remove_ros_args

from sea_agent.nodes.control_node import ControlLoopNode, EpisodeData, StepRecord, run_control_node
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.policy import FastPolicy, configure_torch_threads
from sea_agent.run_dir import RunFolder
from sea_msgs.msg import CurrentCommand, EpisodeEvent
from sea_task.trajectory import parse_trajectory, training_trajectory

# ---- what evaluate and pid share ---------------------------------------------------------------

def add_common_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectory", nargs="+", default=["chirp"], metavar="SPEC",
                        help="'sine FREQ_HZ', 'chirp' (50 N, linear 0.05 -> 0.35 Hz over the episode) or "
                        "'training' (each episode the sine a trainer of --seed draws for it)")
    parser.add_argument("--seed", type=int, help="the run seed whose training draws 'training' follows "
                        "(formulation.seed)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes to run (default 1)")
    parser.add_argument("--episode-seconds", type=float, help="episode length [s] (default 60)")
    parser.add_argument("--out", type=Path, help="folder for metrics and traces (default runs/eval-<time>-<kind>)")
    parser.add_argument("--realtime", action="store_true", help="use the wall clock even if /clock is published")


class EvaluationNode(ControlLoopNode):
    """Runs a fixed trajectory for a few episodes; writes episodes.csv and one trace CSV per episode."""

    kind = "eval"

    def __init__(self, node_name: str, opts: argparse.Namespace, extra_specs=(), overrides=None) -> None:
        seed = {"formulation.seed": opts.seed} if opts.seed is not None else {}
        super().__init__(node_name, extra_specs, episodes=opts.episodes, episode_seconds=opts.episode_seconds,
                         overrides={**(overrides or {}), **seed})
        self.opts = opts
        # 'training': each episode's training draw (choose_trajectory); the first one names the run here.
        self.training_draws = [w.lower() for w in opts.trajectory] == ["training"]
        self.trajectory = (training_trajectory(self.cfg.formulation, 0)[0] if self.training_draws else
                           parse_trajectory(opts.trajectory, self.cfg.formulation,
                                            duration_s=self.steps_per_episode / self.rate_hz))
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        out = opts.out if opts.out is not None else Path("runs") / f"eval-{stamp}-{self.kind}"
        self.run = RunFolder.create(out, out.parent)
        self.run_id = self.run.run_id
        self.trace: list[dict[str, float]] = []
        what = (f"training draws of seed {self.cfg.formulation.seed}" if self.training_draws
                else self.trajectory.label)
        self.get_logger().info(f"{node_name}: {opts.episodes} x {what} -> {self.run.path}")

    def choose_trajectory(self, index: int):
        if self.training_draws:
            return training_trajectory(self.cfg.formulation, index)
        return self.trajectory, 0

    def on_transition(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                      reward: float | None) -> None:
        applied_a, limit = episode.applied_for(step)
        t_s = episode.stand_time_s(step.sample.stamp_ns)  # the stand's clock, as F_d (lost ticks leave gaps)
        self.trace.append({"t_s": t_s, "desired_force_n": step.desired_force_n,
                           "force_n": step.sample.force_n, "q_rad": step.sample.q_rad,
                           "requested_current_a": step.requested_a, "applied_current_a": applied_a,
                           "limit": limit, "frequency_hz": float(episode.trajectory.frequency_at_hz(t_s))})

    def on_episode_start(self, episode: EpisodeData) -> None:
        self.trace = []

    def on_episode_end(self, episode: EpisodeData, summary: EpisodeEvent) -> None:
        row = {"episode": episode.index, "controller": self.kind, "trajectory": summary.trajectory,
               "end_reason": summary.end_reason, "steps": summary.steps, "episode_reward": summary.episode_reward,
               "mae_n": summary.mae_n, "max_overshoot_pct": summary.max_overshoot_pct,
               "safety_events": summary.safety_events, "policy_version": summary.policy_version}
        self.run.append_row("episodes.csv", row)
        for line in self.trace:
            self.run.append_row(f"trace_{episode.index:05d}.csv", line)
        print(f"[{self.get_name()}] {self.kind} ep {episode.index} | {summary.trajectory} | reward "
              f"{summary.episode_reward:.3f} | MAE {summary.mae_n:.1f} N | overshoot {summary.max_overshoot_pct:.1f} %"
              f" | {summary.end_reason}", flush=True)
        if self.episodes.phase.name == "DONE":
            raise SystemExit(0)


def main_for(node_cls: type[EvaluationNode], parser: argparse.ArgumentParser, args: list[str] | None) -> int:
    argv = sys.argv if args is None else args
    try:
        opts = parser.parse_args(remove_ros_args(argv)[1:])
    except SystemExit as exc:
        return int(exc.code or 0)
    if opts.episodes < 1 or (opts.episode_seconds is not None and not math.isfinite(opts.episode_seconds)):
        print(f"[{node_cls.node_name}] error: --episodes must be >= 1", file=sys.stderr)
        return 2
    if opts.seed is not None and not 0 <= opts.seed < 2**31:
        print(f"[{node_cls.node_name}] error: --seed must be within [0, 2^31)", file=sys.stderr)
        return 2
    return run_control_node(lambda: node_cls(opts), argv, node_cls.node_name, opts.realtime)


# ---- evaluate ---------------------------------------------------------------------------------

class Evaluate(EvaluationNode):
    """Deterministic policy (the Gaussian's mean) on a fixed trajectory (node name `evaluate`)."""

    node_name = "evaluate"
    kind = "ppo"
    source = CurrentCommand.SOURCE_AGENT

    def __init__(self, opts: argparse.Namespace) -> None:
        try:
            state = ckpt.load(ckpt.resolve(opts.checkpoint))
        except ckpt.CheckpointError:
            state = None  # named below, after the parameters: a bad parameter file is reported first
        # A residual policy needs its base and its observation: the checkpoint's formulation says so.
        residual = {k: v for k, v in (state.config or {}).items()
                    if k in ("formulation.residual_base", "formulation.residual_limit_a")} if state else {}
        super().__init__("evaluate", opts, overrides=residual)
        if state is None:
            state = ckpt.load(ckpt.resolve(opts.checkpoint))
        configure_torch_threads(1)
        self.policy = FastPolicy(self.cfg)
        self.policy.load(ckpt.policy_weights(state))
        self.get_logger().info(f"policy version {self.policy.version} from {opts.checkpoint}")

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        out = self.policy.act(obs, deterministic=True)
        return self.residual_command(obs, out.current_a), out, out.policy_version


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ros2 run sea_agent evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    add_common_options(parser)
    return main_for(Evaluate, parser, args)


if __name__ == "__main__":
    sys.exit(main())
