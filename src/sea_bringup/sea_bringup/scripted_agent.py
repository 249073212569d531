"""A scripted stand-in for the agent: answers every tick on /agent/current_cmd with a set current.

For graph tests and benchmarks of the safety path, and for checking a real stand's safety layer
before any learning: ``ros2 run sea_bringup scripted_agent --ros-args -p current_a:=0.3``.
The current can be changed while it runs by publishing std_msgs/Float64 on
``/scripted_agent/current_a``. It answers each tick as soon as the tick's derivatives message
(the last of the driver's three) arrives, with ``llc_seq`` of that tick, as the tick contract asks.
"""

from __future__ import annotations

import math
import sys

import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64

from sea_common import topics
from sea_common.executor import make_executor
from sea_common.params import ParameterError, ParamSpec, declare_parameters
from sea_common.qos import COMMAND_PUB_QOS, SENSOR_QOS
from sea_common.realtime import apply_realtime_priority
from sea_common.spin import spin_until_shutdown
from sea_msgs.msg import CurrentCommand, JointDerivatives

NODE_NAME = "scripted_agent"

PARAMS = [
    ParamSpec("current_a", 0.0, "Current requested on every tick (may be anything, also beyond the limits)",
              unit="A", low=-1e308, high=1e308),
    ParamSpec("realtime_priority", 0, "SCHED_FIFO priority of all the node's threads (0: normal scheduling)",
              low=0, high=99),
    ParamSpec("pump_a", 0.0, "Adds +-pump_a with the sign of q_dot: pushes along the motion, pumping energy "
              "into the swing (the worst case for the learning boundary; 0: off)", unit="A", low=0.0, high=10.0),
    ParamSpec("sine_amplitude_a", 0.0, "Added sinusoid amplitude (0: constant current)", unit="A",
              low=0.0, high=10.0),
    ParamSpec("sine_frequency_hz", 0.1, "Frequency of the added sinusoid, in LLC time", unit="Hz",
              low=0.0, high=50.0),
]


class ScriptedAgent(Node):
    """Answers each tick with ``current_a + sine_amplitude_a * sin(2 pi f t) + pump_a * sign(q_dot)``."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_parameters(self, PARAMS)
        self._current_a = float(p["current_a"])
        self._amplitude_a = float(p["sine_amplitude_a"])
        self._frequency_hz = float(p["sine_frequency_hz"])
        self._pump_a = float(p["pump_a"])
        self._pub = self.create_publisher(CurrentCommand, topics.AGENT_COMMAND.name, COMMAND_PUB_QOS)
        self.create_subscription(JointDerivatives, topics.JOINT_DERIVATIVES.name, self.on_tick, SENSOR_QOS)
        self.create_subscription(Float64, topics.SCRIPTED_SETPOINT, self.on_setpoint, 10)
        self._msg = CurrentCommand(source=CurrentCommand.SOURCE_SCRIPT, motor_enable=True)
        self.get_logger().info(f"answering every tick with {self._current_a} A")
        apply_realtime_priority(p["realtime_priority"], self.get_logger())

    def on_setpoint(self, msg: Float64) -> None:
        self._current_a = msg.data
        self.get_logger().info(f"now answering with {self._current_a} A")

    def on_tick(self, msg: JointDerivatives) -> None:
        t_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        current = self._current_a
        if self._amplitude_a:
            current += self._amplitude_a * math.sin(2.0 * math.pi * self._frequency_hz * t_s)
        if self._pump_a:
            current += math.copysign(self._pump_a, msg.q_dot_rad_s)
        out = self._msg
        out.header.stamp = msg.header.stamp
        out.llc_seq = msg.llc_seq
        out.current_a = current
        out.requested_a = current
        self._pub.publish(out)


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run sea_bringup scripted_agent``."""
    rclpy.init(args=args)
    try:
        node = ScriptedAgent()
    except ParameterError as exc:
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
