"""EpisodeBags: the recorder's bag in progress, from opening it to its closing and confirmation (writer thread)."""

from __future__ import annotations

import collections
import contextlib
import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from rosbags.typesys.store import Typestore

from sea_data.bag_names import BagNames
from sea_data.format import EVENT_NAMES, SUMMARY_FIELDS, TICK_TOPIC, TopicSpec
from sea_data.recorder_config import WHOLE_KEPT, RecorderConfig, whole_key
from sea_data.writer import EpisodeBagWriter

# An episode bag whose first force sample is later than this after the episode's START lacks its first
# ticks (the START is stamped with the first tick's stamp): a recorder restarted mid-episode got the
# START replayed, or a driver restarted just before and its first samples were sent before the recorder
# had matched its new writer (volatile: those never reach it; the trainer had them). It never counts as
# complete. Half a 100 Hz tick: one missing tick is caught (a fresh-clone CI soak learned an episode
# whose bag held 399 of its 400 ticks, with 100 ms here) [ns].
LATE_START_NS = 5_000_000

# The bag in progress as a whole: (writer, kind, (run_id, episode) of an episode bag, when it opened).
_Current = tuple[EpisodeBagWriter | None, str, tuple[str, int] | None, float]


class EpisodeBags:
    """Owns the bag in progress: opens it named and with its metadata, writes to it, finalises bags and
    confirms whole episode bags (on_whole). Which bag a message belongs to is decided by the caller
    (sea_data.boundary); bags past their boundary are handed back to finalize() and mark_whole().

    Args:
        config: returns the recorder's config of the moment (the node replaces it while running).
        typestore: types of the topics.
        topics: the recorded topics (shared with the recorder, which adds discovered ones).
        before_open: called before each bag opens; raises to keep it from opening (a full disk).
        report: report(level, message), as EpisodeRecorder's on_report.
        on_whole: on_whole(key) once an episode's bag is whole on disk to its END, and once an ended
            episode's bag is known never to become whole (``never_whole``): the verdict is news either way.
    """

    def __init__(self, config: Callable[[], RecorderConfig], typestore: Typestore, topics: Mapping[str, TopicSpec],
                 *, before_open: Callable[[], None], report: Callable[[str, str], None],
                 on_whole: Callable[[str], None] | None) -> None:
        self._config = config
        self._typestore = typestore
        self._topics = topics
        self._before_open = before_open
        self._report = report
        self._on_whole = on_whole
        self._names: BagNames | None = None
        self.bags_dir: Path | None = None
        self.current: EpisodeBagWriter | None = None
        self.kind = ""  # "episode" or "between" while a bag is open
        self.opened_mono = 0.0
        self.episode: tuple[str, int] | None = None  # (run_id, episode) of the episode bag in progress
        self.last_episode: int | None = None  # the newest episode a bag was opened for
        self.first_tick_ns: int | None = None  # of the episode bag in progress
        self.episode_start_ns: int | None = None
        # The newest whole episode bags (this recorder's and, after a restart, those found on disk).
        self.whole: collections.deque[str] = collections.deque(maxlen=WHOLE_KEPT)
        # The newest ended episodes whose bags lack their beginning: never whole, the trainer need not wait.
        self.never_whole: collections.deque[str] = collections.deque(maxlen=WHOLE_KEPT)
        self.closed = 0
        self.closed_bags: list[Path] = []

    def bind(self, bags_dir: Path) -> None:
        """Write bags into bags_dir (it exists) from now on."""
        self.bags_dir = bags_dir
        self._names = BagNames(bags_dir)

    # -- the bag in progress ----------------------------------------------------------------------

    def open_episode(self, event: Any, start_ns: int | None) -> None:
        """Open the bag of the episode an EpisodeEvent START begins (stamped start_ns)."""
        assert self._names is not None
        name = self._names.episode(int(event.episode))
        self._open(name, "episode", episode_metadata(self._config(), event, start_ns))
        self.episode = (event.run_id, int(event.episode))
        self.last_episode = int(event.episode)
        self.first_tick_ns, self.episode_start_ns = None, start_ns

    def open_between(self, after_episode: int | None) -> None:
        """Open a between bag for the time after the episode after_episode (None: before the first)."""
        assert self._names is not None
        name = self._names.between()
        after = "" if after_episode is None else str(after_episode)
        self._open(name, "between", {**self._config().base_metadata, "kind": "between",
                                     "after_episode": after, "complete": "false"})
        self.episode = None

    def _open(self, name: str, kind: str, metadata: dict[str, str]) -> None:
        assert self.bags_dir is not None
        self._before_open()
        run_metadata = self._config().run_metadata
        if run_metadata is not None:
            try:
                metadata = {**metadata, **run_metadata(self.bags_dir.parent)}
            except Exception as exc:  # provenance is worth a warning, never the episode's bag
                self._report("warn", f"run metadata not read from {self.bags_dir.parent}: {exc}")
        bag = EpisodeBagWriter(self.bags_dir / name, typestore=self._typestore, topics=self._topics,
                               custom_data=metadata, compression=self._config().compression)
        bag.open()
        self.current, self.kind, self.opened_mono = bag, kind, time.monotonic()

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write one raw message to the bag in progress (there is one)."""
        assert self.current is not None
        spec = self._topics.get(topic)
        self.current.write_raw(topic, stamp_ns, data, spec.msgtype if spec else None)
        if topic == TICK_TOPIC and self.first_tick_ns is None and self.kind == "episode":
            self.first_tick_ns = stamp_ns

    def end_episode(self, event: Any) -> str | None:
        """Note an EpisodeEvent END or ABORT in the episode's bag; returns the key to confirm it by once its
        ticks are in, or None if it lacks its beginning."""
        bag = self.current
        assert bag is not None
        summary = {name: _plain(getattr(event, name)) for name in SUMMARY_FIELDS}
        bag.set_custom_data("end_event", EVENT_NAMES.get(event.event, str(event.event)))
        # The END event carries the final word on learning (a START cannot know how it ends).
        bag.set_custom_data("used_for_learning", str(bool(event.used_for_learning)).lower())
        bag.set_custom_data("end_reason", event.end_reason)
        bag.set_custom_data("summary", json.dumps(summary, sort_keys=True))
        first, start = self.first_tick_ns, self.episode_start_ns
        key = whole_key(event.run_id, int(event.episode), start)
        if start and (first is None or first - start > LATE_START_NS):
            # Its beginning is in no bag of ours (the START was replayed to a restarted recorder).
            bag.set_custom_data("begun_late", "true")
            self._report("warn", f"{bag.path.name}: recorded from "
                                 f"{(first - start) / 1e9 if first else float('nan'):.2f} s after the episode's "
                                 "start only (the recorder started late, or missed the first ticks of a "
                                 "restarted driver): not complete")
            self.never_whole.append(key)
            self._confirm(key)
            return None
        return key

    def detach(self) -> tuple[EpisodeBagWriter | None, str]:
        """Let go of the bag in progress (its writer and kind), leaving it open: none is in progress then."""
        bag, kind = self.current, self.kind
        self.current, self.kind, self.episode = None, "", None
        return bag, kind

    def save(self) -> _Current:
        """The bag in progress, for restore() after a bag opened in between."""
        return self.current, self.kind, self.episode, self.opened_mono

    def restore(self, saved: _Current) -> None:
        self.current, self.kind, self.episode, self.opened_mono = saved

    # -- closing ------------------------------------------------------------------------------------

    def close(self, why: str) -> None:
        """Finalise the bag in progress, if any."""
        bag, kind = self.detach()
        if bag is not None:
            self.finalize(bag, kind, why)

    def finalize(self, bag: EpisodeBagWriter, kind: str, why: str) -> None:
        """Close a bag with its closing reason and counts (an episode bag without its END is warned of)."""
        bag.set_custom_data("closed_by", why)
        bag.set_custom_data("recorded_counts", json.dumps(bag.counts, sort_keys=True))
        try:
            bag.close()
        except BaseException:
            bag.abort()
            raise
        self.closed += 1
        self.closed_bags.append(bag.path)
        if kind == "episode" and bag.custom_data.get("complete") != "true" and "begun_late" not in bag.custom_data:
            self._report("warn", f"{bag.path.name} closed without an END event ({why})")

    def close_after_failure(self, retired: list[EpisodeBagWriter]) -> None:
        """After a failed write: close these bags and the one in progress as they are, if the disk lets."""
        bags = [*retired, *([self.current] if self.current is not None else [])]
        self.current, self.kind = None, ""
        for bag in bags:
            try:
                bag.close()  # may still work (when opening the next bag failed, say)
                self.closed += 1
                self.closed_bags.append(bag.path)
            except Exception:  # the disk is gone; leave the file as it is
                bag.abort()

    def mark_whole(self, bag: EpisodeBagWriter, key: str) -> None:
        """Mark an episode bag whole to its END and confirm it (on_whole)."""
        bag.set_custom_data("complete", "true")
        # On disk now, messages and metadata: a kill within the boundary grace leaves it whole to END.
        bag.flush()
        self.whole.append(key)
        self._confirm(key)

    def _confirm(self, key: str) -> None:
        """Tell the verdict on an episode's bag at once (on_whole)."""
        if self._on_whole is not None:
            with contextlib.suppress(Exception):  # a failing publisher must not stop the writer
                self._on_whole(key)


def episode_metadata(config: RecorderConfig, event: Any, start_ns: int | None) -> dict[str, str]:
    """An episode bag's metadata at its START."""
    return {
        **config.base_metadata,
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


def _plain(value: Any) -> Any:
    if isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None  # JSON has no NaN
    return str(value)
