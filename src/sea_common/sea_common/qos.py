"""rclpy QoS profiles of the graph, built from the contracts of `sea_common.topics` (the one table)."""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from sea_common import topics
from sea_common.topics import QosContract


def reader_qos(contract: QosContract) -> QoSProfile:
    """The profile a live reader of the contract subscribes with."""
    return _profile(contract, contract.reader_depth)


def writer_qos(contract: QosContract) -> QoSProfile:
    """The profile a writer of the contract publishes with (a deeper history for starved readers)."""
    return _profile(contract, contract.writer_depth)


def _profile(contract: QosContract, depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if contract.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if contract.transient_local else DurabilityPolicy.VOLATILE,
    )


# The profiles by contract; why each contract is what it is: sea_common/topics.py.
SENSOR_QOS = reader_qos(topics.SENSOR)
COMMAND_QOS = reader_qos(topics.COMMAND)
WRITER_HISTORY_DEPTH = topics.SENSOR.writer_depth  # 2 s at 100 Hz
SENSOR_PUB_QOS = writer_qos(topics.SENSOR)
COMMAND_PUB_QOS = writer_qos(topics.COMMAND)
STATUS_QOS = reader_qos(topics.STATUS)
EVENT_QOS = reader_qos(topics.EVENT)
DEFAULT_QOS = reader_qos(topics.DEFAULT)
