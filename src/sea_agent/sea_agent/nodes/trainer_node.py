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
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.utilities import remove_ros_args
from tensordict import TensorDict

from sea_agent.config import to_yaml_dict
from sea_agent.nodes.control_node import ControlLoopNode, EpisodeData, StepRecord, run_control_node
from sea_agent.nodes.episode import Outcome
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.buffer import BufferError as EpisodeBufferError
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.learner import AsyncLearner, LearnerError, UpdateResult
from sea_agent.ppo.metrics import PruningMonitor
from sea_agent.ppo.policy import FastPolicy, configure_torch_threads
from sea_agent.run_dir import RunFolder, resume_point
from sea_common.params import param, param_specs
from sea_msgs.msg import CurrentCommand, EpisodeEvent
from sea_task.reward import step_reward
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
    parser.add_argument("--init-from", type=Path, metavar="CHECKPOINT", help="start a new run from learned "
                        "weights (fresh counters, optimiser and schedule): re-training after recalibration")
    parser.add_argument("--realtime", action="store_true", help="use the wall clock even if /clock is published")
    opts = parser.parse_args(argv)
    if opts.episodes is not None and opts.episodes < 1:
        parser.error("--episodes must be >= 1")
    if opts.episode_seconds is not None and not (0.05 <= opts.episode_seconds <= 3600):
        parser.error("--episode-seconds must be within [0.05, 3600]")
    if opts.resume and opts.init_from:
        parser.error("--resume and --init-from exclude each other")
    return opts


class Trainer(ControlLoopNode):
    """The PPO trainer node (node name `trainer`)."""

    node_name = "trainer"
    source = CurrentCommand.SOURCE_AGENT

    def __init__(self, opts: argparse.Namespace) -> None:
        resume_state = ckpt.load(ckpt.resolve(opts.resume)) if opts.resume else None
        super().__init__("trainer", TRAINER_SPECS, episode_seconds=opts.episode_seconds)
        self.opts = opts
        total = opts.episodes if opts.episodes is not None else self.values["episodes"]
        self.episodes.episodes = total
        configure_torch_threads(1)

        # ---- run folder ------------------------------------------------------------------
        if resume_state is not None:
            self.run = RunFolder.open_existing(ckpt.run_folder_of(opts.resume))
        else:
            self.run = RunFolder.create(opts.run_dir, Path(self.values["run_root"]))
        self.run_id = self.run.run_id
        self.run.write_config(to_yaml_dict(self.cfg), self.values, vars(opts))

        # ---- models and the learner process ----------------------------------------------------
        self.policy = FastPolicy(self.cfg, seed=self.cfg.formulation.seed)
        learner_state, weights_only = None, False
        if resume_state is not None:
            learner_state = resume_state.learner
            self.episodes.completed = resume_state.completed
            self.policy.set_rng_state(resume_state.policy_rng)
        elif opts.init_from:
            learner_state, weights_only = ckpt.load(ckpt.resolve(opts.init_from)).learner, True
        # Resumed, or started again in a folder with episodes but no checkpoint yet (a restart before the
        # first one): numbering goes on after every logged episode, and what the restart rolled back is said.
        logged = self.run.rows("episodes.csv")
        # An episode that ended just before a kill has its bag but no row yet: its index is taken too.
        logged += [{"episode": name[8:13]} for name in sorted(p.name for p in self.run.bags.glob("episode_*"))
                   if name[8:13].isdigit()]
        if resume_state is not None or logged:
            unconfirmed = resume_state.extra.get("unconfirmed_episodes", []) if resume_state is not None else []
            self._note_restart(logged, resume_state.next_episode if resume_state is not None else 0,
                               str(opts.resume or ""), resume_state.completed if resume_state is not None else 0,
                               unconfirmed)
        self.learner = AsyncLearner(self.cfg, state=learner_state, weights_only=weights_only)
        self.policy.load(self.learner.initial_weights)
        self.pending: UpdateResult | None = None
        self.batches: deque[TensorDict] = deque()  # finished episodes waiting for the learner
        self._holding = False  # the next episode is waiting for the learner (logged once per wait)
        self.buffer = EpisodeBuffer(self.steps_per_episode + 1)
        self.logger = self.run.make_logger(self.values["logger"])
        self.last_update: dict[str, float] = {}
        self.since_checkpoint = 0
        self.checkpoint_due = False  # a checkpoint waits for the learner to be idle (_checkpoint_if_due)
        self.checkpoint_current = False  # the newest checkpoint holds all there is (nothing learned since)
        self._checkpoint_request: int | None = None  # the learner is writing this checkpoint request
        self._unconfirmed: set[int] = set()  # ended episodes whose bags the recorder has not named whole yet
        if resume_state is not None:  # finished episodes the learner had not taken yet: learned first
            self.batches.extend(resume_state.extra.get("queued_batches", []))
        # The paper's pruning heuristic judges the first minutes of *training* (stand time of
        # learning episodes: simulated seconds on the simulator, real seconds on the stand).
        self.prune = PruningMonitor(self.cfg.prune)
        self.training_s = 0.0
        if resume_state is not None and resume_state.extra:
            self.training_s = float(resume_state.extra.get("training_s", 0.0))
            if "prune" in resume_state.extra:
                self.prune.load_state_dict(resume_state.extra["prune"])
        self.stopping = False  # set on the way out: no new stops raised from update handling
        self.finishing = False  # all episodes done: exit once the learner has learned from every one
        self.started_wall = time.monotonic()
        self.started_ros_ns = self.get_clock().now().nanoseconds
        self.create_timer(0.1, self.on_poll_learner)
        what = "resumed" if resume_state is not None else "started"
        self.get_logger().info(f"run {self.run_id} {what} in {self.run.path}: episode {self.next_episode_index}, "
                               f"{total} learning episodes of {self.steps_per_episode} steps")

    def _note_restart(self, logged: list[dict[str, str]], checkpoint_next: int, checkpoint: str,
                      completed: int, unconfirmed: list[int]) -> None:
        point = resume_point(logged, checkpoint_next, unconfirmed)
        self.next_episode_index = point.next_episode
        if point.rolled_back:
            since = f"the checkpoint before episode {checkpoint_next}" if checkpoint else "no checkpoint"
            self.get_logger().warning(
                f"started from {since}: the updates of episodes {point.rolled_back} came after it and are not "
                f"in the weights (their bags stay); {len(point.rolled_back)} more episodes run in their place")
        self.run.append_row("resumes.csv", {
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "checkpoint": checkpoint,
            "checkpoint_next_episode": checkpoint_next, "next_episode": point.next_episode, "completed": completed,
            "rolled_back": " ".join(map(str, point.rolled_back)), "updates_before": len(self.run.rows("updates.csv"))})

    # ---- the loop --------------------------------------------------------------------------
    def choose_trajectory(self, index: int):
        return training_trajectory(self.cfg.formulation, index)

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        out = self.policy.act(obs)
        return out.current_a, out, out.policy_version

    def on_transition(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                      reward: float | None) -> None:
        if step.extra is None:
            return
        if next_obs is None:  # cut by the supervisor: the terminal step's own measurement
            next_obs = step.obs
            reward = float(step_reward(step.desired_force_n, step.sample.force_n,
                                       self.cfg.formulation.reward_divisor))
        applied_a, limit = episode.applied_for(step)
        try:
            self.buffer.add(step.obs, step.extra, float(reward), next_obs, applied_a, limit)
        except EpisodeBufferError as exc:
            self.get_logger().error(f"episode {episode.index}: step dropped from learning: {exc}")

    def on_episode_start(self, episode: EpisodeData) -> None:
        self.buffer.clear()
        if self.pending is not None:  # new weights only at an episode boundary
            self.policy.load(self.pending.weights)
            self.pending = None
        episode.policy_version = self.policy.version

    def on_episode_end(self, episode: EpisodeData, summary: EpisodeEvent) -> None:
        batch = None
        if episode.outcome is not Outcome.ABORTED and len(self.buffer) > 0:
            try:
                self.buffer.finish(terminated=episode.outcome is Outcome.TERMINATED,
                                   truncated=episode.outcome is Outcome.TRUNCATED)
                batch = self.buffer.to_tensordict()  # a copy: the next episode reuses the buffer
            except EpisodeBufferError as exc:
                self.get_logger().error(f"episode {episode.index} not learned from: {exc}")
        if batch is None:
            self._log_episode(episode, summary, False)
            self._done_if_all_learned()
            return
        # Learned only once its bag is whole on disk (the bring-up's wait_for_recorder; at once without).
        self._unconfirmed.add(episode.index)
        self.when_bag_whole(episode, lambda: self._learn(episode, summary, batch),
                            lambda why: self._not_learned(episode, summary, why))

    def _learn(self, episode: EpisodeData, summary: EpisodeEvent, batch: TensorDict) -> None:
        self._unconfirmed.discard(episode.index)
        used = True
        try:
            self.batches.append(batch)
            self._feed_learner()
        except LearnerError as exc:
            self.get_logger().error(f"episode {episode.index} not learned from: {exc}")
            used = False
        self._log_episode(episode, summary, used)
        if used:
            self.training_s += summary.sim_time_s
            self.since_checkpoint += 1
            self.checkpoint_current = False
            if self.since_checkpoint >= self.values["checkpoint_every"]:
                self.checkpoint_due = True
                self._checkpoint_if_due()
        self._done_if_all_learned()

    def _not_learned(self, episode: EpisodeData, summary: EpisodeEvent, why: str) -> None:
        """The recorder never named the episode's bag whole: recorded as aborted, and one more episode runs."""
        self._unconfirmed.discard(episode.index)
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

    def hold_start(self) -> bool:
        # Asked on the tick that may end the running episode, before that episode is queued: when the
        # learner is busy, its batch will wait, so it counts (else up to max_queued_episodes + 1 waited).
        ending = self.episode is not None and self.learner.busy
        held = len(self.batches) + ending >= self.values["max_queued_episodes"]
        if held and self.episode is None and not self._holding:
            n = len(self.batches)
            self.get_logger().info(f"next episode waits for the learner ({n} finished episode{'s' * (n != 1)} "
                                   "queued, one update running)")
        self._holding = held and self.episode is None
        return held

    def _feed_learner(self) -> None:
        # One update in flight at a time; if episodes come faster than updates, they wait here (the
        # stored behaviour log-probs keep the importance ratio right despite the lag).
        if self.batches and not self.learner.busy:
            self.learner.submit(self.batches.popleft())

    def on_poll_learner(self) -> None:
        try:
            result = self.learner.poll()
            self._collect_checkpoint()
            if result is None:
                self._feed_learner()
                self._checkpoint_if_due()  # one that waited for a bag's confirmation
                self._done_if_all_learned()  # a run resumed with all its episodes done ends here
                self._exit_if_drained()
                return
        except LearnerError as exc:
            self.get_logger().fatal(f"learner failed: {exc}; stopping (checkpoint of the last good weights kept)")
            raise SystemExit(1) from exc
        self._handle_update(result)

    def _drain_learner(self) -> None:
        """Learn from every finished episode still queued (end of the run, shutdown), publishing each update."""
        timeout_s = self.values["learner_timeout_s"]
        while self.batches or self.learner.busy:
            self._feed_learner()
            self._handle_update(self.learner.wait(timeout_s))

    def _handle_update(self, result: UpdateResult) -> None:
        self.pending = result
        self.checkpoint_current = False
        m = result.metrics
        self.last_update = m.as_dict()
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
        self._checkpoint_if_due()
        self._feed_learner()
        verdict = self.prune.observe(self.training_s / 60.0, m.kl, m.entropy)
        if verdict.prune:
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
        if used:
            for key in ("episode_reward", "mae_n", "max_overshoot_pct", "safety_events", "overridden_steps"):
                self.logger.log_scalar(f"train/{key}", float(row[key]), step=episode.index)
        u = self.last_update
        note = "" if used else "(not learned) "
        # The newest finished update (it runs beside the next episode): none yet prints dashes.
        learned = (f"KL {u['kl']:.4f} | entropy {u['entropy']:.3f} | lr {u['lr']:.2e} (v{int(u['policy_version'])})"
                   if u else "KL      - | entropy     - | lr        -     ")
        print(f"[trainer] ep {episode.index:5d} {note}| reward {summary.episode_reward:8.3f}"
              f" | MAE {summary.mae_n:6.1f} N | overshoot {summary.max_overshoot_pct:6.1f} %"
              f" | {summary.trajectory:>16s} | {learned} | {speed:5.1f}x real time | safety {summary.safety_events}"
              f" | {summary.end_reason}", flush=True)

    def _checkpoint_if_due(self) -> None:
        """Checkpoint once the learner is idle: at the end of the update that runs (or at once).

        The learner process writes it (AsyncLearner.request_checkpoint): its state, pickled and fsynced
        there at its low priority, never crosses the 100 Hz thread's process (unpickling it here, and the
        write's pickling on a thread of this process, held Python's lock against the ticks). The outcome is
        collected by the learner poll. Asked for while an update runs, the file would come only after the
        update, so it waits for an idle learner. Finished episodes still queued for the learner go into the
        checkpoint with it (a resume learns from them first), so a run whose episodes come faster than its
        updates still checkpoints at every update. It does not wait for the recorder: an episode whose bag
        is not confirmed yet is not in it and is named in it (a resume calls it rolled back if it was learned
        later). Waiting for none to be awaited starved the checkpoints of a fast graph with short episodes:
        the next episode's bag was always awaited when the learner went idle, and the only checkpoint was
        the last.
        """
        if not self.checkpoint_due or self.learner.busy or self._checkpoint_request is not None:
            return
        self.checkpoint_due = False
        try:
            self._checkpoint_request = self.learner.request_checkpoint(self.run.checkpoints,
                                                                       self._trainer_state_fields())
        except LearnerError as exc:
            self.get_logger().error(f"checkpoint skipped: {exc}")
            return
        self.since_checkpoint = 0
        self.checkpoint_current = True  # until something is learned after this request

    def _trainer_state_fields(self) -> dict[str, Any]:
        """The trainer's side of a checkpoint, as it stands now (the learner adds its state)."""
        # An episode still waiting for its bag's confirmation is not learned yet: not counted.
        return {"next_episode": self.next_episode_index, "completed": self.episodes.completed - self.bags_awaited,
                "policy_rng": self.policy.rng_state(), "run_id": self.run_id,
                "extra": {"training_s": self.training_s, "prune": self.prune.state_dict(),
                          "queued_batches": list(self.batches), "unconfirmed_episodes": sorted(self._unconfirmed)}}

    def _collect_checkpoint(self, timeout_s: float | None = None) -> None:
        """The outcome of the checkpoint the learner is writing, if it came (timeout_s: wait that long)."""
        seq = self._checkpoint_request
        if seq is None:
            return
        try:
            path = (self.learner.poll_checkpoint(seq) if timeout_s is None
                    else self.learner.wait_checkpoint(seq, timeout_s))
        except (LearnerError, TimeoutError) as exc:
            self._checkpoint_request = None
            self.checkpoint_current = False
            self.get_logger().error(f"checkpoint not written: {exc}")
            return
        if path is None:
            return
        self._checkpoint_request = None
        self.get_logger().info(f"checkpoint {path}")

    def save_checkpoint(self) -> Path | None:
        """A checkpoint now, waiting for the file (the way out: nothing ticks any more)."""
        timeout_s = self.values["learner_timeout_s"]
        self._collect_checkpoint(timeout_s)  # one on its way is written first (the learner's order)
        try:
            path = self.learner.checkpoint(self.run.checkpoints, self._trainer_state_fields(), timeout_s)
        except (LearnerError, TimeoutError) as exc:
            self.get_logger().error(f"checkpoint not written: {exc}")
            return None
        self.since_checkpoint = 0
        self.checkpoint_current = True
        self.get_logger().info(f"checkpoint {path}")
        return path

    def _finish_run(self) -> None:
        # The updates still due run on while the stand is answered with zero requests (the loop is
        # DONE): draining here, on the 100 Hz thread, left the ticks of those seconds unanswered.
        self.stopping = True
        self.finishing = True
        self._exit_if_drained()

    def _exit_if_drained(self) -> None:
        if self.finishing and not self.batches and not self.learner.busy:
            raise SystemExit(0)  # shutdown() writes the final checkpoint

    def shutdown(self) -> None:
        if getattr(self, "learner", None) is None:
            return
        self.stopping = True
        try:
            if self.learner.alive():
                try:
                    if self.finishing:
                        self._drain_learner()
                    elif self.learner.busy:
                        # Stopped (Ctrl-C, SIGTERM): only the update in flight is waited for; the finished
                        # episodes still queued go into the checkpoint and a resume learns them first (a drain
                        # of several updates outlasted the bring-up's stop grace on a slow machine, and its
                        # SIGTERM took the learner, and with it the checkpoint).
                        self._handle_update(self.learner.wait(self.values["learner_timeout_s"]))
                    if self.batches:
                        self.get_logger().info(f"{len(self.batches)} finished episodes go into the checkpoint "
                                               "unlearned: a resume learns from them first")
                except (LearnerError, TimeoutError) as exc:
                    self.get_logger().error(f"queued episodes not learned from: {exc}")
                finally:  # whatever the drain met, keep what was learned (once: it may be saved already)
                    # The checkpoint being written counts only once it is on disk.
                    self._collect_checkpoint(self.values["learner_timeout_s"])
                    if not self.checkpoint_current:
                        self.save_checkpoint()
        finally:
            self.learner.close()
            wall = time.monotonic() - self.started_wall
            print(f"[trainer] run {self.run_id}: {self.episodes.completed} learning episodes, {self.episodes.aborted} "
                  f"aborted, {wall / 60:.1f} min wall; folder {self.run.path}", flush=True)


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    try:
        opts = parse_options(remove_ros_args(argv)[1:])
    except SystemExit as exc:
        return int(exc.code or 0)
    return run_control_node(lambda: Trainer(opts), argv, "trainer", opts.realtime)


if __name__ == "__main__":
    sys.exit(main())
