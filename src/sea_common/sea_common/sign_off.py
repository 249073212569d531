"""An agent's sign-off: the one command that tells the supervisor this agent stops on purpose.

A ``CurrentCommand`` on /agent/current_cmd with ``limit = LIMIT_DISARMED``: the supervisor disarms at once
with exactly 0 A and counts the silence that follows as no STALE (sea_safety.supervisor). Every node that
answers ticks on /agent/current_cmd sends it first on its way out, while its ROS context is still up.
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher

from sea_msgs.msg import CurrentCommand

SIGN_OFF_ACK_S = 0.5  # how long the sign-off waits for the supervisor's reader to acknowledge it


def sign_off(node: Node, publisher: Publisher, llc_seq: int, source: int,
             ack_timeout_s: float = SIGN_OFF_ACK_S) -> bool:
    """Publish the sign-off after the answer to tick ``llc_seq``; whether it was acknowledged in time.

    False without publishing once the context is down (a SIGTERM): the supervisor then counts the
    silence as STALE, the safe side. A sign-off not acknowledged in time is logged as a warning.
    """
    if not node.context.ok():
        return False
    msg = CurrentCommand(llc_seq=llc_seq, source=source, current_a=0.0, requested_a=0.0,
                         limit=CurrentCommand.LIMIT_DISARMED, motor_enable=True, llc_rearm=False)
    msg.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(msg)
    acked = publisher.wait_for_all_acked(Duration(seconds=ack_timeout_s))
    if not acked:
        node.get_logger().warning(f"sign-off not acknowledged within {ack_timeout_s:g} s: the supervisor "
                                  "may count this stop as STALE")
    return acked
