"""`ros2 run sea_agent trainer`: PPO learns force tracking on whatever stand the graph is connected to.

The stand sets the pace (RLlib ExternalEnv style): each sensor tick asks the policy for an action
(bare network, well under a millisecond). Each finished episode goes to the learner process; its
update runs while the next episode is collected, and the new weights are swapped in at the next
episode boundary. Safety take-overs abort the episode (not learned from) and the trainer waits
for the re-arm, then resumes by itself.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.utilities import remove_ros_args
from tensordict import TensorDict

from sea_agent.config import RESIDUAL_INIT_LOG_STD, AgentConfig, from_ros_parameters, to_flat_dict, to_yaml_dict
from sea_agent.control.residual import RESIDUAL_BASES
from sea_agent.nodes.checkpoints import CheckpointCoordinator, ResumeState
from sea_agent.nodes.control_node import ControlLoopNode, EpisodeData, StepRecord, run_control_node
from sea_agent.nodes.learner_feed import LearnerFeed
from sea_agent.ppo.learner import LearnerError, UpdateMetrics, UpdateResult
from sea_agent.ppo.metrics import PruningMonitor
from sea_agent.ppo.policy import FastPolicy, configure_torch_threads
from sea_common.eta import STAND_TIME, WALL, EtaEstimator, progress_status
from sea_common.params import param, param_specs
from sea_msgs.msg import CurrentCommand, EpisodeEvent
from sea_task.trajectory import training_trajectory


@dataclass(frozen=True)
class TrainerParams:
    """The trainer node's own parameters (beside the AgentConfig's and the control loop's)."""

    episodes: int = param(2048, "Learning episodes to run (paper: the lr schedule ends at 2048)", "", 1,
                          10_000_000)
    run_root: str = param("runs", "Folder under which each run gets its own folder (relative: to the "
                          "current directory)")
    checkpoint_every: int = param(10, "Write a checkpoint every N learning episodes (and on shutdown)", "",
                                  1, 100_000)
    logger: str = param("csv", "TorchRL logger for the per-episode metrics", choices=("csv", "tensorboard"))
    max_queued_episodes: int = param(1, "Finished episodes that may wait for the learner before the next "
                                     "episode waits too (the update of k runs beside k+1; in lockstep on 2 "
                                     "cores the graph can outrun the learner, and an unbounded queue makes the "
                                     "data ever more off-policy)", "", 1, 1000)
    learner_timeout_s: float = param(600.0, "Longest wait for the learner process (checkpoint, shutdown)", "s",
                                     1.0, 86_400.0)


TRAINER_SPECS = param_specs(TrainerParams)


def parse_options(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="ros2 run sea_agent trainer", description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, help="learning episodes to run (default: parameter episodes)")
    parser.add_argument("--episode-seconds", type=float, help="episode length [s] (default 60)")
    parser.add_argument("--run-dir", type=Path, help="this run's folder (default: RUN_ROOT/<date-time>)")
    parser.add_argument("--resume", type=Path, metavar="RUN", help="continue a run exactly from its latest "
                        "checkpoint (a run folder or a checkpoint file)")
    parser.add_argument("--init-from", type=Path, metavar="RUN", help="start a new run from learned weights "
                        "(fresh counters, optimiser and schedule): a checkpoint or trainer run folder (re-training "
                        "after recalibration), or a study run folder STUDY_DIR/<variant>-s<seed> (fine-tuning a "
                        "pretraining)")
    parser.add_argument("--finetune-lr", type=float, help="with --init-from: a constant learning rate instead of "
                        "the ppo.lr_* schedule")
    parser.add_argument("--obs-stats", choices=("keep", "restart"), default="keep", help="with --init-from: keep "
                        "the observation statistics, or restart their counts on this plant")
    parser.add_argument("--critic-warmup", type=int, help="with --init-from: first updates that train only the "
                        "critic (default 1 from a study run, 0 from a checkpoint)")
    parser.add_argument("--residual", choices=RESIDUAL_BASES, help="learn a bounded residual on this base "
                        f"controller (formulation.residual_base; ppo.init_log_std becomes {RESIDUAL_INIT_LOG_STD}: "
                        "a small initial spread)")
    parser.add_argument("--seed", type=int, help="the run seed (formulation.seed): network init, action sampling, "
                        "trajectory draws")
    parser.add_argument("--checkpoint-every", type=int, metavar="N", help="a checkpoint every N learned episodes "
                        "(default: parameter checkpoint_every)")
    parser.add_argument("--realtime", action="store_true", help="use the wall clock even if /clock is published")
    opts = parser.parse_args(argv)
    if opts.seed is not None and not 0 <= opts.seed < 2**31:
        parser.error("--seed must be within [0, 2^31)")
    if opts.checkpoint_every is not None and not 1 <= opts.checkpoint_every <= 1_000_000:
        parser.error("--checkpoint-every must be >= 1")
    if opts.episodes is not None and opts.episodes < 1:
        parser.error("--episodes must be >= 1")
    if opts.episode_seconds is not None and not (0.05 <= opts.episode_seconds <= 3600):
        parser.error("--episode-seconds must be within [0.05, 3600]")
    if opts.resume and opts.init_from:
        parser.error("--resume and --init-from exclude each other")
    if not opts.init_from and (opts.finetune_lr is not None or opts.critic_warmup is not None
                               or opts.obs_stats != "keep"):
        parser.error("--finetune-lr, --obs-stats and --critic-warmup go with --init-from")
    if opts.finetune_lr is not None and not (0.0 < opts.finetune_lr < 1.0):
        parser.error("--finetune-lr must be in (0, 1)")
    if opts.critic_warmup is not None and not 0 <= opts.critic_warmup <= 1000:
        parser.error("--critic-warmup must be within [0, 1000]")
    return opts


def residual_overrides(base: str | None) -> dict[str, Any]:
    """The parameters ``--residual BASE`` sets: the base, and a small initial spread."""
    if base is None:
        return {}
    return {"formulation.residual_base": base, "ppo.init_log_std": RESIDUAL_INIT_LOG_STD}


def finetune_overrides(lr: float | None) -> dict[str, Any]:
    """``--finetune-lr``: one constant learning rate."""
    if lr is None:
        return {}
    return {"ppo.lr_start": lr, "ppo.lr_mid": lr, "ppo.lr_end": lr, "ppo.lr_decay_start_episode": 0}


def check_pretrained_fits(pretrained: AgentConfig, cfg: AgentConfig, source: str) -> None:
    """The trainer's networks and what they mean must be those of the run it starts from (``source``: the
    option and the path); ValueError naming the fix."""
    p, f = pretrained.formulation, cfg.formulation
    if p.residual_base != f.residual_base:
        fix = f"add --residual {p.residual_base}" if p.residual else "drop --residual"
        raise ValueError(f"{source}: its policy has residual_base {p.residual_base}, this run "
                         f"{f.residual_base}: {fix}")
    checks = [(f"formulation.{n}", getattr(p, n), getattr(f, n))
              for n in ("residual_limit_a", "current_limit_a", "obs_q_limit_rad")]
    checks += [(f"ppo.{n}", getattr(pretrained.ppo, n), getattr(cfg.ppo, n))
               for n in ("hidden_layers", "hidden_units", "activation", "obs_norm", "obs_norm_clip")]
    for name, theirs, ours in checks:
        if theirs != ours:
            raise ValueError(f"{source}: its {name} is {theirs!r}, this run's {ours!r}: set it so in the "
                             "parameter file")


class Trainer(ControlLoopNode):
    """The PPO trainer node (node name `trainer`).

    The episodes go to the learner through ``LearnerFeed``; ``CheckpointCoordinator`` takes the
    checkpoints; ``ResumeState`` is what the run starts from.
    """

    node_name = "trainer"
    source = CurrentCommand.SOURCE_AGENT

    def __init__(self, opts: argparse.Namespace) -> None:
        resume = ResumeState(opts)
        super().__init__("trainer", TRAINER_SPECS, episode_seconds=opts.episode_seconds,
                         overrides={**residual_overrides(opts.residual), **finetune_overrides(opts.finetune_lr),
                                    **({"formulation.seed": opts.seed} if opts.seed is not None else {})})
        if resume.pretrained is not None:
            check_pretrained_fits(resume.pretrained.cfg, self.cfg, f"--init-from {opts.init_from}")
        elif resume.state is not None and resume.state.config:  # before config.yaml is rewritten below
            check_pretrained_fits(from_ros_parameters(resume.state.config), self.cfg, f"--resume {opts.resume}")
        total = opts.episodes if opts.episodes is not None else self.values["episodes"]
        self.episodes.episodes = total
        # The ETA is in wall time; in real time (stand, realtime sim) that is the stand's time too.
        self.eta = EtaEstimator(total)
        self.eta_clock = WALL if self.get_parameter("use_sim_time").value else STAND_TIME
        configure_torch_threads(1)
        self.run = resume.open_run(opts.run_dir, Path(self.values["run_root"]))
        self.run_id = self.run.run_id
        self.run.write_config(to_yaml_dict(self.cfg), self.values, vars(opts))
        self.policy = FastPolicy(self.cfg, seed=self.cfg.formulation.seed)
        self.feed = self._start_learner(resume)
        self.logger = self.run.make_logger(self.values["logger"])
        self.checkpoints = CheckpointCoordinator(self.feed.learner, self.run.checkpoints,
                                                 opts.checkpoint_every or self.values["checkpoint_every"],
                                                 self.values["learner_timeout_s"],
                                                 self._trainer_state_fields, self.get_logger())
        # The paper's pruning heuristic judges the first minutes of *training* (stand time of
        # learning episodes: simulated seconds on the simulator, real seconds on the stand).
        self.prune = PruningMonitor(self.cfg.prune)
        self.training_s = resume.restore_progress(self.prune)
        self.stopping = False  # set on the way out: no new stops raised from update handling
        self.finishing = False  # all episodes done: exit once the learner has learned from every one
        self.started_wall = time.monotonic()
        self.create_timer(0.1, self.on_poll_learner)
        what = "resumed" if resume.state is not None else "started"
        self.get_logger().info(f"run {self.run_id} {what} in {self.run.path}: episode {self.next_episode_index}, "
                               f"{total} learning episodes of {self.steps_per_episode} steps")

    def _start_learner(self, resume: ResumeState) -> LearnerFeed:
        """The learner process with the resumed state (or --init-from's weights), and where numbering goes on."""
        if resume.state is not None:
            self.episodes.completed = resume.state.completed
            self.policy.set_rng_state(resume.state.policy_rng)
        learner_state, weights_only = resume.learner_start()
        next_episode = resume.next_episode(self.run, self.get_logger())
        if next_episode is not None:
            self.next_episode_index = next_episode
        # Finished episodes the learner had not taken yet at the checkpoint: learned first.
        return LearnerFeed(self.cfg, self.policy, self.steps_per_episode, learner_state=learner_state,
                           weights_only=weights_only, queued=resume.extra("queued_batches", []),
                           max_queued=self.values["max_queued_episodes"],
                           timeout_s=self.values["learner_timeout_s"], logger=self.get_logger())

    # ---- the loop --------------------------------------------------------------------------
    def choose_trajectory(self, index: int):
        return training_trajectory(self.cfg.formulation, index)

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        out = self.policy.act(obs)
        return self.residual_command(obs, out.current_a), out, out.policy_version

    def on_transition(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                      reward: float | None) -> None:
        self.feed.add_step(episode, step, next_obs, reward)

    def on_episode_start(self, episode: EpisodeData) -> None:
        self.feed.episode_started(episode)

    def hold_start(self) -> bool:
        return self.feed.hold(in_episode=self.episode is not None)

    def on_episode_end(self, episode: EpisodeData, summary: EpisodeEvent) -> None:
        batch = self.feed.batch_of(episode)
        if batch is None:
            self._log_episode(episode, summary, False)
            self._done_if_all_learned()
            return
        # Learned only once its bag is whole on disk (the bring-up's wait_for_recorder; at once without).
        self.checkpoints.awaiting(episode.index)
        self.when_bag_whole(episode, lambda: self._learn(episode, summary, batch),
                            lambda why: self._not_learned(episode, summary, why))

    def _learn(self, episode: EpisodeData, summary: EpisodeEvent, batch: TensorDict) -> None:
        self.checkpoints.settled(episode.index)
        used = True
        try:
            self.feed.learn(batch)
        except LearnerError as exc:
            self.get_logger().error(f"episode {episode.index} not learned from: {exc}")
            used = False
        self._log_episode(episode, summary, used)
        if used:
            self.training_s += summary.sim_time_s
            self.checkpoints.learned()
        self._done_if_all_learned()

    def _not_learned(self, episode: EpisodeData, summary: EpisodeEvent, why: str) -> None:
        """The recorder never named the episode's bag whole: recorded as aborted, and one more episode runs."""
        self.checkpoints.settled(episode.index)
        self.get_logger().warning(f"episode {episode.index} not learned from: {why}")
        summary.end_reason = episode.end_reason = f"aborted: {why}"
        summary.used_for_learning = False
        self.episodes.unlearn()
        self._log_episode(episode, summary, False)
        self._done_if_all_learned()

    def _done_if_all_learned(self) -> None:
        if self.episodes.phase.name == "DONE" and not self.bags_awaited and not self.finishing:
            self.get_logger().info(f"all {self.episodes.episodes} episodes done")
            self._finish_run()

    # ---- the learner's updates ---------------------------------------------------------------
    def on_poll_learner(self) -> None:
        try:
            result = self.feed.poll()
            self.checkpoints.collect()
            if result is None:
                self.feed.submit_next()
                self.checkpoints.if_due()  # one that waited for a bag's confirmation
                self._done_if_all_learned()  # a run resumed with all its episodes done ends here
                self._exit_if_drained()
                return
        except LearnerError as exc:
            self.get_logger().fatal(f"learner failed: {exc}; stopping (checkpoint of the last good weights kept)")
            raise SystemExit(1) from exc
        self._handle_update(result)

    def _handle_update(self, result: UpdateResult) -> None:
        m = self.feed.took(result)
        self.checkpoints.outdated()
        index = m.episodes_seen - 1
        self._event(EpisodeEvent.EVENT_UPDATE, index, used=True, entropy=m.entropy, approx_kl=m.kl,
                    clip_fraction=m.clip_fraction, explained_variance=m.explained_variance, lr=m.lr,
                    loss_policy=m.loss_policy, loss_value=m.loss_value, kl_coeff=m.kl_coeff)
        for key, value in m.as_dict().items():
            self.logger.log_scalar(f"losses/{key}" if key.startswith("loss") else f"train/{key}", float(value),
                                   step=index)
        self.run.append_row("updates.csv", {"episode": index, **m.as_dict()})
        self.get_logger().info(f"update on episode {index} -> policy v{m.policy_version} (KL {m.kl:.4f}, "
                               f"entropy {m.entropy:.3f}, {m.update_time_s:.1f} s)")
        self.checkpoints.if_due()
        self.feed.submit_next()
        self._check_pruning(m)

    def _check_pruning(self, m: UpdateMetrics) -> None:
        verdict = self.prune.observe(self.training_s / 60.0, m.kl, m.entropy)
        if not verdict.prune:
            return
        if self.cfg.prune.enabled and not self.stopping:
            self.get_logger().error(f"pruning heuristic: {verdict.reason}; stopping the run")
            (self.run.path / "PRUNED").write_text(verdict.reason + "\n")
            raise SystemExit(0)
        self.get_logger().warning(f"pruning heuristic tripped ({verdict.reason}); prune.enabled is false: "
                                  "going on", throttle_duration_sec=600.0)

    # ---- records -----------------------------------------------------------------------------
    def _log_episode(self, episode: EpisodeData, summary: EpisodeEvent, used: bool) -> None:
        sim_s = summary.sim_time_s
        speed = sim_s / summary.wall_time_s if summary.wall_time_s > 0 else math.nan
        row = {"episode": episode.index, "used_for_learning": used, "end_reason": summary.end_reason,
               "trajectory": summary.trajectory, "frequency_hz": summary.frequency_hz, "seed": summary.seed,
               "policy_version": summary.policy_version, "steps": summary.steps,
               "episode_reward": summary.episode_reward, "mae_n": summary.mae_n,
               "max_overshoot_pct": summary.max_overshoot_pct, "safety_events": summary.safety_events,
               "overridden_steps": summary.overridden_steps, "wall_time_s": summary.wall_time_s,
               "sim_time_s": sim_s, "speed_x_realtime": speed}
        self.run.append_row("episodes.csv", row)
        now_s = time.monotonic()
        if used:
            self.eta.episode_done(self.learned_episodes, now_s)
            for key in ("episode_reward", "mae_n", "max_overshoot_pct", "safety_events", "overridden_steps"):
                self.logger.log_scalar(f"train/{key}", float(row[key]), step=episode.index)
        u = self.feed.last_update
        note = "" if used else "(not learned) "
        # The newest finished update (it runs beside the next episode): none yet prints dashes.
        learned = (f"KL {u['kl']:.4f} | entropy {u['entropy']:.3f} | lr {u['lr']:.2e} (v{int(u['policy_version'])})"
                   if u else "KL      - | entropy     - | lr        -     ")
        print(f"[trainer] ep {episode.index:5d} ({self.learned_episodes}/{self.episodes.episodes}) {note}"
              f"| reward {summary.episode_reward:8.3f}"
              f" | MAE {summary.mae_n:6.1f} N | overshoot {summary.max_overshoot_pct:6.1f} %"
              f" | {summary.trajectory:>16s} | {learned} | {speed:5.1f}x real time | safety {summary.safety_events}"
              f" | {summary.end_reason} | {self.eta.describe(self.eta_clock, now_s)}", flush=True)

    @property
    def learned_episodes(self) -> int:
        """Learning episodes done: ended and learned from (one waiting for its bag's confirmation is not)."""
        return max(0, self.episodes.completed - self.bags_awaited)

    def extra_diagnostics(self) -> list[Any]:
        """The progress and ETA on /diagnostics (``sea_common.eta.PROGRESS_KEYS``): the console shows them."""
        return [progress_status(f"{self.get_name()}: progress", self.run_id, self.learned_episodes, self.eta,
                                self.eta_clock, time.monotonic())]

    def _trainer_state_fields(self) -> dict[str, Any]:
        """The trainer's side of a checkpoint, as it stands now (the learner adds its state)."""
        # An episode still waiting for its bag's confirmation is not learned yet: not counted.
        # The run's config travels with its weights: evaluate and compare build the policy (a residual's
        # base and observation) from it.
        return {"next_episode": self.next_episode_index, "completed": self.learned_episodes,
                "policy_rng": self.policy.rng_state(), "run_id": self.run_id, "config": to_flat_dict(self.cfg),
                "extra": {"training_s": self.training_s, "prune": self.prune.state_dict(),
                          "queued_batches": list(self.feed.batches),
                          "unconfirmed_episodes": sorted(self.checkpoints.unconfirmed)}}

    # ---- the end -------------------------------------------------------------------------------
    def _finish_run(self) -> None:
        # The updates still due run on while the stand is answered with zero requests (the loop is
        # DONE): no drain here, on the 100 Hz thread, whose ticks must be answered meanwhile.
        self.stopping = True
        self.finishing = True
        self._exit_if_drained()

    def _exit_if_drained(self) -> None:
        if self.finishing and self.feed.drained:
            raise SystemExit(0)  # shutdown() writes the final checkpoint

    def shutdown(self) -> None:
        if getattr(self, "feed", None) is None:
            return
        self.stopping = True
        try:
            if self.feed.alive():
                try:
                    self._last_updates()
                except (LearnerError, TimeoutError) as exc:
                    self.get_logger().error(f"queued episodes not learned from: {exc}")
                finally:  # whatever the drain met, keep what was learned (once: it may be saved already)
                    self.checkpoints.final()
        finally:
            self.feed.close()
            wall = time.monotonic() - self.started_wall
            print(f"[trainer] run {self.run_id}: {self.episodes.completed} learning episodes, {self.episodes.aborted} "
                  f"aborted, {wall / 60:.1f} min wall; folder {self.run.path}", flush=True)

    def _last_updates(self) -> None:
        """The way out: all episodes done, every queued one is learned from; stopped (Ctrl-C, SIGTERM), only
        the update in flight is waited for, and the queued episodes go into the checkpoint (a resume learns
        from them first). A drain of several updates can outlast the bring-up's stop grace, whose SIGTERM
        takes the learner, and the checkpoint with it."""
        if self.finishing:
            self.feed.drain(self._handle_update)
        elif self.feed.busy:
            self._handle_update(self.feed.wait())
        if self.feed.batches:
            self.get_logger().info(f"{len(self.feed.batches)} finished episodes go into the checkpoint "
                                   "unlearned: a resume learns from them first")


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    try:
        opts = parse_options(remove_ros_args(argv)[1:])
    except SystemExit as exc:
        return int(exc.code or 0)
    return run_control_node(lambda: Trainer(opts), argv, "trainer", opts.realtime)


if __name__ == "__main__":
    sys.exit(main())
