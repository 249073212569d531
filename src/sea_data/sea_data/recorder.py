"""EpisodeRecorder: splits a stream of raw messages into one bag per episode (no ROS: the node feeds it)."""

from __future__ import annotations

import collections
import contextlib
import errno
import json
import queue
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.typesys.store import Typestore

from sea_data.cdr import header_stamp_ns, llc_seq_of, seq_after_header, stamp_first
from sea_data.format import (
    BAGS_SUBDIR,
    EPISODE_EVENT_TYPE,
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_END,
    EVENT_NAMES,
    EVENT_START,
    LLC_SEQ_EXTRAPOLATION,
    LLC_SEQ_PERIOD_NS,
    STREAM_TOPICS,
    SUMMARY_FIELDS,
    TICK_TOPIC,
    BagError,
    TopicSpec,
)
from sea_data.reader import BagInfo, list_bags
from sea_data.recorder_config import (
    WHOLE_KEPT,
    RecorderConfig,
    RecorderState,
    RecorderStats,
    TopicCounts,
    whole_key,
)
from sea_data.repair import REPAIR_IDLE_S, close_partial_bag, partial_custom_data
from sea_data.typestore import default_typestore
from sea_data.writer import CLOSED_KEY, EpisodeBagWriter

# ---- the recorder's bag logic (no ROS: fed raw messages by the node) --------------------------------


_Item = tuple[str, bytes, int]
# How long a restarted recorder waits for a partial bag's old writer to fall quiet before leaving it [s].
REPAIR_WAIT_S = 60.0

# Paused for low disk space: recording resumes once this much more than min_free_mb is free (so that
# it does not flap at the threshold) [MB].
RESUME_MARGIN_MB = 50.0
# An episode bag whose first force sample is later than this after the episode's START lacks its first
# ticks (the START is stamped with the first tick's stamp): a recorder restarted mid-episode got the
# START replayed, or a driver restarted just before and its first samples were sent before the recorder
# had matched its new writer (volatile: those never reach it; the trainer had them). It never counts as
# complete. Half a 100 Hz tick: one missing tick is caught (a fresh-clone CI soak learned an episode
# whose bag held 399 of its 400 ticks, with 100 ms here) [ns].
LATE_START_NS = 5_000_000
# A retired bag waits for its per-tick streams to pass its boundary at most this long, and for a tick
# stream that has fallen silent (a dead driver, a stalled clock) twice the grace [s].
PASSAGE_CAP_S = 60.0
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
        self.config = config
        self.typestore = typestore or default_typestore()
        self._on_report = on_report
        self._on_whole = on_whole
        # The newest whole episode bags (this recorder's and, after a restart, those found on disk).
        self._whole: collections.deque[str] = collections.deque(maxlen=WHOLE_KEPT)
        self._clock_ns = clock_ns
        self._queue: queue.Queue[_Item] = queue.Queue(maxsize=config.queue_size)
        self._counts = {topic: TopicCounts() for topic in config.topics}
        self._topics = dict(config.topics)
        self._stamped = {t: stamp_first(spec.msgtype, self.typestore) for t, spec in self._topics.items()}
        self._sequenced = {t: seq_after_header(spec.msgtype, self.typestore) for t, spec in self._topics.items()}
        # Tick stamps by llc_seq, learnt from the driver's force samples (the tick's own stamp).
        self._tick_stamps: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._state = RecorderState.WAITING
        self._error = ""
        self._bags_dir: Path | None = None
        self._pending: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._bag: EpisodeBagWriter | None = None
        self._bag_kind = ""
        self._bag_opened_mono = 0.0
        self._bag_episode: tuple[str, int] | None = None
        self._closing: list[_ClosingBag] = []  # retired bags in their grace period, oldest first
        # Per-tick streams: the newest route stamp each has brought, and when the tick topic last spoke.
        self._stream_newest_ns: dict[str, int] = {}
        self._tick_heard_mono = 0.0
        # Messages held for boundary_grace_s: (topic, data, stamp_ns, route_ns, arrival monotonic).
        self._delayed: collections.deque[tuple[str, bytes, int, int | None, float]] = collections.deque()
        self._bags_closed = 0
        self._last_episode: int | None = None
        self._between_seq = 0
        self._recorded_starts: set[tuple[str, int, int | None]] = set()
        self._replayed: tuple[str, int] | None = None
        self._last_disk_check = 0.0
        self._skip_to_boundary = False  # resumed after a pause: nothing is written until an episode event
        self._first_tick_ns: int | None = None  # of the episode bag in progress
        self._episode_start_ns: int | None = None
        # The episode in progress followed time with no bag open: (from this stamp, the END before it or 0;
        # the episode before it), for _open_late_between; None: a bag was open.
        self._gap: tuple[int, int | None] | None = None
        self._last_end_ns = 0
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._repairer: threading.Thread | None = None
        self.closed_bags: list[Path] = []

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
        return self._bags_dir

    def add_topic(self, topic: str, spec: TopicSpec) -> None:
        """Record one more topic (its type found later, by graph discovery)."""
        self._stamped[topic] = stamp_first(spec.msgtype, self.typestore)
        self._sequenced[topic] = seq_after_header(spec.msgtype, self.typestore)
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
        bag = self._bag
        return RecorderStats(
            state=self._state, error=self._error, current_bag=bag.path.name if bag else "",
            bags_closed=self._bags_closed, queue_depth=self._queue.qsize() + len(self._delayed),
            counts={t: TopicCounts(c.received, c.written, c.skipped, c.dropped)
                    for t, c in list(self._counts.items())},
            whole_episodes=tuple(self._whole),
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
                self._flush_delayed()
                self._close_retired(force=True)
                self._close("recorder stopped")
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
                self._count_drop(item[0])
            return
        counts = self._counts.get(item[0]) if item is not None else None
        written_before = counts.written if counts is not None else 0
        try:
            if item is not None:
                self._handle(*item)
            self._housekeeping()
        except Exception as exc:  # the recorder must never take the graph down
            # The message at hand is lost unless it was written before the failure.
            lost = item is not None and (counts is None or counts.written == written_before)
            self._fail(exc, item[0] if item is not None and lost else "")

    def _stamp(self, topic: str, data: bytes, recv_ns: int) -> int:
        if self.config.stamp_source == "header" and self._stamped.get(topic):
            stamp = header_stamp_ns(data)
            if stamp is not None:
                return stamp
        return recv_ns

    def _handle(self, topic: str, data: bytes, recv_ns: int) -> None:
        event = self._decode_event(data) if topic == EPISODE_TOPIC else None
        if self._bags_dir is None:
            if event is None:
                self._hold(topic, data, recv_ns)
                return
            run_id = _SAFE_NAME.sub("_", event.run_id).strip("._") or "unnamed"
            self._bind(self.config.runs_root / run_id / BAGS_SUBDIR)
            pending, self._pending = self._pending, collections.deque()
            for held in pending:
                self._write(held[0], held[1], self._stamp(*held), self._route(held[0], held[1]))
        if self._skip_to_boundary and event is not None and event.event in (EVENT_START, EVENT_END, EVENT_ABORT):
            # Back from a pause, the episode that was cut is not recorded further (its bag is closed,
            # incomplete): what is stamped before the next episode event is dropped (_write); a START
            # opens the next bag, after an END or ABORT messages go to between bags again.
            self._flush_delayed_before(header_stamp_ns(data))
            self._skip_to_boundary = False
            if event.event != EVENT_START:
                self._count_drop(topic)
                return
        stamp_ns = self._stamp(topic, data, recv_ns)
        if event is not None and self._on_event(event, data, stamp_ns):
            return
        if self.config.boundary_grace_s <= 0:
            self._write(topic, data, stamp_ns)
            return
        # Held for the grace period: an episode event that arrives meanwhile, stamped before this
        # message, moves it to the bag after the boundary (see _flush_delayed).
        route_ns = self._route(topic, data)
        self._delayed.append((topic, data, stamp_ns, route_ns, time.monotonic()))
        if route_ns is not None and topic in STREAM_TOPICS:
            self._note_stream(topic, route_ns)

    def _note_stream(self, topic: str, route_ns: int) -> None:
        """A per-tick stream brought a message of the tick route_ns: bags it passed stop waiting for it."""
        now = time.monotonic()
        # The latest, not the largest: one writer delivers in order, and stamps that jump back (an LLC
        # restart on the wall clock) are the stream's time from then on.
        self._stream_newest_ns[topic] = route_ns
        if topic == TICK_TOPIC:
            self._tick_heard_mono = now
        for retired in self._closing:
            if topic in retired.waiting and route_ns >= retired.boundary_ns:
                retired.waiting.discard(topic)
                if topic == TICK_TOPIC:
                    retired.tick_passed_mono = now

    def _route(self, topic: str, data: bytes) -> int | None:
        """The stamp that decides which side of an episode boundary a message is on.

        The stamp of the tick a message belongs to: its header stamp, except for messages that
        answer a tick (CurrentCommand is stamped when it was made): the stamp of the tick whose
        llc_seq they carry.
        """
        if not self._stamped.get(topic):
            return None
        stamp = header_stamp_ns(data)
        if self._sequenced.get(topic):
            seq = llc_seq_of(data)
            if seq:
                if topic == TICK_TOPIC:
                    if stamp is not None:
                        self._tick_stamps[seq] = stamp
                        if len(self._tick_stamps) > 4096:
                            self._tick_stamps.popitem(last=False)
                else:
                    known = self._tick_stamps.get(seq)
                    if known is not None:
                        return known
                    # The answer came before its tick's /sea/force (the executor takes ready
                    # topics in any order): the LLC counts 400 sequence numbers a second, so a
                    # nearby tick's stamp follows from the newest tick seen. A far one (an LLC
                    # restart, a stray command) is placed by its own stamp.
                    if self._tick_stamps:
                        ref_seq, ref_stamp = next(reversed(self._tick_stamps.items()))
                        if abs(seq - ref_seq) <= LLC_SEQ_EXTRAPOLATION:
                            return ref_stamp + (seq - ref_seq) * LLC_SEQ_PERIOD_NS
        return stamp

    def _flush_delayed(self, due_only: bool = False) -> None:
        """Write held messages in arrival order: all, or those held for the grace period."""
        deadline = time.monotonic() - self.config.boundary_grace_s
        while self._delayed and (not due_only or self._delayed[0][4] <= deadline):
            topic, data, stamp_ns, route_ns, _ = self._delayed[0]
            self._write(topic, data, stamp_ns, route_ns)
            self._delayed.popleft()  # only once written: a failed write is counted as dropped

    def _flush_delayed_before(self, boundary_ns: int | None) -> None:
        """At a boundary: write the held messages that belong before it (stamped earlier, or unstamped:
        they arrived before the event); those stamped at or after it stay held for the next bag."""
        keep: collections.deque[tuple[str, bytes, int, int | None, float]] = collections.deque()
        try:
            while self._delayed:
                item = self._delayed[0]
                if boundary_ns is None or item[3] is None or item[3] < boundary_ns:
                    self._write(item[0], item[1], item[2], item[3])
                else:
                    keep.append(item)
                self._delayed.popleft()
        finally:
            keep.extend(self._delayed)
            self._delayed = keep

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
        self._bags_dir = bags_dir
        self._between_seq = self._next_between_seq()
        found = list_bags(bags_dir)
        self._recorded_starts = self._scan_recorded_starts(found)
        self._report("info", f"recording to {bags_dir}")
        # Bags a killed recorder left open are closed in place, beside the recording (sea_data.repair).
        partial = [i.path for i in found if i.custom_data.get(CLOSED_KEY) == "false"]
        if partial:
            self._repairer = threading.Thread(target=self._repair, args=(partial,), name="bag-repair", daemon=True)
            self._repairer.start()

    def _repair(self, paths: list[Path]) -> None:
        """Close each partial bag once its old writer has been quiet for REPAIR_IDLE_S (repair thread)."""
        for path in paths:
            deadline = time.monotonic() + REPAIR_WAIT_S
            while True:
                try:
                    kept = close_partial_bag(path, typestore=self.typestore, reason="closed by a restarted recorder")
                except BagError as exc:
                    self._report("warn", f"{path.name} left partial: {exc}")
                    break
                if kept is not None:
                    self._report("info", f"{path.name}: closed the bag a killed recorder left open "
                                         f"({kept} messages kept)")
                    break
                if partial_custom_data(path) is None or time.monotonic() > deadline:
                    break  # closed meanwhile, or a writer that stays alive: not ours to touch
                time.sleep(REPAIR_IDLE_S / 3)

    def _write(self, topic: str, data: bytes, stamp_ns: int, route_ns: int | None = None) -> None:
        counts = self._counts[topic]
        spec = self._topics.get(topic)
        if route_ns is not None:
            # Stamped before a boundary that has passed: it belongs to the bag before it.
            for retired in self._closing:
                if route_ns < retired.boundary_ns:
                    retired.bag.write_raw(topic, stamp_ns, data, spec.msgtype if spec else None)
                    counts.written += 1
                    return
        if (route_ns is not None and topic != EPISODE_TOPIC and self._bag is not None
                and self._bag_kind == "episode" and self._episode_start_ns and route_ns < self._episode_start_ns):
            # Data stamped before this episode began, later than the grace kept the bag before it open (a
            # busy or restarted recorder): in no bag, lost (episode events are the run's record, whatever
            # their stamp). Unless no bag was open then: between-time, skipped if not recorded (as in time),
            # else in a between bag of its own, opened now and closed with the grace.
            if self._gap is not None and route_ns >= self._gap[0]:
                if not self.config.record_between:
                    counts.skipped += 1
                else:
                    self._open_late_between(topic, data, stamp_ns, self._gap[1])
                return
            counts.dropped += 1
            return
        if self._bag is None:
            if self._skip_to_boundary:
                counts.dropped += 1
                return
            if not self.config.record_between:
                counts.skipped += 1
                return
            self._open_between()
        assert self._bag is not None
        self._bag.write_raw(topic, stamp_ns, data, spec.msgtype if spec else None)
        counts.written += 1
        if topic == TICK_TOPIC and self._first_tick_ns is None and self._bag_kind == "episode":
            self._first_tick_ns = stamp_ns
        if self._state is RecorderState.WAITING:
            self._state = RecorderState.RECORDING

    def _decode_event(self, data: bytes) -> Any | None:
        try:
            return self.typestore.deserialize_cdr(data, EPISODE_EVENT_TYPE)
        except Exception as exc:  # a malformed event is recorded, not obeyed
            self._report("warn", f"undecodable EpisodeEvent ({len(data)} bytes) written as is: {exc}")
            return None

    def _on_event(self, event: Any, data: bytes, stamp_ns: int) -> bool:
        """Act on an episode event; returns True if it was consumed (written here or ignored)."""
        key = (event.run_id, int(event.episode))
        event_ns = header_stamp_ns(data)
        if event.event == EVENT_START:
            if (event.run_id, int(event.episode), event_ns) in self._recorded_starts:
                # Replayed by EVENT_QOS's transient-local history after a recorder restart:
                # that episode's bag is complete on disk already.
                self._replayed = key
                self._report("info", f"episode {event.episode} of {event.run_id!r} is recorded already; "
                                     "ignoring its replayed events")
                return True
            self._replayed = None
            self._flush_delayed_before(event_ns)
            gap = (self._last_end_ns, self._last_episode) if self._bag is None else None
            self._retire("next episode started" if self._bag_kind == "episode" else "episode started", event_ns)
            self._open_episode(event, event_ns)
            self._gap = gap
            self._write(EPISODE_TOPIC, data, stamp_ns)
            return True
        if self._replayed == key:
            if event.event in (EVENT_END, EVENT_ABORT):
                self._replayed = None
            return True
        ends = event.event in (EVENT_END, EVENT_ABORT)
        if ends and self._bag_kind == "episode" and self._bag_episode == key:
            self._write(EPISODE_TOPIC, data, stamp_ns)
            self._flush_delayed_before(event_ns)
            self._finish_episode(event, event_ns)
            return True
        return False

    def _episode_metadata(self, event: Any, start_ns: int | None) -> dict[str, str]:
        return {
            **self.config.base_metadata,
            "kind": "episode",
            "run_id": event.run_id,
            "episode": str(event.episode),
            "trajectory": event.trajectory,
            "frequency_hz": repr(float(event.frequency_hz)),
            "seed": str(event.seed),
            "policy_version": str(event.policy_version),
            "used_for_learning": str(bool(event.used_for_learning)).lower(),
            "start_stamp_ns": str(start_ns or 0),
            "complete": "false",
        }

    def _open_episode(self, event: Any, start_ns: int | None) -> None:
        name = self._free_name(f"episode_{int(event.episode):05d}")
        self._open_bag(name, "episode", self._episode_metadata(event, start_ns))
        self._bag_episode = (event.run_id, int(event.episode))
        self._last_episode = int(event.episode)
        self._first_tick_ns, self._episode_start_ns = None, start_ns

    def _open_between(self) -> None:
        name = self._free_name(f"between_{self._between_seq:05d}")
        self._between_seq += 1
        after = "" if self._last_episode is None else str(self._last_episode)
        self._open_bag(name, "between", {**self.config.base_metadata, "kind": "between",
                                         "after_episode": after, "complete": "false"})
        self._bag_episode = None

    def _open_late_between(self, topic: str, data: bytes, stamp_ns: int, before: int | None) -> None:
        """The between bag before the episode in progress, for a message stamped before its START that came
        after it; retired at once, bounded by the START: later data of that time finds it in the grace."""
        episode_bag = (self._bag, self._bag_kind, self._bag_episode, self._bag_opened_mono)
        last, self._last_episode = self._last_episode, before  # after the episode before this one
        try:
            self._open_between()
            self._write(topic, data, stamp_ns)
            self._retire("episode started", self._episode_start_ns)
        finally:
            self._last_episode = last
            self._bag, self._bag_kind, self._bag_episode, self._bag_opened_mono = episode_bag
        self._gap = None  # that time has its bag now

    def _open_bag(self, name: str, kind: str, metadata: dict[str, str]) -> None:
        assert self._bags_dir is not None
        self._check_disk(force=True)
        if self._state in (RecorderState.FAILED, RecorderState.PAUSED):
            raise _StoppedError
        if self.config.run_metadata is not None:
            try:
                metadata = {**metadata, **self.config.run_metadata(self._bags_dir.parent)}
            except Exception as exc:  # provenance is worth a warning, never the episode's bag
                self._report("warn", f"run metadata not read from {self._bags_dir.parent}: {exc}")
        bag = EpisodeBagWriter(self._bags_dir / name, typestore=self.typestore, topics=self._topics,
                               custom_data=metadata, compression=self.config.compression)
        bag.open()
        self._bag, self._bag_kind, self._bag_opened_mono = bag, kind, time.monotonic()

    def _finish_episode(self, event: Any, end_ns: int | None) -> None:
        assert self._bag is not None
        summary = {name: _plain(getattr(event, name)) for name in SUMMARY_FIELDS}
        self._bag.set_custom_data("end_event", EVENT_NAMES.get(event.event, str(event.event)))
        # The END event carries the final word on learning (a START cannot know how it ends).
        self._bag.set_custom_data("used_for_learning", str(bool(event.used_for_learning)).lower())
        self._bag.set_custom_data("end_reason", event.end_reason)
        self._bag.set_custom_data("summary", json.dumps(summary, sort_keys=True))
        first, start = self._first_tick_ns, self._episode_start_ns
        if start and (first is None or first - start > LATE_START_NS):
            # Its beginning is in no bag of ours (the START was replayed to a restarted recorder).
            self._bag.set_custom_data("begun_late", "true")
            self._report("warn", f"{self._bag.path.name}: recorded from "
                                 f"{(first - start) / 1e9 if first else float('nan'):.2f} s after the episode's "
                                 "start only (the recorder started late, or missed the first ticks of a "
                                 "restarted driver): not complete")
            whole = None
        else:
            whole = whole_key(event.run_id, int(event.episode), start)
        self._retire(f"episode {EVENT_NAMES.get(event.event)}", end_ns, whole)
        self._last_end_ns = end_ns or 0

    def _mark_whole(self, bag: EpisodeBagWriter, key: str) -> None:
        bag.set_custom_data("complete", "true")
        # On disk now, messages and metadata: a kill within the boundary grace leaves it whole to END.
        bag.flush()
        self._note_whole(key)

    def _retire(self, why: str, boundary_ns: int | None, whole: str | None = None) -> None:
        """End the current bag at a boundary: closed once its streams passed it and the grace ran out, or
        now if unstamped. whole: the key to name it by (on_whole) once it holds every tick before the
        boundary."""
        if self._bag is None:
            return
        if boundary_ns is None or self.config.boundary_grace_s <= 0:
            if whole is not None:
                self._mark_whole(self._bag, whole)
            self._close(why)
            return
        waiting = {t for t in STREAM_TOPICS
                   if self._bag.counts.get(t) and self._stream_newest_ns.get(t, -1) < boundary_ns}
        now = time.monotonic()
        passed = None if TICK_TOPIC in waiting else now
        self._closing.append(_ClosingBag(self._bag, self._bag_kind, why, boundary_ns, now, whole, waiting, passed))
        self._closing.sort(key=lambda c: c.boundary_ns)
        self._bag, self._bag_kind, self._bag_episode = None, "", None

    def _close_retired(self, force: bool) -> None:
        now = time.monotonic()
        grace = 2 * self.config.boundary_grace_s + 0.05  # a late message is held one grace before it is written
        for retired in list(self._closing):
            if retired.deadline_mono is None:
                passed = not retired.waiting or (
                    retired.tick_passed_mono is not None and now - retired.tick_passed_mono >= grace)
                silent = now - max(retired.retired_mono, self._tick_heard_mono) >= grace
                capped = now - retired.retired_mono >= PASSAGE_CAP_S
                if not (force or passed or silent or capped):
                    continue
                # Every tick before the boundary is in: write those still held, then name the bag.
                self._flush_delayed_before(retired.boundary_ns)
                if retired.whole is not None:
                    if capped and not (passed or silent):
                        retired.bag.set_custom_data("incomplete_reason", "the recorder's tick stream did not reach "
                                                    f"the END within {PASSAGE_CAP_S:g} s")
                        self._report("warn", f"{retired.bag.path.name}: not named whole (the tick stream did not "
                                             f"reach its END within {PASSAGE_CAP_S:g} s)")
                    else:
                        self._mark_whole(retired.bag, retired.whole)
                # Passed: open a grace longer for late messages of other topics; silent or capped: waited already.
                retired.deadline_mono = now + grace if passed else now
            if force or retired.deadline_mono <= now:
                self._closing.remove(retired)
                self._finalize(retired.bag, retired.kind, retired.why)

    def _close(self, why: str) -> None:
        bag, self._bag = self._bag, None
        kind, self._bag_kind, self._bag_episode = self._bag_kind, "", None
        if bag is not None:
            self._finalize(bag, kind, why)

    def _finalize(self, bag: EpisodeBagWriter, kind: str, why: str) -> None:
        bag.set_custom_data("closed_by", why)
        bag.set_custom_data("recorded_counts", json.dumps(bag.counts, sort_keys=True))
        try:
            bag.close()
        except BaseException:
            bag.abort()
            raise
        self._bags_closed += 1
        self.closed_bags.append(bag.path)
        if kind == "episode" and bag.custom_data.get("complete") != "true" and "begun_late" not in bag.custom_data:
            self._report("warn", f"{bag.path.name} closed without an END event ({why})")

    def _housekeeping(self) -> None:
        if self._delayed:
            self._flush_delayed(due_only=True)
        if self._closing:
            self._close_retired(force=False)
        # A stream that pauses (a stalled graph) leaves nothing in memory for longer than the flush period.
        for bag in (self._bag, *(c.bag for c in self._closing)):
            if bag is not None:
                bag.flush_if_due()
        if (self._bag is not None and self._bag_kind == "between"
                and time.monotonic() - self._bag_opened_mono > self.config.between_split_s):
            self._close("split")
        self._check_disk(force=False)

    def _check_disk(self, force: bool) -> None:
        now = time.monotonic()
        if self._bags_dir is None or (not force and now - self._last_disk_check < 1.0):
            return
        self._last_disk_check = now
        free_mb = shutil.disk_usage(self._bags_dir).free / 1e6
        if self._state is RecorderState.PAUSED:
            resume_mb = self.config.min_free_mb + RESUME_MARGIN_MB
            if free_mb >= resume_mb:
                self._state, self._error = RecorderState.WAITING, ""
                self._skip_to_boundary = True
                self._report("info", f"disk space back: {free_mb:.0f} MB free under {self._bags_dir}; "
                                     "recording resumes at the next episode boundary")
            return
        if free_mb < self.config.min_free_mb:
            # Close while there is still room for the summary: the bag in progress stays readable.
            message = (f"disk almost full: {free_mb:.0f} MB free under {self._bags_dir} "
                       f"(min_free_mb {self.config.min_free_mb:g}); recording paused until "
                       f"{self.config.min_free_mb + RESUME_MARGIN_MB:g} MB are free")
            self._state, self._error = RecorderState.PAUSED, message
            for topic, *_ in self._delayed:
                self._count_drop(topic)
            self._delayed.clear()
            with contextlib.suppress(Exception):
                self._close_retired(force=True)
            with contextlib.suppress(Exception):
                self._close("disk almost full")
            self._report("error", message)

    def _fail(self, exc: BaseException, topic: str) -> None:
        if isinstance(exc, _StoppedError):
            self._count_drop(topic)
            return
        where = self._bags_dir or self.config.runs_root
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            message = f"disk full while writing under {where}; recording stopped: {exc}"
        elif isinstance(exc, OSError):
            message = f"disk error while writing under {where}; recording stopped: {exc}"
        else:
            message = f"recording stopped after an internal error: {type(exc).__name__}: {exc}"
        self._state, self._error = RecorderState.FAILED, message
        for held_topic, *_ in self._delayed:
            self._count_drop(held_topic)
        self._delayed.clear()
        bags = [c.bag for c in self._closing] + ([self._bag] if self._bag is not None else [])
        self._closing, self._bag, self._bag_kind = [], None, ""
        for bag in bags:
            try:
                bag.close()  # may still work (when opening the next bag failed, say)
                self._bags_closed += 1
                self.closed_bags.append(bag.path)
            except Exception:  # the disk is gone; leave the file as it is
                bag.abort()
        self._count_drop(topic)
        self._report("error", message)

    def _count_drop(self, topic: str) -> None:
        if topic and topic in self._counts:
            self._counts[topic].dropped += 1

    def _note_whole(self, key: str) -> None:
        self._whole.append(key)
        if self._on_whole is not None:
            with contextlib.suppress(Exception):  # a failing publisher must not stop the writer
                self._on_whole(key)

    def _free_name(self, name: str) -> str:
        assert self._bags_dir is not None
        if not (self._bags_dir / name).exists():
            return name
        k = 1
        while (self._bags_dir / f"{name}_{k}").exists():
            k += 1
        return f"{name}_{k}"

    def _next_between_seq(self) -> int:
        assert self._bags_dir is not None
        seqs = [int(m.group(1)) for p in self._bags_dir.glob("between_*")
                if (m := re.match(r"between_(\d+)", p.name))]
        return max(seqs, default=-1) + 1

    def _scan_recorded_starts(self, found: list[BagInfo]) -> set[tuple[str, int, int | None]]:
        """(run_id, episode, START stamp) of the whole episode bags among those found on disk."""
        starts: set[tuple[str, int, int | None]] = set()
        for info in found:
            data = info.custom_data
            # Whole to its END, closed or not (a recorder killed in the boundary grace flushed it at END).
            if data.get("kind") == "episode" and data.get("complete") == "true":
                stamp = int(data.get("start_stamp_ns", "0")) or None
                starts.add((data.get("run_id", ""), int(data.get("episode", "-1")), stamp))
                # Confirmed again after a restart: the trainer may still wait for this bag.
                self._whole.append(whole_key(data.get("run_id", ""), int(data.get("episode", "-1")), stamp))
        return starts


@dataclass
class _ClosingBag:
    """A bag past its episode boundary, still taking late messages stamped before it."""

    bag: EpisodeBagWriter
    kind: str
    why: str
    boundary_ns: int
    retired_mono: float
    whole: str | None  # the key it is named by once its ticks are in (an episode bag ended whole)
    waiting: set[str]  # per-tick streams it holds that have not yet brought a message past the boundary
    tick_passed_mono: float | None  # when the tick topic passed the boundary
    deadline_mono: float | None = None  # closed then; set once its ticks are in


class _StoppedError(Exception):
    """Internal: recording is stopped; the message at hand is dropped."""




def _plain(value: Any) -> Any:
    if isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None  # JSON has no NaN
    return str(value)
