"""The graph's one table of topics and services: names, types, producers and QoS contracts (no rclpy).

Everything that names a topic imports it from here: the nodes (through `sea_common.qos` for the
rclpy profiles), the recorder and the bag readers (`sea_data`), `ros2 bag play` (what was latched),
the console and the docs (docs/architecture.md points here).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QosContract:
    """What a topic's writers promise and its live readers keep.

    ``writer_depth`` is deeper than ``reader_depth`` for the 100 Hz topics: a reader starved for a moment
    (the recorder on a loaded machine) asks for what it missed, and a keep-last 10 writer has overwritten
    it 50 ms later. Depth is not part of QoS matching and a keep-last writer never blocks.
    """

    name: str
    reliable: bool
    transient_local: bool
    reader_depth: int
    writer_depth: int


# 100 Hz sensor topics: reliable (on loopback it costs nothing in the normal case, and bags must hold
# every sample), keep-last 10 so a slow reader drops old samples instead of queueing latency.
SENSOR = QosContract("sensor", reliable=True, transient_local=False, reader_depth=10, writer_depth=200)
# Current commands: reliable and a short reader history; readers act on the newest by its llc_seq.
COMMAND = QosContract("command", reliable=True, transient_local=False, reader_depth=10, writer_depth=200)
# /safety/status: latched, so a node that starts late sees the present state at once.
STATUS = QosContract("status", reliable=True, transient_local=True, reader_depth=1, writer_depth=1)
# Episode events and other low-rate records: every one matters, none may be dropped; latched history.
EVENT = QosContract("event", reliable=True, transient_local=True, reader_depth=100, writer_depth=100)
# /clock: rclpy's own clock subscription is best effort, depth 1.
CLOCK = QosContract("clock", reliable=False, transient_local=False, reader_depth=1, writer_depth=1)
# rclpy's default profile (reliable, volatile, keep-last 10): /diagnostics, the operator's topics.
DEFAULT = QosContract("default", reliable=True, transient_local=False, reader_depth=10, writer_depth=10)


@dataclass(frozen=True)
class Topic:
    """One topic of the graph."""

    name: str
    msgtype: str  # 'pkg/msg/Name', as rosbags and the bag metadata spell it
    qos: QosContract
    producer: str  # node name(s) that publish it
    recorded: bool  # in the recorder's default topic list


JOINT_STATES = Topic("/joint_states", "sensor_msgs/msg/JointState", SENSOR, "sea_driver", True)
FORCE = Topic("/sea/force", "sea_msgs/msg/ForceStamped", SENSOR, "sea_driver", True)
JOINT_DERIVATIVES = Topic("/sea/joint_derivatives", "sea_msgs/msg/JointDerivatives", SENSOR, "sea_driver", True)
DESIRED_FORCE = Topic("/agent/desired_force", "sea_msgs/msg/ForceStamped", SENSOR, "trainer, evaluate, pid", True)
AGENT_COMMAND = Topic("/agent/current_cmd", "sea_msgs/msg/CurrentCommand", COMMAND, "trainer, evaluate, pid", True)
MOTOR_COMMAND = Topic("/current_cmd", "sea_msgs/msg/CurrentCommand", COMMAND, "sea_safety", True)
SAFETY_STATUS = Topic("/safety/status", "sea_msgs/msg/SafetyStatus", STATUS, "sea_safety", True)
EPISODE = Topic("/agent/episode", "sea_msgs/msg/EpisodeEvent", EVENT, "trainer, evaluate, pid", True)
GROUND_TRUTH = Topic("/sea_sim/ground_truth", "sea_msgs/msg/PlantTruth", SENSOR, "sea_sim", True)
# /clock duplicates the stamps and /diagnostics is 1 Hz chatter: known, not recorded by default.
CLOCK_TOPIC = Topic("/clock", "rosgraph_msgs/msg/Clock", CLOCK, "sea_sim (simulated time)", False)
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", DEFAULT,
                    "sea_driver, sea_sim, sea_safety, trainer, evaluate, pid, recorder", False)
# The LLC restarted (data: restarts since the driver started). Volatile on purpose: a supervisor that
# starts later is not latched by a restart it never guarded. Not recorded by default (as /diagnostics).
LLC_RESTART = Topic("/sea/llc_restart", "std_msgs/msg/UInt32", DEFAULT, "sea_driver", False)
# The LLC's e-stop switch (mechanism 4; data: true = pressed, motor power severed), on every change and
# with the first datagram. Latched: a supervisor that starts while it is pressed must know. Recorded:
# a bag shows why the motor had no power.
LLC_ESTOP_SWITCH = Topic("/sea/llc_estop_switch", "std_msgs/msg/Bool", STATUS, "sea_driver", True)
# Each supervisor's start (stamp: wall clock; frame_id: pid@host/random), latched: of two supervisors
# that hear each other, the later stops (sea_safety.rival). Not recorded: one sample per start.
SUPERVISOR_START = Topic("/safety/supervisor_start", "std_msgs/msg/Header", STATUS, "sea_safety", False)

TOPICS: dict[str, Topic] = {t.name: t for t in (
    JOINT_STATES, FORCE, JOINT_DERIVATIVES, DESIRED_FORCE, AGENT_COMMAND, MOTOR_COMMAND, SAFETY_STATUS,
    EPISODE, GROUND_TRUTH, CLOCK_TOPIC, DIAGNOSTICS, LLC_RESTART, LLC_ESTOP_SWITCH, SUPERVISOR_START,
)}
RECORDED_TOPICS: tuple[str, ...] = tuple(t.name for t in TOPICS.values() if t.recorded)
# The driver's per-tick sample: its stamp is the tick's time.
TICK_TOPIC = FORCE.name

# The scripted test agent's set-point (std_msgs/Float64, A); not part of the stand's contract.
SCRIPTED_SETPOINT = "/scripted_agent/current_a"


@dataclass(frozen=True)
class ServiceName:
    """One service of the graph."""

    name: str
    srvtype: str
    server: str


REMOTE_SHUTOFF = ServiceName("/remote_shutoff", "std_srvs/srv/Trigger", "sea_safety")
REARM = ServiceName("/safety/rearm", "sea_msgs/srv/Rearm", "sea_safety")
ESTOP_SWITCH = ServiceName("/sea_sim/estop_switch", "std_srvs/srv/SetBool", "sea_sim")
LLC_REBOOT = ServiceName("/sea_sim/llc_reboot", "std_srvs/srv/Trigger", "sea_sim")  # a fault, for tests and soaks
SERVICES: dict[str, ServiceName] = {s.name: s for s in (REMOTE_SHUTOFF, REARM, ESTOP_SWITCH, LLC_REBOOT)}
