"""Real-time scheduling for a node's whole process: SCHED_FIFO on every thread it has (Linux).

Why the whole process: a control tick crosses the driver's receive thread, the DDS threads that
carry the message, the supervisor's and the agent's executors and back. Raising one thread only
(the driver's receive thread) was measured worse than nothing (bench/bench_graph.py), while
SCHED_FIFO on all threads of the graph's processes took the driver's p99 latency from about 10 ms
to about 2 ms beside a CPU-heavy learner on 2 cores. Threads started after the call inherit the
policy (glibc's default PTHREAD_INHERIT_SCHED). The kernel's RT throttling
(/proc/sys/kernel/sched_rt_runtime_us, 95 % by default) still leaves the CPU to others if a thread
ever spins.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from sea_common.params import param

# Below the 50 that PREEMPT_RT kernels give their IRQ threads, so the NIC's interrupts still win.
DEFAULT_PRIORITY = 40


@dataclass(frozen=True)
class RealtimeParams:
    """The ``realtime_priority`` parameter, for a node config that inherits it (sea_common.node_main applies it)."""

    # 0 by default (tests, ad-hoc runs on a shared machine); the stand's config/*.yaml set DEFAULT_PRIORITY.
    realtime_priority: int = param(
        0, f"SCHED_FIFO priority of all the node's threads (0: normal scheduling; the stand uses "
        f"{DEFAULT_PRIORITY}; needs root or CAP_SYS_NICE, else a warning)", low=0, high=99)


class RealtimeError(OSError):
    """The scheduling policy could not be set; the message says what to do."""


def thread_ids() -> list[int]:
    """The kernel thread ids of this process."""
    return sorted(int(p.name) for p in Path("/proc/self/task").iterdir() if p.name.isdigit())


def set_process_fifo(priority: int) -> int:
    """Put every thread of this process under SCHED_FIFO at ``priority``; returns how many.

    ``priority`` 0 leaves scheduling as it is (returns 0). Raises RealtimeError when the kernel
    refuses (no CAP_SYS_NICE / RLIMIT_RTPRIO) or the priority is out of range; no thread is left
    half-changed in that case only if the first one fails, which is where a missing privilege shows.
    """
    if priority == 0:
        return 0
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        raise RealtimeError(f"SCHED_FIFO priority {priority} is outside {low}..{high}")
    changed = 0
    for tid in thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except PermissionError as exc:
            raise RealtimeError(
                f"SCHED_FIFO {priority} refused ({exc.strerror}): run as root, give the process "
                f"CAP_SYS_NICE, or allow it with `ulimit -r {priority}` (RLIMIT_RTPRIO); "
                f"or set realtime_priority to 0"
            ) from exc
        changed += 1
    return changed


class _Logger(Protocol):
    def info(self, message: str) -> object: ...

    def warning(self, message: str) -> object: ...


def apply_realtime_priority(priority: int, logger: _Logger) -> None:
    """``set_process_fifo`` for a node's ``realtime_priority``: a refusal is a warning, not an error.

    Call it once the node exists, so that the DDS threads and the node's own threads are covered.
    """
    try:
        n = set_process_fifo(priority)
    except RealtimeError as exc:
        logger.warning(f"realtime_priority: {exc}; running with normal scheduling")
        return
    if n:
        logger.info(f"SCHED_FIFO {priority} on {n} threads")
