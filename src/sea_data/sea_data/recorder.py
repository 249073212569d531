"""EpisodeRecorder: splits a stream of raw messages into one bag per episode (no ROS: the node feeds it).

The recorder takes messages on any thread and writes them on a thread of its own, with collaborators for
the rest: which bag a message goes to (sea_data.boundary), the bag in progress and its closing
(sea_data.episode_bags), bag names (sea_data.bag_names) and free disk space (sea_data.disk_guard).
"""

from __future__ import annotations

import collections
import contextlib
import queue
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rosbags.typesys.store import Typestore

from sea_data.boundary import BoundaryRouter, RouteStamps, count_drop, whole_episodes_on_disk
from sea_data.disk_guard import DiskGuard, failure_message
from sea_data.episode_bags import EpisodeBags
from sea_data.format import BAGS_SUBDIR, EPISODE_EVENT_TYPE, EPISODE_TOPIC, BagError, TopicSpec
from sea_data.reader import list_bags
from sea_data.recorder_config import RecorderConfig, RecorderState, RecorderStats, TopicCounts, whole_key
from sea_data.repair import REPAIR_IDLE_S, close_partial_bag, partial_custom_data, remove_unopened_bags
from sea_data.typestore import default_typestore
from sea_data.writer import CLOSED_KEY

_Item = tuple[str, bytes, int]
# How long a restarted recorder waits for a partial bag's old writer to fall quiet before leaving it [s].
REPAIR_WAIT_S = 60.0
_STOP: _Item = ("", b"", -1)
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


class EpisodeRecorder:
    """Splits a stream of raw messages into one bag per episode, writing on a thread of its own.

    The ROS callbacks only call put() (a non-blocking queue append). The writer thread
    opens `episode_<NNNNN>` on EpisodeEvent START and closes it on END or ABORT; the
    START and END events are the first and last messages of their bag. Messages outside an
    episode go to `between_<NNNNN>` bags (split every between_split_s of wall time) unless
    record_between is off. A bag is closed (summary and metadata.yaml written, flushed) as
    soon as its episode ends, so a SIGKILL loses at most the bag in progress. A disk error
    stops recording (reported once through on_report); low free space pauses it: the bag in
    progress is closed (readable, incomplete), and recording resumes at the next episode
    boundary once the space is back. Nothing here raises into the caller.

    Without a bags_dir, messages wait in memory (at most pending_limit, oldest skipped
    first) until the first EpisodeEvent names the run; they then go to a between bag there.

    Args:
        config: where and how to write.
        typestore: types of the topics; default: default_typestore().
        on_report: called as on_report(level, message) with level "info", "warn" or "error",
            from the writer thread.
        on_whole: called as on_whole(key) from the writer thread once an episode's bag is whole on
            disk to its END (see whole_key): the trainer learns an episode only then. That is once
            every per-tick stream the bag holds (STREAM_TOPICS) has brought a message stamped at or
            after the END, not at the END event: a busy recorder may take the event seconds before
            the episode's last ticks.
        clock_ns: receive-time source for stamp_source "receive" and for missing stamps.
    """

    def __init__(self, config: RecorderConfig, *, typestore: Typestore | None = None,
                 on_report: Callable[[str, str], None] | None = None,
                 on_whole: Callable[[str], None] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        if config.stamp_source not in ("header", "receive"):
            raise BagError(f"stamp_source must be 'header' or 'receive', got {config.stamp_source!r}")
        if config.compression not in ("zstd", "none"):
            raise BagError(f"compression must be 'zstd' or 'none', got {config.compression!r}")
        self.config = config  # replaced whole while running (the node's runtime parameters); read on each use
        self.typestore = typestore or default_typestore()
        self._on_report = on_report
        self._clock_ns = clock_ns
        self._queue: queue.Queue[_Item] = queue.Queue(maxsize=config.queue_size)
        self._counts = {topic: TopicCounts() for topic in config.topics}
        self._topics = dict(config.topics)
        self._state = RecorderState.WAITING
        self._error = ""
        self._pending: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._routes = RouteStamps(self.typestore, self._topics)
        self._bags = EpisodeBags(lambda: self.config, self.typestore, self._topics, before_open=self._before_open,
                                 report=self._report, on_whole=on_whole)
        self._router = BoundaryRouter(lambda: self.config, self._bags, self._routes, self._counts, self._topics,
                                      report=self._report, on_written=self._written)
        self._disk = DiskGuard()
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._repairer: threading.Thread | None = None

    def _report(self, level: str, message: str) -> None:
        if self._on_report is None:
            return
        # A failing log sink (the node shutting down) must not stop the writer.
        with contextlib.suppress(Exception):
            self._on_report(level, message)

    # -- called from any thread -------------------------------------------------------

    @property
    def bags_dir(self) -> Path | None:
        """Where bags are written (None until the run folder is known)."""
        return self._bags.bags_dir

    @property
    def closed_bags(self) -> list[Path]:
        """The bags closed so far, in the order they were closed."""
        return self._bags.closed_bags

    def add_topic(self, topic: str, spec: TopicSpec) -> None:
        """Record one more topic (its type found later, by graph discovery)."""
        self._routes.add_topic(topic, spec)
        self._counts.setdefault(topic, TopicCounts())
        self._topics[topic] = spec  # read by the writer thread; a dict store is atomic

    def start(self) -> None:
        """Start the writer thread (and create the bags folder, if known)."""
        if self.config.bags_dir is not None:
            self._bind(self.config.bags_dir)
        self._thread.start()

    def put(self, topic: str, data: bytes, recv_ns: int | None = None) -> bool:
        """Hand over one raw message; never blocks. Returns False if it was dropped."""
        counts = self._counts.get(topic)
        if counts is None:
            counts = self._counts.setdefault(topic, TopicCounts())
        counts.received += 1
        if self._state in (RecorderState.FAILED, RecorderState.STOPPED):
            counts.dropped += 1
            return False
        try:
            self._queue.put_nowait((topic, data, self._clock_ns() if recv_ns is None else recv_ns))
        except queue.Full:
            counts.dropped += 1
            return False
        return True

    def stop(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, close the bag in progress and end the writer thread."""
        if self._thread.is_alive():
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    self._queue.put(_STOP, timeout=0.1)
                    break
                except queue.Full:
                    if time.monotonic() > deadline:
                        break
            self._thread.join(max(0.0, deadline - time.monotonic()))
            if self._thread.is_alive():
                self._report("error", f"writer thread did not finish within {timeout_s} s; bag left open")
        if self._state is not RecorderState.FAILED:
            self._state = RecorderState.STOPPED

    def stats(self) -> RecorderStats:
        """A snapshot of state and counts (copied, safe to read from another thread)."""
        bag = self._bags.current
        return RecorderStats(
            state=self._state, error=self._error, current_bag=bag.path.name if bag else "",
            bags_closed=self._bags.closed, queue_depth=self._queue.qsize() + self._router.held,
            counts={t: TopicCounts(c.received, c.written, c.skipped, c.dropped)
                    for t, c in list(self._counts.items())},
            whole_episodes=tuple(self._bags.whole), never_whole_episodes=tuple(self._bags.never_whole),
        )

    # -- writer thread ------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            try:
                item: _Item | None = self._queue.get(timeout=0.1)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            self._step(item)
        # Messages put after the stop marker (the node still spinning down) are written too.
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP:
                self._step(item)
        if self._state is not RecorderState.FAILED:
            try:
                self._flush_pending_unbound()
                self._router.flush_delayed()
                self._router.close_retired(force=True)
                self._bags.close("recorder stopped")
            except Exception as exc:
                self._fail(exc, "")

    def _step(self, item: _Item | None) -> None:
        if self._state is RecorderState.PAUSED:
            try:
                self._check_disk(force=False)
            except Exception as exc:
                self._fail(exc, item[0] if item is not None else "")
                return
        if self._state in (RecorderState.FAILED, RecorderState.STOPPED, RecorderState.PAUSED):
            if item is not None:
                count_drop(self._counts, item[0])
            return
        counts = self._counts.get(item[0]) if item is not None else None
        written_before = counts.written if counts is not None else 0
        try:
            if item is not None:
                self._handle(*item)
            self._router.housekeeping()
            self._check_disk(force=False)
        except Exception as exc:  # the recorder must never take the graph down
            # The message at hand is lost unless it was written before the failure.
            lost = item is not None and (counts is None or counts.written == written_before)
            self._fail(exc, item[0] if item is not None and lost else "")

    def _handle(self, topic: str, data: bytes, recv_ns: int) -> None:
        event = self._decode_event(data) if topic == EPISODE_TOPIC else None
        if self.bags_dir is None:
            if event is None:
                self._hold(topic, data, recv_ns)
                return
            run_id = _SAFE_NAME.sub("_", event.run_id).strip("._") or "unnamed"
            self._bind(self.config.runs_root / run_id / BAGS_SUBDIR)
            pending, self._pending = self._pending, collections.deque()
            self._router.take_held(pending)
        self._router.take(topic, data, recv_ns, event)

    def _decode_event(self, data: bytes) -> Any | None:
        try:
            return self.typestore.deserialize_cdr(data, EPISODE_EVENT_TYPE)
        except Exception as exc:  # a malformed event is recorded, not obeyed
            self._report("warn", f"undecodable EpisodeEvent ({len(data)} bytes) written as is: {exc}")
            return None

    def _written(self) -> None:
        if self._state is RecorderState.WAITING:
            self._state = RecorderState.RECORDING

    # -- the run folder -------------------------------------------------------------------

    def _hold(self, topic: str, data: bytes, recv_ns: int) -> None:
        if len(self._pending) >= self.config.pending_limit:
            old_topic = self._pending.popleft()[0]
            self._counts[old_topic].skipped += 1
        self._pending.append((topic, data, recv_ns))

    def _flush_pending_unbound(self) -> None:
        # Stopped before any episode named the run: nowhere to write what was held.
        for topic, _, _ in self._pending:
            self._counts[topic].skipped += 1
        if self._pending:
            self._report("warn", f"{len(self._pending)} messages not recorded: no EpisodeEvent named the run "
                                 "folder (set the run_dir parameter)")
        self._pending.clear()

    def _bind(self, bags_dir: Path) -> None:
        bags_dir.mkdir(parents=True, exist_ok=True)
        self._bags.bind(bags_dir)
        found = list_bags(bags_dir)
        on_disk = whole_episodes_on_disk(found)
        self._router.recorded_starts = set(on_disk)
        # Confirmed again after a restart: the trainer may still wait for these bags.
        self._bags.whole.extend(whole_key(*episode) for episode in on_disk)
        self._report("info", f"recording to {bags_dir}")
        # Bags a killed recorder left open are closed in place, beside the recording (sea_data.repair);
        # one it was killed opening, which holds no message, is removed.
        partial = [i.path for i in found if i.custom_data.get(CLOSED_KEY) == "false"]
        self._repairer = threading.Thread(target=_repair, args=(bags_dir, partial, self.typestore, self._report),
                                          name="bag-repair", daemon=True)
        self._repairer.start()

    # -- a full disk, a failed write ----------------------------------------------------------

    def _before_open(self) -> None:
        """Before a bag opens: it does not while the disk is almost full (then it pauses recording)."""
        self._check_disk(force=True)
        if self._state in (RecorderState.FAILED, RecorderState.PAUSED):
            raise _StoppedError

    def _check_disk(self, force: bool) -> None:
        change = self._disk.check(self.bags_dir, self.config.min_free_mb,
                                  paused=self._state is RecorderState.PAUSED, force=force)
        if change is None:
            return
        if not change.pause:
            self._state, self._error = RecorderState.WAITING, ""
            self._router.skip_to_boundary = True
            self._report("info", change.message)
            return
        # Close while there is still room for the summary: the bag in progress stays readable.
        self._state, self._error = RecorderState.PAUSED, change.message
        self._router.drop_held()
        with contextlib.suppress(Exception):
            self._router.close_retired(force=True)
        with contextlib.suppress(Exception):
            self._bags.close("disk almost full")
        self._report("error", change.message)

    def _fail(self, exc: BaseException, topic: str) -> None:
        if isinstance(exc, _StoppedError):
            count_drop(self._counts, topic)
            return
        message = failure_message(exc, self.bags_dir or self.config.runs_root)
        self._state, self._error = RecorderState.FAILED, message
        self._router.drop_held()
        self._bags.close_after_failure(self._router.take_retired())
        count_drop(self._counts, topic)
        self._report("error", message)


class _StoppedError(Exception):
    """Internal: recording is stopped; the message at hand is dropped."""


def _repair(bags_dir: Path, paths: list[Path], typestore: Typestore, report: Callable[[str, str], None]) -> None:
    """Close each partial bag once its old writer has been quiet for REPAIR_IDLE_S, and remove the
    folders of bags a killed writer did not finish opening (repair thread)."""
    started = time.monotonic()
    for path in paths:
        deadline = time.monotonic() + REPAIR_WAIT_S
        while True:
            try:
                kept = close_partial_bag(path, typestore=typestore, reason="closed by a restarted recorder")
            except BagError as exc:
                report("warn", f"{path.name} left partial: {exc}")
                break
            if kept is not None:
                report("info", f"{path.name}: closed the bag a killed recorder left open ({kept} messages kept)")
                break
            if partial_custom_data(path) is None or time.monotonic() > deadline:
                break  # closed meanwhile, or a writer that stays alive: not ours to touch
            time.sleep(REPAIR_IDLE_S / 3)
    # Past the idle time, a folder the old writer was opening in its last moments is quiet.
    time.sleep(max(0.0, REPAIR_IDLE_S - (time.monotonic() - started)))
    for name in remove_unopened_bags(bags_dir):
        report("info", f"{name}: removed the folder of a bag a killed recorder was opening (no messages in it)")
