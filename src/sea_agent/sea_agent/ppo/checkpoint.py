"""Checkpoints of a run: learner state, policy sampling RNG, the trainer's counters; atomic writes.

API:

- ``TrainerState``: ``learner`` (``Learner.state_dict()`` / ``AsyncLearner.state_dict()``: policy and
  value weights with the observation statistics, optimiser, KL coefficient, policy version,
  episodes consumed = lr-schedule position, minibatch-shuffle RNG), ``policy_rng`` (the
  ``FastPolicy`` sampling generator), ``next_episode`` (index of the next episode: trajectory draws
  follow from it), ``completed`` (learning episodes done), ``run_id``, ``config`` (flat dotted
  parameters, optional), ``extra`` (anything else picklable the node keeps: pruning monitor, ...).
- ``save(folder, state, keep_last=None) -> Path``: ``folder/ckpt_<completed>.pt`` via
  ``save_checkpoint``; ``keep_last`` deletes all but the newest N.
- ``save_checkpoint(path, state)``: write ``path.tmp`` in the same folder, fsync, rename over
  ``path``, fsync the folder: a crash leaves the old or the new file, never half of one.
- ``load(path)`` / ``load_checkpoint(path) -> TrainerState``: ``CheckpointError`` with the reason
  for a missing, truncated, foreign or other-format file.
- ``resolve(arg) -> Path``: a checkpoint file as given, or the newest checkpoint of a run folder
  (``RUN/checkpoints/ckpt_*.pt``) or of a checkpoints folder; ``run_folder_of(arg)``: the run folder.
- ``policy_weights(state) -> PolicyWeights``: what ``FastPolicy.load`` takes (evaluate).
- Semantics of the trainer's options:
    - ``--resume RUN``: ``load(resolve(RUN))``; pass ``state.learner`` to the learner as is and
      restore ``policy_rng``/``next_episode``/``completed``: weights, optimiser, schedule position,
      KL coefficient, counters and every RNG continue exactly (actions bit for bit, tested).
    - ``--init-from CHECKPOINT``: the same ``state.learner`` with ``weights_only=True``: the learned
      weights and their observation statistics; optimiser, KL coefficient, schedule (episode 0),
      version and counters start afresh (the paper's re-training after recalibration).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from sea_agent.moved import torch_load
from sea_agent.ppo.policy import PolicyWeights

CHECKPOINT_FORMAT = 1
_MAGIC = "sea_agent.checkpoint"  # the file format's mark, not a module path
_NAME = re.compile(r"^ckpt_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint cannot be written or read; the message says which file and why."""


@dataclass
class TrainerState:
    """Everything a run needs to continue (see the module docstring)."""

    learner: dict[str, Any]
    policy_rng: torch.Tensor | None = None
    next_episode: int = 0
    completed: int = 0
    run_id: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    format: int = CHECKPOINT_FORMAT
    created_unix_s: float = field(default_factory=time.time)

    @property
    def episodes_seen(self) -> int:
        """Learning episodes the learner has consumed (its lr-schedule position)."""
        return int(self.learner.get("episodes_seen", 0))

    @property
    def policy_version(self) -> int:
        return int(self.learner.get("version", 0))


def checkpoint_name(completed: int) -> str:
    """File name of the checkpoint taken after ``completed`` learning episodes."""
    return f"ckpt_{completed:06d}.pt"


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # some file systems cannot open a directory: the rename is atomic all the same
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(path: str | Path, state: TrainerState) -> Path:
    """Atomically write ``state`` to ``path`` (tmp file + fsync + rename); returns the path."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    payload = {"magic": _MAGIC, "format": state.format, "created_unix_s": state.created_unix_s,
               "learner": state.learner, "policy_rng": state.policy_rng,
               "next_episode": int(state.next_episode), "completed": int(state.completed),
               "run_id": state.run_id, "config": dict(state.config), "extra": dict(state.extra)}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise CheckpointError(f"cannot write checkpoint {path}: {exc}") from exc
    _fsync_dir(path.parent)
    return path


def save(folder: str | Path, state: TrainerState, keep_last: int | None = None) -> Path:
    """Save as ``folder/ckpt_<completed>.pt``; with ``keep_last``, delete all but the newest N."""
    folder = Path(folder)
    path = save_checkpoint(folder / checkpoint_name(state.completed), state)
    if keep_last is not None and keep_last > 0:
        for old in list_checkpoints(folder)[:-keep_last]:
            with contextlib.suppress(OSError):
                old.unlink()
    return path


def load_checkpoint(path: str | Path) -> TrainerState:
    """Read a checkpoint written by ``save_checkpoint``; CheckpointError on anything else."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file at {path}")
    try:
        # Our own files hold tensors, dicts, numbers and strings; the optimiser state needs the
        # full unpickler, so never point this at a file from elsewhere.
        payload = torch_load(path, map_location="cpu")
    except Exception as exc:  # truncated, or not a torch file at all
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("magic") != _MAGIC:
        raise CheckpointError(f"{path} is not a sea_agent checkpoint")
    fmt = payload.get("format")
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {fmt!r}, this code reads {CHECKPOINT_FORMAT}")
    learner = payload.get("learner")
    if not isinstance(learner, dict) or "policy" not in learner:
        raise CheckpointError(f"{path}: checkpoint has no learner state")
    return TrainerState(learner=learner, policy_rng=payload.get("policy_rng"),
                        next_episode=int(payload.get("next_episode", 0)),
                        completed=int(payload.get("completed", 0)), run_id=str(payload.get("run_id", "")),
                        config=dict(payload.get("config") or {}), extra=dict(payload.get("extra") or {}),
                        format=fmt, created_unix_s=float(payload.get("created_unix_s", 0.0)))


load = load_checkpoint


def list_checkpoints(folder: str | Path) -> list[Path]:
    """``ckpt_*.pt`` files of a folder, oldest (fewest episodes) first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def resolve(arg: str | Path) -> Path:
    """A checkpoint file, or the newest checkpoint of a run folder or a checkpoints folder."""
    path = Path(arg)
    if path.is_file():
        return path
    if path.is_dir():
        for folder in (path / "checkpoints", path):
            found = list_checkpoints(folder)
            if found:
                return found[-1]
        raise CheckpointError(f"no checkpoint (ckpt_*.pt) in {path} or {path / 'checkpoints'}")
    raise CheckpointError(f"{path}: no such checkpoint file or run folder")


def run_folder_of(arg: str | Path) -> Path:
    """The run folder a checkpoint or folder argument belongs to (parent of ``checkpoints/``)."""
    path = Path(arg)
    if path.is_dir():
        if (path / "checkpoints").is_dir():
            return path
        return path.parent if path.name == "checkpoints" else path
    folder = path.parent
    return folder.parent if folder.name == "checkpoints" else folder


def policy_weights(state: TrainerState) -> PolicyWeights:
    """The policy of a checkpoint, for ``FastPolicy.load`` (evaluation: no learner needed)."""
    return PolicyWeights(state.policy_version, state.learner["policy"])
