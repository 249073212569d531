"""The bag library in one import: `from sea_data.bags import ...` for scripts and notebooks.

Each role has its module (as rosbags gives its reader, writer and typesys theirs): format (what a bag of
ours is), typestore, cdr (stamps from raw bytes), writer, recorder, reader. This module defines nothing.
"""

from sea_data.cdr import (  # noqa: F401
    header_stamp_ns,
    llc_seq_of,
    seq_after_header,
    stamp_first,
)
from sea_data.format import (  # noqa: F401
    BAG_VERSION,
    BAGS_SUBDIR,
    DEFAULT_TOPICS,
    EPISODE_EVENT_TYPE,
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_COUNT_FIELDS,
    EVENT_END,
    EVENT_NAMES,
    EVENT_PAUSE,
    EVENT_RESUME,
    EVENT_START,
    EVENT_UPDATE,
    KNOWN_TOPICS,
    LEARNER_FIELDS,
    LLC_SEQ_EXTRAPOLATION,
    LLC_SEQ_PERIOD_NS,
    METADATA_FILE,
    SUMMARY_FIELDS,
    TICK_TOPIC,
    BagError,
    TopicSpec,
)
from sea_data.reader import (  # noqa: F401
    BagInfo,
    bag_info,
    find_bag_dirs,
    list_bags,
    open_bag,
    read_messages,
    read_topics,
)
from sea_data.recorder import (  # noqa: F401
    EpisodeRecorder,
    RecorderConfig,
    RecorderState,
    RecorderStats,
    TopicCounts,
)
from sea_data.typestore import (  # noqa: F401
    default_typestore,
    make_typestore,
    sea_msgs_share,
)
from sea_data.writer import (  # noqa: F401
    EpisodeBagWriter,
)
