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
