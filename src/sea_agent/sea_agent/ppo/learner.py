"""The PPO update of complete episodes, in-process (``Learner``) or in a learner process (``AsyncLearner``).

API:

- ``Learner(cfg)``: models, loss, GAE (``torchrl.objectives.value.GAE``), Adam, lr schedule, KL
  controller, observation statistics.
    - ``Learner(cfg, seed=None, fused=None)``: ``fused`` None = the paper preset's update on
      ``fused.FusedPPO`` (stacked weights, closed-form gradients, fused Adam; the same maths, tested
      equal), the torchrl preset's through ``SeaPPOLoss``; True/False force either path.
    - ``begin_update(batch, episodes)`` / ``end_update(job, means)``: the update's set-up and its
      bookkeeping, apart, so that ``stacked.StackedRuns`` can run K learners' epochs in one FusedPPO.
    - ``update(batch, episodes=1) -> UpdateMetrics``: GAE over the batch (one or more complete
      episodes from ``buffer.EpisodeBuffer.to_tensordict``), advantage standardisation, then
      ``num_epochs`` x shuffled minibatches of Adam steps on the summed loss; then the KL
      coefficient adapts, the batch is folded into the observation statistics, ``version`` + 1 and
      ``episodes_seen`` + ``episodes``. Non-finite losses restore the pre-update state and raise
      ``LearnerError`` (the stand keeps running on the previous weights).
    - ``policy_weights() -> PolicyWeights`` (for ``FastPolicy.load``), ``version``, ``episodes_seen``,
      ``lr`` (for the next update), ``kl_coeff``.
    - ``state_dict()`` / ``load_state_dict(state, weights_only=False)``: everything a resume needs;
      ``weights_only`` keeps weights and observation statistics and starts counters, optimiser,
      schedule and KL coefficient afresh (``--init-from``).
- ``AsyncLearner(cfg, state=None)``: the same ``Learner`` in a ``torch.multiprocessing`` "spawn"
  process (``torch.set_num_threads(ppo.learner_num_threads)`` and ``os.nice(ppo.learner_nice)``
  there), so the update of episode k runs while episode k+1 is collected:
    - ``submit(batch, episodes=1)`` (returns at once; one update in flight at a time),
      ``poll() -> UpdateResult | None`` (non-blocking), ``wait(timeout_s) -> UpdateResult``;
      swap ``result.weights`` into the ``FastPolicy`` at the next episode boundary;
    - ``state_dict(timeout_s)`` (after the pending update), ``close()``;
    - checkpoints written by the learner process itself: ``request_checkpoint(folder, fields)`` ->
      request number, ``poll_checkpoint(seq) -> Path | None``, ``checkpoint(folder, fields, timeout_s)``
      (blocking). ``fields`` are the trainer's side of ``checkpoint.TrainerState``; the learner adds its
      state after every update submitted before, and writes, fsyncs and renames the file at its own
      (low) priority. Done in the trainer, the state's unpickling (about 1 ms) and the write's
      pickling on a thread of its own held Python's lock for up to 19 ms against the 100 Hz thread;
    - a learner that died (crash, OOM kill) raises ``LearnerDied`` with its exit code from
      ``poll``/``wait``/``submit``; an exception inside it comes back as ``LearnerError`` with its
      traceback. Nothing blocks forever: every wait has a timeout, and an orphaned learner process
      (its trainer SIGKILLed) exits by itself within a second of being idle (after an update
      already running).

Data lag in async mode: the batch of episode k+1 was sampled by the weights of update k-1 while the
learner already holds update k; PPO's ratio is against the stored behaviour log-probs, so this
stays correct importance weighting, and ``UpdateMetrics.policy_lag`` reports the lag.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import multiprocessing as mp
import os
import queue
import signal
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.objectives.value import GAE

from sea_agent.config import AgentConfig
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.buffer import learn_mask
from sea_agent.ppo.fused import METRIC_KEYS, FusedPPO, RunData, fused_supported
from sea_agent.ppo.losses import MASK_KEY, AdaptiveKLController, SeaPPOLoss, make_loss, standardize
from sea_agent.ppo.models import ACTION_KEY, LOC_KEY, LOG_PROB_KEY, OBS_KEY, SCALE_KEY, make_actor_critic
from sea_agent.ppo.policy import PolicyWeights
from sea_agent.ppo.schedule import LrSchedule

STATE_FORMAT = 1
_PARENT_CHECK_S = 1.0  # how often an idle learner process checks that its parent is alive
_REQUIRED_KEYS = (OBS_KEY, ACTION_KEY, LOG_PROB_KEY, LOC_KEY, SCALE_KEY, "overridden", "policy_version",
                  ("next", OBS_KEY), ("next", "reward"), ("next", "done"), ("next", "terminated"))


class LearnerError(RuntimeError):
    """An update failed (bad batch, non-finite loss, exception in the learner process)."""


class LearnerDied(LearnerError):  # noqa: N818 - reads as what happened: the learner died
    """The learner process is gone; the message has its exit code. Restart it from a checkpoint."""


@dataclass(frozen=True)
class UpdateMetrics:
    """What one update did (means over its minibatches unless noted)."""

    policy_version: int  # version after this update
    episodes_seen: int  # learning episodes consumed, after this update
    steps: int  # steps in the batch
    learn_steps: int  # steps in the policy loss (not masked)
    lr: float  # learning rate used
    kl_coeff: float  # KL coefficient after the adaptation
    kl_coeff_used: float  # KL coefficient during this update
    loss_policy: float  # surrogate loss (loss_objective)
    loss_value: float  # value loss (x value_loss_coeff)
    loss_kl: float  # KL penalty term
    loss_entropy: float  # entropy term
    entropy: float  # policy entropy
    kl: float  # analytic KL(pi_old || pi_new), RLlib's "kl" (the paper's KL monitor)
    approx_kl: float  # sample estimate mean(log pi_old - log pi_new) (TorchRL/CleanRL style)
    clip_fraction: float  # fraction of steps with a clipped ratio
    explained_variance: float  # of the critic on the value targets
    grad_steps: int  # optimiser steps
    update_time_s: float  # wall time of the update
    policy_lag: int  # learner version before the update - newest policy_version in the batch
    mean_reward: float  # mean step reward of the batch

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class UpdateResult:
    """An update's outcome from the learner process."""

    seq: int
    weights: PolicyWeights
    metrics: UpdateMetrics


@dataclass
class UpdateJob:
    """An update between ``begin_update`` and ``end_update`` (what the stacked learner hands around)."""

    t0: float
    batch: TensorDict
    td: TensorDict
    mask: torch.Tensor
    lr: float
    kl_used: float
    episodes: int
    backup: dict[str, Any]
    data: RunData | None


def _finite(x: torch.Tensor) -> bool:
    return bool(torch.isfinite(x).all())


class Learner:
    """PPO learner for complete episodes (see the module docstring)."""

    def __init__(self, cfg: AgentConfig, seed: int | None = None, fused: bool | None = None) -> None:
        self.cfg = cfg
        p = cfg.ppo
        # The paper preset's update runs on the fused path (fused.py); the torchrl preset through
        # TorchRL's ClipPPOLoss. ``fused`` forces either (benchmarks, the equality tests).
        self.use_fused = (p.preset == "paper" and fused_supported(p) is None) if fused is None else bool(fused)
        if self.use_fused and fused_supported(p) is not None:
            raise LearnerError(f"fused update: {fused_supported(p)}")
        seed = cfg.formulation.seed if seed is None else seed
        self.models = make_actor_critic(cfg, seed=seed)
        self.loss: SeaPPOLoss = make_loss(self.models, p)
        self.gae = GAE(gamma=p.gamma, lmbda=p.gae_lambda, value_network=self.models.critic,
                       average_gae=False)
        self.gae.set_keys(value="state_value", advantage="advantage", value_target="value_target")
        self.params = list(self.models.policy_net.parameters()) + list(self.models.value_net.parameters())
        self.optimizer = torch.optim.Adam(self.params, lr=p.lr_start, eps=p.adam_eps)
        self.schedule = LrSchedule.from_config(p)
        self.kl = AdaptiveKLController.from_config(p)
        self.loss.kl_coeff.fill_(self.kl.coeff)
        # Minibatch shuffling has its own generator: a resumed run shuffles as the original would.
        self.generator = torch.Generator().manual_seed(seed + 7919)
        self.version = 0
        self.episodes_seen = 0
        # Updates left that train the critic only (fine-tuning a pretrained policy on a new plant: its
        # critic is off there, and its first advantages would move the policy by that error).
        self.critic_warmup_left = 0

    # ---- what the trainer reads ----------------------------------------------------------------
    @property
    def lr(self) -> float:
        """Learning rate of the next update."""
        return self.schedule(self.episodes_seen)

    @property
    def kl_coeff(self) -> float:
        return self.kl.coeff

    def policy_weights(self) -> PolicyWeights:
        return PolicyWeights(self.version, self.models.policy_state_dict())

    # ---- the update ----------------------------------------------------------------------------
    def _check(self, batch: TensorDict) -> None:
        if batch.batch_dims != 1 or batch.numel() < 2:
            raise LearnerError(f"a batch is one flat run of >= 2 steps, got batch size {batch.batch_size}")
        for key in _REQUIRED_KEYS:
            if key not in batch.keys(include_nested=True):
                raise LearnerError(f"batch lacks {key!r}: build it with EpisodeBuffer.to_tensordict()")
        if not bool(batch.get(("next", "done"))[-1]):
            raise LearnerError("the batch must end with a finished episode (done on its last step)")
        for key in (OBS_KEY, ACTION_KEY, LOG_PROB_KEY, LOC_KEY, SCALE_KEY, ("next", OBS_KEY),
                    ("next", "reward")):
            if not _finite(batch.get(key)):
                raise LearnerError(f"non-finite values in batch[{key!r}]")

    @torch.no_grad()
    def _advantages(self, td: TensorDict, mask: torch.Tensor) -> None:
        self.gae(td)
        if self.cfg.ppo.advantage_norm == "batch":  # RLlib: standardize_fields(["advantages"])
            td.set("advantage", standardize(td.get("advantage"), mask, unbiased=False, eps=1e-4))

    def update(self, batch: TensorDict, episodes: int = 1) -> UpdateMetrics:
        """One PPO update on complete episodes; see the module docstring."""
        job = self.begin_update(batch, episodes)
        try:
            if self.use_fused:
                fused = FusedPPO(self.cfg.ppo, [(self.models.policy_net, self.models.value_net)],
                                 [self.optimizer])
                try:
                    (result,) = fused.update([job.data], [job.lr], [job.kl_used], [self.generator])
                except FloatingPointError as exc:
                    raise LearnerError(str(exc).removeprefix("run 0: ")) from exc
                fused.export()
            else:
                result = self._torchrl_epochs(job)
            self.check_weights()
        except Exception:
            self._restore(job.backup)
            raise
        return self.end_update(job, self.warm_up_critic(job, result))

    def warm_up_critic(self, job: UpdateJob, result: dict[str, float]) -> dict[str, float]:
        """During the critic warm-up, after an update's epochs: the policy's weights as before them (a
        critic-only update), no KL for the adaptation, and a fresh Adam (step 0, zero moments) for both
        networks, so the first update that moves the policy starts with Adam's bias correction, as a new
        run does. Otherwise ``result`` unchanged."""
        if self.critic_warmup_left <= 0:
            return result
        self.models.policy_net.load_state_dict(job.backup["policy"])
        self.optimizer.state.clear()
        self.critic_warmup_left -= 1
        return {k: v for k, v in result.items() if k != "kl"}

    def begin_update(self, batch: TensorDict, episodes: int = 1) -> UpdateJob:
        """Checks, learn mask, lr and KL coefficient of the update, a backup; the batch as RunData."""
        t0 = time.perf_counter()
        p = self.cfg.ppo
        self._check(batch)
        td = batch.clone()
        mask = learn_mask(td, p.override_handling)
        td.set(MASK_KEY, mask)
        if not p.bootstrap_timeout:  # RLlib's ExternalEnv: the time limit ends the episode as terminated
            td.set(("next", "terminated"), td.get(("next", "done")).clone())
        lr = self.lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        kl_used = self.kl.coeff
        self.loss.kl_coeff.fill_(kl_used)
        data = None
        if self.use_fused:
            with torch.no_grad():
                norm = self.models.obs_norm
                data = RunData(obs=norm(td.get(OBS_KEY)), next_obs=norm(td.get(("next", OBS_KEY))),
                               action=td.get(ACTION_KEY)[:, 0], log_prob=td.get(LOG_PROB_KEY),
                               loc=td.get(LOC_KEY)[:, 0], scale=td.get(SCALE_KEY)[:, 0],
                               reward=td.get(("next", "reward"))[:, 0], done=td.get(("next", "done"))[:, 0],
                               terminated=td.get(("next", "terminated"))[:, 0], learn_mask=mask)
        return UpdateJob(t0=t0, batch=batch, td=td, mask=mask, lr=lr, kl_used=kl_used, episodes=int(episodes),
                         backup=self._snapshot(), data=data)

    def _torchrl_epochs(self, job: UpdateJob) -> dict[str, float]:
        """The epochs through TorchRL's modules and ``SeaPPOLoss`` (the ``torchrl`` preset's path)."""
        p = self.cfg.ppo
        td, mask = job.td, job.mask
        n = td.numel()
        mb = min(p.minibatch_size, n)
        sums: dict[str, float] = {}
        count = 0
        self._advantages(td, mask)
        for epoch in range(p.num_epochs):
            if p.gae_every_epoch and epoch > 0:
                self._advantages(td, mask)
            perm = torch.randperm(n, generator=self.generator) if p.shuffle_minibatches else torch.arange(n)
            for start in range(0, n, mb):
                idx = perm[start:start + mb]
                if idx.numel() < 2 and n >= 2:
                    continue  # a 1-step remainder has no variance to learn from
                out = self.loss(td[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_kl"] + out["loss_entropy"]
                if not _finite(total):
                    raise LearnerError(
                        f"non-finite loss in epoch {epoch} (objective {out['loss_objective'].item()}, "
                        f"value {out['loss_critic'].item()}, kl {out['kl'].item()})")
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                if p.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_(self.params, p.max_grad_norm)
                self.optimizer.step()
                count += 1
                for key in METRIC_KEYS:
                    sums[key] = sums.get(key, 0.0) + float(out[key].detach())
        return {k: v / max(count, 1) for k, v in sums.items()} | {"grad_steps": count}

    def check_weights(self) -> None:
        if not all(_finite(q) for q in self.params):
            raise LearnerError("non-finite weights after the update")

    def end_update(self, job: UpdateJob, mean: dict[str, float]) -> UpdateMetrics:
        """KL adaptation, observation statistics, counters; the update's metrics."""
        p = self.cfg.ppo
        batch = job.batch
        count = int(mean.get("grad_steps", 0))
        if count == 0:
            mean = {}
        if p.use_kl_penalty and math.isfinite(mean.get("kl", math.nan)):
            self.kl.update(mean["kl"])
        self.loss.kl_coeff.fill_(self.kl.coeff)
        # Statistics change only between episodes, after the update that used the old ones (RLlib's
        # filter sync order): the stored log-probs were computed with the statistics of this batch.
        self.models.obs_norm.update(batch.get(OBS_KEY))
        lag = self.version - int(batch.get("policy_version").max())
        self.version += 1
        self.episodes_seen += job.episodes
        return UpdateMetrics(
            policy_version=self.version, episodes_seen=self.episodes_seen, steps=job.td.numel(),
            learn_steps=int(job.mask.sum()), lr=job.lr, kl_coeff=self.kl.coeff, kl_coeff_used=job.kl_used,
            loss_policy=mean.get("loss_objective", math.nan), loss_value=mean.get("loss_critic", math.nan),
            loss_kl=mean.get("loss_kl", math.nan), loss_entropy=mean.get("loss_entropy", math.nan),
            entropy=mean.get("entropy", math.nan), kl=mean.get("kl", math.nan),
            approx_kl=mean.get("approx_kl", math.nan), clip_fraction=mean.get("clip_fraction", math.nan),
            explained_variance=mean.get("explained_variance", math.nan), grad_steps=count,
            update_time_s=time.perf_counter() - job.t0, policy_lag=lag,
            mean_reward=float(batch.get(("next", "reward")).mean()),
        )

    # ---- state ---------------------------------------------------------------------------------
    def _snapshot(self) -> dict[str, Any]:
        return {"policy": copy.deepcopy(self.models.policy_net.state_dict()),
                "value": copy.deepcopy(self.models.value_net.state_dict()),
                "optimizer": copy.deepcopy(self.optimizer.state_dict()),
                "rng": self.generator.get_state()}

    def _restore(self, snap: dict[str, Any]) -> None:
        self.models.policy_net.load_state_dict(snap["policy"])
        self.models.value_net.load_state_dict(snap["value"])
        self.optimizer.load_state_dict(snap["optimizer"])
        self.generator.set_state(snap["rng"])

    def state_dict(self) -> dict[str, Any]:
        """Everything a bit-exact resume needs (tensors are copies)."""
        return {
            "format": STATE_FORMAT,
            "policy": copy.deepcopy(self.models.policy_net.state_dict()),
            "value": copy.deepcopy(self.models.value_net.state_dict()),
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "kl_coeff": self.kl.coeff,
            "version": self.version,
            "episodes_seen": self.episodes_seen,
            "shuffle_rng": self.generator.get_state(),
            "critic_warmup_left": self.critic_warmup_left,
        }

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        """Restore a ``state_dict``; ``weights_only``: networks + observation statistics, fresh rest."""
        if state.get("format") != STATE_FORMAT:
            raise LearnerError(f"learner state format {state.get('format')!r}; this code reads "
                               f"{STATE_FORMAT}")
        try:
            self.models.policy_net.load_state_dict(state["policy"], strict=True)
            self.models.value_net.load_state_dict(state["value"], strict=True)
        except RuntimeError as exc:
            raise LearnerError(f"checkpoint weights do not fit this config's networks: {exc}") from exc
        self.critic_warmup_left = int(state.get("critic_warmup_left", 0))  # states saved before it: 0
        if weights_only:
            return
        self.optimizer.load_state_dict(state["optimizer"])
        self.kl.coeff = float(state["kl_coeff"])
        self.loss.kl_coeff.fill_(self.kl.coeff)
        self.version = int(state["version"])
        self.episodes_seen = int(state["episodes_seen"])
        self.generator.set_state(state["shuffle_rng"])


# ---- the learner process ---------------------------------------------------------------------

def _pack(obj: Any) -> bytes:
    """Tensors as plain bytes (no shared-memory handles: nothing to leak over a night of updates)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _unpack(data: bytes) -> Any:
    return torch.load(io.BytesIO(data), weights_only=False)


def _learner_main(cfg: AgentConfig, state: bytes | None, weights_only: bool, requests: mp.Queue,
                  replies: mp.Queue, parent_pid: int) -> None:
    """Learner process: one thread of torch, lower priority than the 100 Hz graph.

    It exits by itself when its parent is gone (a SIGKILLed trainer must not leave it behind).
    """
    # Ctrl-C goes to the whole process group: the parent decides when we stop (after the final
    # checkpoint has fetched our state), so the learner must not die of the same SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGTERM too (the bring-up's second word to a trainer that is slow to stop goes to its group): the
    # trainer still needs our state for its checkpoint; it closes us itself (SIGKILL if we hang).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        torch.set_num_threads(cfg.ppo.learner_num_threads)
        if cfg.ppo.learner_nice:
            os.nice(cfg.ppo.learner_nice)
        learner = Learner(cfg)
        if state is not None:
            learner.load_state_dict(_unpack(state), weights_only=weights_only)
        replies.put(("ready", 0, _pack(learner.policy_weights())))
    except Exception:  # the parent must hear why we could not start
        replies.put(("error", 0, traceback.format_exc()))
        return
    while True:
        try:
            msg = requests.get(timeout=_PARENT_CHECK_S)
        except queue.Empty:
            if os.getppid() != parent_pid:  # orphaned: the trainer died without closing us
                replies.cancel_join_thread()  # nobody reads the pipe any more: do not wait on it
                return
            continue
        kind, seq = msg[0], msg[1]
        try:
            if kind == "stop":
                replies.put(("stopped", seq, b""))
                return
            if kind == "update":
                batch = _unpack(msg[2])
                metrics = learner.update(batch, episodes=msg[3])
                replies.put(("updated", seq, _pack((learner.policy_weights(), metrics))))
            elif kind == "state":
                replies.put(("state", seq, _pack(learner.state_dict())))
            elif kind == "checkpoint":
                fields, folder = _unpack(msg[2]), msg[3]
                try:
                    path = ckpt.save(folder, ckpt.TrainerState(learner=learner.state_dict(), **fields))
                except ckpt.CheckpointError as exc:  # a full or read-only disk: said in one line
                    replies.put(("error", seq, str(exc)))
                else:
                    replies.put(("saved", seq, str(path)))
            else:
                replies.put(("error", seq, f"unknown request {kind!r}"))
        except Exception:  # report, keep serving: the previous weights are intact
            replies.put(("error", seq, traceback.format_exc()))


class AsyncLearner:
    """A ``Learner`` in its own process (see the module docstring).

    Args:
        cfg: agent config.
        state: a ``Learner.state_dict()`` to start from (resume), or None.
        weights_only: with ``state``: take only its weights (``--init-from``).
        start_timeout_s: how long the process may take to import torch and build the models.
    """

    def __init__(self, cfg: AgentConfig, state: dict[str, Any] | None = None, weights_only: bool = False,
                 start_timeout_s: float = 180.0) -> None:
        self.cfg = cfg
        ctx = torch.multiprocessing.get_context("spawn")
        self._requests = ctx.Queue()
        self._replies = ctx.Queue()
        self._proc = ctx.Process(
            target=_learner_main,
            args=(cfg, _pack(state) if state is not None else None, weights_only, self._requests,
                  self._replies, os.getpid()),
            name="sea-learner", daemon=True)
        self._proc.start()
        self._seq = 0
        self._pending: int | None = None
        self._stash: dict[int, tuple[str, bytes]] = {}
        try:
            _, payload = self._receive(0, start_timeout_s, "start")
        except BaseException:
            self.close(timeout_s=1.0)
            raise
        self.initial_weights: PolicyWeights = _unpack(payload)

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def busy(self) -> bool:
        """An update was submitted and its result not yet collected."""
        return self._pending is not None

    def alive(self) -> bool:
        return self._proc.is_alive()

    def _died(self) -> LearnerDied:
        code = self._proc.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return LearnerDied(f"learner process {self._proc.pid} died ({how})")

    def _pump(self, timeout_s: float) -> bool:
        """Move one reply (if any arrives within timeout_s) into the stash."""
        try:
            msg = self._replies.get(timeout=timeout_s) if timeout_s > 0 else self._replies.get_nowait()
        except queue.Empty:
            return False
        kind, seq, payload = msg
        self._stash[seq] = (kind, payload)
        return True

    def _take(self, seq: int, what: str) -> tuple[str, Any]:
        kind, payload = self._stash.pop(seq)
        if kind == "error":
            raise LearnerError(f"learner {what} failed:\n{payload}")
        return kind, payload

    def _receive(self, seq: int, timeout_s: float, what: str) -> tuple[str, Any]:
        """The reply to request ``seq``; LearnerError/LearnerDied/TimeoutError otherwise."""
        deadline = time.monotonic() + timeout_s
        while seq not in self._stash:
            if self._pump(min(0.2, max(0.0, deadline - time.monotonic()))):
                continue
            if not self._proc.is_alive():
                if self._pump(0.05):  # a last reply may still be in the pipe behind the exit
                    continue
                raise self._died()
            if time.monotonic() >= deadline:
                raise TimeoutError(f"learner {what}: no reply within {timeout_s:.0f} s")
        return self._take(seq, what)

    def submit(self, batch: TensorDict, episodes: int = 1) -> int:
        """Start an update of a finished batch; returns its request number."""
        if self._pending is not None:
            raise LearnerError("an update is already in flight: collect it with poll()/wait() first")
        self._pending = self._request("update", _pack(batch.detach().clone()), int(episodes))
        return self._pending

    def poll(self) -> UpdateResult | None:
        """The finished update, if it is done (never blocks)."""
        if self._pending is None:
            return None
        while self._pump(0):
            pass
        if self._pending not in self._stash:
            if self._proc.is_alive() or self._pump(0.05):
                return None if self._pending not in self._stash else self._result()
            self._pending = None
            raise self._died()
        return self._result()

    def wait(self, timeout_s: float = 600.0) -> UpdateResult:
        """Block until the pending update is done (or raise on timeout / death / error)."""
        if self._pending is None:
            raise LearnerError("no update in flight")
        deadline = time.monotonic() + timeout_s
        while self._pending not in self._stash:
            if self._pump(min(0.2, max(0.0, deadline - time.monotonic()))):
                continue
            if not self._proc.is_alive() and not self._pump(0.05):
                self._pending = None
                raise self._died()
            if time.monotonic() >= deadline:
                raise TimeoutError(f"learner update: no reply within {timeout_s:.0f} s")
        return self._result()

    def _result(self) -> UpdateResult:
        seq = self._pending
        assert seq is not None
        self._pending = None
        _, payload = self._take(seq, "update")
        weights, metrics = _unpack(payload)
        return UpdateResult(seq, weights, metrics)

    def _request(self, kind: str, *args: Any) -> int:
        """Send request ``kind`` to a live learner; returns its request number."""
        if not self._proc.is_alive():
            raise self._died()
        self._seq += 1
        self._requests.put((kind, self._seq, *args))
        return self._seq

    def state_dict(self, timeout_s: float = 600.0) -> dict[str, Any]:
        """The learner's full state (after any pending update), for a checkpoint."""
        _, payload = self._receive(self.request_state(), timeout_s, "state")
        return _unpack(payload)

    def request_state(self) -> int:
        """Ask for the learner's full state without waiting (after any update submitted before); collect it
        with ``poll_state``. Returns the request number."""
        return self._request("state")

    def _poll_reply(self, seq: int, what: str) -> tuple[bool, Any]:
        """(True, payload) of request ``seq`` if its reply came, else (False, None); never blocks."""
        while self._pump(0):
            pass
        if seq not in self._stash:
            if not self._proc.is_alive() and not self._pump(0.05):
                raise self._died()
            if seq not in self._stash:
                return False, None
        return True, self._take(seq, what)[1]

    def poll_state(self, seq: int) -> dict[str, Any] | None:
        """The state asked for by ``request_state(seq)``, if it came (never blocks)."""
        came, payload = self._poll_reply(seq, "state")
        return _unpack(payload) if came else None

    def request_checkpoint(self, folder: str | os.PathLike[str], fields: dict[str, Any]) -> int:
        """Have the learner write a checkpoint into ``folder`` (``checkpoint.save``) without waiting: its state
        after every update submitted before, with ``fields`` (``TrainerState``'s other fields). Collect the
        outcome with ``poll_checkpoint``. Returns the request number."""
        return self._request("checkpoint", _pack(fields), os.fspath(folder))

    def poll_checkpoint(self, seq: int) -> Path | None:
        """The file written for ``request_checkpoint(seq)``, once written (never blocks); LearnerError when it
        could not be written, LearnerDied when the learner is gone."""
        came, payload = self._poll_reply(seq, "checkpoint")
        return Path(payload) if came else None

    def wait_checkpoint(self, seq: int, timeout_s: float = 600.0) -> Path:
        """Block until the checkpoint of ``request_checkpoint(seq)`` is written (or raise)."""
        _, payload = self._receive(seq, timeout_s, "checkpoint")
        return Path(payload)

    def checkpoint(self, folder: str | os.PathLike[str], fields: dict[str, Any], timeout_s: float = 600.0) -> Path:
        """``request_checkpoint`` and wait for the file."""
        return self.wait_checkpoint(self.request_checkpoint(folder, fields), timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the process (politely, then by force)."""
        if self._proc.is_alive():
            self._seq += 1
            with contextlib.suppress(OSError, ValueError):  # queue already broken: go on to terminate
                self._requests.put(("stop", self._seq))
            self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.kill()  # it ignores SIGTERM (see _learner_main)
            self._proc.join(5.0)
        for q in (self._requests, self._replies):
            q.close()
            q.cancel_join_thread()

    def __enter__(self) -> AsyncLearner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
