"""The recorder's disk guard: when free space pauses recording and resumes it, and what a failed write says."""

from __future__ import annotations

import errno
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

# Paused for low disk space: recording resumes once this much more than min_free_mb is free (so that
# it does not flap at the threshold) [MB].
RESUME_MARGIN_MB = 50.0
# The free space is looked at no more often than this, unless a bag is about to open [s].
CHECK_PERIOD_S = 1.0


@dataclass(frozen=True)
class DiskChange:
    """What a free-space check found: recording must pause (pause True) or may resume; message says so."""

    pause: bool
    message: str


class DiskGuard:
    """Watches the free space under the bags folder.

    Below min_free_mb recording pauses (the recorder closes its bags while there is still room for their
    summaries); it may resume once RESUME_MARGIN_MB more is free.
    """

    def __init__(self) -> None:
        self._last_check = 0.0

    def check(self, bags_dir: Path | None, min_free_mb: float, *, paused: bool, force: bool) -> DiskChange | None:
        """Look at the free space (once a second at most, unless forced); None: nothing to change.

        Raises OSError if the free space cannot be read.
        """
        now = time.monotonic()
        if bags_dir is None or (not force and now - self._last_check < CHECK_PERIOD_S):
            return None
        self._last_check = now
        free_mb = shutil.disk_usage(bags_dir).free / 1e6
        if paused:
            if free_mb >= min_free_mb + RESUME_MARGIN_MB:
                return DiskChange(False, f"disk space back: {free_mb:.0f} MB free under {bags_dir}; "
                                         "recording resumes at the next episode boundary")
            return None
        if free_mb < min_free_mb:
            return DiskChange(True, f"disk almost full: {free_mb:.0f} MB free under {bags_dir} "
                                    f"(min_free_mb {min_free_mb:g}); recording paused until "
                                    f"{min_free_mb + RESUME_MARGIN_MB:g} MB are free")
        return None


def failure_message(exc: BaseException, where: Path) -> str:
    """Why recording stopped after exc, for the log and the recorder's error (where: the bags' folder)."""
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        return f"disk full while writing under {where}; recording stopped: {exc}"
    if isinstance(exc, OSError):
        return f"disk error while writing under {where}; recording stopped: {exc}"
    return f"recording stopped after an internal error: {type(exc).__name__}: {exc}"
