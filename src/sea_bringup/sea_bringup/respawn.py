"""Respawn of dead nodes by the bring-up: the budget, the backoff, the argv of a restart, the night's record.

Plain Python (no processes here): ``bringup.Supervisor`` asks ``RestartLedger`` whether a node that
died may be started again and when, builds the argv with ``restart_argv``, and the ledger writes
each restart to ``<run folder>/bringup/restarts.jsonl`` and the night's summary to
``<run folder>/bringup/summary.json`` (restarts per node, aborted episodes, faults, exit status).
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

HOUR_S = 3600.0


@dataclass(frozen=True)
class RespawnPolicy:
    """How often a node may be restarted."""

    max_per_hour: int = 6
    """Restarts of one node within any hour; one more stops the run as before (0: never restart)."""
    first_backoff_s: float = 1.0
    """Wait before the first restart [s]; doubled for each restart within the hour."""
    max_backoff_s: float = 60.0
    """The backoff never exceeds this [s]."""


@dataclass
class RestartLedger:
    """Restarts per node in a sliding hour, their backoff, and the run folder's record of the night.

    Args:
        policy: the budget and backoff.
        record_dir: where restarts.jsonl and summary.json go (None: nowhere, the log only).
        clock: monotonic seconds (injectable for tests).
    """

    policy: RespawnPolicy = field(default_factory=RespawnPolicy)
    record_dir: Path | None = None
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        self._recent: dict[str, deque[float]] = {}
        self.restarts: dict[str, int] = {}
        self.aborted_episodes = 0
        self.faults: list[dict[str, Any]] = []

    def _window(self, name: str, now_s: float) -> deque[float]:
        recent = self._recent.setdefault(name, deque())
        while recent and now_s - recent[0] >= HOUR_S:
            recent.popleft()
        return recent

    def allowed(self, name: str) -> bool:
        """May ``name`` be restarted now (budget of the last hour)?"""
        return len(self._window(name, self.clock())) < self.policy.max_per_hour

    def backoff_s(self, name: str) -> float:
        """How long to wait before this restart: doubles with each restart of the last hour."""
        n = len(self._window(name, self.clock()))
        return min(self.policy.first_backoff_s * (2.0 ** n), self.policy.max_backoff_s)

    def record(self, name: str, exit_code: int, backoff_s: float, aborted_episode: bool) -> int:
        """A restart is decided: count it and write it down. Returns its number for this node."""
        now_s = self.clock()
        self._window(name, now_s).append(now_s)
        self.restarts[name] = self.restarts.get(name, 0) + 1
        if aborted_episode:
            self.aborted_episodes += 1
        fault = {"utc": datetime.now(UTC).isoformat(timespec="seconds"), "node": name, "exit_code": exit_code,
                 "restart": self.restarts[name], "backoff_s": backoff_s, "aborted_episode": aborted_episode}
        self.faults.append(fault)
        self._append("restarts.jsonl", fault)
        return self.restarts[name]

    def note_fault(self, name: str, exit_code: int, what: str) -> None:
        """A death that is not restarted (budget spent, or not restartable)."""
        fault = {"utc": datetime.now(UTC).isoformat(timespec="seconds"), "node": name, "exit_code": exit_code,
                 "what": what}
        self.faults.append(fault)
        self._append("restarts.jsonl", fault)

    def summary(self, exit_status: int, outcome: str) -> dict[str, Any]:
        """The night in one record; written to summary.json when there is a record folder."""
        out = {"outcome": outcome, "exit_status": exit_status, "restarts": dict(self.restarts),
               "restarts_total": sum(self.restarts.values()), "aborted_episodes": self.aborted_episodes,
               "faults": len(self.faults)}
        if self.record_dir is not None:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            (self.record_dir / "summary.json").write_text(json.dumps(out, indent=2) + "\n")
        return out

    def _append(self, filename: str, row: dict[str, Any]) -> None:
        if self.record_dir is None:
            return
        self.record_dir.mkdir(parents=True, exist_ok=True)
        with open(self.record_dir / filename, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")


def has_checkpoint(run_dir: Path) -> bool:
    """The run folder holds a checkpoint to resume from (the trainer's ckpt_*.pt files)."""
    folder = run_dir / "checkpoints"
    return folder.is_dir() and any(p.suffix == ".pt" for p in folder.iterdir())


def restart_argv(argv: Sequence[str], *, resume_dir: Path | None = None,
                 restart_args: Sequence[str] = ()) -> list[str]:
    """The command line of a restart.

    The trainer (``resume_dir``, its run folder): ``--run-dir DIR`` becomes ``--resume DIR`` once DIR
    holds a checkpoint (before the first one it starts the same run afresh); ``--init-from`` goes,
    since it excludes ``--resume``. ``restart_args`` (the supervisor's ``-p restarted:=true``)
    go at the very end: ROS takes the last value of a parameter, and the ``--params-file`` before
    them sets it too (seen: a restart placed before it came up unlatched).
    """
    out = list(argv)
    if resume_dir is not None and has_checkpoint(resume_dir):
        cleaned: list[str] = []
        skip = False
        for i, arg in enumerate(out):
            if skip:
                skip = False
                continue
            if arg in ("--run-dir", "--init-from", "--resume") and i + 1 < len(out):
                skip = True
                continue
            if arg.startswith(("--run-dir=", "--init-from=", "--resume=")):
                continue
            cleaned.append(arg)
        at = cleaned.index("--ros-args") if "--ros-args" in cleaned else len(cleaned)
        out = [*cleaned[:at], "--resume", str(resume_dir), *cleaned[at:]]
    return [*out, *restart_args]


def run_folder_of(arg: str | Path) -> Path:
    """The run folder of a ``--resume`` argument (a run folder, or a checkpoint inside checkpoints/).

    As sea_agent.ppo.checkpoint.run_folder_of, without importing torch into the bring-up.
    """
    path = Path(arg)
    if path.is_dir() or path.suffix != ".pt":
        return path.parent if path.name == "checkpoints" else path
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent
