"""ObservationAssembler: three topics matched by stamp, each tick emitted once, losses bounded."""

import itertools

from hypothesis import given
from hypothesis import strategies as st

from sea_agent.observation import ObservationAssembler


def feed(assembler: ObservationAssembler, stamp: int, order: tuple[int, ...]):
    out = []
    for part in order:
        if part == 0:
            out.append(assembler.add_joint_state(stamp, 0.1 * stamp, 0.2))
        elif part == 1:
            out.append(assembler.add_force(stamp, stamp // 10, 5.0 * stamp))
        else:
            out.append(assembler.add_derivatives(stamp, stamp // 10, -1.5))
    return [o for o in out if o is not None]


def test_emits_once_when_all_three_arrived_in_any_order() -> None:
    for order in itertools.permutations(range(3)):
        assembler = ObservationAssembler()
        samples = feed(assembler, 100, order)
        assert len(samples) == 1
        s = samples[0]
        assert (s.llc_seq, s.stamp_ns, s.q_rad, s.q_dot_rad_s, s.q_ddot_rad_s2, s.force_n) == (
            10, 100, 10.0, 0.2, -1.5, 500.0)


def test_a_lost_part_costs_one_tick_and_late_parts_are_dropped() -> None:
    assembler = ObservationAssembler()
    feed(assembler, 10, (0, 1))  # derivatives of tick 10 lost
    assert len(feed(assembler, 20, (0, 1, 2))) == 1
    assert assembler.dropped_incomplete == 1
    assert feed(assembler, 10, (2,)) == []  # arrives after tick 20 was emitted
    assert assembler.dropped_late == 1


@given(st.lists(st.tuples(st.integers(1, 50), st.integers(0, 2)), max_size=300))
def test_never_emits_a_stamp_twice_or_out_of_order_and_stays_bounded(parts) -> None:
    assembler = ObservationAssembler(max_pending=8)
    emitted = []
    for stamp, part in parts:
        emitted += feed(assembler, stamp, (part,))
        assert len(assembler._pending) <= 8
    stamps = [s.stamp_ns for s in emitted]
    assert stamps == sorted(set(stamps))
