"""`experiment STUDY --ray [ADDRESS]`: a study's stacks of runs as Ray tasks, on a local instance or a cluster.

Ray only schedules: each task runs ``experiment._work`` on one stack of runs, the function a local
worker runs on its share, so checkpoints, resume, the copies of identical runs, the summary and
the plots are the local workers' own. The parent splits the runs into the same ``--workers`` shares
as for local workers and each share into its stacks (``stacks_of``), so the same W gives the same
numbers on Ray as on local workers. A task whose worker process dies (killed, out of memory, node
lost) is rerun by Ray up to ``MAX_RETRIES`` times and resumes from its runs' checkpoints; an
exception in the task's own code is not retried (it would fail alike) and fails the study, exit 1.
Ctrl-C or SIGTERM of the parent: every task finishes its round, checkpoints its runs and returns
(exit 130, ``--resume DIR`` continues); a second one cancels the tasks (force). The parent's
progress lines come from the tasks' round reports through a small actor (``_Channel``), which also
holds the stop flag. On a cluster every node must see the study folder at the same absolute path
(a shared filesystem) and have sea_lab installed; the runs' files go through that filesystem, not
through Ray's object store.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from sea_lab.experiment import _done, _groups, _Progress, _work
from sea_lab.study import Study

MAX_RETRIES = 3  # reruns of a task whose worker died; each resumes from the runs' last checkpoints
OBJECT_STORE_BYTES = 100 * 1024**2  # a local instance's store: only round reports and results pass through it
POLL_S = 0.5  # how often the parent relays progress and looks at its stop requests
# Ray waits a fixed 30 s for a local raylet to register, which a loaded 2-core machine now and then misses.
LOCAL_START_ATTEMPTS = 2
CONNECT_TIMEOUT_S = 10.0  # a head node that does not take a TCP connection in this time is refused at once


class RayStudyError(Exception):
    """Ray cannot be started or reached; the message names the --ray value and what went wrong."""


@dataclass
class RaySession:
    """A Ray connection: where it is (for a study's start line), its CPUs, and whether we own it."""

    where: str
    cpus: int
    owned: bool  # started or connected here: shut down (a local instance) or disconnected at the end
    _sigterm: Any = field(default=None, repr=False)  # the handler before ray.init replaced it

    def close(self) -> None:
        if self.owned:
            _channels.clear()
            ray.shutdown()
            if self._sigterm is not None:
                signal.signal(signal.SIGTERM, self._sigterm)


def _cluster_cpus() -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def connect(address: str, workers: int | None) -> RaySession:
    """``address`` "local": a local Ray instance of ``workers`` CPUs (default all cores), no dashboard,
    a small object store, the workers' output relayed here; else ``ray.init(address=address)``. A Ray
    this process has initialized already (a caller's own ``ray.init``) is used as it is and left running."""
    if address not in ("local", "auto"):  # Ray itself waits minutes on an address where nothing answers
        host, _, port = address.removeprefix("ray://").rpartition(":")
        try:
            socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
        except OSError as exc:
            raise RayStudyError(f"--ray {address}: nothing answers at {host}:{port} "
                                f"({exc.strerror or type(exc).__name__}): is the cluster's head node up?") from exc
    if ray.is_initialized():
        return RaySession(f"this process's Ray ({_cluster_cpus()} CPUs)", _cluster_cpus(), owned=False)
    sigterm = signal.getsignal(signal.SIGTERM)
    attempts = LOCAL_START_ATTEMPTS if address == "local" else 1
    for attempt in range(1, attempts + 1):
        try:
            where = _init(address, workers)
            break
        except Exception as exc:  # ConnectionError, RuntimeError, ValueError, ...: whatever Ray says, in one line
            ray.shutdown()  # whatever of it did start
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            if attempt == attempts:
                raise RayStudyError(f"--ray {address}: Ray did not start or connect ({first})") from exc
            print(f"[experiment] the local Ray instance did not start ({first}); starting it again", flush=True)
    return RaySession(where, _cluster_cpus(), owned=True, _sigterm=sigterm)


def _init(address: str, workers: int | None) -> str:
    """``ray.init`` for ``connect``; where the study runs, for its start line."""
    if address == "local":
        ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                 object_store_memory=OBJECT_STORE_BYTES, log_to_driver=True, logging_level=logging.WARNING)
        return f"a local Ray instance ({_cluster_cpus()} CPUs)"
    ray.init(address=address, log_to_driver=True, logging_level=logging.WARNING)
    return f"the Ray cluster at {address} ({_cluster_cpus()} CPUs)"


def stacks_of(study: Study, folder: Path, shares: list[list[str]]) -> list[list[str]]:
    """The stacks of runs the local workers would train for ``shares`` (as ``experiment._open_stacks``
    groups them, from the runs' checkpoints): one Ray task each."""
    by_name = {s.name: s for s in study.runs()}
    done = {name: _done(folder / name) for share in shares for name in share}
    return [[s.name for s in group] for share in shares for group in _groups([by_name[n] for n in share], done)]


@ray.remote(num_cpus=0)
class _Channel:
    """The study's mailbox and stop flag, shared by its tasks (the local workers' queue and event)."""

    def __init__(self) -> None:
        self._messages: list[tuple] = []
        self._stop = False

    def put(self, message: tuple) -> None:
        self._messages.append(message)

    def drain(self) -> list[tuple]:
        out, self._messages = self._messages, []
        return out

    def set_stop(self) -> None:
        self._stop = True

    def reset(self) -> None:
        self._messages, self._stop = [], False

    def is_set(self) -> bool:
        return self._stop


_channels: dict[tuple[str, str], Any] = {}  # (Ray job, driver's node) -> this driver's channel


def _channel() -> Any:
    """This driver's channel, emptied: one for all its studies, as an actor's worker process starts
    cold (seconds on an idle machine, far more on a loaded one) and the next study would wait for it."""
    context = ray.get_runtime_context()
    key = (context.get_job_id(), context.get_node_id())
    if key not in _channels:
        _channels.clear()  # of a Ray that is gone
        _channels[key] = _Channel.remote()
    ray.get(_channels[key].reset.remote())
    return _channels[key]


class _Messages:
    """``put`` of ``experiment._work``'s messages, into the channel (waited for, so none is lost)."""

    def __init__(self, channel: Any) -> None:
        self.channel = channel

    def put(self, message: tuple) -> None:
        ray.get(self.channel.put.remote(message))


class _Stop:
    """``is_set`` of ``experiment._work``'s stop event: the channel's flag, asked once per round."""

    def __init__(self, channel: Any) -> None:
        self.channel = channel

    def is_set(self) -> bool:
        return bool(ray.get(self.channel.is_set.remote()))


@ray.remote(num_cpus=1, max_retries=MAX_RETRIES)
def _train_stack(folder: str, episodes: int, names: list[str], task: int, channel: Any) -> list[dict] | None:
    """One stack of runs, each from its checkpoint (a rerun after a dead worker resumes there): the
    runs' evaluations, or None when stopped."""
    from sea_agent.ppo.policy import configure_torch_threads

    configure_torch_threads(1)  # as a local worker: one core per task, and the same floats
    main_thread = threading.current_thread() is threading.main_thread()
    # The parent turns Ctrl-C into the stop flag; a terminal's SIGINT must not interrupt a round here.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        messages = _Messages(channel)
        messages.put(("start", os.getpid(), (task, names)))
        return _work(Path(folder), episodes, names, messages, _Stop(channel))
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, old)


def _failure(task: int, names: list[str], exc: Exception) -> str:
    """What to print of a task that failed for good."""
    what = f"Ray task {task} ({', '.join(names)})"
    if isinstance(exc, ray.exceptions.RayTaskError):
        return f"{what} raised (not retried: it would fail alike): {exc}"
    if isinstance(exc, ray.exceptions.TaskCancelledError):
        return f"{what} cancelled (a second Ctrl-C); its runs keep their last periodic checkpoints"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{what} failed after {MAX_RETRIES} retries: {type(exc).__name__}: {first}"


def run_tasks(folder: Path, episodes: int, stacks: list[list[str]],
              progress: _Progress) -> tuple[list[dict[str, Any]], list[str], bool]:
    """Every stack as a Ray task until all have returned: their results, the errors of those that
    failed for good, and whether the tasks were told to stop (Ctrl-C, SIGTERM, or a failed task)."""
    requests = [0]  # the signal handler only counts: Ray is called from the loop, never from a handler

    def on_signal(_signum: int, _frame: Any) -> None:
        requests[0] += 1

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    results: list[dict[str, Any]] = []
    errors: list[str] = []
    starts: dict[int, int] = {}
    stopped, handled = False, 0
    try:
        channel = _channel()
        tasks = {_train_stack.remote(str(folder.resolve()), episodes, names, k, channel): (k, names)
                 for k, names in enumerate(stacks)}
        pending = list(tasks)
        while pending:
            ready, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_S)
            _relay(ray.get(channel.drain.remote()), progress, starts)
            for ref in ready:
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    errors.append(_failure(*tasks[ref], exc))
                    out = None
                if out is not None:
                    results.extend(out)
            if errors and not stopped:  # as with local workers: the others stop at a checkpoint
                channel.set_stop.remote()
                stopped = True
            if requests[0] > handled:
                handled = requests[0]
                if not stopped:
                    print("[experiment] stopping: every Ray task finishes its round and checkpoints its runs "
                          "(Ctrl-C again to cancel them; the last periodic checkpoints stay)", flush=True)
                    channel.set_stop.remote()
                    stopped = True
                if handled > 1:
                    for ref in pending:
                        ray.cancel(ref, force=True)
        _relay(ray.get(channel.drain.remote()), progress, starts)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return results, errors, stopped


def _relay(messages: list[tuple], progress: _Progress, starts: dict[int, int]) -> None:
    """The tasks' messages to the progress line; a task's second start is a rerun after its worker died."""
    for kind, _pid, payload in messages:
        if kind == "round":
            progress.round(payload)
        elif kind == "start":
            task, names = payload
            starts[task] = starts.get(task, 0) + 1
            if starts[task] > 1:
                print(f"[experiment] Ray task {task} ({', '.join(names)}) restarted (attempt {starts[task]}): "
                      "its runs resume from their last checkpoints", flush=True)
