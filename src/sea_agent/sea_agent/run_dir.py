"""A run's folder (config used, checkpoints, metrics, bags), config-file lookup, sim-clock detection."""

from __future__ import annotations

import csv
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from sea_common.provenance import config_hash, git_revision


def append_csv_row(path: Path, row: Mapping[str, Any]) -> None:
    """Append a row to a CSV file, the header first if the file is new (closed after: survives a crash)."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


@dataclass(frozen=True)
class ResumePoint:
    """Where a resumed run goes on, from its checkpoint and its episodes.csv."""

    next_episode: int
    """The first index not used yet: episodes are never numbered twice (their bags and rows are unique)."""
    rolled_back: list[int]
    """Episodes learned after the checkpoint (their update is not in it): in the bags and episodes.csv,
    but not in the weights; the run learns as many new ones in their place."""


def resume_point(rows: list[dict[str, str]], checkpoint_next_episode: int,
                 unconfirmed: Iterable[int] = ()) -> ResumePoint:
    """Where to go on after a restart from a checkpoint taken before episode ``checkpoint_next_episode``.

    ``unconfirmed``: the episodes that had ended but whose bags the recorder had not named whole yet when
    the checkpoint was taken (not in it); one learned after it is rolled back like a later episode.
    """
    indices = [int(r["episode"]) for r in rows if r.get("episode", "").lstrip("-").isdigit()]
    outside = set(unconfirmed)
    rolled = sorted(int(r["episode"]) for r in rows if r.get("used_for_learning") == "True"
                    and r.get("episode", "").isdigit()
                    and (int(r["episode"]) >= checkpoint_next_episode or int(r["episode"]) in outside))
    return ResumePoint(max([checkpoint_next_episode, *(i + 1 for i in indices)]), rolled)


class RunFolderError(RuntimeError):
    """A run folder cannot be created or opened; the message says which and why."""


def wait_for_sim_clock(ros_args: list[str], timeout_s: float = 3.0) -> bool:
    """True if something publishes /clock (a simulated stand): the trainer then follows simulated time."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(args=ros_args, context=context)
    try:
        node = rclpy.create_node("sea_clock_probe", context=context, start_parameter_services=False)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if node.count_publishers("/clock") > 0:
                return True
            time.sleep(0.05)
        return False
    finally:
        rclpy.try_shutdown(context=context)


class RunFolder:
    """runs/<run-id>/: config.yaml, checkpoints/, episodes.csv, updates.csv, logs/, bags/, report/."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.run_id = path.name
        self.checkpoints = path / "checkpoints"
        self.bags = path / "bags"
        self.checkpoints.mkdir(parents=True, exist_ok=True)

    @classmethod
    def create(cls, run_dir: Path | None, run_root: Path) -> RunFolder:
        if run_dir is None:
            stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
            run_dir = run_root / stamp
            n = 1
            while run_dir.exists():
                n += 1
                run_dir = run_root / f"{stamp}-{n}"
        if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
            raise RunFolderError(f"{run_dir} already holds a run: continue it with --resume {run_dir}, or "
                                 "choose another --run-dir")
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFolderError(f"cannot create run folder {run_dir}: {exc}") from exc
        return cls(run_dir.resolve())

    @classmethod
    def open_existing(cls, run_dir: Path) -> RunFolder:
        if not run_dir.is_dir():
            raise RunFolderError(f"run folder {run_dir} does not exist")
        return cls(run_dir.resolve())

    def write_config(self, agent_yaml: Mapping[str, Any], parameters: Mapping[str, Any],
                     options: Mapping[str, Any]) -> str:
        """Write the exact config of this start (config.yaml; earlier starts kept as config.N.yaml)."""
        record = {"agent": dict(agent_yaml), "parameters": dict(sorted(parameters.items())),
                  "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in options.items()},
                  "git_revision": git_revision(), "started_utc": datetime.now(UTC).isoformat()}
        text = yaml.safe_dump(record, sort_keys=False)
        target = self.path / "config.yaml"
        if target.exists():
            n = 1
            while (self.path / f"config.{n}.yaml").exists():
                n += 1
            target.rename(self.path / f"config.{n}.yaml")
        target.write_text(text)
        return config_hash(agent_yaml)

    def append_row(self, name: str, row: Mapping[str, Any]) -> None:
        """Append a row to a CSV in the run folder (header written once; flushed: survives a crash)."""
        append_csv_row(self.path / name, row)

    def rows(self, name: str) -> list[dict[str, str]]:
        """The rows of a CSV in the run folder ([] if it does not exist yet)."""
        path = self.path / name
        if not path.is_file():
            return []
        with path.open(newline="") as f:
            return list(csv.DictReader(f))

    def make_logger(self, kind: str) -> Any:
        """TorchRL's logger: CSV by default (logs/<run-id>/scalars/*.csv), TensorBoard when asked."""
        if kind == "tensorboard":
            try:
                from torchrl.record.loggers.tensorboard import TensorboardLogger
                return TensorboardLogger(self.run_id, log_dir=str(self.path / "logs"))
            except ImportError as exc:
                raise RunFolderError("logger 'tensorboard' needs the tensorboard package: pip install "
                                     "tensorboard, or use logger:=csv") from exc
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(self.run_id, log_dir=str(self.path / "logs"))
