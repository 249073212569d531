"""One commander per topic: which writer of a command topic may drive the motor, judged from the graph.

Plain Python (no rclpy): the nodes feed it the writers the ROS graph lists for the topic
(``Node.get_publishers_info_by_topic``) and, per received message, the reader's count of matched
writers and the message's publication sequence number (rclpy's ``MessageInfo``).

Why these inputs: rclpy Jazzy (7.1.6) hands a subscription callback a ``MessageInfo`` with
``source_timestamp``, ``received_timestamp``, ``publication_sequence_number`` and
``reception_sequence_number``, but no ``publisher_gid`` (verified on this install), so a message
cannot be traced to its writer. What can be known is who exists: DDS delivers a sample only from a
writer the reader has matched, so while the reader has matched exactly one writer and the graph
lists exactly one, the trusted one, every sample taken came from it. Any second writer (alive or
not yet expired) makes the topic contested: nothing is forwarded and the node answers with zero.
A writer's publication sequence numbers only grow, which catches a sample from an earlier writer
still queued when the graph already changed back (the residual window: a rogue that appears,
publishes and disappears between two graph checks, faster than its writer is matched and listed).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol


class Verdict(enum.Enum):
    """Who writes the topic now."""

    NONE = "no writer"
    TRUSTED = "one trusted writer"
    FOREIGN = "one writer, not the trusted one"
    CONTESTED = "more than one writer"


@dataclass(frozen=True, slots=True)
class Writer:
    """One writer of the topic as the graph lists it."""

    node: str  # fully qualified node name, "/sea_safety"
    gid: bytes


class EndpointInfo(Protocol):
    """The part of rclpy's TopicEndpointInfo used here."""

    node_name: str
    node_namespace: str
    endpoint_gid: Sequence[int]


def writers_from_graph(infos: Iterable[EndpointInfo]) -> list[Writer]:
    """rclpy's publisher infos as Writers (node names fully qualified)."""
    out = []
    for info in infos:
        namespace = info.node_namespace.rstrip("/")
        out.append(Writer(f"{namespace}/{info.node_name}", bytes(info.endpoint_gid)))
    return out


# How the ROS graph names the node of an endpoint whose node's discovery info has not arrived (rmw).
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def _one_per_gid(writers: Iterable[Writer]) -> list[Writer]:
    """One entry per writer: a GID is one DDS writer, whatever names the graph lists it under (a writer
    listed both under its node and, while discovery info is re-sent, under the unknown node is one)."""
    by_gid: dict[bytes, Writer] = {}
    for writer in writers:
        known = by_gid.get(writer.gid)
        if known is None or (known.node.endswith(UNKNOWN_NODE) and not writer.node.endswith(UNKNOWN_NODE)):
            by_gid[writer.gid] = writer
    return list(by_gid.values())


@dataclass
class GateCounters:
    """Counters since start (the driver reports them on /diagnostics)."""

    dropped_contested: int = 0  # samples taken while more than one writer existed
    dropped_foreign: int = 0  # samples from a writer that is not the trusted one (or out of its order)
    contested: int = 0  # times the topic became contested
    graph_changes: int = 0  # times the set of writers changed
    commander_changes: int = 0  # times the trusted writer's GID changed (a restarted commander)


@dataclass
class CommanderGate:
    """Admits a command topic's samples only from its one commander.

    Args:
        topic: the topic, for messages.
        trusted_node: fully qualified node name whose writer is the commander ("/sea_safety"), or
            None when any single writer is (the agent's topic: whichever agent runs).
    """

    topic: str
    trusted_node: str | None = None
    counters: GateCounters = field(default_factory=GateCounters)

    def __post_init__(self) -> None:
        self._writers: tuple[Writer, ...] = ()
        self._verdict = Verdict.NONE
        self._trusted_gid: bytes | None = None
        self._last_publication_seq: int | None = None

    @property
    def verdict(self) -> Verdict:
        return self._verdict

    @property
    def contested(self) -> bool:
        return self._verdict is Verdict.CONTESTED

    @property
    def writers(self) -> tuple[Writer, ...]:
        return self._writers

    def describe(self) -> str:
        """One line for a log or a status reason."""
        names = ", ".join(sorted(w.node for w in self._writers)) or "none"
        return f"{len(self._writers)} writer(s) on {self.topic} ({names})"

    def update(self, writers: Sequence[Writer], matched_writers: int = 0) -> bool:
        """The graph's writers of the topic now, and the reader's matched writers (rcl's publisher count).

        Either above one contests the topic: the graph lists a new writer under an unknown node name
        until its node's discovery info arrives, and was seen to drop a live writer of a process with
        two nodes, so the reader's own matches count too. Returns True when the verdict changed.
        """
        current = tuple(sorted(_one_per_gid(writers), key=lambda w: (w.node, w.gid)))
        if current != self._writers:
            self.counters.graph_changes += 1
            self._writers = current
        if len(current) > 1 or matched_writers > 1:
            verdict = Verdict.CONTESTED
        elif not current:
            verdict = Verdict.NONE
        elif self.trusted_node is None or current[0].node == self.trusted_node:
            verdict = Verdict.TRUSTED
            if current[0].gid != self._trusted_gid:
                if self._trusted_gid is not None:
                    self.counters.commander_changes += 1
                self._trusted_gid = current[0].gid
                self._last_publication_seq = None  # a new writer numbers its samples from 1
        else:
            verdict = Verdict.FOREIGN
        changed = verdict is not self._verdict
        if changed and verdict is Verdict.CONTESTED:
            self.counters.contested += 1
        self._verdict = verdict
        return changed

    def admit(self, matched_writers: int, publication_seq: int | None = None) -> bool:
        """A sample was taken: forward it? Call ``update`` with the graph first.

        Args:
            matched_writers: the reader's matched writers now (rcl's publisher count).
            publication_seq: the sample's publication sequence number (MessageInfo), if known.
        """
        if matched_writers > 1 or self._verdict is Verdict.CONTESTED:
            self.counters.dropped_contested += 1
            return False
        if self._verdict is not Verdict.TRUSTED:
            self.counters.dropped_foreign += 1
            return False
        if publication_seq is not None:
            last = self._last_publication_seq
            if last is not None and publication_seq <= last:
                self.counters.dropped_foreign += 1  # not the order of the one trusted writer
                return False
            self._last_publication_seq = publication_seq
        return True
