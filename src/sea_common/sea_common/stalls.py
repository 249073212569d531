"""Where a node's 100 Hz thread goes: callbacks and collector pauses longer than a threshold, on stderr.

``SEA_STALL_TRACE_MS=5 python -m sea_bringup train --realtime ...`` makes every node of the graph
write one line per callback that ran longer than 5 ms, and per garbage collection that paused the
process that long::

    stall 1798071988.341 23.4 ms callback Trainer.on_poll_learner
    stall 1798071988.402 6.1 ms gc generation 2 (collected 0)

The first number is the wall-clock time the stall ended (the clock of the tick stamps in real time,
so a line lines up with a late answer or a STALE of the supervisor). A callback that is cheap by itself
(a tick) and shows here was held up by another thread of its process (Python's lock), not by its own
work. Off by default: the cost is two clock reads per callback.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import time
import types
from collections.abc import Callable
from typing import Any, TextIO

STALL_TRACE_ENV = "SEA_STALL_TRACE_MS"


def describe(callback: Callable[..., Any]) -> str:
    """A callback's name for the trace: ``Class.method`` or the function's qualified name."""
    owner = getattr(callback, "__self__", None)
    name = getattr(callback, "__name__", None) or type(callback).__name__
    if owner is not None and not isinstance(owner, types.ModuleType):  # a builtin's __self__ is its module
        return f"{type(owner).__name__}.{name}"
    return getattr(callback, "__qualname__", name)


class StallTrace:
    """Reports callbacks and collections longer than ``threshold_s`` (one line each, flushed)."""

    def __init__(self, threshold_s: float, out: TextIO | None = None,
                 clock: Callable[[], float] = time.perf_counter, wall: Callable[[], float] = time.time) -> None:
        if not (math.isfinite(threshold_s) and threshold_s > 0.0):
            raise ValueError(f"{STALL_TRACE_ENV}: the threshold must be a positive number of ms, "
                             f"got {threshold_s * 1e3!r}")
        self.threshold_s = threshold_s
        self._out = out
        self._clock = clock
        self._wall = wall
        self._gc_started: float | None = None
        self.reported = 0

    def run(self, callback: Callable[..., Any], *args: Any) -> Any:
        """``callback(*args)``, reported when it took longer than the threshold (also when it raised)."""
        start = self._clock()
        try:
            return callback(*args)
        finally:
            took = self._clock() - start
            if took > self.threshold_s:
                self._report(took, f"callback {describe(callback)}")

    def on_gc(self, phase: str, info: dict[str, int]) -> None:
        """A ``gc.callbacks`` entry: times each collection."""
        if phase == "start":
            self._gc_started = self._clock()
            return
        if self._gc_started is None:
            return
        took = self._clock() - self._gc_started
        self._gc_started = None
        if took > self.threshold_s:
            self._report(took, f"gc generation {info.get('generation')} (collected {info.get('collected')})")

    def install_gc_hook(self) -> None:
        if self.on_gc not in gc.callbacks:
            gc.callbacks.append(self.on_gc)

    def remove_gc_hook(self) -> None:
        if self.on_gc in gc.callbacks:
            gc.callbacks.remove(self.on_gc)

    def _report(self, took_s: float, what: str) -> None:
        self.reported += 1
        out = self._out if self._out is not None else sys.stderr
        # A closed stderr at shutdown: the trace is a diagnostic, never a crash.
        with contextlib.suppress(OSError, ValueError):
            print(f"stall {self._wall():.3f} {took_s * 1e3:.1f} ms {what}", file=out, flush=True)


def stall_trace_from_env(environ: dict[str, str] | None = None) -> StallTrace | None:
    """The trace ``SEA_STALL_TRACE_MS`` asks for, or None when it is unset or empty; ValueError on a bad value."""
    value = (os.environ if environ is None else environ).get(STALL_TRACE_ENV, "").strip()
    if not value:
        return None
    try:
        threshold_ms = float(value)
    except ValueError:
        raise ValueError(f"{STALL_TRACE_ENV}={value!r}: expected a number of milliseconds") from None
    return StallTrace(threshold_ms / 1e3)
