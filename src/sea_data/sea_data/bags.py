"""Episode bags: a sea_msgs-aware typestore, an MCAP rosbag2 writer, the recorder's bag logic, readers."""

from __future__ import annotations

import collections
import contextlib
import enum
import errno
import functools
import hashlib
import json
import os
import queue
import re
import shutil
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# rosbag2 metadata version that Jazzy's rosbag2 writes (and reads); rosbags writes 8 or 9.
BAG_VERSION = 9
EPISODE_EVENT_TYPE = "sea_msgs/msg/EpisodeEvent"
EPISODE_TOPIC = "/agent/episode"
TICK_TOPIC = "/sea/force"  # the driver's per-tick sample: its stamp is the tick's time
LLC_SEQ_PERIOD_NS = 2_500_000  # the LLC's datagrams are numbered at 400 Hz (a tick every 4)
LLC_SEQ_EXTRAPOLATION = 400  # sequence numbers (1 s) over which a tick's stamp is extrapolated
METADATA_FILE = "metadata.yaml"
BAGS_SUBDIR = "bags"

# EpisodeEvent.EVENT_* (kept here so that this module needs no rclpy or generated message code).
EVENT_START = 0
EVENT_END = 1
EVENT_PAUSE = 2
EVENT_RESUME = 3
EVENT_ABORT = 4
EVENT_UPDATE = 5  # the PPO update of an episode's batch: comes during the next episode
EVENT_NAMES = {EVENT_START: "START", EVENT_END: "END", EVENT_PAUSE: "PAUSE", EVENT_RESUME: "RESUME",
               EVENT_ABORT: "ABORT", EVENT_UPDATE: "UPDATE"}
LEARNER_FIELDS = ("entropy", "approx_kl", "clip_fraction", "explained_variance", "lr", "loss_policy",
                  "loss_value", "kl_coeff")


class BagError(Exception):
    """A bag cannot be written or read; the message names the bag and says what to do."""


# ---- typestore ------------------------------------------------------------------


def sea_msgs_share() -> Path:
    """Folder holding sea_msgs' msg/ and srv/ definitions.

    The installed share folder (ament index) comes first, so that the definitions are
    those the running graph was built with; the source tree is the fallback for use
    without a sourced workspace.

    Raises:
        BagError: neither is found.
    """
    try:
        from ament_index_python.packages import (  # optional outside a ROS shell
            PackageNotFoundError,
            get_package_share_directory,
        )

        try:
            share = Path(get_package_share_directory("sea_msgs"))
            if (share / "msg").is_dir():
                return share
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parents[2] / "sea_msgs"
    if (source / "msg").is_dir():
        return source
    raise BagError("sea_msgs definitions not found: source install/setup.bash (or build the workspace)")


def _srv_types(text: str, name: str) -> dict[str, Any]:
    """Request and response types of a .srv file, as rosbags type definitions."""
    parts = re.split(r"^---\s*$", text, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise BagError(f"{name}.srv: no '---' line between request and response")
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(parts[0], f"{name}_Request"))
    types.update(get_types_from_msg(parts[1], f"{name}_Response"))
    # rosbags files any parsed .msg text under <pkg>/msg/ (giving "sea_msgs/srv/msg/Rearm_Request");
    # ROS names service parts <pkg>/srv/<Name>_Request.
    return {key.replace("/srv/msg/", "/srv/"): value for key, value in types.items()}


def make_typestore(share: Path | None = None) -> Typestore:
    """A ROS 2 Jazzy typestore with every sea_msgs message and service type registered.

    Args:
        share: folder with msg/*.msg and srv/*.srv; default: sea_msgs_share().

    Returns:
        A new typestore (callers may register more types in it).
    """
    share = share or sea_msgs_share()
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted((share / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"sea_msgs/msg/{path.stem}"))
    for path in sorted((share / "srv").glob("*.srv")):
        types.update(_srv_types(path.read_text(), f"sea_msgs/srv/{path.stem}"))
    if not types:
        raise BagError(f"no .msg files under {share / 'msg'}")
    store.register(types)
    return store


@functools.cache
def default_typestore() -> Typestore:
    """The process-wide typestore of make_typestore() (built once; treat as read-only)."""
    return make_typestore()


# ---- the graph's topics -----------------------------------------------------------


@dataclass(frozen=True)
class TopicSpec:
    """A recorded topic: its type and the QoS its publishers offer (docs/architecture.md)."""

    msgtype: str
    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def rosbags_qos(self) -> Qos:
        """The offered QoS stored in the bag, so that `ros2 bag play` republishes it the same way."""
        zero = QosTime(0, 0)
        return Qos(
            history=QosHistory.KEEP_LAST,
            depth=self.depth,
            reliability=QosReliability.RELIABLE if self.reliable else QosReliability.BEST_EFFORT,
            durability=QosDurability.TRANSIENT_LOCAL if self.transient_local else QosDurability.VOLATILE,
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )


# Mirrors the table in docs/architecture.md and the profiles of sea_common.qos.
KNOWN_TOPICS: dict[str, TopicSpec] = {
    "/joint_states": TopicSpec("sensor_msgs/msg/JointState"),
    "/sea/force": TopicSpec("sea_msgs/msg/ForceStamped"),
    "/sea/joint_derivatives": TopicSpec("sea_msgs/msg/JointDerivatives"),
    "/agent/desired_force": TopicSpec("sea_msgs/msg/ForceStamped"),
    "/agent/current_cmd": TopicSpec("sea_msgs/msg/CurrentCommand", depth=1),
    "/current_cmd": TopicSpec("sea_msgs/msg/CurrentCommand", depth=1),
    "/safety/status": TopicSpec("sea_msgs/msg/SafetyStatus", transient_local=True, depth=1),
    EPISODE_TOPIC: TopicSpec(EPISODE_EVENT_TYPE, transient_local=True, depth=100),
    "/sea_sim/ground_truth": TopicSpec("sea_msgs/msg/PlantTruth"),
    "/clock": TopicSpec("rosgraph_msgs/msg/Clock", reliable=False, depth=1),
    "/diagnostics": TopicSpec("diagnostic_msgs/msg/DiagnosticArray"),
}
# Recorded unless the topic list says otherwise (/clock duplicates the stamps; /diagnostics is 1 Hz chatter).
DEFAULT_TOPICS: tuple[str, ...] = (
    "/joint_states", "/sea/force", "/sea/joint_derivatives", "/agent/desired_force", "/agent/current_cmd",
    "/current_cmd", "/safety/status", EPISODE_TOPIC, "/sea_sim/ground_truth",
)

# Types whose serialized form begins with a std_msgs/Header or a builtin_interfaces/Time,
# so their stamp sits at a fixed offset of the CDR bytes (read without deserializing).
_STAMP_FIRST = {"std_msgs/msg/Header", "builtin_interfaces/msg/Time"}


def stamp_first(msgtype: str, typestore: Typestore | None = None) -> bool:
    """Whether the type's first field is a Header or a Time (see header_stamp_ns)."""
    store = typestore or default_typestore()
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    _, (kind, name) = fields[1][0]
    # rosbags: (Nodetype.NAME, "std_msgs/msg/Header") for a nested message field.
    return isinstance(name, str) and name in _STAMP_FIRST and int(kind) == 2


def seq_after_header(msgtype: str, typestore: Typestore | None = None) -> bool:
    """Whether the type is a Header followed by `uint32 llc_seq` (ForceStamped, CurrentCommand, ...)."""
    store = typestore or default_typestore()
    fields = store.fielddefs.get(msgtype)
    if not fields or len(fields[1]) < 2 or not stamp_first(msgtype, store):
        return False
    name, (kind, detail) = fields[1][1]
    return name == "llc_seq" and int(kind) == 1 and detail[0] == "uint32"


def llc_seq_of(data: bytes | memoryview) -> int | None:
    """llc_seq of a CDR message laid out as Header, uint32 llc_seq (see seq_after_header).

    After the 4-byte encapsulation header: int32 sec, uint32 nanosec, the frame_id string
    (uint32 length with its NUL, then the bytes), padding to 4, then llc_seq.
    """
    if len(data) < 16:
        return None
    fmt = "<I" if data[1] & 1 else ">I"
    (length,) = struct.unpack_from(fmt, data, 12)
    offset = 4 + ((12 + length + 3) & ~3)  # CDR aligns relative to the end of the encapsulation header
    if offset + 4 > len(data):
        return None
    return int(struct.unpack_from(fmt, data, offset)[0])


def header_stamp_ns(data: bytes | memoryview) -> int | None:
    """Stamp of a CDR message whose first field is a Header/Time, or None when absent or zero.

    CDR: a 4-byte encapsulation header (byte 1: 0 big endian, 1 little endian), then
    int32 sec and uint32 nanosec.
    """
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    if sec < 0 or nanosec >= 1_000_000_000 or (sec == 0 and nanosec == 0):
        return None
    return sec * 1_000_000_000 + nanosec


# ---- writing -------------------------------------------------------------------------


def _fsync_path(path: Path) -> None:
    """Flush a file or folder to the disk (a closed bag then survives a power cut too)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class EpisodeBagWriter:
    """A rosbag2 bag in MCAP storage with the message definitions embedded; use as a context manager.

    Topics are added on their first message (a topic without messages is not listed).
    Timestamps are integer nanoseconds. custom_data goes into metadata.yaml and into the
    MCAP file's rosbag2 metadata record, as strings.

    Args:
        path: the bag folder to create (must not exist).
        typestore: types of the messages written; default: default_typestore().
        topics: QoS and types of topics known in advance; others must name their type.
        custom_data: initial metadata (more with set_custom_data before close).
        compression: "zstd" compresses MCAP chunks (readers decompress transparently); "none".
    """

    def __init__(self, path: Path | str, *, typestore: Typestore | None = None,
                 topics: Mapping[str, TopicSpec] | None = None,
                 custom_data: Mapping[str, str] | None = None, compression: str = "zstd") -> None:
        if compression not in ("zstd", "none"):
            raise BagError(f"compression must be 'zstd' or 'none', got {compression!r}")
        self.path = Path(path)
        self.typestore = typestore or default_typestore()
        self.topics = dict(KNOWN_TOPICS if topics is None else topics)
        self.custom_data: dict[str, str] = dict(custom_data or {})
        self.counts: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.compression = compression
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self._open = False

    def __enter__(self) -> EpisodeBagWriter:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self._open:
            return
        if exc_type is None:
            self.close()
            return
        # Keep what was written if the bag can still be finished (an exception in the
        # caller's code is no reason to lose the episode); a failing disk gets abort().
        try:
            self.close()
        except Exception:  # the caller's exception is the one to raise
            self.abort()

    def open(self) -> None:
        """Create the bag folder and the MCAP file."""
        if self.path.exists():
            raise BagError(f"{self.path} exists already: choose a new bag folder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        self._writer = writer
        self._open = True

    def _connection(self, topic: str, msgtype: str | None) -> Any:
        conn = self._connections.get(topic)
        if conn is not None:
            return conn
        spec = self.topics.get(topic)
        if spec is None:
            if msgtype is None:
                raise BagError(f"{self.path}: topic {topic} has no known type: pass msgtype")
            spec = TopicSpec(msgtype)
            self.topics[topic] = spec
        if spec.msgtype not in self.typestore.fielddefs:
            raise BagError(f"{self.path}: type {spec.msgtype} of {topic} is not in the typestore")
        assert self._writer is not None
        conn = self._writer.add_connection(topic, spec.msgtype, typestore=self.typestore,
                                           offered_qos_profiles=[spec.rosbags_qos()])
        self._connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes | memoryview,
                  msgtype: str | None = None) -> None:
        """Write one CDR-serialized message as it came off the wire.

        Args:
            topic: topic name.
            timestamp_ns: bag timestamp [ns] (what `ros2 bag play` paces by).
            data: the CDR bytes, encapsulation header included.
            msgtype: type name, needed only for a topic not given at construction.
        """
        if not self._open:
            raise BagError(f"{self.path}: bag is not open")
        conn = self._connection(topic, msgtype)
        assert self._writer is not None
        self._writer.write(conn, int(timestamp_ns), data)
        self.counts[topic] += 1
        if self.first_ns is None or timestamp_ns < self.first_ns:
            self.first_ns = int(timestamp_ns)
        if self.last_ns is None or timestamp_ns > self.last_ns:
            self.last_ns = int(timestamp_ns)

    def write(self, topic: str, timestamp_ns: int, msg: Any, msgtype: str | None = None) -> None:
        """Serialize a rosbags message object with the typestore and write it."""
        name = msgtype or getattr(msg, "__msgtype__", None) or self.topics[topic].msgtype
        self.write_raw(topic, timestamp_ns, self.typestore.serialize_cdr(msg, name), name)

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one metadata entry (a string) before close."""
        self.custom_data[key] = str(value)

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self.counts.values())

    def close(self) -> None:
        """Write the MCAP summary and metadata.yaml, and flush both to the disk."""
        if not self._open or self._writer is None:
            return
        for key, value in self.custom_data.items():
            self._writer.set_custom_data(key, value)
        self._open = False
        self._writer.close()
        for path in (*self.path.glob("*.mcap"), self.path / METADATA_FILE, self.path):
            with contextlib.suppress(OSError):
                _fsync_path(path)

    def abort(self) -> None:
        """Stop writing without a summary (after a disk error); the folder stays as it is."""
        self._open = False
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.abort()


# ---- provenance -----------------------------------------------------------------------


def git_revision(where: Path | None = None) -> str:
    """Commit of the source tree this code runs from ("-dirty" if modified), or "unknown"."""
    cwd = where or Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}-dirty" if dirty else rev


def config_hash(files: Iterable[Path]) -> str:
    """First 16 hex digits of the SHA-256 over the files' names and contents (sorted by name)."""
    digest = hashlib.sha256()
    for path in sorted(files, key=lambda p: p.name):
        digest.update(path.name.encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


# ---- the recorder's bag logic (no ROS: fed raw messages by the node) --------------------------------


class RecorderState(enum.Enum):
    """What the recorder is doing."""

    WAITING = "waiting for messages"
    RECORDING = "recording"
    FAILED = "stopped recording after an error"
    STOPPED = "stopped"


@dataclass
class TopicCounts:
    """Per topic: messages handed to the recorder, written to a bag, skipped on purpose, lost."""

    received: int = 0
    written: int = 0
    skipped: int = 0  # outside an episode with record_between off
    dropped: int = 0  # queue full, or after a failure: lost data


@dataclass
class RecorderStats:
    """A snapshot of the recorder for diagnostics."""

    state: RecorderState
    error: str
    current_bag: str
    bags_closed: int
    queue_depth: int
    counts: dict[str, TopicCounts] = field(default_factory=dict)


@dataclass(frozen=True)
class RecorderConfig:
    """How the recorder splits and writes bags (the node fills it from its parameters)."""

    bags_dir: Path | None  # None: <runs_root>/<run_id of the first EpisodeEvent>/bags
    topics: Mapping[str, TopicSpec]
    runs_root: Path = Path("runs")
    base_metadata: Mapping[str, str] = field(default_factory=dict)
    record_between: bool = True  # messages outside episodes go to between_* bags (else: skipped)
    between_split_s: float = 300.0  # wall time after which a between bag is closed and a new one begun
    stamp_source: str = "header"  # "header": the message's header stamp when set; "receive": arrival time
    queue_size: int = 200_000  # messages buffered between callbacks and the writer thread
    pending_limit: int = 100_000  # messages held while the run folder is not yet known
    min_free_mb: float = 200.0  # below this free space the recorder closes its bag and stops
    compression: str = "zstd"
    # After an episode boundary the previous bag stays open this long (wall time) for messages
    # stamped before the boundary that arrive after the event (other topics, other processes).
    boundary_grace_s: float = 0.3
    # Metadata read from the run folder when a bag is opened (the trainer's config hash and git
    # revision, say); it overrides base_metadata.
    run_metadata: Callable[[Path], Mapping[str, str]] | None = None


_Item = tuple[str, bytes, int]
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
    or low free space stops recording (reported once through on_report); it never raises
    into the caller.

    Without a bags_dir, messages wait in memory (at most pending_limit, oldest skipped
    first) until the first EpisodeEvent names the run; they then go to a between bag there.

    Args:
        config: where and how to write.
        typestore: types of the topics; default: default_typestore().
        on_report: called as on_report(level, message) with level "info", "warn" or "error",
            from the writer thread.
        clock_ns: receive-time source for stamp_source "receive" and for missing stamps.
    """

    def __init__(self, config: RecorderConfig, *, typestore: Typestore | None = None,
                 on_report: Callable[[str, str], None] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        if config.stamp_source not in ("header", "receive"):
            raise BagError(f"stamp_source must be 'header' or 'receive', got {config.stamp_source!r}")
        if config.compression not in ("zstd", "none"):
            raise BagError(f"compression must be 'zstd' or 'none', got {config.compression!r}")
        self.config = config
        self.typestore = typestore or default_typestore()
        self._on_report = on_report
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
        # Messages held for boundary_grace_s: (topic, data, stamp_ns, route_ns, arrival monotonic).
        self._delayed: collections.deque[tuple[str, bytes, int, int | None, float]] = collections.deque()
        self._bags_closed = 0
        self._last_episode: int | None = None
        self._between_seq = 0
        self._recorded_starts: set[tuple[str, int, int | None]] = set()
        self._replayed: tuple[str, int] | None = None
        self._last_disk_check = 0.0
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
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
        if self._state in (RecorderState.FAILED, RecorderState.STOPPED):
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
        stamp_ns = self._stamp(topic, data, recv_ns)
        if event is not None and self._on_event(event, data, stamp_ns):
            return
        if self.config.boundary_grace_s <= 0:
            self._write(topic, data, stamp_ns)
            return
        # Held for the grace period: an episode event that arrives meanwhile, stamped before this
        # message, moves it to the bag after the boundary (see _flush_delayed).
        self._delayed.append((topic, data, stamp_ns, self._route(topic, data), time.monotonic()))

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
        self._recorded_starts = self._scan_recorded_starts()
        self._report("info", f"recording to {bags_dir}")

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
        if self._bag is None:
            if not self.config.record_between:
                counts.skipped += 1
                return
            self._open_between()
        assert self._bag is not None
        self._bag.write_raw(topic, stamp_ns, data, spec.msgtype if spec else None)
        counts.written += 1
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
            self._retire("next episode started" if self._bag_kind == "episode" else "episode started", event_ns)
            self._open_episode(event, event_ns)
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

    def _open_between(self) -> None:
        name = self._free_name(f"between_{self._between_seq:05d}")
        self._between_seq += 1
        after = "" if self._last_episode is None else str(self._last_episode)
        self._open_bag(name, "between", {**self.config.base_metadata, "kind": "between",
                                         "after_episode": after, "complete": "false"})
        self._bag_episode = None

    def _open_bag(self, name: str, kind: str, metadata: dict[str, str]) -> None:
        assert self._bags_dir is not None
        self._check_disk(force=True)
        if self._state is RecorderState.FAILED:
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
        summary = {name: _plain(getattr(event, name)) for name in _SUMMARY_FIELDS}
        self._bag.set_custom_data("end_event", EVENT_NAMES.get(event.event, str(event.event)))
        # The END event carries the final word on learning (a START cannot know how it ends).
        self._bag.set_custom_data("used_for_learning", str(bool(event.used_for_learning)).lower())
        self._bag.set_custom_data("end_reason", event.end_reason)
        self._bag.set_custom_data("summary", json.dumps(summary, sort_keys=True))
        self._bag.set_custom_data("complete", "true")
        self._retire(f"episode {EVENT_NAMES.get(event.event)}", end_ns)

    def _retire(self, why: str, boundary_ns: int | None) -> None:
        """End the current bag at a boundary: closed after the grace period, or now if unstamped."""
        if self._bag is None:
            return
        if boundary_ns is None or self.config.boundary_grace_s <= 0:
            self._close(why)
            return
        # Twice the grace: a late message is held for one grace period before it is written.
        self._closing.append(_ClosingBag(self._bag, self._bag_kind, why, boundary_ns,
                                         time.monotonic() + 2 * self.config.boundary_grace_s + 0.05))
        self._closing.sort(key=lambda c: c.boundary_ns)
        self._bag, self._bag_kind, self._bag_episode = None, "", None

    def _close_retired(self, force: bool) -> None:
        now = time.monotonic()
        for retired in [c for c in self._closing if force or c.deadline_mono <= now]:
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
        if kind == "episode" and bag.custom_data.get("complete") != "true":
            self._report("warn", f"{bag.path.name} closed without an END event ({why})")

    def _housekeeping(self) -> None:
        if self._delayed:
            self._flush_delayed(due_only=True)
        if self._closing:
            self._close_retired(force=False)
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
        if free_mb < self.config.min_free_mb:
            # Close while there is still room for the summary: the bag in progress stays readable.
            message = (f"disk almost full: {free_mb:.0f} MB free under {self._bags_dir} "
                       f"(min_free_mb {self.config.min_free_mb:g}); recording stopped: free some space and "
                       "restart the recorder")
            self._state, self._error = RecorderState.FAILED, message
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

    def _scan_recorded_starts(self) -> set[tuple[str, int, int | None]]:
        assert self._bags_dir is not None
        starts: set[tuple[str, int, int | None]] = set()
        for info in list_bags(self._bags_dir):
            data = info.custom_data
            if info.complete and data.get("kind") == "episode":
                stamp = int(data.get("start_stamp_ns", "0")) or None
                starts.add((data.get("run_id", ""), int(data.get("episode", "-1")), stamp))
        return starts


@dataclass
class _ClosingBag:
    """A bag past its episode boundary, still taking late messages stamped before it."""

    bag: EpisodeBagWriter
    kind: str
    why: str
    boundary_ns: int
    deadline_mono: float


class _StoppedError(Exception):
    """Internal: recording is stopped; the message at hand is dropped."""


_SUMMARY_FIELDS = (
    "steps", "episode_reward", "mae_n", "max_overshoot_pct", "entropy", "approx_kl", "clip_fraction",
    "explained_variance", "lr", "loss_policy", "loss_value", "kl_coeff", "safety_events", "overridden_steps",
    "wall_time_s", "sim_time_s", "end_reason", "policy_version", "used_for_learning",
)


_EVENT_COUNT_FIELDS = ("steps", "safety_events", "overridden_steps", "policy_version")


def _plain(value: Any) -> Any:
    if isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None  # JSON has no NaN
    return str(value)


# ---- reading -----------------------------------------------------------------------------


@dataclass
class BagInfo:
    """What metadata.yaml says about a bag (or why it cannot be read)."""

    path: Path
    complete: bool  # metadata.yaml present: the bag was closed
    custom_data: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    start_ns: int = 0
    duration_ns: int = 0
    problem: str = ""

    @property
    def kind(self) -> str:
        """"episode", "between" or "" (a bag not written by the recorder)."""
        return self.custom_data.get("kind", "")

    @property
    def episode(self) -> int | None:
        """Episode index, for episode bags."""
        value = self.custom_data.get("episode")
        return int(value) if value not in (None, "") else None

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return sum(self.counts.values())


def bag_info(path: Path | str) -> BagInfo:
    """Read a bag folder's metadata.yaml; a folder without one is reported as incomplete."""
    path = Path(path)
    meta = path / METADATA_FILE
    if not meta.is_file():
        mcaps = list(path.glob("*.mcap"))
        why = "no metadata.yaml: the bag was never closed (recorder killed or disk full)" if mcaps else \
            "not a rosbag2 folder"
        return BagInfo(path, False, problem=why)
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        topics = info.get("topics_with_message_count") or []
        return BagInfo(
            path=path,
            complete=True,
            custom_data={str(k): str(v) for k, v in (info.get("custom_data") or {}).items()},
            counts={t["topic_metadata"]["name"]: int(t["message_count"]) for t in topics},
            types={t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in topics},
            start_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
            duration_ns=int(info["duration"]["nanoseconds"]),
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        return BagInfo(path, False, problem=f"unreadable metadata.yaml: {exc}")


def _is_bag_dir(path: Path) -> bool:
    return path.is_dir() and ((path / METADATA_FILE).is_file() or any(path.glob("*.mcap")))


def _bag_sort_key(path: Path) -> tuple[int, str]:
    m = re.match(r"episode_(\d+)", path.name)
    return (int(m.group(1)) if m else 1 << 62, path.name)


def find_bag_dirs(paths: Sequence[Path | str]) -> list[Path]:
    """Bag folders named by paths: a bag folder, a folder of bags, or a run folder (with bags/)."""
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise BagError(f"{path} does not exist")
        if _is_bag_dir(path):
            found.append(path)
            continue
        root = path / BAGS_SUBDIR if (path / BAGS_SUBDIR).is_dir() else path
        found.extend(sorted((p for p in root.iterdir() if _is_bag_dir(p)), key=_bag_sort_key))
    unique = list(dict.fromkeys(p.resolve() for p in found))
    return unique


def list_bags(root: Path | str) -> list[BagInfo]:
    """bag_info() of every bag folder under root (a bags folder or a run folder), in episode order."""
    root = Path(root)
    if not root.exists():
        return []
    return [bag_info(p) for p in find_bag_dirs([root])]


@contextlib.contextmanager
def open_bag(path: Path | str, typestore: Typestore | None = None) -> Iterator[AnyReader]:
    """An open rosbags AnyReader of one bag (embedded definitions first, typestore as fallback).

    Raises:
        BagError: the bag cannot be opened (incomplete or not a rosbag2 folder).
    """
    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=typestore or default_typestore())
        reader.open()
    except Exception as exc:
        raise BagError(f"cannot read bag {path}: {exc}") from exc
    try:
        yield reader
    finally:
        reader.close()


def read_messages(path: Path | str, topics: Iterable[str] | None = None,
                  typestore: Typestore | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield (topic, timestamp_ns, message) of a bag with rosbags' AnyReader, in timestamp order.

    The bag's embedded definitions are used (so a bag from another build of sea_msgs
    still decodes); typestore is only the fallback for a bag without them.

    Raises:
        BagError: the bag cannot be opened (incomplete or not a rosbag2 folder).
    """
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    try:
        with AnyReader([path], default_typestore=typestore or default_typestore()) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            for conn, timestamp, raw in reader.messages(connections=conns):
                yield conn.topic, timestamp, reader.deserialize(raw, conn.msgtype)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f"cannot read bag {path}: {exc}") from exc


def read_topics(path: Path | str, topics: Iterable[str] | None = None,
                typestore: Typestore | None = None) -> dict[str, list[tuple[int, Any]]]:
    """All messages of a bag grouped by topic: {topic: [(timestamp_ns, message), ...]}."""
    out: dict[str, list[tuple[int, Any]]] = {}
    for topic, stamp, msg in read_messages(path, topics, typestore):
        out.setdefault(topic, []).append((stamp, msg))
    return out


# ---- synthetic episodes (tests, benchmarks, trying the analysis without a stand) -----------------------

REWARD_SCALE_D = 1e6  # reward per step: -(F_d - F)^2 / D (spec: D = 1e6)
CONTROL_PERIOD_NS = 10_000_000  # 100 Hz


def desired_force_n(trajectory: str, t_s: Any, duration_s: float, amplitude_n: float = 50.0) -> Any:
    """F_d(t) [N] of an EpisodeEvent.trajectory string ("sine 0.10 Hz", "chirp 0.05-0.35 Hz").

    Works on floats and numpy arrays. A chirp is linear in frequency from its first to its
    second frequency over duration_s.

    Raises:
        BagError: the string is neither form.
    """
    import numpy as np

    kind, f0_hz, f1_hz = parse_trajectory(trajectory)
    if kind == "sine":
        return amplitude_n * np.sin(2 * np.pi * f0_hz * t_s)
    rate = (f1_hz - f0_hz) / duration_s
    return amplitude_n * np.sin(2 * np.pi * (f0_hz * t_s + 0.5 * rate * t_s**2))


def parse_trajectory(trajectory: str) -> tuple[str, float, float]:
    """("sine" | "chirp", start frequency [Hz], end frequency [Hz]) of a trajectory string."""
    m = re.match(r"\s*(sine|chirp)\s+([0-9.]+)(?:\s*-\s*([0-9.]+))?\s*Hz", trajectory)
    if not m:
        raise BagError(f"trajectory {trajectory!r}: expected 'sine F Hz' or 'chirp F0-F1 Hz'")
    f0 = float(m.group(2))
    return m.group(1), f0, float(m.group(3)) if m.group(3) else f0


def synthetic_episode_messages(
    episode: int, *, trajectory: str = "sine 0.10 Hz", seconds: float = 2.0, run_id: str = "synthetic",
    start_ns: int = 1_000_000_000_000, lag_s: float = 0.2, gain: float = 1.0, noise_n: float = 1.0,
    source: str = "agent", policy_version: int = 0, seed: int = 0, learning: dict[str, float] | None = None,
    safety_states: Sequence[tuple[float, int]] = (), ground_truth: bool = True,
    used_for_learning: bool = True, learning_event: bool = True, typestore: Typestore | None = None,
) -> list[tuple[str, int, Any]]:
    """Messages of one episode as the graph publishes them: (topic, stamp_ns, rosbags message).

    The "plant" is a first-order lag (lag_s) with a gain and Gaussian noise on the force, so
    tracking error is controlled by the arguments. START and END events bracket the ticks;
    the END summary carries the reward and MAE computed from the ticks. The `learning` entries
    (entropy, approx_kl, lr, ...) come, as from the trainer, in an EVENT_UPDATE after END
    (learning_event), or in the END summary itself.

    Args:
        episode: episode index.
        trajectory: "sine F Hz" or "chirp F0-F1 Hz".
        seconds: episode length [s] (100 ticks per second).
        run_id: EpisodeEvent.run_id.
        start_ns: stamp of the first tick [ns].
        lag_s: time constant of the force response [s].
        gain: steady-state force gain.
        noise_n: standard deviation of the force noise [N].
        source: "agent" or "pid": CurrentCommand.source of /agent/current_cmd.
        policy_version: policy version stamped on commands and events.
        seed: seed of the noise, stored in the events.
        learning: extra END summary fields (entropy, approx_kl, lr, clip_fraction, ...).
        safety_states: (time [s], SafetyStatus.STATE_*) transitions to publish on /safety/status.
        ground_truth: include /sea_sim/ground_truth.
        used_for_learning: EpisodeEvent.used_for_learning.
        learning_event: put `learning` into a trailing EVENT_UPDATE instead of the END summary.
        typestore: default: default_typestore().
    """
    import numpy as np

    store = typestore or default_typestore()
    types = store.types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Force, Deriv = types["sea_msgs/msg/ForceStamped"], types["sea_msgs/msg/JointDerivatives"]
    Cmd, Event = types["sea_msgs/msg/CurrentCommand"], types["sea_msgs/msg/EpisodeEvent"]
    Status, Truth = types["sea_msgs/msg/SafetyStatus"], types["sea_msgs/msg/PlantTruth"]
    JointState = types["sensor_msgs/msg/JointState"]

    def header(ns: int) -> Any:
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="sea")

    rng = np.random.default_rng(seed)
    steps = max(2, round(seconds * 100))
    t_s = np.arange(steps) * 0.01
    f_d = desired_force_n(trajectory, t_s, seconds)
    alpha = 0.01 / max(lag_s, 0.01)
    force = np.empty(steps)
    level = 0.0
    for k in range(steps):  # first-order lag of the desired force
        level += alpha * (gain * f_d[k] - level)
        force[k] = level
    force += rng.normal(0.0, noise_n, steps)
    q = force / 2e4  # about 2.5 mrad at 50 N: a stiff spring on a pendulum
    q_dot = np.gradient(q, 0.01)
    q_ddot = np.gradient(q_dot, 0.01)
    current = np.clip(0.02 * (f_d - force), -0.75, 0.75)
    _, f0_hz, _ = parse_trajectory(trajectory)
    src = {"agent": 0, "pid": 1}[source]
    stamps = start_ns + np.arange(steps, dtype=np.int64) * CONTROL_PERIOD_NS
    base_seq = 4 * (start_ns // CONTROL_PERIOD_NS % 1_000_000)

    def event(ns: int, kind_: int, **summary: Any) -> Any:
        fields: dict[str, Any] = {name: 0 for name in _EVENT_COUNT_FIELDS}
        fields.update({name: 0.0 for name in _SUMMARY_FIELDS if name not in _EVENT_COUNT_FIELDS})
        # Like the trainer: a START does not know yet whether the episode will be learned from.
        fields.update(end_reason="", policy_version=policy_version,
                      used_for_learning=used_for_learning and kind_ != EVENT_START)
        fields.update(summary)
        return Event(header=header(ns), run_id=run_id, episode=episode, event=kind_, trajectory=trajectory,
                     frequency_hz=f0_hz, seed=seed, **fields)

    first_ns = int(stamps[0]) - 1
    out: list[tuple[str, int, Any]] = [(EPISODE_TOPIC, first_ns, event(first_ns, EVENT_START))]
    status_at = sorted(safety_states)
    for k in range(steps):
        ns, seq = int(stamps[k]), int(base_seq + 4 * k)
        while status_at and status_at[0][0] <= t_s[k]:
            _, state = status_at.pop(0)
            out.append(("/safety/status", ns, Status(
                header=header(ns), state=state, state_name=str(state), mechanism=0, reason="synthetic",
                last_change=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), transitions=0,
                estop_count=0, shutoff_count=0, boundary_count=0, stale_count=0, saturation_count=0,
                clamp_count=0, rearm_count=0, rearm_refused_count=0, motor_enabled=state in (1, 2),
                q_rad=float(q[k]), force_n=float(force[k]))))
        out.append(("/joint_states", ns, JointState(header=header(ns), name=["sea_joint"],
                                                    position=np.array([q[k]]), velocity=np.array([q_dot[k]]),
                                                    effort=np.array([], dtype=np.float64))))
        out.append(("/sea/force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(force[k]))))
        out.append(("/sea/joint_derivatives", ns, Deriv(header=header(ns), llc_seq=seq,
                                                        q_dot_rad_s=float(q_dot[k]),
                                                        q_ddot_rad_s2=float(q_ddot[k]))))
        out.append(("/agent/desired_force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(f_d[k]))))
        cmd = dict(llc_seq=seq, current_a=float(current[k]), requested_a=float(current[k]), limit=0,
                   motor_enable=True, llc_rearm=False, policy_version=policy_version if src == 0 else 0)
        out.append(("/agent/current_cmd", ns, Cmd(header=header(ns), source=src, **cmd)))
        out.append(("/current_cmd", ns, Cmd(header=header(ns), source=2, **cmd)))
        if ground_truth:
            out.append(("/sea_sim/ground_truth", ns, Truth(
                header=header(ns), q_true_rad=float(q[k]), q_dot_true_rad_s=float(q_dot[k]),
                q_measured_rad=float(q[k]), encoder_offset_rad=0.0, force_true_n=float(force[k]),
                motor_pos_rad=0.0, motor_current_a=float(current[k]), commanded_current_a=float(current[k]),
                motor_enabled=True, estop_latched=False, power_switch_on=True, status_flags=0)))
    error = f_d - force
    amplitude = float(np.max(np.abs(f_d)))
    end_ns = int(stamps[-1]) + 1
    summary = {"steps": steps, "episode_reward": float(-np.sum(error**2) / REWARD_SCALE_D),
               "mae_n": float(np.mean(np.abs(error))),
               "max_overshoot_pct": float(max(0.0, (np.max(np.abs(force)) - amplitude) / amplitude * 100)),
               "end_reason": "truncated", "sim_time_s": steps * 0.01, "wall_time_s": steps * 0.01,
               "safety_events": sum(1 for _, s in safety_states if s not in (0, 1)),
               **({} if learning_event else learning or {})}
    out.append((EPISODE_TOPIC, end_ns, event(end_ns, EVENT_END, **summary)))
    if learning_event and learning:
        out.append((EPISODE_TOPIC, end_ns + 1, event(end_ns + 1, EVENT_UPDATE, **learning)))
    return out
