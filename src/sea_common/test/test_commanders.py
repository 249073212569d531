"""CommanderGate over generated graphs and samples: nothing is admitted unless one trusted writer exists."""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import given
from hypothesis import strategies as st

from sea_common.commanders import CommanderGate, Verdict, Writer, writers_from_graph

SAFETY = Writer("/sea_safety", b"\x01" * 16)
SAFETY_RESTARTED = Writer("/sea_safety", b"\x03" * 16)
ROGUE = Writer("/rogue", b"\x02" * 16)
IMPOSTOR = Writer("/sea_safety", b"\x04" * 16)  # a second node of the same name

graphs = st.lists(st.sampled_from([SAFETY, SAFETY_RESTARTED, ROGUE, IMPOSTOR]), max_size=3)
events = st.lists(st.tuples(graphs, st.integers(0, 3), st.one_of(st.none(), st.integers(1, 50))), max_size=40)


@given(events)
def test_admitted_only_with_one_trusted_writer_matched_and_listed(steps) -> None:
    gate = CommanderGate("/current_cmd", trusted_node="/sea_safety")
    for writers, matched, seq in steps:
        gate.update(writers)
        admitted = gate.admit(matched, seq)
        unique = set(writers)
        if admitted:
            assert matched <= 1 and len(unique) == 1 and next(iter(unique)).node == "/sea_safety"
        if len(unique) > 1:
            assert gate.contested and not admitted


def test_a_rogue_beside_the_supervisor_contests_and_is_counted_once() -> None:
    gate = CommanderGate("/current_cmd", trusted_node="/sea_safety")
    assert gate.update([SAFETY]) and gate.verdict is Verdict.TRUSTED
    assert gate.admit(1, 1) and gate.admit(1, 2)
    assert gate.update([SAFETY, ROGUE]) and gate.contested
    assert not gate.update([ROGUE, SAFETY])  # same graph: no second log line
    assert not gate.admit(2, 3) and not gate.admit(1, 4)
    assert gate.counters.contested == 1 and gate.counters.dropped_contested == 2
    assert gate.update([SAFETY]) and gate.admit(1, 5)
    assert "rogue" not in gate.describe()


def test_a_lone_foreign_writer_and_samples_out_of_order_are_dropped() -> None:
    gate = CommanderGate("/current_cmd", trusted_node="/sea_safety")
    gate.update([ROGUE])
    assert gate.verdict is Verdict.FOREIGN and not gate.admit(1, 1)
    gate.update([SAFETY])
    assert gate.admit(1, 10)
    assert not gate.admit(1, 3)  # numbered below the trusted writer's newest: another writer's
    gate.update([SAFETY_RESTARTED])  # a restarted supervisor numbers from 1 again
    assert gate.admit(1, 1) and gate.counters.commander_changes == 1
    assert gate.counters.dropped_foreign == 2


def test_any_single_agent_is_the_commander_without_a_trusted_name() -> None:
    gate = CommanderGate("/agent/current_cmd")
    gate.update([ROGUE])
    assert gate.admit(1)
    gate.update([ROGUE, SAFETY])
    assert not gate.admit(1)


@dataclass
class _Info:
    node_name: str
    node_namespace: str
    endpoint_gid: list[int]


def test_writers_from_graph_qualifies_names() -> None:
    writers = writers_from_graph([_Info("sea_safety", "/", [1] * 16), _Info("x", "/ns", [2] * 16)])
    assert writers == [Writer("/sea_safety", b"\x01" * 16), Writer("/ns/x", b"\x02" * 16)]


def test_one_writer_listed_under_two_node_names_is_one_writer_and_two_gids_are_two() -> None:
    gate = CommanderGate("/agent/current_cmd")
    pid = Writer("/pid", b"g1")
    listed_twice = [pid, Writer("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_", b"g1")]
    gate.update(listed_twice, matched_writers=1)
    assert gate.verdict is Verdict.TRUSTED and gate.writers == (pid,)  # the known name is kept
    assert gate.admit(1)
    # A writer under the unknown name with a GID of its own is a second writer: refused, as any other.
    gate.update([pid, Writer("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_", b"g2")], matched_writers=1)
    assert gate.contested and not gate.admit(1)
    gate.update([pid], matched_writers=1)  # once the graph says it is gone, the stand recovers by itself
    assert gate.verdict is Verdict.TRUSTED and gate.admit(1)
