"""Closing a bag whose writer was killed: every whole message of its MCAP file, rewritten in place as a closed bag.

A recorder killed mid-bag leaves a readable but partial bag (no MCAP summary, ``closed: false`` in its
provisional metadata.yaml; sea_data.writer). rosbags, ``ros2 bag play`` and the dataset tools want a
closed one. ``close_partial_bag`` reads the file record by record (Foxglove's mcap StreamReader, as
``ros2 bag info`` here does), writes the messages into a new bag beside it, and swaps the new MCAP file
and metadata.yaml in by atomic renames: a kill at any point leaves the old partial bag or the closed
one, never less. The restarted recorder runs it on the bags its predecessor left (EpisodeRecorder).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import yaml
from rosbags.typesys.store import Typestore

from sea_data.format import METADATA_FILE, BagError
from sea_data.writer import CLOSED_KEY, OPENING_PREFIX, EpisodeBagWriter

# A bag written to within this long may still have a live writer (it flushes every 0.5 s): left alone [s].
REPAIR_IDLE_S = 3.0
REPAIRED_KEY = "repaired"


def partial_custom_data(path: Path) -> dict[str, str] | None:
    """The custom_data of a bag left partial by its writer (closed: false); None for a closed bag or no bag."""
    try:
        info = yaml.safe_load((path / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
        custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return None
    return custom if custom.get(CLOSED_KEY) == "false" else None


def last_write_age_s(path: Path) -> float:
    """Seconds since any file of the bag folder was last written."""
    stamps = [p.stat().st_mtime for p in path.iterdir() if p.is_file()]
    return time.time() - max(stamps, default=0.0)


def _messages(mcap: Path) -> list[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time [ns], CDR data) of every whole message, in file order."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    out: list[tuple[str, str, int, bytes]] = []
    with mcap.open("rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, record.schema_id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, schema_id = channels[record.channel_id]
                    out.append((topic, schemas.get(schema_id, ""), record.log_time, bytes(record.data)))
        except (McapError, EOFError, ValueError):
            pass  # where the killed writer stopped: everything before is whole (it flushes whole chunks)
    return out


def close_partial_bag(path: Path | str, *, typestore: Typestore | None = None, reason: str = "",
                      idle_s: float = REPAIR_IDLE_S) -> int | None:
    """Rewrite a partial bag as a closed one holding every whole message of its MCAP file.

    Its custom_data stays (``complete`` included: a bag flushed whole at its END stays complete), with
    ``repaired`` saying why and how many messages, and ``closed_by`` if it had none.

    Returns:
        The messages kept, or None: the bag is closed already, not a bag of ours, or written to within
        ``idle_s`` (its writer may be alive).

    Raises:
        BagError: the bag cannot be rewritten (an unknown message type, a disk error); it is left as it was.
    """
    path = Path(path)
    custom = partial_custom_data(path)
    if custom is None or last_write_age_s(path) < idle_s:
        return None
    mcaps = sorted(path.glob("*.mcap"))
    if len(mcaps) != 1:
        raise BagError(f"{path}: {len(mcaps)} MCAP files; a bag of ours has one")
    messages = _messages(mcaps[0])
    staging = path.parent / f".repair-{path.name}"
    shutil.rmtree(staging, ignore_errors=True)  # a repair killed before
    new = staging / path.name  # the writer names its MCAP file after the folder: as the old one
    kept = {k: v for k, v in custom.items() if k != CLOSED_KEY}
    kept.setdefault("closed_by", "closed after its writer died")
    kept[REPAIRED_KEY] = f"{reason or 'closed after its writer died'}: {len(messages)} messages kept"
    try:
        with EpisodeBagWriter(new, typestore=typestore, custom_data=kept) as writer:
            for topic, msgtype, stamp_ns, data in messages:
                writer.write_raw(topic, stamp_ns, data, msgtype=msgtype or None)
        written = sorted(new.glob("*.mcap"))
        if [p.name for p in written] != [mcaps[0].name]:
            raise BagError(f"{path}: the rewritten bag has {[p.name for p in written]}, not {mcaps[0].name}")
        # The closed MCAP file first (with the old metadata.yaml the bag still reads as partial, and a
        # repair again finds every message in it), then its metadata.yaml: two atomic renames.
        os.replace(written[0], mcaps[0])
        os.replace(new / METADATA_FILE, path / METADATA_FILE)
    except BagError:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    except Exception as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise BagError(f"{path}: not rewritten: {exc}") from exc
    shutil.rmtree(staging, ignore_errors=True)
    return len(messages)


def remove_unopened_bags(bags_dir: Path | str, *, idle_s: float = REPAIR_IDLE_S) -> list[str]:
    """Remove what a writer killed while opening a bag left: folders without metadata.yaml or a message.

    That is the hidden staging folder ``EpisodeBagWriter.open`` builds a bag in (``OPENING_PREFIX``),
    and a bag folder holding only an MCAP file without any whole message (what a writer that created
    its folder in place left). A folder written to within ``idle_s`` is left alone (its writer may be
    alive), and so is any folder with a message in it.

    Returns:
        The names of the folders removed.
    """
    bags_dir = Path(bags_dir)
    removed: list[str] = []
    if not bags_dir.is_dir():
        return removed
    for path in sorted(bags_dir.iterdir()):
        if not path.is_dir() or (path / METADATA_FILE).exists():
            continue
        staging = path.name.startswith(OPENING_PREFIX)
        mcaps = sorted(path.rglob("*.mcap")) if staging else sorted(path.glob("*.mcap"))
        if not staging and not mcaps:
            continue  # not a bag folder: not ours to touch
        if any(p.stat().st_mtime > time.time() - idle_s for p in (path, *path.rglob("*"))):
            continue
        if any(_messages(m) for m in mcaps):
            continue
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            removed.append(path.name)
    return removed
