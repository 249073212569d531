"""What a bag of ours is: file names, the episode events, the recorded topics, and BagError (no rclpy)."""

from __future__ import annotations

from dataclasses import dataclass

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from sea_common import topics

BAG_VERSION = 9
EPISODE_EVENT_TYPE = topics.EPISODE.msgtype
EPISODE_TOPIC = topics.EPISODE.name
TICK_TOPIC = topics.TICK_TOPIC  # the driver's per-tick sample: its stamp is the tick's time
LLC_SEQ_PERIOD_NS = 2_500_000  # the LLC's datagrams are numbered at 400 Hz (a tick every 4)
LLC_SEQ_EXTRAPOLATION = 400  # sequence numbers (1 s) over which a tick's stamp is extrapolated
# Published on every tick whatever the episode (the driver's, the supervisor's, the simulator's): once
# each of them has brought a message stamped at or past a boundary, the bag before it has all of its own.
STREAM_TOPICS = (topics.FORCE.name, topics.JOINT_STATES.name, topics.JOINT_DERIVATIVES.name,
                 topics.MOTOR_COMMAND.name, topics.GROUND_TRUTH.name)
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




SUMMARY_FIELDS = (
    "steps", "episode_reward", "mae_n", "max_overshoot_pct", "entropy", "approx_kl", "clip_fraction",
    "explained_variance", "lr", "loss_policy", "loss_value", "kl_coeff", "safety_events", "overridden_steps",
    "wall_time_s", "sim_time_s", "end_reason", "policy_version", "used_for_learning",
)


EVENT_COUNT_FIELDS = ("steps", "safety_events", "overridden_steps", "policy_version")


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


# The bags' view of the graph's one topic table (sea_common.topics): the offered QoS stored in a bag is
# what the topic's writers offer, so `ros2 bag play` republishes it the same way.
KNOWN_TOPICS: dict[str, TopicSpec] = {
    t.name: TopicSpec(t.msgtype, reliable=t.qos.reliable, transient_local=t.qos.transient_local,
                      depth=t.qos.writer_depth)
    for t in topics.TOPICS.values()
}
# Recorded unless the topic list says otherwise.
DEFAULT_TOPICS: tuple[str, ...] = topics.RECORDED_TOPICS
