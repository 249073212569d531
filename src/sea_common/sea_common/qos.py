"""QoS profiles of the graph, each chosen for its contract."""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# 100 Hz sensor topics: reliable (on loopback it costs nothing in the normal case,
# and bags must hold every sample), keep-last 10 so a slow reader drops old samples
# instead of building a queue that adds latency to the control loop.
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Current commands: reliable, and a short history: with depth 1 a writer may overwrite a command
# a slower reader (the recorder, the trainer's record of what was applied) has not acknowledged
# yet, and that command is lost to it. Readers act on the newest by its llc_seq.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# The writers of those two kinds keep a deeper history than their live readers take: a reader
# starved for a moment (the recorder on a loaded machine, with the graph in lockstep at 2x real
# time) asks for what it missed, and a keep-last 10 writer had overwritten it 50 ms later (seen:
# 1-3 ticks of every topic missing from a bag under load). Depth is not part of QoS matching, and a
# keep-last writer never blocks, so the control loop's readers keep their short queues.
WRITER_HISTORY_DEPTH = 200  # 2 s at 100 Hz

SENSOR_PUB_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=WRITER_HISTORY_DEPTH,
    reliability=SENSOR_QOS.reliability,
    durability=SENSOR_QOS.durability,
)

COMMAND_PUB_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=WRITER_HISTORY_DEPTH,
    reliability=COMMAND_QOS.reliability,
    durability=COMMAND_QOS.durability,
)

# /safety/status: latched, so a node that starts late sees the present state at once.
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Episode events and other low-rate records: every one matters, none may be dropped.
EVENT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
