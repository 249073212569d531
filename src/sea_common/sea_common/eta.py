"""How long a run has left: the pace of its recent episodes, one formatter of durations, the trainer's progress.

- ``format_duration(s)``: ``"42 s"``, ``"4 min 05 s"``, ``"3 h 12 min"``, ``"1 d 09 h"`` (two units at
  most, the smaller rounded); ``"--"`` for an unknown (non-finite) duration.
- ``EtaEstimator``: the time left from the last ``ETA_WINDOW`` intervals between counted episodes, which
  hold everything that costs time between them (the PPO update a start waits for, the settle time,
  aborted episodes and re-arms).
- ``progress_status`` / ``read_progress``: the trainer's progress on /diagnostics (a DiagnosticStatus
  whose KeyValues are ``PROGRESS_KEYS``), written by the trainer and read by the console.

Plain Python; only ``progress_status`` imports diagnostic_msgs.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

# A window rather than an EWMA: the mean of the last 10 intervals is the plain "time per episode lately",
# it counts a slow stretch (re-arms, aborted episodes) fully while it lasts and forgets it entirely 10
# episodes later; an EWMA never forgets and its weight would be one more number to choose.
ETA_WINDOW = 10
NO_ETA = "--"  # the ETA before two counted episodes (no interval yet)
STAND_TIME = "stand time"  # the trainer runs in real time (stand or realtime sim): wall and stand time agree
WALL = "wall"  # simulated time (lockstep, scaled): the ETA is in wall time, not in the simulated time

# /diagnostics: the KeyValue keys of the trainer's progress status (the console finds it by "eta").
PROGRESS_KEYS = ("run_id", "episodes_done", "episodes_total", "eta", "eta_s", "eta_clock")


class EtaError(ValueError):
    """A bad argument to the estimator or the formatter; the message names it."""


def format_duration(seconds: float) -> str:
    """A duration in two units at most, the smaller one rounded: ``"1 d 09 h"``, ``"3 h 12 min"``,
    ``"4 min 05 s"``, ``"42 s"``; ``"--"`` if it is not finite (unknown). Raises EtaError below zero."""
    if not math.isfinite(seconds):
        return NO_ETA
    if seconds < 0:
        raise EtaError(f"seconds must be >= 0, got {seconds!r}")
    whole_s = math.floor(seconds + 0.5)
    if whole_s < 60:
        return f"{whole_s} s"
    if whole_s < 3600:
        return f"{whole_s // 60} min {whole_s % 60:02d} s"
    whole_min = math.floor(seconds / 60 + 0.5)  # rounded again from the seconds: 3 h 12 min 40 s is 3 h 13 min
    if whole_min < 24 * 60:
        return f"{whole_min // 60} h {whole_min % 60:02d} min"
    whole_h = math.floor(seconds / 3600 + 0.5)
    return f"{whole_h // 24} d {whole_h % 24:02d} h"


class EtaEstimator:
    """The time a run has left, from the pace of its recent episodes.

    ``episode_done(done, t_s)`` after each counted episode (``done``: episodes counted so far, ``t_s``: any
    monotonic clock in seconds); the time per episode is the mean of the last ``window`` intervals between
    them, and the ETA that times the episodes left, less the time since the last one. Args:
        total: episodes the run is for; None or 0: no limit, and no ETA.
        window: intervals averaged (>= 1).
    """

    def __init__(self, total: int | None, window: int = ETA_WINDOW) -> None:
        if total is not None and total < 0:
            raise EtaError(f"total must be >= 0 (0 or None: no limit), got {total!r}")
        if window < 1:
            raise EtaError(f"window must be >= 1, got {window!r}")
        self.total = total or None
        self._points: deque[tuple[int, float]] = deque(maxlen=window + 1)  # (done, t_s): window intervals

    @property
    def done(self) -> int | None:
        """Episodes counted at the newest point (None before the first)."""
        return self._points[-1][0] if self._points else None

    def episode_done(self, done: int, t_s: float) -> None:
        """``done`` episodes are counted at ``t_s``. A count that did not grow adds nothing; one that fell
        (an episode counted and then taken back) starts the window again from here."""
        if not math.isfinite(t_s):
            raise EtaError(f"t_s must be finite, got {t_s!r}")
        if self._points and done <= self._points[-1][0]:
            if done == self._points[-1][0]:
                return
            self._points.clear()
        self._points.append((done, t_s))

    def seconds_per_episode(self) -> float | None:
        """The mean of the window's intervals [s]; None before two points."""
        if len(self._points) < 2:
            return None
        (done0, t0), (done1, t1) = self._points[0], self._points[-1]
        return max(0.0, t1 - t0) / (done1 - done0)

    def eta_s(self, now_s: float | None = None) -> float | None:
        """Time left at ``now_s`` (default: the newest point) [s]: 0 once all are done; None without a limit
        or before two points."""
        if self.total is None or not self._points:
            return None
        done, last_s = self._points[-1]
        if done >= self.total:
            return 0.0
        per_episode_s = self.seconds_per_episode()
        if per_episode_s is None:
            return None
        since_s = 0.0 if now_s is None else max(0.0, now_s - last_s)
        return max(0.0, (self.total - done) * per_episode_s - since_s)

    def describe(self, clock: str, now_s: float | None = None) -> str:
        """``"ETA 1 d 09 h (stand time)"``, ``"ETA --"`` before two points, ``""`` without a limit."""
        if self.total is None:
            return ""
        eta = self.eta_s(now_s)
        return f"ETA {NO_ETA}" if eta is None else f"ETA {format_duration(eta)} ({clock})"


def progress_status(name: str, run_id: str, done: int, estimator: EtaEstimator, clock: str,
                    now_s: float | None = None) -> Any:
    """The trainer's progress as a /diagnostics entry (diagnostic_msgs/DiagnosticStatus, level OK):
    message ``"12/2048 episodes, ETA 1 d 09 h (stand time)"``, values ``PROGRESS_KEYS`` (``eta_s`` and
    ``episodes_total`` empty when unknown)."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # ROS only here: the estimator is plain Python

    eta = estimator.eta_s(now_s)
    total = estimator.total
    eta_text = format_duration(eta) if eta is not None else NO_ETA
    values = {"run_id": run_id, "episodes_done": str(done), "episodes_total": "" if total is None else str(total),
              "eta": eta_text if total is not None else "", "eta_s": "" if eta is None else f"{eta:.0f}",
              "eta_clock": clock}
    counted = f"{done}/{total} episodes" if total is not None else f"{done} episodes (no limit)"
    message = counted + (f", {estimator.describe(clock, now_s)}" if total is not None else "")
    return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message=message, hardware_id="sea",
                            values=[KeyValue(key=k, value=values[k]) for k in PROGRESS_KEYS])


def read_progress(values: Mapping[str, str]) -> dict[str, Any] | None:
    """A /diagnostics entry's values back as the trainer's progress (None: not a progress entry):
    ``{"run_id", "done", "total", "eta", "eta_s", "clock"}``, numbers as int/float or None."""
    if "eta" not in values or "episodes_done" not in values:
        return None

    def number(key: str, kind: type) -> Any:
        try:
            return kind(values.get(key, ""))
        except ValueError:
            return None

    return {"run_id": values.get("run_id", ""), "done": number("episodes_done", int),
            "total": number("episodes_total", int), "eta": values["eta"], "eta_s": number("eta_s", float),
            "clock": values.get("eta_clock", "")}
