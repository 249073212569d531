"""The recorder node: each episode of the graph into a rosbag2 bag of its own (MCAP, written with rosbags)."""

from __future__ import annotations

import dataclasses
import importlib
import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sea_common.node_main import run_node
from sea_common.params import (
    ParameterError,
    accept_runtime_parameters,
    declare_parameters,
    param,
    param_specs,
)
from sea_common.provenance import config_files_hash, config_hash, git_revision
from sea_common.topics import DIAGNOSTICS
from sea_data.bags import (
    DEFAULT_TOPICS,
    KNOWN_TOPICS,
    BagError,
    EpisodeRecorder,
    RecorderConfig,
    RecorderState,
    TopicSpec,
    default_typestore,
)


@dataclass(frozen=True)
class RecorderParams:
    """The recorder node's parameters (config/recorder.yaml), declared once (sea_common.params)."""

    run_dir: str = param("", "Run folder; bags go to <run_dir>/bags/. Empty: <runs_root>/<run_id of the first "
                         "EpisodeEvent>")
    runs_root: str = param("runs", "Parent of run folders named by EpisodeEvent.run_id (used when run_dir is "
                           "empty)")
    # param() gives a list default its own default_factory: no instance shares it.
    topics: list[str] = param(list(DEFAULT_TOPICS), "Topics to record; types of topics outside "  # noqa: RUF009
                              "docs/architecture.md are discovered from the graph")
    record_between: bool = param(True, "Record messages outside episodes into between_<NNNNN> bags")
    between_split_s: float = param(300.0, "Wall time after which a between-episodes bag is closed and a new "
                                   "one begun", "s", 1.0, 86400.0)
    boundary_grace_s: float = param(1.0, "After an episode starts or ends, the previous bag stays open this "
                                    "long for late messages stamped before the event", "s", 0.0, 10.0)
    stamp_source: str = param("header", "Bag timestamp: the message's header stamp (ROS time of the tick; "
                              "arrival time if unset) or its arrival time", choices=("header", "receive"))
    compression: str = param("zstd", "MCAP chunk compression", choices=("zstd", "none"))
    queue_size: int = param(200_000, "Messages buffered between the callbacks and the writer thread", "",
                            1000, 10_000_000)
    subscription_depth: int = param(1000, "History depth of the recording subscriptions (keeps samples while "
                                    "the executor is busy)", "", 10, 100_000)
    min_free_mb: float = param(200.0, "Free disk space below which the bag in progress is closed and "
                               "recording pauses until 50 MB more are free (may be set while running)", "MB",
                               0.0, 1e7)
    config_hash: str = param("", "Stored in each bag's metadata; empty: hash of the installed config/*.yaml")
    git_revision: str = param("", "Stored in each bag's metadata; empty: `git rev-parse HEAD` of the sources")
    diagnostics_period_s: float = param(1.0, "Period of the recorder's /diagnostics status", "s", 0.05, 60.0)
    discovery_period_s: float = param(2.0, "How often topics of unknown type are looked up in the graph", "s",
                                      0.1, 60.0)


PARAMS = tuple(param_specs(RecorderParams))
RUNTIME_PARAMS = ("min_free_mb",)

# The graph's parameter files, hashed into the bags' metadata when config_hash is not given.
CONFIG_PACKAGES = ("sea_sim", "sea_driver", "sea_safety", "sea_agent")


def installed_config_files() -> list[Path]:
    """config/*.yaml of the graph's packages, as installed (what `ros2 run` nodes read)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    files: list[Path] = []
    for package in CONFIG_PACKAGES:
        try:
            files.extend(sorted((Path(get_package_share_directory(package)) / "config").glob("*.yaml")))
        except PackageNotFoundError:
            continue
    # The same file may be installed by several packages; hash each name once.
    return list({p.name: p for p in files}.values())


def trainer_provenance(run_dir: Path) -> dict[str, str]:
    """The trainer's config hash and git revision of this run, from <run_dir>/config.yaml ({} if absent).

    The same values as the trainer's own records (checkpoints, episodes.csv), so a bag can be
    matched to the exact configuration that produced it.
    """
    import yaml


    path = run_dir / "config.yaml"
    if not path.is_file():
        return {}
    record = yaml.safe_load(path.read_text()) or {}
    out: dict[str, str] = {}
    if isinstance(record.get("agent"), dict):
        out["config_hash"] = config_hash(record["agent"])
    if record.get("git_revision"):
        out["git_revision"] = str(record["git_revision"])
    return out


def message_class(msgtype: str) -> Any:
    """The generated Python class of 'pkg/msg/Name'."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def subscription_qos(spec: TopicSpec, depth: int) -> QoSProfile:
    """Compatible with the publishers' offered QoS, and deep enough not to drop while busy."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, spec.depth),
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE,
    )


class RecorderNode(Node):
    """Subscribes the configured topics raw (CDR bytes, no deserialization) and feeds an EpisodeRecorder."""

    def __init__(self) -> None:
        super().__init__("recorder")
        self.params = declare_parameters(self, PARAMS)
        self._typestore = default_typestore()
        topics: list[str] = list(dict.fromkeys(self.params["topics"]))
        bad = [t for t in topics if not t.startswith("/")]
        if bad:
            raise ParameterError(f"parameter 'topics': names must be absolute, got {bad[0]!r}")
        self._specs: dict[str, TopicSpec] = {t: KNOWN_TOPICS[t] for t in topics if t in KNOWN_TOPICS}
        self._undiscovered = [t for t in topics if t not in KNOWN_TOPICS]

        run_dir = self.params["run_dir"]
        # Given values win; else the trainer's (from the run folder, once it exists), else our own.
        metadata = {
            "config_hash": self.params["config_hash"] or config_files_hash(installed_config_files()),
            "git_revision": self.params["git_revision"] or git_revision(),
        }
        given = {k for k in ("config_hash", "git_revision") if self.params[k]}

        def run_metadata(path: Path) -> dict[str, str]:
            return {k: v for k, v in trainer_provenance(path).items() if k not in given}

        self._clock = self.get_clock()
        config = RecorderConfig(
            bags_dir=Path(run_dir) / "bags" if run_dir else None,
            runs_root=Path(self.params["runs_root"]),
            topics=dict(self._specs),
            base_metadata=metadata,
            record_between=self.params["record_between"],
            between_split_s=self.params["between_split_s"],
            boundary_grace_s=self.params["boundary_grace_s"],
            stamp_source=self.params["stamp_source"],
            queue_size=self.params["queue_size"],
            min_free_mb=self.params["min_free_mb"],
            compression=self.params["compression"],
            run_metadata=run_metadata,
        )
        self.recorder = EpisodeRecorder(config, typestore=self._typestore, on_report=self.on_report,
                                        on_whole=self.on_whole,
                                        clock_ns=lambda: self._clock.now().nanoseconds)
        self.recorder.start()
        # A random id of this recorder's life: the trainer tells a restarted recorder by it.
        self._instance = secrets.token_hex(4)
        accept_runtime_parameters(self, PARAMS, RUNTIME_PARAMS, self._apply_runtime)

        self._subs: list[Any] = []
        for topic, spec in self._specs.items():
            self._subscribe(topic, spec)
        # Published with the default QoS, like the driver's and the simulator's diagnostics.
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name, 10)
        self._reported_state = self.recorder.stats().state
        self.create_timer(self.params["diagnostics_period_s"], self.on_diagnostics_timer)
        if self._undiscovered:
            self.create_timer(self.params["discovery_period_s"], self.on_discovery_timer)
        where = config.bags_dir if config.bags_dir else f"{config.runs_root}/<run_id>/bags"
        waiting = f"; waiting for {', '.join(self._undiscovered)}" if self._undiscovered else ""
        self.get_logger().info(f"recording {len(self._specs)} topics to {where}{waiting}")

    def _subscribe(self, topic: str, spec: TopicSpec) -> None:
        put = self.recorder.put
        clock = self._clock

        def on_message(data: bytes, topic: str = topic) -> None:
            # Raw CDR in, straight onto the writer's queue: no deserialization on the executor.
            put(topic, data, clock.now().nanoseconds)

        self._subs.append(self.create_subscription(
            message_class(spec.msgtype), topic, on_message,
            subscription_qos(spec, self.params["subscription_depth"]), raw=True))

    def on_discovery_timer(self) -> None:
        """Subscribe configured topics of unknown type once a publisher shows their type."""
        if not self._undiscovered:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in list(self._undiscovered):
            types = graph.get(topic)
            if not types:
                continue
            self._undiscovered.remove(topic)
            msgtype = types[0]
            if msgtype not in self._typestore.fielddefs:
                self.get_logger().error(f"{topic}: type {msgtype} unknown to the bag typestore; not recorded")
                continue
            infos = self.get_publishers_info_by_topic(topic)
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = bool(infos) and all(
                i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            spec = TopicSpec(msgtype, reliable=reliable, transient_local=latched)
            self._specs[topic] = spec
            self.recorder.add_topic(topic, spec)
            self._subscribe(topic, spec)
            self.get_logger().info(f"recording {topic} ({msgtype})")

    def _apply_runtime(self, values: dict[str, Any]) -> None:
        """min_free_mb while running: the reserve the recorder keeps free (checked within 1 s)."""
        self.recorder.config = dataclasses.replace(self.recorder.config, **values)

    def on_report(self, level: str, message: str) -> None:
        """Writer-thread reports go to the log; errors are also put on /diagnostics at once."""
        # One call site per severity: rclpy refuses a second severity from the same source line.
        logger = self.get_logger()
        if level == "info":
            logger.info(message)
        elif level == "warn":
            logger.warning(message)
        else:
            logger.error(message)
        if level == "error" and self.context.ok():
            self.publish_diagnostics()

    def on_whole(self, key: str) -> None:
        """An episode's bag is whole on disk: say so at once (the trainer learns the episode only then)."""
        if self.context.ok() and hasattr(self, "_diag_pub"):
            self.publish_diagnostics()

    def on_diagnostics_timer(self) -> None:
        """Periodic status on /diagnostics; a state change is logged."""
        stats = self.recorder.stats()
        if stats.state is not self._reported_state:
            self._reported_state = stats.state
            self.get_logger().info(f"recorder {stats.state.value}")
        self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """One DiagnosticStatus: state, bag in progress, and per-topic received/written/dropped."""
        stats = self.recorder.stats()
        status = DiagnosticStatus(name="recorder: episode bags", hardware_id="recorder")
        lost = sum(c.dropped for c in stats.counts.values())
        if stats.state in (RecorderState.FAILED, RecorderState.PAUSED):
            status.level, status.message = DiagnosticStatus.ERROR, stats.error
        elif lost:
            status.level = DiagnosticStatus.WARN
            status.message = f"{lost} messages dropped; {stats.state.value}"
        else:
            status.level, status.message = DiagnosticStatus.OK, stats.state.value
        values = {
            "instance": self._instance,
            "recording": str(stats.state in (RecorderState.WAITING, RecorderState.RECORDING)).lower(),
            "bags_dir": str(self.recorder.bags_dir or ""),
            "current_bag": stats.current_bag,
            "bags_closed": str(stats.bags_closed),
            "queue_depth": str(stats.queue_depth),
            # The trainer's confirmation that an episode it ended may be learned (RecorderGate).
            "whole_episodes": ",".join(stats.whole_episodes),
            # ... and that one will never be whole (its bag lacks the beginning): no need to wait for it.
            "never_whole_episodes": ",".join(stats.never_whole_episodes),
        }
        for topic, c in sorted(stats.counts.items()):
            key = f"{topic} received/written/skipped/dropped"
            values[key] = f"{c.received}/{c.written}/{c.skipped}/{c.dropped}"
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._clock.now().to_msg()
        self._diag_pub.publish(msg)

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything queued and close the bag in progress (the end of a run, or Ctrl-C)."""
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs.clear()
        t0 = time.monotonic()
        self.recorder.stop(timeout_s)
        stats = self.recorder.stats()
        written = sum(c.written for c in stats.counts.values())
        lost = sum(c.dropped for c in stats.counts.values())
        message = (f"recorder stopped: {stats.bags_closed} bags, {written} messages written, {lost} dropped "
                   f"({time.monotonic() - t0:.2f} s to finish)")
        if self.context.ok():
            self.get_logger().info(message)
        else:  # after Ctrl-C/SIGTERM the context is gone, and with it /rosout
            print(f"[INFO] [{self.get_name()}]: {message}", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> int:
    """Console entry point: `ros2 run sea_data recorder`."""
    return run_node(RecorderNode, args, name="recorder", setup_errors=(ParameterError, BagError),
                    close=RecorderNode.close)


if __name__ == "__main__":
    sys.exit(main())
