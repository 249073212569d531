"""`ros2 bag info`: a rosbag2 bag's metadata, read with rosbags and printed as rosbag2 prints it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from rosbags.rosbag2 import Reader, ReaderError

_LABEL_WIDTH = 19  # rosbag2 aligns every value after "Topic information: "
_STORAGE_BY_SUFFIX = {".mcap": "mcap", ".db3": "sqlite3"}


class BagError(ValueError):
    """A path that is not a readable rosbag2 bag; the message says why."""


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int
    serialization_format: str


@dataclass(frozen=True)
class BagSummary:
    """What `ros2 bag info` shows."""

    files: list[str]
    size_bytes: int
    storage_id: str
    ros_distro: str
    duration_ns: int
    start_ns: int
    message_count: int
    topics: list[TopicSummary] = field(default_factory=list)
    partial: bool = False  # the writer never closed it (killed): read by scanning, up to its last chunk

    @property
    def services(self) -> list[TopicSummary]:
        """Service event topics (recorded services), shown apart as rosbag2 does."""
        return [t for t in self.topics if _is_service_event(t)]


def _is_service_event(topic: TopicSummary) -> bool:
    return topic.name.endswith("/_service_event") and topic.msgtype.endswith("_Event")


def open_reader(path: Path) -> Reader:
    """An opened rosbags Reader for a bag folder, an .mcap or a .db3 file.

    Raises:
        BagError: The path does not exist or is not a readable bag.
    """
    if not path.exists():
        raise BagError(f"bag '{path}' does not exist")
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError, ValueError) as exc:
        hint = " (a bag folder needs its metadata.yaml)" if path.is_dir() else ""
        raise BagError(f"cannot read bag '{path}'{hint}: {exc}") from None
    return reader


def _not_closed(path: Path) -> bool:
    """metadata.yaml says the writer never closed the bag (sea_data.writer's closed: 'false')."""
    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return str((meta.get("custom_data") or {}).get("closed", "")) == "false"
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return False


def summarize_partial(path: Path) -> BagSummary:
    """A bag whose writer was killed: its MCAP file has no summary; count what its chunks hold.

    Foxglove's mcap StreamReader reads records in order and ends with EndOfFile where the file
    stops; everything before is whole (the writer flushes whole chunks).
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    files = sorted(path.glob("*.mcap"))
    counts: dict[int, int] = {}
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    first, last = None, None
    for file in files:
        with open(file, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                        first = record.log_time if first is None else min(first, record.log_time)
                        last = record.log_time if last is None else max(last, record.log_time)
            except (McapError, EOFError, ValueError):
                pass  # the end of what was written
    topics = [TopicSummary(name=c.topic, msgtype=schemas[c.schema_id].name if c.schema_id in schemas else "",
                           count=counts.get(cid, 0), serialization_format=c.message_encoding)
              for cid, c in sorted(channels.items(), key=lambda item: item[1].topic)]
    total = sum(counts.values())
    return BagSummary(files=[f.name for f in files], size_bytes=sum(f.stat().st_size for f in files),
                      storage_id="mcap", ros_distro="rosbags", duration_ns=(last - first) if total else 0,
                      start_ns=first or 0, message_count=total, topics=topics, partial=True)


def summarize(path: Path) -> BagSummary:
    """Read a bag's metadata and per-topic counts (a partial bag of a killed writer by scanning it).

    Raises:
        BagError: The path is not a readable bag.
    """
    if path.is_dir() and _not_closed(path):
        return summarize_partial(path)
    reader = open_reader(path)
    try:
        if path.is_dir():
            try:
                meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
                files = [Path(p).name for p in meta.get("relative_file_paths", [])]
                storage_id = str(meta.get("storage_identifier", ""))
            except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
                raise BagError(f"cannot read {path / 'metadata.yaml'}: {exc}") from None
            size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        else:
            files = [path.name]
            storage_id = _STORAGE_BY_SUFFIX.get(path.suffix, path.suffix.lstrip("."))
            size = path.stat().st_size
        count = reader.message_count
        # rosbags reports end and duration one nanosecond past the last message; rosbag2 does not.
        duration = max(0, reader.duration - 1) if count else 0
        start = reader.start_time if count else 0
        topics = [
            TopicSummary(name=name, msgtype=info.msgtype or "", count=info.msgcount,
                         serialization_format=getattr(info.connections[0].ext, "serialization_format", "cdr")
                         if info.connections else "cdr")
            for name, info in sorted(reader.topics.items())
        ]
        return BagSummary(files=files, size_bytes=size, storage_id=storage_id,
                          ros_distro=reader.ros_distro or "unknown", duration_ns=duration,
                          start_ns=start, message_count=count, topics=topics)
    finally:
        reader.close()


def format_size(size_bytes: int) -> str:
    """1024-based size with one decimal, as rosbag2 prints it ("48.3 KiB", "512 B")."""
    size = float(size_bytes)
    units = ["B", "KiB", "MiB", "GiB", "TiB"]
    index = 0
    while size >= 1024 and index < len(units) - 1:
        size /= 1024
        index += 1
    return f"{size:.0f} {units[0]}" if index == 0 else f"{size:.1f} {units[index]}"


def format_seconds(ns: int) -> str:
    """Seconds with nine decimals ("9.990000000")."""
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def format_time_point(ns: int) -> str:
    """Local date and time with nanoseconds, then epoch seconds: "Jan  2 2026 10:15:04.120000000 (...)"."""
    local = time.localtime(ns // 1_000_000_000)
    day = f"{local.tm_mday:2d}"  # strftime's %e (space-padded day) is not portable
    stamp = time.strftime(f"%b {day} %Y %H:%M:%S", local)
    return f"{stamp}.{ns % 1_000_000_000:09d} ({format_seconds(ns)})"


def format_info(summary: BagSummary) -> str:
    """The text of `ros2 bag info`, line for line (without the leading blank line)."""
    pad = " " * _LABEL_WIDTH
    lines = ["Files:             " + (summary.files[0] if summary.files else "")]
    lines += [pad + f for f in summary.files[1:]]
    topics = [t for t in summary.topics if not _is_service_event(t)]
    services = summary.services
    service_messages = sum(s.count for s in services)
    lines += [
        f"Bag size:          {format_size(summary.size_bytes)}",
        f"Storage id:        {summary.storage_id}",
        f"ROS Distro:        {summary.ros_distro}",
        f"Duration:          {format_seconds(summary.duration_ns)}s",
        f"Start:             {format_time_point(summary.start_ns)}",
        f"End:               {format_time_point(summary.start_ns + summary.duration_ns)}",
        f"Messages:          {summary.message_count - service_messages}",
    ]
    topic_lines = [f"Topic: {t.name} | Type: {t.msgtype} | Count: {t.count} | "
                   f"Serialization Format: {t.serialization_format}" for t in topics]
    lines.append("Topic information: " + (topic_lines[0] if topic_lines else ""))
    lines += [pad + line for line in topic_lines[1:]]
    lines.append(f"Service:           {len(services)}")
    service_lines = [f"Service: {s.name.removesuffix('/_service_event')} | "
                     f"Type: {s.msgtype.removesuffix('_Event')} | Event Count: {s.count} | "
                     f"Serialization Format: {s.serialization_format}" for s in services]
    lines.append("Service information: " + (service_lines[0] if service_lines else ""))
    lines += [" " * (_LABEL_WIDTH + 2) + line for line in service_lines[1:]]
    if summary.partial:
        lines.append("Incomplete:        yes (writer did not close it: counted up to its last flushed chunk)")
    return "\n".join(lines)
