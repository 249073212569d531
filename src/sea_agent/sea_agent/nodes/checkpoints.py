"""The trainer's checkpoints: what a run starts from (``ResumeState``) and when and how checkpoints are
taken (``CheckpointCoordinator``)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.learner import AsyncLearner, LearnerError
from sea_agent.ppo.metrics import PruningMonitor
from sea_agent.run_dir import RunFolder, resume_point


class ResumeState:
    """What a trainer run starts from: the checkpoint it resumes (--resume), the learned weights it starts
    from (--init-from: fresh counters, optimiser and schedule), or nothing.

    The resumed checkpoint is read when this is made, before the node: a bad one is a set-up error.
    """

    def __init__(self, opts: argparse.Namespace) -> None:
        from sea_agent.ppo.init_from import FineTune, is_pretrained_run, read_run

        self.source: Path | None = opts.resume
        self.init_from: Path | None = opts.init_from
        self.state: ckpt.TrainerState | None = ckpt.load(ckpt.resolve(opts.resume)) if opts.resume else None
        # --init-from a study run (pretraining; critic warm-up 1 update unless told) or a trainer checkpoint
        # (re-training after a recalibration; none unless told), fine-tuned with the options given.
        self.pretrained = None
        self.fine_tune = None
        if opts.init_from is not None:
            study_run = is_pretrained_run(opts.init_from)
            if study_run:
                self.pretrained = read_run(opts.init_from)
            warmup = opts.critic_warmup if opts.critic_warmup is not None else int(study_run)
            self.fine_tune = FineTune(opts.init_from, opts.finetune_lr, opts.obs_stats, warmup)

    def open_run(self, run_dir: Path | None, run_root: Path) -> RunFolder:
        """The resumed run's folder, or a new one (``run_dir``, else a new folder under ``run_root``)."""
        if self.state is not None:
            return RunFolder.open_existing(ckpt.run_folder_of(self.source))
        return RunFolder.create(run_dir, run_root)

    def extra(self, key: str, default: Any) -> Any:
        """A value of the resumed checkpoint's ``extra`` (the trainer's side), ``default`` without one."""
        return self.state.extra.get(key, default) if self.state is not None else default

    def learner_start(self) -> tuple[dict[str, Any] | None, bool]:
        """(state, weights only) for the AsyncLearner: the resumed learner, --init-from's, or none."""
        if self.state is not None:
            return self.state.learner, False
        if self.init_from:
            from sea_agent.ppo.init_from import fine_tune_state

            learner = (self.pretrained.learner if self.pretrained is not None
                       else ckpt.load(ckpt.resolve(self.init_from)).learner)
            return fine_tune_state(learner, self.fine_tune), True
        return None, False

    def restore_progress(self, prune: PruningMonitor) -> float:
        """Load the pruning heuristic's state into ``prune``; returns the training seconds so far."""
        if self.state is None or not self.state.extra:
            return 0.0
        if "prune" in self.state.extra:
            prune.load_state_dict(self.state.extra["prune"])
        return float(self.state.extra.get("training_s", 0.0))

    def next_episode(self, run: RunFolder, logger: Any) -> int | None:
        """The first episode index of a run resumed, or started again in a folder with episodes but no
        checkpoint yet: numbering goes on after every logged episode, and resumes.csv (and the log) say
        what the restart rolled back. None: a new run in an empty folder."""
        logged = run.rows("episodes.csv")
        # An episode that ended just before a kill has its bag but no row yet: its index is taken too.
        logged += [{"episode": name[8:13]} for name in sorted(p.name for p in run.bags.glob("episode_*"))
                   if name[8:13].isdigit()]
        if self.state is None and not logged:
            return None
        checkpoint_next = self.state.next_episode if self.state is not None else 0
        checkpoint = str(self.source or "")
        point = resume_point(logged, checkpoint_next, self.extra("unconfirmed_episodes", []))
        if point.rolled_back:
            since = f"the checkpoint before episode {checkpoint_next}" if checkpoint else "no checkpoint"
            logger.warning(
                f"started from {since}: the updates of episodes {point.rolled_back} came after it and are not "
                f"in the weights (their bags stay); {len(point.rolled_back)} more episodes run in their place")
        run.append_row("resumes.csv", {
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "checkpoint": checkpoint,
            "checkpoint_next_episode": checkpoint_next, "next_episode": point.next_episode,
            "completed": self.state.completed if self.state is not None else 0,
            "rolled_back": " ".join(map(str, point.rolled_back)), "updates_before": len(run.rows("updates.csv"))})
        return point.next_episode


class CheckpointCoordinator:
    """When and how the trainer's checkpoints are taken: every ``every`` learned episodes, once the learner
    is idle, and on the way out.

    The learner process writes them (AsyncLearner.request_checkpoint): its state is pickled and fsynced
    there, at its low priority, and never crosses into the process of the 100 Hz thread, where pickling
    would hold Python's lock against the ticks. A request made while an update runs would be written only
    after that update, so a due checkpoint waits for an idle learner; the learner poll collects the outcome
    (``collect``). ``fields`` gives the trainer's side of a checkpoint; the finished episodes still queued
    for the learner are in it (a resume learns from them first), so a run whose episodes come faster than
    its updates still checkpoints at every update. A checkpoint does not wait for the recorder: an episode
    whose bag is not confirmed yet (``unconfirmed``) is not in it and is named in it (a resume calls it
    rolled back if it was learned later). With short episodes a bag is awaited whenever the learner goes
    idle, so waiting for none would leave a run without checkpoints until its last.
    """

    def __init__(self, learner: AsyncLearner, folder: Path, every: int, timeout_s: float,
                 fields: Callable[[], dict[str, Any]], logger: Any) -> None:
        self.learner = learner
        self.folder = folder
        self.every = every
        self.timeout_s = timeout_s  # the longest wait for the learner (the way out)
        self._fields = fields
        self._logger = logger
        self.since = 0  # learned episodes since the last checkpoint request
        self.due = False  # a checkpoint waits for the learner to be idle (if_due)
        self.current = False  # the newest checkpoint holds all there is (nothing learned since)
        self._request: int | None = None  # the learner is writing this checkpoint request
        self.unconfirmed: set[int] = set()  # ended episodes whose bags the recorder has not named whole yet

    # ---- the bags awaited -----------------------------------------------------------------------
    def awaiting(self, episode: int) -> None:
        """The ended episode waits for the recorder's word on its bag."""
        self.unconfirmed.add(episode)

    def settled(self, episode: int) -> None:
        """The recorder's word on the episode's bag came (learned, or not learned from)."""
        self.unconfirmed.discard(episode)

    # ---- when -------------------------------------------------------------------------------------
    def learned(self) -> None:
        """An episode went to the learner: a checkpoint is due after every ``every`` of them."""
        self.since += 1
        self.current = False
        if self.since >= self.every:
            self.due = True
            self.if_due()

    def outdated(self) -> None:
        """An update came: the newest checkpoint does not hold it."""
        self.current = False

    def if_due(self) -> None:
        """Request the due checkpoint once the learner is idle (at once if it is)."""
        if not self.due or self.learner.busy or self._request is not None:
            return
        self.due = False
        try:
            self._request = self.learner.request_checkpoint(self.folder, self._fields())
        except LearnerError as exc:
            self._logger.error(f"checkpoint skipped: {exc}")
            return
        self.since = 0
        self.current = True  # until something is learned after this request

    # ---- the files ----------------------------------------------------------------------------------
    def collect(self, timeout_s: float | None = None) -> None:
        """The outcome of the checkpoint the learner is writing, if it came (timeout_s: wait that long)."""
        seq = self._request
        if seq is None:
            return
        try:
            path = (self.learner.poll_checkpoint(seq) if timeout_s is None
                    else self.learner.wait_checkpoint(seq, timeout_s))
        except (LearnerError, TimeoutError) as exc:
            self._request = None
            self.current = False
            self._logger.error(f"checkpoint not written: {exc}")
            return
        if path is None:
            return
        self._request = None
        self._logger.info(f"checkpoint {path}")

    def save(self) -> Path | None:
        """A checkpoint now, waiting for the file (the way out: nothing ticks any more)."""
        self.collect(self.timeout_s)  # one on its way is written first (the learner's order)
        try:
            path = self.learner.checkpoint(self.folder, self._fields(), self.timeout_s)
        except (LearnerError, TimeoutError) as exc:
            self._logger.error(f"checkpoint not written: {exc}")
            return None
        self.since = 0
        self.current = True
        self._logger.info(f"checkpoint {path}")
        return path

    def final(self) -> None:
        """The way out: keep what was learned. The checkpoint being written counts once it is on disk; a new
        one is written only if something was learned after the newest."""
        self.collect(self.timeout_s)
        if not self.current:
            self.save()
