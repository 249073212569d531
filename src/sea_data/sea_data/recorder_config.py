"""What the episode recorder is told (RecorderConfig) and what it says (RecorderState, RecorderStats,
TopicCounts, whole_key): plain data, no ROS; the bag logic is sea_data.recorder."""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from sea_data.format import TopicSpec


class RecorderState(enum.Enum):
    """What the recorder is doing."""

    WAITING = "waiting for messages"
    RECORDING = "recording"
    PAUSED = "paused: disk almost full"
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
    whole_episodes: tuple[str, ...] = ()  # "run_id:episode" of the newest whole episode bags, oldest first
    never_whole_episodes: tuple[str, ...] = ()  # ended episodes whose bags lack their beginning, oldest first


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
    min_free_mb: float = 200.0  # below this free space the recorder closes its bag and pauses
    compression: str = "zstd"
    # After an episode boundary the previous bag stays open this long (wall time) for messages
    # stamped before the boundary that arrive after the event (other topics, other processes),
    # counted from when the per-tick streams have passed the boundary (a busy recorder may take
    # the event seconds before the last ticks it ends).
    boundary_grace_s: float = 1.0
    # Metadata read from the run folder when a bag is opened (the trainer's config hash and git
    # revision, say); it overrides base_metadata.
    run_metadata: Callable[[Path], Mapping[str, str]] | None = None


# How many of the newest whole episode bags the recorder names on /diagnostics (whole_episodes).
WHOLE_KEPT = 16


def whole_key(run_id: str, episode: int, start_ns: int | None) -> str:
    """How the recorder names a whole episode bag to the trainer: "run_id:episode:START stamp [ns]" (a
    resumed run may number an episode again; the START stamp tells the two apart)."""
    return f"{run_id}:{episode}:{start_ns or 0}"
