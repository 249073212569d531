"""The sea_safety node in its own process, driven by a test node that owns /clock (fully deterministic)."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

pytestmark = pytest.mark.graph


class Bench:
    """The test side: a clock, the driver's three topics, an agent, the operator's services."""

    def __init__(self, node, wait_for) -> None:
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from sea_common.qos import COMMAND_QOS, SENSOR_QOS, STATUS_QOS
        from sea_msgs.msg import CurrentCommand, ForceStamped, JointDerivatives, SafetyStatus
        from sea_msgs.srv import Rearm

        self.node, self.wait_for = node, wait_for
        self.t_ns = 5_000_000_000
        self.commands: list = []
        self.status: list = []
        self.pub_clock = node.create_publisher(Clock, "/clock", 10)
        self.pub_joint = node.create_publisher(JointState, "/joint_states", SENSOR_QOS)
        self.pub_force = node.create_publisher(ForceStamped, "/sea/force", SENSOR_QOS)
        self.pub_deriv = node.create_publisher(JointDerivatives, "/sea/joint_derivatives", SENSOR_QOS)
        self.pub_agent = node.create_publisher(CurrentCommand, "/agent/current_cmd", COMMAND_QOS)
        node.create_subscription(CurrentCommand, "/current_cmd", self.commands.append, COMMAND_QOS)
        node.create_subscription(SafetyStatus, "/safety/status", self.status.append, STATUS_QOS)
        self.shutoff = node.create_client(Trigger, "/remote_shutoff")
        self.rearm_client = node.create_client(Rearm, "/safety/rearm")
        self._types = (Clock, JointState, ForceStamped, JointDerivatives, CurrentCommand, Trigger, Rearm)
        for pub in (self.pub_clock, self.pub_joint, self.pub_force, self.pub_deriv, self.pub_agent):
            wait_for(lambda p=pub: p.get_subscription_count() > 0, 30, f"sea_safety on {pub.topic_name}")
        wait_for(lambda: node.count_publishers("/current_cmd") > 0, 30, "sea_safety publishing /current_cmd")
        wait_for(lambda: self.shutoff.service_is_ready() and self.rearm_client.service_is_ready(), 30,
                 "the services")

    def clock(self, dt_ns: int) -> None:
        Clock = self._types[0]
        self.t_ns += dt_ns
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(self.t_ns, 10**9)
        self.pub_clock.publish(msg)

    def clock_until(self, predicate, step_ns: int = 10_000_000, limit: int = 200) -> int:
        """Be a clock: advance 10 ms every 20 ms of wall time until predicate() holds.

        Returns the simulated time that took [ns]. The pacing is that of a clock source, not a
        wait for a result: a supervisor that falls behind sees a coarser clock, never a wrong one.
        """
        start = self.t_ns
        for _ in range(limit):
            if predicate():
                return self.t_ns - start
            self.clock(step_ns)
            time.sleep(0.02)
        raise AssertionError(f"not reached within {limit} clock steps")

    def tick(self, seq: int, q: float = 0.0, force: float = 0.0, behind_ns: int = 0) -> None:
        """10 ms of simulated time, then the three sensor messages of tick ``seq``, stamped ``behind_ns``
        before the clock (the driver stamps a tick with its datagram's arrival, before the supervisor hears it)."""
        _, JointState, ForceStamped, JointDerivatives, *_ = self._types
        self.clock(10_000_000)
        stamp = self.node.get_clock().now().to_msg()
        stamp.sec, stamp.nanosec = divmod(self.t_ns - behind_ns, 10**9)
        joint = JointState(name=["sea_joint"], position=[q], velocity=[0.0])
        joint.header.stamp = stamp
        force_msg = ForceStamped(llc_seq=seq, force_n=force)
        force_msg.header.stamp = stamp
        deriv = JointDerivatives(llc_seq=seq)
        deriv.header.stamp = stamp
        self.pub_joint.publish(joint)
        self.pub_force.publish(force_msg)
        self.pub_deriv.publish(deriv)

    def agent(self, seq: int, current_a: float) -> None:
        CurrentCommand = self._types[4]
        self.pub_agent.publish(CurrentCommand(llc_seq=seq, current_a=current_a, requested_a=current_a,
                                              source=CurrentCommand.SOURCE_SCRIPT, policy_version=7))

    def command_for(self, seq: int):
        self.wait_for(lambda: any(c.llc_seq == seq for c in self.commands), 10, f"/current_cmd, tick {seq}")
        matching = [c for c in self.commands if c.llc_seq == seq]
        assert len(matching) == 1, "at most one /current_cmd per llc_seq"
        return matching[0]

    def state_is(self, name: str):
        def latest():
            return self.status[-1] if self.status and self.status[-1].state_name == name else None

        return self.wait_for(latest, 10, f"state {name}")

    def call(self, client, request):
        future = client.call_async(request)
        self.wait_for(future.done, 10, f"the answer of {client.srv_name}")
        return future.result()

    def rearm(self, area_clear: bool, encoder_recalibrated: bool):
        Rearm = self._types[6]
        return self.call(self.rearm_client, Rearm.Request(area_clear=area_clear,
                                                          encoder_recalibrated=encoder_recalibrated,
                                                          operator_note="test"))


def test_supervisor_node_gates_the_agent_and_serves_shutoff_and_rearm(launch: Callable, ros_node,
                                                                       wait_for) -> None:
    from std_srvs.srv import Trigger

    from sea_msgs.msg import CurrentCommand, SafetyStatus

    proc = launch("sea_safety", "supervisor", params={"use_sim_time": True})
    bench = Bench(ros_node, wait_for)
    bench.clock(0)
    assert bench.state_is("DISARMED").state == SafetyStatus.STATE_DISARMED  # latched: seen though late

    bench.tick(4)
    cmd = bench.command_for(4)
    assert cmd.current_a == 0.0 and cmd.limit == CurrentCommand.LIMIT_DISARMED
    assert cmd.source == CurrentCommand.SOURCE_SAFETY and cmd.motor_enable
    bench.agent(4, 0.5)
    bench.state_is("ARMED")

    bench.tick(8)
    bench.agent(8, 0.5)
    cmd = bench.command_for(8)
    assert cmd.current_a == 0.5 and cmd.limit == CurrentCommand.LIMIT_NONE and cmd.policy_version == 7
    bench.tick(12)
    bench.agent(12, 5.0)
    cmd = bench.command_for(12)
    assert cmd.current_a == 0.75 and cmd.requested_a == 5.0 and cmd.limit == CurrentCommand.LIMIT_SATURATION

    answer = bench.call(bench.shutoff, Trigger.Request())
    assert answer.success
    status = bench.state_is("SHUTOFF")
    assert not status.motor_enabled and status.shutoff_count == 1
    bench.tick(16)
    cmd = bench.command_for(16)
    assert cmd.current_a == 0.0 and not cmd.motor_enable and cmd.limit == CurrentCommand.LIMIT_SHUTOFF
    bench.agent(16, 0.5)

    refused = bench.rearm(True, False)
    assert not refused.success and "encoder_recalibrated" in refused.message
    assert refused.state == SafetyStatus.STATE_SHUTOFF
    accepted = bench.rearm(True, True)
    assert accepted.success and accepted.state == SafetyStatus.STATE_ARMED
    bench.tick(20)
    bench.agent(20, 0.5)
    cmd = bench.command_for(20)
    assert cmd.current_a == 0.5 and cmd.motor_enable and cmd.llc_rearm  # clears the LLC's e-stop once
    bench.tick(24)
    bench.agent(24, 0.5)
    assert not bench.command_for(24).llc_rearm

    bench.tick(28, q=0.3)  # beyond the learning boundary: answered at once, restoring
    cmd = bench.command_for(28)
    assert cmd.current_a == -0.2 and cmd.limit == CurrentCommand.LIMIT_BOUNDARY
    bench.state_is("BOUNDARY")

    # Simulated time passes without sensor ticks, 10 ms at a time, until the ROS-clock timer's two
    # checks declare the sensors stale (a clock that jumps once would trigger it once only).
    stale_after_ns = bench.clock_until(lambda: bench.status[-1].state_name == "STALE")
    assert stale_after_ns > 40_000_000  # not before the 40 ms timeout (and then two 20 ms checks)
    status = bench.state_is("STALE")
    assert status.mechanism == CurrentCommand.LIMIT_STALE and "sensor" in status.reason
    assert proc.alive()


@pytest.mark.parametrize("bad, fragment", [
    ({"boundary_rad": 0.35}, "boundary_rad"),  # not inside the e-stop limit
    ({"agent_limit_a": 2.0}, "agent_limit_a"),
    ({"sensor_timeout_s": -1.0}, "sensor_timeout_s"),
])
def test_bad_parameter_exits_2_naming_it(launch: Callable, bad: dict, fragment: str, wait_for) -> None:
    proc = launch("sea_safety", "supervisor", params=bad)
    wait_for(lambda: not proc.alive(), 30, "the supervisor to exit")
    assert proc.proc.returncode == 2
    lines = [line for line in proc.output().splitlines() if line.strip()]
    assert len(lines) == 1 and f"'{fragment}'" in lines[0], lines


def test_the_supervisor_reports_the_agents_answer_latency_on_diagnostics(launch: Callable, ros_node,
                                                                          wait_for) -> None:
    """Tick stamp to the answer's arrival at the supervisor (the motor path's own view of the deadline).

    Each answer is sent with the clock standing still after its tick, so its latency is how far the tick's
    stamp lies behind the clock: after the first (which arms), 45 ms for three ticks (later than
    agent_timeout_s, 30 ms: misses), then 12 ms. The supervisor may not yet have the newest /clock when
    the answer comes (another topic): up to one 10 ms step less.
    """
    from diagnostic_msgs.msg import DiagnosticArray

    reports: list[dict[str, str]] = []

    def on_diagnostics(msg) -> None:
        reports.extend({kv.key: kv.value for kv in s.values} | {"_message": s.message}
                       for s in msg.status if s.name == "sea_safety: agent answers")

    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    launch("sea_safety", "supervisor", params={"use_sim_time": True, "diagnostics_period_s": 0.2})
    bench = Bench(ros_node, wait_for)
    # The first answer arms (DISARMED -> ARMED) and is not counted: the figures are of the agent in control.
    for seq, behind_ms in enumerate([45, 45, 45, 45, 12, 12, 12, 12, 12], start=1):  # stamps never go back
        bench.tick(seq, behind_ns=behind_ms * 1_000_000)
        bench.agent(seq, 0.1)
        bench.command_for(seq)  # answered before the clock moves on
    bench.state_is("ARMED")
    last = wait_for(lambda: next((r for r in reversed(reports) if r["total_ticks"] == "8"), None), 10,
                    "a report of the 8 answers")
    assert last["total_deadline_misses"] == "3", last
    assert 35.0 - 0.1 <= float(last["total_latency_max_ms"]) <= 45.0 + 0.1, last
    assert 2.0 - 0.1 <= float(last["total_latency_p50_ms"]) <= 12.0 + 0.1, last
    window = [r for r in reports if r["ticks"] != "0"]
    assert sum(int(r["ticks"]) for r in window) == 8 and sum(int(r["deadline_misses"]) for r in window) == 3
    assert any("later than 30 ms" in r["_message"] for r in window)
