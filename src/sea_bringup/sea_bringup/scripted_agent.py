"""A scripted stand-in for the agent: answers every tick on /agent/current_cmd with a set current.

For graph tests and benchmarks of the safety path, and for checking a real stand's safety layer
before any learning: ``ros2 run sea_bringup scripted_agent --ros-args -p current_a:=0.3``.
The current can be changed while it runs by publishing std_msgs/Float64 on
``/scripted_agent/current_a``. It answers each tick as soon as the tick's derivatives message
(the last of the driver's three) arrives, with ``llc_seq`` of that tick, as the tick contract asks.
On Ctrl-C it signs off (``sea_common.sign_off``): the supervisor disarms with zero current, no STALE.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from rclpy.node import Node
from std_msgs.msg import Float64

from sea_common import topics
from sea_common.node_main import run_node
from sea_common.params import declare_config, param, param_specs
from sea_common.qos import COMMAND_PUB_QOS, SENSOR_QOS
from sea_common.realtime import RealtimeParams
from sea_common.sign_off import sign_off
from sea_msgs.msg import CurrentCommand, JointDerivatives

NODE_NAME = "scripted_agent"

@dataclass(frozen=True)
class ScriptedParams(RealtimeParams):
    """The node's parameters (and realtime_priority, applied by sea_common.node_main)."""

    current_a: float = param(0.0, "Current requested on every tick (may be anything, also beyond the limits)",
                             "A", -1e308, 1e308)
    pump_a: float = param(0.0, "Adds +-pump_a with the sign of q_dot: pushes along the motion, pumping energy "
                          "into the swing (the worst case for the learning boundary; 0: off)", "A", 0.0, 10.0)
    sine_amplitude_a: float = param(0.0, "Added sinusoid amplitude (0: constant current)", "A", 0.0, 10.0)
    sine_frequency_hz: float = param(0.1, "Frequency of the added sinusoid, in LLC time", "Hz", 0.0, 50.0)


PARAMS = param_specs(ScriptedParams)


class ScriptedAgent(Node):
    """Answers each tick with ``current_a + sine_amplitude_a * sin(2 pi f t) + pump_a * sign(q_dot)``."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_config(self, ScriptedParams)
        self._current_a = p.current_a
        self._amplitude_a = p.sine_amplitude_a
        self._frequency_hz = p.sine_frequency_hz
        self._pump_a = p.pump_a
        self._pub = self.create_publisher(CurrentCommand, topics.AGENT_COMMAND.name, COMMAND_PUB_QOS)
        self.create_subscription(JointDerivatives, topics.JOINT_DERIVATIVES.name, self.on_tick, SENSOR_QOS)
        self.create_subscription(Float64, topics.SCRIPTED_SETPOINT, self.on_setpoint, 10)
        self._msg = CurrentCommand(source=CurrentCommand.SOURCE_SCRIPT, motor_enable=True)
        self._answered_seq = 0
        self.get_logger().info(f"answering every tick with {self._current_a} A")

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
        self._answered_seq = msg.llc_seq

    def sign_off(self) -> bool:
        """The supervisor disarms at once, and this agent's silence after it is no STALE."""
        return sign_off(self, self._pub, self._answered_seq, CurrentCommand.SOURCE_SCRIPT)


def main(args: list[str] | None = None) -> int:
    """Entry point: ``ros2 run sea_bringup scripted_agent``."""
    return run_node(ScriptedAgent, args, name=NODE_NAME, close=ScriptedAgent.sign_off, sigint_keeps_context=True)


if __name__ == "__main__":
    sys.exit(main())
