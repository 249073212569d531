"""The ROS side of the tick join: the driver's three sensor topics subscribed once, for every node that acts on ticks.

The supervisor and the agent's control loop both call ``subscribe_ticks``; the join itself
(sea_common.tick_join) is plain Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState

from sea_common import topics
from sea_common.qos import SENSOR_QOS
from sea_common.tick_join import JoinedTick, TickJoin
from sea_msgs.msg import ForceStamped, JointDerivatives


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (the join's key: exact, unlike float seconds)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def subscribe_ticks(node: Node, on_tick: Callable[[JoinedTick], None], joint_name: str | None = None) -> TickJoin:
    """Subscribe /joint_states, /sea/force and /sea/joint_derivatives; ``on_tick`` gets each joined tick.

    ``joint_name`` picks q out of a named /joint_states (a joint missing from it gives q = NaN, which
    the readers treat as a bad sample); None takes the first position. Returns the join (its counters).
    """
    join = TickJoin()

    def deliver(tick: JoinedTick | None) -> None:
        if tick is not None:
            on_tick(tick)

    def on_joint_states(msg: JointState) -> None:
        index = 0
        if joint_name is not None and msg.name:
            names = list(msg.name)
            index = names.index(joint_name) if joint_name in names else -1
        q_rad = float(msg.position[index]) if 0 <= index < len(msg.position) else math.nan
        deliver(join.add_joint_state(stamp_ns(msg.header.stamp), q_rad))

    def on_force(msg: ForceStamped) -> None:
        deliver(join.add_force(stamp_ns(msg.header.stamp), msg.llc_seq, msg.force_n))

    def on_derivatives(msg: JointDerivatives) -> None:
        deliver(join.add_derivatives(stamp_ns(msg.header.stamp), msg.llc_seq, msg.q_dot_rad_s, msg.q_ddot_rad_s2))

    node.create_subscription(JointState, topics.JOINT_STATES.name, on_joint_states, SENSOR_QOS)
    node.create_subscription(ForceStamped, topics.FORCE.name, on_force, SENSOR_QOS)
    node.create_subscription(JointDerivatives, topics.JOINT_DERIVATIVES.name, on_derivatives, SENSOR_QOS)
    return join
