"""`ros2 bag play` logic without rclpy: which topics to replay how, message conversion, timing."""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy
from rosbags.interfaces import Connection, MessageDefinitionFormat, QosDurability
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosidl_parser import definition as idl

from sea_common import topics
from sea_common.packages import installed_type_hash

# Depth of replay publishers for volatile topics: deep enough that a subscriber that is a
# little slow at 100 Hz x several topics loses nothing (reliable, keep-last).
VOLATILE_DEPTH = 1000

# Latched topics of this graph and their history depth (sea_common.topics), for bags recorded without QoS
# metadata.
KNOWN_LATCHED_DEPTH = {t.name: t.qos.writer_depth for t in topics.TOPICS.values() if t.qos.transient_local}


@dataclass(frozen=True)
class ReplayQos:
    """Publisher QoS for one replayed topic (always reliable: compatible with every subscriber)."""

    transient_local: bool
    depth: int


@dataclass
class TopicPlan:
    """How one topic of the bag is replayed.

    mode: "raw" (the recorded CDR bytes are published as they are), "convert" (the bag's
    definition differs from the installed one: decode with the bag's embedded definition and
    copy field by field into the installed type) or "skip" (cannot be published; `note` says why).
    """

    topic: str
    msgtype: str
    connections: list[Connection]
    qos: ReplayQos
    mode: str
    msg_class: type | None = None
    note: str = ""
    count: int = 0


@dataclass
class PlayPlan:
    """Every topic's plan, and the typestore that decodes the bag's own definitions."""

    topics: dict[str, TopicPlan] = field(default_factory=dict)
    typestore: Any = None

    def active(self) -> list[TopicPlan]:
        """Topics that will be published."""
        return [t for t in self.topics.values() if t.mode != "skip"]


def replay_qos(connections: Iterable[Connection], topic: str) -> ReplayQos:
    """The replay QoS: transient-local where the recorded publisher was (or the topic is latched here)."""
    profiles = [p for c in connections for p in getattr(c.ext, "offered_qos_profiles", [])]
    if profiles:
        latched = [p for p in profiles if p.durability == QosDurability.TRANSIENT_LOCAL]
        if latched:
            return ReplayQos(transient_local=True, depth=max(1, max(p.depth for p in latched)))
        return ReplayQos(transient_local=False, depth=VOLATILE_DEPTH)
    if topic in KNOWN_LATCHED_DEPTH:
        return ReplayQos(transient_local=True, depth=KNOWN_LATCHED_DEPTH[topic])
    return ReplayQos(transient_local=False, depth=VOLATILE_DEPTH)


def import_message_class(msgtype: str) -> type | None:
    """The installed rclpy class of 'pkg/msg/Name', or None if it is not installed."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    except ImportError:
        return None
    cls = getattr(module, parts[2], None)
    return cls if isinstance(cls, type) else None


def bag_typestore(connections: Iterable[Connection]) -> Any:
    """A typestore of the definitions embedded in the bag (MCAP schemas / sqlite3 definitions).

    Standard ROS 2 Jazzy types fill in what the bag does not embed.

    Raises:
        TypesysError: The bag's definitions cannot be parsed or contradict each other.
    """
    types: dict[str, Any] = {}
    for conn in connections:
        if conn.msgdef.format == MessageDefinitionFormat.MSG:
            types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        elif conn.msgdef.format == MessageDefinitionFormat.IDL:
            sep = "=" * 80 + "\n"
            if conn.msgdef.data.startswith(f"{sep}IDL: "):
                for part in conn.msgdef.data.split(sep)[1:]:
                    types.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                types.update(get_types_from_idl(conn.msgdef.data))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    missing = {name: value for name, value in jazzy.fielddefs.items() if name not in store.fielddefs}
    if missing:
        store.register(missing)
    return store


def _bag_hash(conn: Connection, store: Callable[[], Any]) -> str | None:
    if conn.digest:
        return conn.digest
    if conn.msgdef.format != MessageDefinitionFormat.NONE and store() is not None:
        try:
            return str(store().hash_rihs01(conn.msgtype))
        except (TypesysError, KeyError):
            return None
    return None


def plan_playback(connections: list[Connection], topics: list[str] | None = None,
                  skip: Iterable[str] = ()) -> PlayPlan:
    """Decide, per topic, whether and how to replay it.

    Args:
        connections: The bag's connections (rosbags Reader.connections).
        topics: Only these topics (None: all).
        skip: Topics never replayed (e.g. /clock when the player publishes its own).
    """
    plan = PlayPlan()
    store_error = ""
    store_built = False

    def store() -> Any:
        # Built only when needed: registering the bag's definitions takes a moment.
        nonlocal store_built, store_error
        if not store_built:
            store_built = True
            try:
                plan.typestore = bag_typestore(connections)
            except (TypesysError, ValueError) as exc:
                store_error = str(exc)
        return plan.typestore

    by_topic: dict[str, list[Connection]] = {}
    for conn in connections:
        by_topic.setdefault(conn.topic, []).append(conn)
    skip = set(skip)
    for topic, conns in sorted(by_topic.items()):
        if topics is not None and topic not in topics:
            continue
        msgtype = conns[0].msgtype
        entry = TopicPlan(topic=topic, msgtype=msgtype, connections=conns,
                          qos=replay_qos(conns, topic), mode="raw", count=sum(c.msgcount for c in conns))
        plan.topics[topic] = entry
        if topic in skip:
            entry.mode, entry.note = "skip", "published by the player itself (--clock)"
            continue
        if len({c.msgtype for c in conns}) > 1:
            types = sorted({c.msgtype for c in conns})
            entry.mode, entry.note = "skip", f"recorded with several types: {types}"
            continue
        entry.msg_class = import_message_class(msgtype)
        if entry.msg_class is None:
            entry.mode, entry.note = "skip", f"type {msgtype} is not installed"
            continue
        installed = installed_type_hash(msgtype)
        if installed is None:
            continue  # nothing to compare against: trust the bytes
        recorded = {_bag_hash(c, store) for c in conns} - {None}
        if not recorded or recorded == {installed}:
            continue  # same definition: the recorded bytes are valid as they are
        if store() is None or msgtype not in plan.typestore.fielddefs:
            entry.mode = "skip"
            entry.note = (f"the bag's {msgtype} differs from the installed one and the bag embeds no "
                          f"usable definition{': ' + store_error if store_error else ''}")
            continue
        entry.mode = "convert"
        entry.note = _difference(msgtype, entry.msg_class, plan.typestore)
    return plan


def _difference(msgtype: str, msg_class: type, store: Any) -> str:
    recorded = [f[0] for f in store.fielddefs[msgtype][1]]
    installed = list(msg_class.get_fields_and_field_types())
    missing = [f for f in installed if f not in recorded]
    dropped = [f for f in recorded if f not in installed]
    parts = []
    if missing:
        parts.append(f"not in the bag (left at default): {', '.join(missing)}")
    if dropped:
        parts.append(f"no longer in {msgtype} (dropped): {', '.join(dropped)}")
    detail = "; ".join(parts) or "same field names, other types"
    return f"the bag's {msgtype} differs from the installed one; copying fields by name ({detail})"


def _namespaced_class(value_type: idl.NamespacedType) -> type:
    return getattr(importlib.import_module(".".join(value_type.namespaces)), value_type.name)


def _to_field(value: Any, field_type: Any) -> Any:
    if isinstance(field_type, idl.NamespacedType):
        return to_installed(value, _namespaced_class(field_type))
    if isinstance(field_type, idl.AbstractNestedType):
        if isinstance(field_type.value_type, idl.NamespacedType):
            cls = _namespaced_class(field_type.value_type)
            return [to_installed(v, cls) for v in value]
        if isinstance(field_type, idl.Array):
            return numpy.asarray(value)
        return value.tolist() if isinstance(value, numpy.ndarray) else list(value)
    if isinstance(value, numpy.generic):
        return value.item()
    return value


def to_installed(obj: Any, msg_class: type) -> Any:
    """Copy a message decoded with another definition (rosbags object) into msg_class, by field name.

    Fields the object lacks, or whose value does not fit the installed type, keep their default.
    """
    msg = msg_class()
    for name, field_type in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES, strict=True):
        if not hasattr(obj, name):
            continue
        try:
            setattr(msg, name, _to_field(getattr(obj, name), field_type))
        except (AssertionError, TypeError, ValueError, AttributeError):
            continue
    return msg


class PlaybackClock:
    """Maps bag time to wall time: message at bag time t is due at start + (t - t0) / rate."""

    def __init__(self, rate: float, monotonic: Callable[[], float] = time.monotonic) -> None:
        """Args:
        rate: Playback rate factor (> 0; 2.0 plays twice as fast).
        monotonic: Wall clock in seconds (injectable for tests).
        """
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.rate = rate
        self._monotonic = monotonic
        self.t0_ns: int | None = None
        self.start_s = 0.0

    def start(self, t0_ns: int, delay_s: float = 0.0) -> None:
        """Begin (or, for a loop, begin again) at bag time t0_ns, `delay_s` from now."""
        self.t0_ns = t0_ns
        self.start_s = self._monotonic() + delay_s

    def due_s(self, t_ns: int) -> float:
        """Wall time (monotonic seconds) at which the message of bag time t_ns is due."""
        assert self.t0_ns is not None, "start() first"
        return self.start_s + (t_ns - self.t0_ns) / 1e9 / self.rate

    def bag_time_ns(self, wall_s: float) -> int:
        """Bag time that corresponds to a wall time (for /clock)."""
        assert self.t0_ns is not None, "start() first"
        return self.t0_ns + round((wall_s - self.start_s) * self.rate * 1e9)


@dataclass
class LatenessStats:
    """How late messages went out relative to their due time (wall seconds)."""

    samples_s: list[float] = field(default_factory=list)
    max_samples: int = 200_000

    def add(self, late_s: float) -> None:
        if len(self.samples_s) < self.max_samples:  # a long --loop keeps its first samples
            self.samples_s.append(max(0.0, late_s))

    def summary(self) -> str:
        if not self.samples_s:
            return "no messages"
        ordered = sorted(self.samples_s)
        p50 = ordered[len(ordered) // 2]
        p99 = ordered[min(len(ordered) - 1, int(len(ordered) * 0.99))]
        return f"late by p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms, max {ordered[-1] * 1e3:.2f} ms"
