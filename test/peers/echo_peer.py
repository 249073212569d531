"""Test peer: echoes every sea_msgs message type and answers a Rearm service, in its own process."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

import sea_msgs.msg
import sea_msgs.srv
from sea_common.qos import EVENT_QOS

MESSAGE_TYPES = ["ForceStamped", "JointDerivatives", "CurrentCommand", "SafetyStatus", "EpisodeEvent", "PlantTruth"]


class EchoPeer(Node):
    def __init__(self) -> None:
        super().__init__("echo_peer")
        self._pubs = {}
        self._subs = []
        for name in MESSAGE_TYPES:
            msg_type = getattr(sea_msgs.msg, name)
            self._pubs[name] = self.create_publisher(msg_type, f"/echo_out/{name}", EVENT_QOS)
            self._subs.append(self.create_subscription(
                msg_type, f"/echo_in/{name}", lambda msg, n=name: self._pubs[n].publish(msg), EVENT_QOS))
        self.create_service(sea_msgs.srv.Rearm, "/echo/rearm", self.on_rearm)
        self.get_logger().info("echo peer ready")

    def on_rearm(self, request: sea_msgs.srv.Rearm.Request, response: sea_msgs.srv.Rearm.Response):
        response.success = request.encoder_recalibrated and request.area_clear
        response.message = request.operator_note[::-1]
        response.state = 7
        return response


def main() -> int:
    rclpy.init(args=sys.argv)
    node = EchoPeer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
