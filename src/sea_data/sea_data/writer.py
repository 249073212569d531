"""EpisodeBagWriter: one rosbag2 bag (MCAP) with its message definitions, written with rosbags."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from io import StringIO
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9
from rosbags.typesys.store import Typestore

from sea_data.format import (
    BAG_VERSION,
    KNOWN_TOPICS,
    METADATA_FILE,
    BagError,
    TopicSpec,
)
from sea_data.typestore import default_typestore

# A SIGKILL loses at most this much of a bag being written [s]: the MCAP chunk in memory is written out
# and the file flushed this often (rosbags keeps up to 1 MiB in memory otherwise: a killed recorder left
# 0 bytes). The page cache keeps what was written when the process dies; fsync is for close().
FLUSH_PERIOD_S = 0.5
# custom_data key of a bag still being written (metadata.yaml at open and at every flush): "false"
# until close() writes the MCAP summary and rosbags' own metadata.yaml (without the key) replaces it.
# A partial bag is read by scanning (ros2 bag info, mcap's StreamReader).
CLOSED_KEY = "closed"
# Name prefix of the hidden folder a bag is built in while it opens (EpisodeBagWriter.open).
OPENING_PREFIX = ".opening-"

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
        flush_period_s: write the pending chunk out and metadata.yaml anew at least this often [s].
    """

    def __init__(self, path: Path | str, *, typestore: Typestore | None = None,
                 topics: Mapping[str, TopicSpec] | None = None,
                 custom_data: Mapping[str, str] | None = None, compression: str = "zstd",
                 flush_period_s: float = FLUSH_PERIOD_S) -> None:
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
        self.flush_period_s = flush_period_s
        self._last_flush_s = 0.0
        self._unflushed = False  # messages written since the last flush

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
        """Create the bag folder, its MCAP file and its provisional metadata.yaml, as one step.

        The folder is built under a hidden staging folder beside it (``OPENING_PREFIX``) and renamed
        into place once both files are there: a writer killed while opening leaves no bag folder
        without its metadata.yaml, only a staging folder without messages (``remove_unopened_bags``).
        """
        if self.path.exists():
            raise BagError(f"{self.path} exists already: choose a new bag folder")
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f"{OPENING_PREFIX}{self.path.name}.", dir=parent))
        writer = Writer(staging / self.path.name, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        self._writer = writer
        self._open = True
        self.flush()  # metadata.yaml from the start: even an empty partial bag is a bag
        try:
            if self.path.exists():  # rename() would replace an empty folder made meanwhile
                raise BagError(f"{self.path} exists already: choose a new bag folder")
            os.rename(writer.path, self.path)
        except (OSError, BagError):
            self.abort()
            shutil.rmtree(staging, ignore_errors=True)
            raise
        # The open MCAP file moves with its folder; rosbags' close() writes to these paths.
        writer.path, writer.metapath = self.path, self.path / METADATA_FILE
        assert writer.storage is not None
        writer.storage.path = self.path / writer.storage.path.name
        os.rmdir(staging)  # no fsync here: it can stall the recorder's thread for seconds; close() syncs

    def flush(self) -> None:
        """Write the MCAP chunk in memory out and metadata.yaml anew (marked not closed).

        The chunk goes out whole (schemas and channels of new topics are in it, as MCAP allows), so a
        reader scanning a file that ends without its summary finds every message up to here.
        """
        if not self._open or self._writer is None:
            return
        storage = self._writer.storage  # rosbags' McapWriter (0.11.9): its pending chunk and file
        assert storage is not None
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self._write_metadata_yaml()
        self._last_flush_s = time.monotonic()
        self._unflushed = False

    def flush_if_due(self) -> None:
        """flush() if messages wait in memory since more than flush_period_s ago (call it when idle, too:
        the last messages before a pause in the stream are then on disk within the period)."""
        if self._unflushed and time.monotonic() - self._last_flush_s >= self.flush_period_s:
            self.flush()

    def _write_metadata_yaml(self) -> None:
        """metadata.yaml as rosbags writes it at close (Writer.close, rosbags 0.11.9), with closed=false."""
        from ruamel.yaml import YAML

        w = self._writer
        assert w is not None and w.storage is not None
        count = sum(w.counts.values())
        start = w.min_timestamp if count else 0
        duration = max(0, w.max_timestamp - w.min_timestamp) if count else 0
        dump_qos = dump_qos_v9 if w.version >= 9 else dump_qos_v8
        info = {
            "version": w.version,
            "storage_identifier": "mcap",
            "relative_file_paths": [w.storage.path.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": c.ext.serialization_format,
                                    "offered_qos_profiles": dump_qos(c.ext.offered_qos_profiles),
                                    "type_description_hash": c.digest},
                 "message_count": w.counts[c.id]}
                for c in w.connections
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": w.storage.path.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": count}],
            "custom_data": {**self.custom_data, CLOSED_KEY: "false"},
            "ros_distro": "rosbags",
        }
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        text = StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, text)
        path = Path(w.path) / METADATA_FILE  # the staging folder while open() runs
        tmp = path.with_suffix(".yaml.tmp")
        tmp.write_text(text.getvalue(), "utf8")
        tmp.replace(path)  # atomic: a kill leaves the old or the new one, never half of one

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
        self._unflushed = True
        self.flush_if_due()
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
        for key, value in self.custom_data.items():  # no CLOSED_KEY: close's metadata.yaml replaces it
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
