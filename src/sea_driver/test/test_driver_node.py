"""The sea_driver node in its own process, against a UDP peer in the test playing the LLC."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus

from sea_common.llc_protocol import (
    CMD_ENABLE,
    CMD_REARM,
    STATUS_ESTOP_LATCHED,
    CommandDatagram,
    ProtocolError,
    StateDatagram,
    unpack_command,
)

pytestmark = pytest.mark.graph


CYCLE_S = 0.0025


def stamp_of(seq: int) -> Time:
    """The stamp the driver gives tick ``seq`` with stamp_source llc_time (the peer's clock)."""
    ns = round((10.0 + seq * CYCLE_S) * 1e9)
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LlcPeer:
    """The LLC's side of the protocol: sends state datagrams, collects the driver's commands."""

    def __init__(self, driver_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.driver = ("127.0.0.1", driver_port)
        self.commands: list[CommandDatagram] = []
        self.bad = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(256)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                self.commands.append(unpack_command(data))
            except ProtocolError:
                self.bad += 1

    def send(self, seq: int, q: float = 0.0, force: float = 0.0, ack: int = 0, flags: int = 0) -> None:
        self.sock.sendto(StateDatagram(seq, ack, 10.0 + seq * CYCLE_S, q, 0.0, force, 0.0, flags).pack(),
                         self.driver)

    def warm_up(self, got: dict[str, list], wait_for) -> int:
        """Send ticks until all three topics deliver (discovery done both ways); returns the next seq.

        Waiting on delivery, not on a fixed sleep: the first ticks may go to a subscriber the
        driver has not matched yet, so a test counts only what follows the warm-up.
        """
        seq = 0
        deadline = time.monotonic() + 30.0
        while not (got["joint"] and got["force"] and got["deriv"]):
            assert time.monotonic() < deadline, "the driver's topics never arrived"
            for _ in range(4):  # one tick's worth of LLC cycles
                self.send(seq)
                seq += 1
            time.sleep(0.02)
        last = stamp_of(seq - 4)
        wait_for(lambda: all(got[k] and got[k][-1].header.stamp == last for k in ("joint", "force", "deriv")),
                 5, "the last warm-up tick on all three topics")
        for messages in got.values():
            messages.clear()
        wait_for(lambda: len(self.answering(seq - 4)) == 1, 5, "the watchdog zero for the last warm-up tick")
        self.commands.clear()
        return seq

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.driver)

    def answering(self, seq: int) -> list[CommandDatagram]:
        return [c for c in self.commands if c.ack_state_seq == seq]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.sock.close()


@pytest.fixture
def driver_and_peer(launch: Callable, ros_node, request: pytest.FixtureRequest):
    extra = getattr(request, "param", {})
    local_port = free_port()
    peer = LlcPeer(local_port)
    proc = launch("sea_driver", "driver", params={
        "local_port": local_port, "llc_port": peer.port, "stamp_source": "llc_time",
        "diagnostics_period_s": 0.2, **extra})
    try:
        yield proc, peer, ros_node
    finally:
        peer.close()


def _subscribe(node, wait_for) -> dict[str, list]:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from sea_common.qos import SENSOR_QOS
    from sea_msgs.msg import ForceStamped, JointDerivatives

    got: dict[str, list] = {"joint": [], "force": [], "deriv": [], "diag": []}
    node.create_subscription(JointState, "/joint_states", got["joint"].append, SENSOR_QOS)
    node.create_subscription(ForceStamped, "/sea/force", got["force"].append, SENSOR_QOS)
    node.create_subscription(JointDerivatives, "/sea/joint_derivatives", got["deriv"].append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, 10)
    wait_for(lambda: node.count_publishers("/sea/joint_derivatives") > 0 and
             node.count_publishers("/joint_states") > 0, 30, "the driver's publishers")
    return got


def test_ticks_publish_three_topics_with_one_stamp_and_the_watchdog_answers(driver_and_peer,
                                                                            wait_for) -> None:
    proc, peer, node = driver_and_peer
    got = _subscribe(node, wait_for)
    base = peer.warm_up(got, wait_for)
    for seq in range(base, base + 13):
        peer.send(seq, q=0.001 * (seq - base))
    wait_for(lambda: len(got["deriv"]) >= 4 and len(got["joint"]) >= 4 and len(got["force"]) >= 4, 10,
             "4 ticks on all three topics")
    ticks = [base, base + 4, base + 8, base + 12]
    assert [m.llc_seq for m in got["force"]] == ticks  # only seq % 4 == 0
    assert [m.llc_seq for m in got["deriv"]] == ticks
    for seq, joint, force, deriv in zip(ticks, got["joint"], got["force"], got["deriv"], strict=True):
        assert joint.header.stamp == force.header.stamp == deriv.header.stamp == stamp_of(seq)  # LLC clock
        assert joint.name == ["sea_joint"] and joint.velocity[0] == deriv.q_dot_rad_s
    assert got["joint"][2].position[0] == pytest.approx(0.008)
    assert got["deriv"][2].q_dot_rad_s == pytest.approx(0.4)  # 0.004 rad per 10 ms of LLC time
    # No /current_cmd publisher at all: the watchdog answers every tick with zero, motor disabled.
    wait_for(lambda: len(peer.answering(base + 12)) == 1, 5, "the watchdog's answer to the last tick")
    for seq in ticks:
        (cmd,) = peer.answering(seq)
        assert cmd.current_a == 0.0 and cmd.flags == 0
    assert proc.alive()


def test_current_cmd_is_forwarded_with_its_tick_and_flags(driver_and_peer, wait_for) -> None:
    import rclpy

    from sea_common.qos import COMMAND_QOS
    from sea_msgs.msg import CurrentCommand

    proc, peer, node = driver_and_peer
    got = _subscribe(node, wait_for)
    # The driver forwards only the supervisor's writer: this one is a node of that name (no other writes).
    commander = rclpy.create_node("sea_safety", context=node.context)
    try:
        pub = commander.create_publisher(CurrentCommand, "/current_cmd", COMMAND_QOS)
        wait_for(lambda: pub.get_subscription_count() > 0, 30, "the driver's /current_cmd subscription")
        # The graph names a new writer late (first as _NODE_NAME_UNKNOWN_): a command before the driver
        # trusts it is dropped, rightly; wait for the driver's own word.
        wait_for(lambda: "one trusted writer" in proc.output(), 30, "the driver trusting /sea_safety's writer")
        k = peer.warm_up(got, wait_for)
        peer.send(k)
        wait_for(lambda: len(peer.answering(k)) == 1, 10, "the watchdog's zero for tick k (nothing came yet)")
        pub.publish(CurrentCommand(llc_seq=k, current_a=0.4, motor_enable=True, llc_rearm=True,
                                   source=CurrentCommand.SOURCE_SAFETY))
        wait_for(lambda: len(peer.answering(k)) == 2, 10, "the forwarded command for tick k")
        cmd = peer.answering(k)[1]
        assert cmd.current_a == 0.4 and cmd.flags == CMD_ENABLE | CMD_REARM
        for n in range(k + 1, k + 5):
            peer.send(n, ack=cmd.seq, flags=STATUS_ESTOP_LATCHED)  # the LLC applied it
        wait_for(lambda: len(got["force"]) == 2, 10, "tick k + 4")
        pub.publish(CurrentCommand(llc_seq=k + 4, current_a=float("nan"), motor_enable=True))
        wait_for(lambda: peer.answering(k + 4), 10, "the command for tick k + 4")
        (cmd,) = peer.answering(k + 4)  # fresh: no watchdog zero; re-arm confirmed: no CMD_REARM
        assert cmd.current_a == 0.0 and cmd.flags == 0  # a NaN never reaches the LLC
        pub.publish(CurrentCommand(llc_seq=k + 999, current_a=0.4, motor_enable=True))  # a tick never seen
        pub.publish(CurrentCommand(llc_seq=k + 4, current_a=0.2, motor_enable=True))  # a marker after it
        wait_for(lambda: len(peer.answering(k + 4)) == 2, 10, "the marker command")
        assert not peer.answering(k + 999) and proc.alive()

        # A second writer on /current_cmd (the probe itself): the driver answers each tick with zero itself and
        # forwards neither writer's command.
        rogue = commander.create_publisher(CurrentCommand, "/current_cmd", COMMAND_QOS)
        wait_for(lambda: rogue.get_subscription_count() > 0, 30, "the driver matching the second writer")
        state = {"n": k + 8}
        peer.send(k + 8)

        def zeroed() -> int | None:
            # Ticks go on until the driver, having seen the second writer, answers one itself with zero.
            answers = peer.answering(state["n"])
            if answers and answers[0].current_a == 0.0 and answers[0].flags == 0:
                return state["n"]
            state["n"] += 4
            peer.send(state["n"])
            return None
        n = wait_for(zeroed, 10, "the driver's own zero once a second writer exists", poll_s=0.05)
        for writer in (pub, rogue):
            writer.publish(CurrentCommand(llc_seq=n, current_a=1.2, motor_enable=True,
                                          source=CurrentCommand.SOURCE_SAFETY))
        peer.send(n + 4)
        wait_for(lambda: peer.answering(n + 4), 10, "the zero for the next tick")
        assert all(c.current_a == 0.0 and c.flags == 0 for c in peer.answering(n) + peer.answering(n + 4))
    finally:  # never leave a /current_cmd writer behind: later supervisors would refuse to start
        commander.destroy_node()


@pytest.mark.parametrize("driver_and_peer", [{"cmd_timeout_s": 0.05}], indirect=True)
def test_garbage_is_counted_on_diagnostics_and_never_stops_the_driver(driver_and_peer, wait_for) -> None:
    proc, peer, node = driver_and_peer
    got = _subscribe(node, wait_for)
    k = peer.warm_up(got, wait_for)

    def link_values() -> dict[str, str]:
        return {kv.key: kv.value for kv in got["diag"][-1].status[0].values} if got["diag"] else {}

    wait_for(lambda: link_values().get("received") == str(k), 10, "diagnostics after the warm-up")
    before = {key: int(v) for key, v in link_values().items() if v.isdigit()}
    peer.send(k)
    for junk in (b"", b"x" * 3000, b"SEAS" + b"\0" * 60, StateDatagram(4, 0, 1.0, 0, 0, 0, 0, 0).pack()[:-1]):
        peer.send_raw(junk)
    peer.send(k)  # duplicate
    peer.send(k + 7)  # k+1 .. k+6 lost, tick k+4 missed
    peer.send(k + 8, flags=STATUS_ESTOP_LATCHED)
    wait_for(lambda: len(got["force"]) == 2, 10, "ticks k and k + 8")
    wait_for(lambda: link_values().get("received") == str(k + 3), 10, "diagnostics counting 3 more")
    after = got["diag"][-1]
    delta = {key: int(v) - before.get(key, 0) for key, v in link_values().items() if v.isdigit()}
    counted = tuple(delta[key] for key in ("malformed", "duplicates", "lost", "ticks_missed", "ticks"))
    assert counted == (4, 1, 6, 1, 2)
    llc = {kv.key: kv.value for kv in after.status[1].values}
    assert llc["estop_latched"] == "True" and after.status[1].level == DiagnosticStatus.ERROR
    assert proc.alive()


@pytest.mark.parametrize("bad, fragment", [
    ({"cmd_timeout_s": 5.0}, "cmd_timeout_s"),
    ({"stamp_source": "turbo"}, "stamp_source"),
    ({"llc_port": 0}, "llc_port"),
])
def test_bad_parameter_exits_2_naming_it(launch: Callable, bad: dict, fragment: str, wait_for) -> None:
    proc = launch("sea_driver", "driver", params={"local_port": free_port(), **bad})
    wait_for(lambda: not proc.alive(), 30, "the driver to exit")
    assert proc.proc.returncode == 2
    lines = [line for line in proc.output().splitlines() if line.strip()]
    assert len(lines) == 1 and f"'{fragment}'" in lines[0], lines
