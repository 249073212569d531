"""Finding, listing and reading our bags (rosbags' AnyReader with our typestore)."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys.store import Typestore

from sea_data.format import (
    BAGS_SUBDIR,
    METADATA_FILE,
    BagError,
)
from sea_data.typestore import default_typestore

# ---- reading -----------------------------------------------------------------------------


@dataclass
class BagInfo:
    """What metadata.yaml says about a bag (or why it cannot be read)."""

    path: Path
    complete: bool  # metadata.yaml present and the bag was closed (else: counts up to its last flush)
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
        closed = str((info.get("custom_data") or {}).get("closed", "")) != "false"
        return BagInfo(
            path=path,
            # Not closed: the writer's provisional metadata (sea_data.writer), killed before close, no MCAP
            # summary; what it says holds up to the writer's last flush.
            complete=closed,
            custom_data={str(k): str(v) for k, v in (info.get("custom_data") or {}).items()},
            counts={t["topic_metadata"]["name"]: int(t["message_count"]) for t in topics},
            types={t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in topics},
            start_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
            duration_ns=int(info["duration"]["nanoseconds"]),
            problem="" if closed else ("not closed: the bag was never closed (writer killed or disk full); "
                                       "`ros2 bag info` counts what it holds"),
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
