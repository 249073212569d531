"""Was this supervisor started fresh, or does it follow one that died? (a marker file, no ROS)

A supervisor that died took its latches with it: the one that follows must come up latched
(SHUTOFF, "supervisor restarted") and wait for an operator. It knows it follows one from either
of two signs: the bring-up says so (parameter ``restarted``, set on every respawn), or the marker
``sea_safety.pid`` in the marker folder (the bring-up passes the run folder) names a process that
is gone without having removed it. A marker naming a live process is a second supervisor.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

MARKER_NAME = "sea_safety.pid"


class SecondSupervisorError(RuntimeError):
    """Another supervisor is alive: one per domain (start-up error)."""


@dataclass(frozen=True)
class StartKind:
    """How this supervisor starts."""

    restarted: bool
    why: str  # for the log


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def claim(folder: Path | None, restarted_flag: bool, pid: int | None = None) -> StartKind:
    """Write this process's marker and say whether it follows a supervisor that died.

    Raises:
        SecondSupervisorError: the marker names another live process.
    """
    pid = os.getpid() if pid is None else pid
    why = "the bring-up respawned it" if restarted_flag else ""
    if folder is not None:
        marker = folder / MARKER_NAME
        try:
            previous = int(marker.read_text().strip() or "0")
        except (FileNotFoundError, ValueError):
            previous = 0
        if previous and previous != pid:
            if _alive(previous):
                raise SecondSupervisorError(f"another supervisor (pid {previous}) is running: {marker}; "
                                       "stop it first, one supervisor per domain")
            why = why or f"the previous supervisor (pid {previous}) died without a clean stop"
        folder.mkdir(parents=True, exist_ok=True)
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(f"{pid}\n")
        tmp.replace(marker)
    return StartKind(bool(why), why)


def release(folder: Path | None, pid: int | None = None) -> None:
    """A clean stop: remove the marker if it is still ours."""
    if folder is None:
        return
    marker = folder / MARKER_NAME
    pid = os.getpid() if pid is None else pid
    with contextlib.suppress(FileNotFoundError, ValueError):
        if int(marker.read_text().strip() or "0") == pid:
            marker.unlink()
