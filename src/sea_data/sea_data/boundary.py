"""Boundary routing: which bag each message goes to as episode events arrive (the recorder's writer thread).

An EpisodeEvent START opens its episode's bag and an END or ABORT ends it; a message belongs to the bag of
the time its tick was stamped (its route stamp, RouteStamps), not of when it arrived. So a bag past its
boundary is retired rather than closed: it stays open for the boundary grace, until its per-tick streams
have passed the boundary, and messages are held for the grace before they are written, so that an event
arriving meanwhile still moves them to the bag after it.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rosbags.typesys.store import Typestore

from sea_data.cdr import header_stamp_ns, llc_seq_of, seq_after_header, stamp_first
from sea_data.episode_bags import EpisodeBags
from sea_data.format import (
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_END,
    EVENT_NAMES,
    EVENT_START,
    LLC_SEQ_EXTRAPOLATION,
    LLC_SEQ_PERIOD_NS,
    STREAM_TOPICS,
    TICK_TOPIC,
    TopicSpec,
)
from sea_data.reader import BagInfo
from sea_data.recorder_config import RecorderConfig, TopicCounts
from sea_data.writer import EpisodeBagWriter

# A retired bag waits for its per-tick streams to pass its boundary at most this long, and for a tick
# stream that has fallen silent (a dead driver, a stalled clock) twice the grace [s].
PASSAGE_CAP_S = 60.0
# Tick stamps remembered by llc_seq, for the messages that answer a tick.
TICK_STAMPS_KEPT = 4096

# A message held for the boundary grace: (topic, data, stamp_ns, route_ns, arrival monotonic).
_Held = tuple[str, bytes, int, int | None, float]


class RouteStamps:
    """Each message's bag timestamp and its route stamp: the stamp that decides which side of an episode
    boundary it is on.

    The route stamp is the stamp of the tick a message belongs to: its header stamp, except for messages
    that answer a tick (CurrentCommand is stamped when it was made): the stamp of the tick whose llc_seq
    they carry, learnt from the driver's force samples.
    """

    def __init__(self, typestore: Typestore, topics: Mapping[str, TopicSpec]) -> None:
        self._typestore = typestore
        self._stamped = {t: stamp_first(spec.msgtype, typestore) for t, spec in topics.items()}
        self._sequenced = {t: seq_after_header(spec.msgtype, typestore) for t, spec in topics.items()}
        self._tick_stamps: collections.OrderedDict[int, int] = collections.OrderedDict()

    def add_topic(self, topic: str, spec: TopicSpec) -> None:
        self._stamped[topic] = stamp_first(spec.msgtype, self._typestore)
        self._sequenced[topic] = seq_after_header(spec.msgtype, self._typestore)

    def stamp(self, topic: str, data: bytes, recv_ns: int, stamp_source: str) -> int:
        """The bag timestamp: the header stamp (stamp_source "header", when set), else recv_ns."""
        if stamp_source == "header" and self._stamped.get(topic):
            stamp = header_stamp_ns(data)
            if stamp is not None:
                return stamp
        return recv_ns

    def route(self, topic: str, data: bytes) -> int | None:
        """The route stamp (None: the topic has no header stamp)."""
        if not self._stamped.get(topic):
            return None
        stamp = header_stamp_ns(data)
        if self._sequenced.get(topic):
            seq = llc_seq_of(data)
            if seq:
                if topic == TICK_TOPIC:
                    if stamp is not None:
                        self._tick_stamps[seq] = stamp
                        if len(self._tick_stamps) > TICK_STAMPS_KEPT:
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


@dataclass
class RetiredBag:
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


class BoundaryRouter:
    """Routes the messages of a bound run folder to their bags (EpisodeBags) across episode boundaries.

    Also keeps between-time: messages outside an episode go to between bags (split by wall time), unless
    record_between is off; the START of an episode already whole on disk (replayed to a restarted recorder)
    and its other events are ignored; back from a pause, nothing is written until the next episode event.

    Args:
        config: returns the recorder's config of the moment.
        bags: the bag in progress.
        routes: the messages' stamps.
        counts: per-topic counts, shared with the recorder (every topic handed over has one).
        topics: the recorded topics, shared with the recorder.
        report: report(level, message).
        on_written: called after each message written to the bag in progress.
    """

    def __init__(self, config: Callable[[], RecorderConfig], bags: EpisodeBags, routes: RouteStamps,
                 counts: Mapping[str, TopicCounts], topics: Mapping[str, TopicSpec], *,
                 report: Callable[[str, str], None], on_written: Callable[[], None]) -> None:
        self._config = config
        self._bags = bags
        self._routes = routes
        self._counts = counts
        self._topics = topics
        self._report = report
        self._on_written = on_written
        self._retired: list[RetiredBag] = []  # in their grace period, oldest boundary first
        # Per-tick streams: the newest route stamp each has brought, and when the tick topic last spoke.
        self._stream_newest_ns: dict[str, int] = {}
        self._tick_heard_mono = 0.0
        self._delayed: collections.deque[_Held] = collections.deque()  # held for the boundary grace
        # (run_id, episode, START stamp) of the whole episode bags on disk, and the replayed episode in progress.
        self.recorded_starts: set[tuple[str, int, int | None]] = set()
        self._replayed: tuple[str, int] | None = None
        self.skip_to_boundary = False  # resumed after a pause: nothing is written until an episode event
        # The episode in progress followed time with no bag open: (from this stamp, the END before it or 0;
        # the episode before it), for _open_late_between; None: a bag was open.
        self._gap: tuple[int, int | None] | None = None
        self._last_end_ns = 0

    @property
    def held(self) -> int:
        """Messages held for the boundary grace."""
        return len(self._delayed)

    def take(self, topic: str, data: bytes, recv_ns: int, event: Any | None) -> None:
        """Route one message (event: it decoded as this EpisodeEvent)."""
        if self.skip_to_boundary and event is not None and event.event in (EVENT_START, EVENT_END, EVENT_ABORT):
            # Back from a pause, the episode that was cut is not recorded further (its bag is closed,
            # incomplete): what is stamped before the next episode event is dropped (write); a START
            # opens the next bag, after an END or ABORT messages go to between bags again.
            self.flush_delayed_before(header_stamp_ns(data))
            self.skip_to_boundary = False
            if event.event != EVENT_START:
                count_drop(self._counts, topic)
                return
        stamp_ns = self._routes.stamp(topic, data, recv_ns, self._config().stamp_source)
        if event is not None and self._on_event(event, data, stamp_ns):
            return
        if self._config().boundary_grace_s <= 0:
            self.write(topic, data, stamp_ns)
            return
        # Held for the grace period: an episode event that arrives meanwhile, stamped before this
        # message, moves it to the bag after the boundary (see flush_delayed).
        route_ns = self._routes.route(topic, data)
        self._delayed.append((topic, data, stamp_ns, route_ns, time.monotonic()))
        if route_ns is not None and topic in STREAM_TOPICS:
            self._note_stream(topic, route_ns)

    def take_held(self, held: Iterable[tuple[str, bytes, int]]) -> None:
        """Write messages held before the run folder was known: (topic, data, receive time)."""
        for topic, data, recv_ns in held:
            self.write(topic, data, self._routes.stamp(topic, data, recv_ns, self._config().stamp_source),
                       self._routes.route(topic, data))

    def _on_event(self, event: Any, data: bytes, stamp_ns: int) -> bool:
        """Act on an episode event; returns True if it was consumed (written here or ignored)."""
        bags = self._bags
        key = (event.run_id, int(event.episode))
        event_ns = header_stamp_ns(data)
        if event.event == EVENT_START:
            if (event.run_id, int(event.episode), event_ns) in self.recorded_starts:
                # Replayed by EVENT_QOS's transient-local history after a recorder restart:
                # that episode's bag is complete on disk already.
                self._replayed = key
                self._report("info", f"episode {event.episode} of {event.run_id!r} is recorded already; "
                                     "ignoring its replayed events")
                return True
            self._replayed = None
            self.flush_delayed_before(event_ns)
            gap = (self._last_end_ns, bags.last_episode) if bags.current is None else None
            self.retire("next episode started" if bags.kind == "episode" else "episode started", event_ns)
            bags.open_episode(event, event_ns)
            self._gap = gap
            self.write(EPISODE_TOPIC, data, stamp_ns)
            return True
        if self._replayed == key:
            if event.event in (EVENT_END, EVENT_ABORT):
                self._replayed = None
            return True
        ends = event.event in (EVENT_END, EVENT_ABORT)
        if ends and bags.kind == "episode" and bags.episode == key:
            self.write(EPISODE_TOPIC, data, stamp_ns)
            self.flush_delayed_before(event_ns)
            whole = bags.end_episode(event)
            self.retire(f"episode {EVENT_NAMES.get(event.event)}", event_ns, whole)
            self._last_end_ns = event_ns or 0
            return True
        return False

    def write(self, topic: str, data: bytes, stamp_ns: int, route_ns: int | None = None) -> None:
        """Write one message to its bag by its route stamp (None: to the bag in progress), or count it
        skipped (between-time not recorded) or dropped."""
        counts = self._counts[topic]
        spec = self._topics.get(topic)
        bags = self._bags
        if route_ns is not None:
            # Stamped before a boundary that has passed: it belongs to the bag before it.
            for retired in self._retired:
                if route_ns < retired.boundary_ns:
                    retired.bag.write_raw(topic, stamp_ns, data, spec.msgtype if spec else None)
                    counts.written += 1
                    return
        if (route_ns is not None and topic != EPISODE_TOPIC and bags.current is not None
                and bags.kind == "episode" and bags.episode_start_ns and route_ns < bags.episode_start_ns):
            # Data stamped before this episode began, later than the grace kept the bag before it open (a
            # busy or restarted recorder): in no bag, lost (episode events are the run's record, whatever
            # their stamp). Unless no bag was open then: between-time, skipped if not recorded (as in time),
            # else in a between bag of its own, opened now and closed with the grace.
            if self._gap is not None and route_ns >= self._gap[0]:
                if not self._config().record_between:
                    counts.skipped += 1
                else:
                    self._open_late_between(topic, data, stamp_ns, self._gap[1])
                return
            counts.dropped += 1
            return
        if bags.current is None:
            if self.skip_to_boundary:
                counts.dropped += 1
                return
            if not self._config().record_between:
                counts.skipped += 1
                return
            bags.open_between(bags.last_episode)
        bags.write(topic, stamp_ns, data)
        counts.written += 1
        self._on_written()

    def _open_late_between(self, topic: str, data: bytes, stamp_ns: int, before: int | None) -> None:
        """The between bag before the episode in progress, for a message stamped before its START that came
        after it; retired at once, bounded by the START: later data of that time finds it in the grace."""
        bags = self._bags
        episode_bag = bags.save()
        try:
            bags.open_between(before)  # after the episode before this one
            self.write(topic, data, stamp_ns)
            self.retire("episode started", bags.episode_start_ns)
        finally:
            bags.restore(episode_bag)
        self._gap = None  # that time has its bag now

    def _note_stream(self, topic: str, route_ns: int) -> None:
        """A per-tick stream brought a message of the tick route_ns: bags it passed stop waiting for it."""
        now = time.monotonic()
        # The latest, not the largest: one writer delivers in order, and stamps that jump back (an LLC
        # restart on the wall clock) are the stream's time from then on.
        self._stream_newest_ns[topic] = route_ns
        if topic == TICK_TOPIC:
            self._tick_heard_mono = now
        for retired in self._retired:
            if topic in retired.waiting and route_ns >= retired.boundary_ns:
                retired.waiting.discard(topic)
                if topic == TICK_TOPIC:
                    retired.tick_passed_mono = now

    # -- held messages --------------------------------------------------------------------------------

    def flush_delayed(self, due_only: bool = False) -> None:
        """Write held messages in arrival order: all, or those held for the grace period."""
        deadline = time.monotonic() - self._config().boundary_grace_s
        while self._delayed and (not due_only or self._delayed[0][4] <= deadline):
            topic, data, stamp_ns, route_ns, _ = self._delayed[0]
            self.write(topic, data, stamp_ns, route_ns)
            self._delayed.popleft()  # only once written: a failed write is counted as dropped

    def flush_delayed_before(self, boundary_ns: int | None) -> None:
        """At a boundary: write the held messages that belong before it (stamped earlier, or unstamped:
        they arrived before the event); those stamped at or after it stay held for the next bag."""
        keep: collections.deque[_Held] = collections.deque()
        try:
            while self._delayed:
                item = self._delayed[0]
                if boundary_ns is None or item[3] is None or item[3] < boundary_ns:
                    self.write(item[0], item[1], item[2], item[3])
                else:
                    keep.append(item)
                self._delayed.popleft()
        finally:
            keep.extend(self._delayed)
            self._delayed = keep

    def drop_held(self) -> None:
        """Count the held messages as dropped and forget them (recording paused or failed)."""
        for topic, *_ in self._delayed:
            count_drop(self._counts, topic)
        self._delayed.clear()

    # -- retired bags ---------------------------------------------------------------------------------

    def retire(self, why: str, boundary_ns: int | None, whole: str | None = None) -> None:
        """End the bag in progress at a boundary: closed once its streams passed it and the grace ran out,
        or now if unstamped. whole: the key to name it by (on_whole) once it holds every tick before the
        boundary."""
        bags = self._bags
        bag = bags.current
        if bag is None:
            return
        if boundary_ns is None or self._config().boundary_grace_s <= 0:
            if whole is not None:
                bags.mark_whole(bag, whole)
            bags.close(why)
            return
        waiting = {t for t in STREAM_TOPICS
                   if bag.counts.get(t) and self._stream_newest_ns.get(t, -1) < boundary_ns}
        now = time.monotonic()
        passed = None if TICK_TOPIC in waiting else now
        self._retired.append(RetiredBag(bag, bags.kind, why, boundary_ns, now, whole, waiting, passed))
        self._retired.sort(key=lambda c: c.boundary_ns)
        bags.detach()

    def close_retired(self, force: bool) -> None:
        """Name whole and close the retired bags that are done waiting (force: all of them, now)."""
        now = time.monotonic()
        grace = 2 * self._config().boundary_grace_s + 0.05  # a late message is held one grace before it is written
        for retired in list(self._retired):
            if retired.deadline_mono is None:
                passed = not retired.waiting or (
                    retired.tick_passed_mono is not None and now - retired.tick_passed_mono >= grace)
                silent = now - max(retired.retired_mono, self._tick_heard_mono) >= grace
                capped = now - retired.retired_mono >= PASSAGE_CAP_S
                if not (force or passed or silent or capped):
                    continue
                # Every tick before the boundary is in: write those still held, then name the bag.
                self.flush_delayed_before(retired.boundary_ns)
                if retired.whole is not None:
                    if capped and not (passed or silent):
                        retired.bag.set_custom_data("incomplete_reason", "the recorder's tick stream did not reach "
                                                    f"the END within {PASSAGE_CAP_S:g} s")
                        self._report("warn", f"{retired.bag.path.name}: not named whole (the tick stream did not "
                                             f"reach its END within {PASSAGE_CAP_S:g} s)")
                    else:
                        self._bags.mark_whole(retired.bag, retired.whole)
                # Passed: open a grace longer for late messages of other topics; silent or capped: waited already.
                retired.deadline_mono = now + grace if passed else now
            if force or retired.deadline_mono <= now:
                self._retired.remove(retired)
                self._bags.finalize(retired.bag, retired.kind, retired.why)

    def take_retired(self) -> list[EpisodeBagWriter]:
        """Let go of the retired bags, unclosed (after a failed write)."""
        bags = [c.bag for c in self._retired]
        self._retired = []
        return bags

    def housekeeping(self) -> None:
        """Between messages: write held messages that are due, close retired bags that are done, flush bags
        written to a while ago and split a between bag that has grown old."""
        if self._delayed:
            self.flush_delayed(due_only=True)
        if self._retired:
            self.close_retired(force=False)
        bags = self._bags
        # A stream that pauses (a stalled graph) leaves nothing in memory for longer than the flush period.
        for bag in (bags.current, *(c.bag for c in self._retired)):
            if bag is not None:
                bag.flush_if_due()
        if (bags.current is not None and bags.kind == "between"
                and time.monotonic() - bags.opened_mono > self._config().between_split_s):
            bags.close("split")


def count_drop(counts: Mapping[str, TopicCounts], topic: str) -> None:
    """Count a message of topic as lost ("": none was at hand)."""
    if topic and topic in counts:
        counts[topic].dropped += 1


def whole_episodes_on_disk(found: list[BagInfo]) -> list[tuple[str, int, int | None]]:
    """(run_id, episode, START stamp) of the whole episode bags among those found on disk."""
    episodes = []
    for info in found:
        data = info.custom_data
        # Whole to its END, closed or not (a recorder killed in the boundary grace flushed it at END).
        if data.get("kind") == "episode" and data.get("complete") == "true":
            stamp = int(data.get("start_stamp_ns", "0")) or None
            episodes.append((data.get("run_id", ""), int(data.get("episode", "-1")), stamp))
    return episodes
