"""The recorder node in a real graph: bag per episode, counts equal to what was published, SIGKILL/SIGTERM."""

from __future__ import annotations

import itertools
import os
import signal
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from sea_common.provenance import config_hash
from sea_data.bags import EPISODE_TOPIC, bag_info, read_messages
from sea_data.recorder_node import trainer_provenance

DATA_TOPICS = ("/joint_states", "/sea/force", "/sea/joint_derivatives", "/agent/desired_force",
               "/agent/current_cmd", "/current_cmd", "/sea_sim/ground_truth")
TIMEOUT_S = 60.0


class StandPublisher:
    """Publishes what the graph publishes per tick, with the graph's QoS, from the test-side node."""

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from sea_common.qos import COMMAND_QOS, EVENT_QOS, SENSOR_QOS, STATUS_QOS
        from sea_msgs.msg import (
            CurrentCommand,
            EpisodeEvent,
            ForceStamped,
            JointDerivatives,
            PlantTruth,
            SafetyStatus,
        )

        self.types = {t.__name__: t for t in (JointState, ForceStamped, JointDerivatives, CurrentCommand,
                                              PlantTruth, EpisodeEvent, SafetyStatus)}
        self.pubs = {
            "/joint_states": node.create_publisher(JointState, "/joint_states", SENSOR_QOS),
            "/sea/force": node.create_publisher(ForceStamped, "/sea/force", SENSOR_QOS),
            "/sea/joint_derivatives": node.create_publisher(JointDerivatives, "/sea/joint_derivatives",
                                                            SENSOR_QOS),
            "/agent/desired_force": node.create_publisher(ForceStamped, "/agent/desired_force", SENSOR_QOS),
            "/agent/current_cmd": node.create_publisher(CurrentCommand, "/agent/current_cmd", COMMAND_QOS),
            "/current_cmd": node.create_publisher(CurrentCommand, "/current_cmd", COMMAND_QOS),
            "/sea_sim/ground_truth": node.create_publisher(PlantTruth, "/sea_sim/ground_truth", SENSOR_QOS),
            "/safety/status": node.create_publisher(SafetyStatus, "/safety/status", STATUS_QOS),
            EPISODE_TOPIC: node.create_publisher(EpisodeEvent, EPISODE_TOPIC, EVENT_QOS),
        }
        self.published: Counter[str] = Counter()
        self.received: dict[str, int] = {}
        self.tick = 0
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.hardware_id != "recorder":
                continue
            for kv in status.values:
                if kv.key.endswith(" received/written/skipped/dropped"):
                    self.received[kv.key.split(" ")[0]] = int(kv.value.split("/")[0])

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def all_received(self) -> bool:
        return all(self.received.get(t, 0) == n for t, n in self.published.items())

    def __repr__(self) -> str:
        return f"published {dict(self.published)}, recorder received {self.received}"

    @staticmethod
    def _stamp(msg: Any, ns: int) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)

    def publish_ticks(self, n: int, wait_for: Any = None) -> None:
        """Publish n ticks in bursts shorter than the QoS depth, each burst waited on at the recorder.

        A KEEP_LAST writer overwrites samples its reader has not acknowledged yet once a burst
        outruns the depth; in the graph one tick follows the last tick's round trip. Waiting on the
        recorder's own counts (its diagnostics) rather than on DDS acknowledgements: Fast DDS can
        take a heartbeat period (3 s) per ack under load, which made a per-tick ack wait too slow.
        """
        burst = min(self.pubs[t].qos_profile.depth for t in DATA_TOPICS) // 2
        if wait_for is None:  # a few ticks only: within the depth, nothing to wait on
            assert n <= burst, f"{n} ticks in one burst outrun the QoS depth"
            self._publish_burst(n)
            return
        done = 0
        while done < n:
            k = min(burst, n - done)
            self._publish_burst(k)
            done += k
            wait_for(self.all_received, TIMEOUT_S, f"recorder received ticks up to {self.tick} ({self})")

    def _publish_burst(self, n: int) -> None:
        t = self.types
        for _ in range(n):
            self.tick += 1
            seq, ns = 4 * self.tick, 1_000_000_000_000 + self.tick * 10_000_000
            msgs = {
                "/joint_states": t["JointState"](name=["sea_joint"], position=[0.001 * self.tick],
                                                 velocity=[0.0]),
                "/sea/force": t["ForceStamped"](llc_seq=seq, force_n=float(self.tick)),
                "/sea/joint_derivatives": t["JointDerivatives"](llc_seq=seq, q_dot_rad_s=0.1,
                                                                q_ddot_rad_s2=0.2),
                "/agent/desired_force": t["ForceStamped"](llc_seq=seq, force_n=50.0),
                "/agent/current_cmd": t["CurrentCommand"](llc_seq=seq, source=0, current_a=0.1,
                                                          requested_a=0.1),
                "/current_cmd": t["CurrentCommand"](llc_seq=seq, source=2, current_a=0.1, requested_a=0.1),
                "/sea_sim/ground_truth": t["PlantTruth"](force_true_n=float(self.tick)),
            }
            for topic, msg in msgs.items():
                self._stamp(msg, ns)
                self.pubs[topic].publish(msg)
                self.published[topic] += 1

    def publish_event(self, episode: int, event: int) -> None:
        msg = self.types["EpisodeEvent"](run_id="graph-test", episode=episode, event=event,
                                         trajectory="sine 0.10 Hz", frequency_hz=0.1, seed=100 + episode,
                                         policy_version=episode, used_for_learning=True)
        self._stamp(msg, 1_000_000_000_000 + self.tick * 10_000_000 + 5_000_000)
        self.pubs[EPISODE_TOPIC].publish(msg)
        self.published[EPISODE_TOPIC] += 1

    def publish_status(self, state: int) -> None:
        msg = self.types["SafetyStatus"](state=state, state_name="ARMED")
        self._stamp(msg, 1_000_000_000_000 + self.tick * 10_000_000 + 1)
        self.pubs["/safety/status"].publish(msg)
        self.published["/safety/status"] += 1


def mcap_counts(bag: Path) -> Counter[str]:
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return Counter(ch.topic for _, ch, _, _ in reader.iter_decoded_messages())


def rosbags_counts(bag: Path) -> Counter[str]:
    return Counter(topic for topic, _, _ in read_messages(bag))


def start_recorder(launch: Any, run_dir: Path) -> Any:
    return launch("sea_data", "recorder", params={"run_dir": str(run_dir), "diagnostics_period_s": 0.1})


def record_episode(stand: StandPublisher, bags: Path, episode: int, ticks: int, wait_for: Any,
                   end: bool = True) -> None:
    from sea_msgs.msg import EpisodeEvent

    stand.publish_event(episode, EpisodeEvent.EVENT_START)
    bag = bags / f"episode_{episode:05d}"
    wait_for(bag.is_dir, TIMEOUT_S, f"bag of episode {episode} opened")
    stand.publish_ticks(ticks, wait_for)
    wait_for(stand.all_received, TIMEOUT_S, f"recorder received episode {episode}'s messages")
    if end:
        stand.publish_event(episode, EpisodeEvent.EVENT_END)
        wait_for(lambda: bag_info(bag).complete, TIMEOUT_S, f"bag of episode {episode} closed")


@pytest.mark.graph
def test_bags_hold_every_published_message_and_survive_sigkill(launch: Any, ros_node: Any, wait_for: Any,
                                                               tmp_path: Path) -> None:
    run = tmp_path / "run"
    bags = run / "bags"
    run.mkdir()
    agent = {"ppo": {"lr_start": 5e-05, "hidden": [256, 256]}, "episode_seconds": 60.0}
    (run / "config.yaml").write_text(yaml.safe_dump({"agent": agent, "git_revision": "abc123-dirty"}))
    recorder = start_recorder(launch, run)
    stand = StandPublisher(ros_node)
    wait_for(stand.matched, TIMEOUT_S, "recorder subscriptions on every topic")
    stand.publish_status(1)
    stand.publish_ticks(5, wait_for)  # before the first episode: a between bag
    wait_for(stand.all_received, TIMEOUT_S, "pre-episode messages received")

    before = Counter(stand.published)
    record_episode(stand, bags, 0, 40, wait_for)
    after0 = Counter(stand.published)
    stand.publish_ticks(7, wait_for)  # the PPO update: between episodes
    wait_for(stand.all_received, TIMEOUT_S, "between-episode messages received")
    after_gap = Counter(stand.published)
    record_episode(stand, bags, 1, 30, wait_for)
    after1 = Counter(stand.published)
    record_episode(stand, bags, 2, 25, wait_for, end=False)

    os.killpg(recorder.pid, signal.SIGKILL)
    recorder.proc.wait(10)
    assert recorder.proc.returncode == -signal.SIGKILL

    expected = {
        "between_00000": before,
        "episode_00000": after0 - before,
        "between_00001": after_gap - after0,
        "episode_00001": after1 - after_gap,
    }
    assert expected["episode_00000"]["/sea/force"] == 40 and expected["episode_00000"][EPISODE_TOPIC] == 2
    for name, counts in expected.items():
        info = bag_info(bags / name)
        assert info.complete, f"{name}: {info.problem}"
        assert info.counts == dict(counts), name
        assert rosbags_counts(bags / name) == counts, name
        assert mcap_counts(bags / name) == counts, name
    killed = bag_info(bags / "episode_00002")
    assert not killed.complete and "never closed" in killed.problem
    # ... and still a bag: `ros2 bag info` reads it (partial) and counts no more than was published in it.
    from sea_cli.bag_info import summarize

    partial = summarize(bags / "episode_00002")
    assert partial.partial and partial.message_count <= sum((Counter(stand.published) - after1).values())

    meta = bag_info(bags / "episode_00001").custom_data
    assert (meta["episode"], meta["seed"], meta["policy_version"]) == ("1", "101", "1")
    assert meta["run_id"] == "graph-test"
    assert meta["complete"] == "true"
    # The trainer's provenance of the run (its config.yaml), not the recorder's own.
    assert meta["config_hash"] == config_hash(agent) and meta["git_revision"] == "abc123-dirty"
    # Bag timestamps are the header stamps the publisher set: the ticks' 10 ms spacing.
    stamps = [s for t, s, _ in read_messages(bags / "episode_00000", ["/sea/force"])]
    assert {b - a for a, b in itertools.pairwise(stamps)} == {10_000_000}
    forces = [m.force_n for _, _, m in read_messages(bags / "episode_00000", ["/sea/force"])]
    assert forces == [float(k) for k in range(6, 46)]  # exactly the ticks published inside the episode


@pytest.mark.graph
@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_stop_signal_finalizes_the_bag_in_progress(launch: Any, ros_node: Any, wait_for: Any, tmp_path: Path,
                                                   stop_signal: int) -> None:
    bags = tmp_path / "run" / "bags"
    recorder = start_recorder(launch, tmp_path / "run")
    stand = StandPublisher(ros_node)
    wait_for(stand.matched, TIMEOUT_S, "recorder subscriptions on every topic")
    record_episode(stand, bags, 3, 20, wait_for, end=False)
    recorder.send(stop_signal)
    recorder.proc.wait(TIMEOUT_S)
    assert recorder.proc.returncode == 0, recorder.output()
    info = bag_info(bags / "episode_00003")
    assert info.complete, info.problem
    assert info.custom_data["closed_by"] == "recorder stopped" and info.custom_data["complete"] == "false"
    assert info.counts == dict(stand.published)
    assert mcap_counts(bags / "episode_00003") == stand.published
    assert "recorder stopped: 1 bags" in recorder.output()


@pytest.mark.graph
@pytest.mark.parametrize(("param", "value"), [("stamp_source", "sometimes"), ("between_split_s", "0.0"),
                                              ("queue_size", "1.5")])
def test_bad_parameter_exits_2_naming_it(launch: Any, tmp_path: Path, param: str, value: str) -> None:
    recorder = launch("sea_data", "recorder", params={"run_dir": str(tmp_path), param: value})
    recorder.proc.wait(TIMEOUT_S)
    assert recorder.proc.returncode == 2
    assert f"parameter '{param}'" in recorder.output()


def test_trainer_provenance_from_the_run_folder(tmp_path: Path) -> None:
    assert trainer_provenance(tmp_path) == {}
    agent = {"b": 1, "a": [0.5, 1e-7]}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump({"agent": agent, "git_revision": "r1"}))
    assert trainer_provenance(tmp_path) == {"config_hash": config_hash(agent), "git_revision": "r1"}


@pytest.mark.graph
def test_a_topic_outside_the_table_is_recorded_once_discovered(launch: Any, ros_node: Any, wait_for: Any,
                                                               tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sea_common.qos import EVENT_QOS
    from sea_msgs.msg import EpisodeEvent

    bags = tmp_path / "run" / "bags"
    recorder = launch("sea_data", "recorder", params={
        "run_dir": str(tmp_path / "run"), "topics": "[/agent/episode, /extra/chatter]",
        "discovery_period_s": 0.2, "record_between": False, "diagnostics_period_s": 0.1})
    events = ros_node.create_publisher(EpisodeEvent, EPISODE_TOPIC, EVENT_QOS)
    latched = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    chatter = ros_node.create_publisher(String, "/extra/chatter", latched)
    wait_for(lambda: events.get_subscription_count() > 0 and chatter.get_subscription_count() > 0, TIMEOUT_S,
             "recorder subscribed the discovered topic")
    start = EpisodeEvent(run_id="x", episode=0, event=EpisodeEvent.EVENT_START)
    events.publish(start)
    wait_for((bags / "episode_00000").is_dir, TIMEOUT_S, "episode bag opened")
    for k in range(10):
        chatter.publish(String(data=f"hello {k}"))
    # Unstamped messages are placed by arrival: wait until the recorder has them all.
    received: dict[str, int] = {}

    def on_diagnostics(msg: Any) -> None:
        for status in msg.status:
            for kv in status.values if status.hardware_id == "recorder" else ():
                if kv.key.endswith(" received/written/skipped/dropped"):
                    received[kv.key.split(" ")[0]] = int(kv.value.split("/")[0])

    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    wait_for(lambda: received.get("/extra/chatter") == 10, TIMEOUT_S, "recorder received the chatter")
    events.publish(EpisodeEvent(run_id="x", episode=0, event=EpisodeEvent.EVENT_END))
    wait_for(lambda: bag_info(bags / "episode_00000").complete, TIMEOUT_S, "episode bag closed")
    info = bag_info(bags / "episode_00000")
    assert info.counts == {EPISODE_TOPIC: 2, "/extra/chatter": 10}
    assert info.types["/extra/chatter"] == "std_msgs/msg/String"
    texts = [m.data for _, _, m in read_messages(bags / "episode_00000", ["/extra/chatter"])]
    assert texts == [f"hello {k}" for k in range(10)]
    assert "recording /extra/chatter (std_msgs/msg/String)" in recorder.output()


@pytest.mark.graph
def test_a_full_disk_pauses_recording_and_it_resumes_when_space_is_back(launch: Any, ros_node: Any,
                                                                       wait_for: Any, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from sea_msgs.msg import EpisodeEvent

    # Asking for 10 TB free makes any disk "almost full": the same path as a filling disk.
    recorder = launch("sea_data", "recorder", params={"run_dir": str(tmp_path / "run"), "min_free_mb": 1e7,
                                                       "diagnostics_period_s": 0.1})
    stand = StandPublisher(ros_node)
    statuses: list[Any] = []
    ros_node.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: statuses.extend(s for s in m.status if s.hardware_id == "recorder"), 10)
    wait_for(stand.matched, TIMEOUT_S, "recorder subscriptions on every topic")
    stand.publish_event(0, EpisodeEvent.EVENT_START)
    stand.publish_ticks(3)
    wait_for(lambda: any(s.level == DiagnosticStatus.ERROR for s in statuses), TIMEOUT_S,
             "an ERROR status from the recorder on /diagnostics")
    error = next(s for s in statuses if s.level == DiagnosticStatus.ERROR)
    values = {kv.key: kv.value for kv in error.values}
    assert "disk almost full" in error.message and "paused" in error.message and values["recording"] == "false"
    stand.publish_ticks(3)  # still alive, still answering, dropping what it cannot write
    stand.publish_event(0, EpisodeEvent.EVENT_END)
    wait_for(lambda: "disk almost full" in recorder.output(), TIMEOUT_S, "the error in the log")

    # The operator frees space (here: lowers the reserve while it runs); a start-only parameter is refused.
    client = ros_node.create_client(SetParameters, "/recorder/set_parameters")
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    answers = []
    for name, value in (("compression", "none"), ("min_free_mb", 0.0)):
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        wait_for(future.done, TIMEOUT_S, "the answer of /recorder/set_parameters")
        answers.append(future.result().results[0])
    assert not answers[0].successful and "read at start only" in answers[0].reason
    assert answers[1].successful
    mark = len(statuses)
    wait_for(lambda: any(s.level != DiagnosticStatus.ERROR and {kv.key: kv.value for kv in s.values}["recording"]
                         == "true" for s in statuses[mark:]), TIMEOUT_S, "the recorder recording again")
    assert {kv.key: kv.value for kv in statuses[-1].values}["instance"] == values["instance"]  # the same life
    stand.publish_event(1, EpisodeEvent.EVENT_START)
    stand.publish_ticks(5)
    stand.publish_event(1, EpisodeEvent.EVENT_END)
    bag = tmp_path / "run" / "bags" / "episode_00001"
    wait_for(lambda: bag.exists() and bag_info(bag).complete, TIMEOUT_S, "episode 1's bag closed")
    info = bag_info(bag)
    assert info.custom_data["complete"] == "true" and info.counts["/sea/force"] == 5
    assert not (tmp_path / "run" / "bags" / "episode_00000").exists()  # begun while the disk was full
    assert recorder.alive()
    assert recorder.stop() == 0
