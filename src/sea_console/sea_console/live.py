"""The console's live picture of the stand, without rclpy: latest values in, decimated frames out."""

from __future__ import annotations

import csv
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sea_common.eta import read_progress

WINDOW_S = 30.0  # the plots' span of stand time [s]
FRAME_PERIOD_S = 0.05  # frames to browsers at most 20 Hz (wall clock) [s]
MAX_ROWS = 1200  # rows kept for a client that connects: 30 s at 20 Hz of wall time, with margin for lockstep
MAX_EPISODES = 5000  # episodes kept (an overnight run at 20 s per episode is ~2000)
LIMIT_NONE = 0  # CurrentCommand.LIMIT_NONE
ROW_FIELDS = ("t_s", "force_n", "desired_n", "q_rad", "requested_a", "applied_a", "limit")
LEARNER_FIELDS = ("approx_kl", "entropy")  # from EVENT_UPDATE only
EPISODE_FIELDS = ("episode", "used_for_learning", "end_reason", "episode_reward", "mae_n", "approx_kl",
                  "entropy", "wall_time_s", "sim_time_s")


def _finite(value: float) -> float | None:
    """JSON has no NaN or infinity: such a value goes out as null."""
    return value if math.isfinite(value) else None


@dataclass
class _Latest:
    """Newest value of each input, and what the safety layer did since the last frame."""

    t_s: float = math.nan  # stamp of the newest force sample (stand time)
    force_n: float = math.nan
    desired_n: float = math.nan
    q_rad: float = math.nan
    requested_a: float = math.nan
    applied_a: float = math.nan
    limit: int = LIMIT_NONE  # strongest LIMIT_* seen on /current_cmd since the last frame


@dataclass
class Episodes:
    """Per-episode summaries from /agent/episode and the run's episodes.csv, merged by episode index."""

    rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    changed: set[int] = field(default_factory=set)

    def merge(self, episode: int, values: Mapping[str, Any]) -> None:
        row = self.rows.setdefault(episode, {"episode": episode})
        row.update({k: v for k, v in values.items() if k in EPISODE_FIELDS})
        self.changed.add(episode)
        if len(self.rows) > MAX_EPISODES:
            del self.rows[min(self.rows)]

    def pop_changed(self) -> list[dict[str, Any]]:
        out = [dict(self.rows[k]) for k in sorted(self.changed) if k in self.rows]
        self.changed.clear()
        return out

    def all(self) -> list[dict[str, Any]]:
        return [dict(self.rows[k]) for k in sorted(self.rows)]


def read_episodes_csv(path: Path) -> list[dict[str, Any]]:
    """The rows of a run's episodes.csv as typed values; a malformed row is skipped, not fatal."""
    out: list[dict[str, Any]] = []
    try:
        with path.open(newline="") as f:
            for raw in csv.DictReader(f):
                try:
                    row: dict[str, Any] = {"episode": int(raw["episode"])}
                    for key in ("episode_reward", "mae_n", "wall_time_s", "sim_time_s"):
                        if raw.get(key) not in (None, ""):
                            row[key] = float(raw[key])
                    row["used_for_learning"] = raw.get("used_for_learning") == "True"
                    row["end_reason"] = raw.get("end_reason", "")
                except (KeyError, ValueError, TypeError):
                    continue
                out.append(row)
    except OSError:
        return []
    return out


def read_episode_budget(run_dir: Path) -> int | None:
    """The number of learning episodes the run was started for (config.yaml), if it says."""
    try:
        record = yaml.safe_load((run_dir / "config.yaml").read_text())
        options = record.get("options") or {}
        total = options.get("episodes") or (record.get("parameters") or {}).get("episodes")
        return int(total) if total else None
    except (OSError, yaml.YAMLError, AttributeError, TypeError, ValueError):
        return None


class LiveModel:
    """Thread-safe: the ROS thread writes the newest values, the web thread takes frames.

    A frame holds one plot row (the newest values at the moment of the frame: decimation to the
    frame rate), the strongest safety limit seen since the previous frame (so a one-tick clip is
    still marked), and whatever else changed: status, diagnostics, training.
    """

    def __init__(self, run_root: Path | None = None, run_dir: Path | None = None) -> None:
        self._lock = threading.Lock()
        self._latest = _Latest()
        self._rows: deque[list[float | int | None]] = deque(maxlen=MAX_ROWS)
        self._status: dict[str, Any] | None = None
        self._status_changed = False
        self._diagnostics: dict[str, dict[str, Any]] = {}
        self._diag_changed = False
        self._episodes = Episodes()
        self._training: dict[str, Any] = {}
        self._training_changed = False
        self._camera: tuple[str, str, bytes] | None = None  # topic, format, data
        self._camera_seq = 0
        self._run_root = run_root
        self._run_dir = run_dir
        self._csv_read_for: Path | None = None
        self._services: dict[str, bool] = {}
        self._services_changed = False

    # ---- inputs (ROS thread) --------------------------------------------------------------------
    def on_force(self, t_s: float, force_n: float) -> None:
        with self._lock:
            self._latest.t_s, self._latest.force_n = t_s, force_n

    def on_desired(self, desired_n: float) -> None:
        with self._lock:
            self._latest.desired_n = desired_n

    def on_joint(self, q_rad: float) -> None:
        with self._lock:
            self._latest.q_rad = q_rad

    def on_command(self, requested_a: float, applied_a: float, limit: int) -> None:
        with self._lock:
            self._latest.requested_a, self._latest.applied_a = requested_a, applied_a
            if limit != LIMIT_NONE and (self._latest.limit == LIMIT_NONE or limit > self._latest.limit):
                self._latest.limit = limit

    def on_status(self, status: Mapping[str, Any]) -> None:
        with self._lock:
            self._status = dict(status)
            self._status["received_wall_s"] = time.time()
            self._status_changed = True

    def on_diagnostics(self, statuses: list[Mapping[str, Any]]) -> None:
        with self._lock:
            for status in statuses:
                self._diagnostics[str(status["name"])] = dict(status)
                progress = read_progress(status.get("values") or {})
                if progress is not None:
                    self._on_progress(progress)
            self._diag_changed = True

    def _on_progress(self, progress: dict[str, Any]) -> None:
        """The trainer's progress entry (sea_common.eta): its count, budget and ETA go to the training card."""
        if progress["run_id"]:
            self._enter_run(progress["run_id"])
        if self._training.get("progress") != progress:
            self._training["progress"] = progress
            self._training_changed = True

    def on_services(self, services: Mapping[str, bool]) -> None:
        """Which of the stand's services are offered (the page shows a control only when its service is)."""
        with self._lock:
            if dict(services) != self._services:
                self._services, self._services_changed = dict(services), True

    def on_camera(self, topic: str, fmt: str, data: bytes) -> None:
        with self._lock:
            self._camera = (topic, fmt, bytes(data))
            self._camera_seq += 1

    def on_episode_event(self, event: Mapping[str, Any]) -> None:
        """One /agent/episode message as a dict (EpisodeEvent's field names, `event` as its name)."""
        kind = event.get("event")
        episode = int(event.get("episode", 0))
        with self._lock:
            run_id = str(event.get("run_id", ""))
            if run_id:
                self._enter_run(run_id)
            if kind == "START":
                self._training.update(episode=episode, trajectory=event.get("trajectory", ""),
                                      episode_started_wall_s=time.time(), paused=False)
            elif kind in ("END", "ABORT"):
                # The learner fields of an END are zeros: they come with the UPDATE that follows.
                self._episodes.merge(episode, {k: v for k, v in event.items() if k not in LEARNER_FIELDS})
                if kind == "END" and event.get("used_for_learning"):
                    self._training["done"] = self._training.get("done", 0) + 1
            elif kind == "UPDATE":
                self._episodes.merge(episode, {k: event[k] for k in LEARNER_FIELDS if k in event})
            elif kind in ("PAUSE", "RESUME"):
                self._training["paused"] = kind == "PAUSE"
            self._training_changed = True

    def _enter_run(self, run_id: str) -> None:
        """A run id seen (an episode event, the trainer's progress): a new one starts the training card over."""
        if run_id != self._training.get("run_id"):
            self._training = {"run_id": run_id, "started_wall_s": time.time(), "done": 0}
            self._find_run(run_id)
            self._training_changed = True

    def _find_run(self, run_id: str) -> None:
        """Read the run's episodes.csv (episodes before the console started) once, if the folder is found."""
        candidates = [self._run_dir] if self._run_dir else []
        if self._run_root is not None:
            candidates.append(self._run_root / run_id)
        for folder in candidates:
            if folder is not None and folder.name == run_id and folder.is_dir():
                if self._csv_read_for != folder:
                    self._csv_read_for = folder
                    for row in read_episodes_csv(folder / "episodes.csv"):
                        self._episodes.merge(row["episode"], row)
                    self._training["run_dir"] = str(folder)
                    self._training["budget"] = read_episode_budget(folder)
                    self._training["done"] = sum(1 for r in self._episodes.rows.values()
                                                 if r.get("used_for_learning"))
                return

    # ---- outputs (web thread) -------------------------------------------------------------------
    def frame(self) -> dict[str, Any]:
        """The next frame: a plot row if the stand time moved, and every section that changed."""
        with self._lock:
            out: dict[str, Any] = {"type": "frame"}
            latest = self._latest
            if math.isfinite(latest.t_s) and (not self._rows or self._rows[-1][0] != latest.t_s):
                row = [latest.t_s, _finite(latest.force_n), _finite(latest.desired_n), _finite(latest.q_rad),
                       _finite(latest.requested_a), _finite(latest.applied_a), latest.limit]
                self._rows.append(row)
                out["rows"] = [row]
                latest.limit = LIMIT_NONE
            if self._status_changed:
                out["status"], self._status_changed = self._status, False
            if self._diag_changed:
                out["diagnostics"], self._diag_changed = list(self._diagnostics.values()), False
            changed = self._episodes.pop_changed()
            if changed:
                out["episodes"] = changed
            if self._training_changed:
                out["training"], self._training_changed = dict(self._training), False
            if self._services_changed:  # a page open before the console saw a service learns of it here
                out["services"], self._services_changed = dict(self._services), False
            out["camera_seq"] = self._camera_seq
            return out

    def snapshot(self) -> dict[str, Any]:
        """Everything, for a client that just connected (the frames after it carry the changes)."""
        with self._lock:
            return {"type": "snapshot", "row_fields": list(ROW_FIELDS), "window_s": WINDOW_S,
                    "rows": list(self._rows), "status": self._status,
                    "diagnostics": list(self._diagnostics.values()), "episodes": self._episodes.all(),
                    "training": dict(self._training), "camera_seq": self._camera_seq,
                    "services": dict(self._services)}

    def status(self) -> dict[str, Any] | None:
        with self._lock:
            return None if self._status is None else dict(self._status)

    def camera(self) -> tuple[str, str, bytes] | None:
        with self._lock:
            return self._camera


class Outbox:
    """One browser's pending frames, merged while it is slow: memory is bounded whatever it does.

    Used from the server's event loop only (no lock).

    Rows and episodes accumulate (rows capped to the plot's length), the other sections keep the
    newest; a client that stops reading costs at most one merged frame.
    """

    def __init__(self) -> None:
        self._pending: dict[str, Any] | None = None
        self.merged = 0  # frames folded into a pending one (the client was slower than the frame rate)

    def put(self, frame: Mapping[str, Any]) -> None:
        if self._pending is None:
            self._pending = dict(frame)
            return
        self.merged += 1
        for key, value in frame.items():
            if key in ("rows", "episodes") and key in self._pending:
                self._pending[key] = (self._pending[key] + list(value))[-MAX_ROWS:]
            else:
                self._pending[key] = value

    def take(self) -> dict[str, Any] | None:
        frame, self._pending = self._pending, None
        return frame
