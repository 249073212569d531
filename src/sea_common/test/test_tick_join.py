"""TickJoin: the three sensor topics of a tick joined by stamp, each complete tick emitted once, in order, bounded."""

import itertools

from hypothesis import given
from hypothesis import strategies as st

from sea_common.tick_join import JoinedTick, TickJoin

JOINT, FORCE, DERIV = range(3)


def add(join: TickJoin, stamp: int, part: int) -> JoinedTick | None:
    """Part ``part`` of the tick stamped ``stamp``, with values derived from the stamp (to check the join)."""
    if part == JOINT:
        return join.add_joint_state(stamp, 0.1 * stamp)
    if part == FORCE:
        return join.add_force(stamp, stamp // 10, 5.0 * stamp)
    return join.add_derivatives(stamp, stamp // 10, 0.2 * stamp, -1.5)


def feed(join: TickJoin, stamp: int, order: tuple[int, ...]) -> list[JoinedTick]:
    out = [add(join, stamp, part) for part in order]
    return [o for o in out if o is not None]


def test_emits_once_when_all_three_arrived_in_any_order() -> None:
    for order in itertools.permutations(range(3)):
        join = TickJoin()
        ticks = feed(join, 100, order)
        assert len(ticks) == 1
        t = ticks[0]
        assert (t.llc_seq, t.stamp_ns, t.q_rad, t.q_dot_rad_s, t.q_ddot_rad_s2, t.force_n) == (
            10, 100, 10.0, 20.0, -1.5, 500.0)
        assert feed(join, 100, (JOINT,)) == [] and join.dropped == 1  # a repeat of an emitted tick


def test_q_dot_comes_from_the_derivatives_topic() -> None:
    join = TickJoin()
    join.add_joint_state(10, 0.05)
    join.add_force(10, 4, 5.0)
    tick = join.add_derivatives(10, 4, 0.1, 0.2)
    assert tick == JoinedTick(4, 10, 0.05, 0.1, 0.2, 5.0)


def test_a_lost_part_costs_one_tick_and_late_parts_are_dropped() -> None:
    join = TickJoin()
    feed(join, 10, (JOINT, FORCE))  # derivatives of tick 10 lost
    assert len(feed(join, 20, (JOINT, FORCE, DERIV))) == 1
    assert join.dropped_incomplete == 1
    assert feed(join, 10, (DERIV,)) == []  # arrives after tick 20 was emitted
    assert join.dropped_late == 1 and join.pending == 0


def test_bounded_and_survives_a_clock_restart() -> None:
    join = TickJoin(max_pending=4)
    for stamp in range(100):
        join.add_joint_state(stamp, 0.0)
    assert join.pending == 4
    assert len(feed(join, 5_000_000_000, (JOINT, FORCE, DERIV))) == 1
    assert len(feed(join, 1, (JOINT, FORCE, DERIV))) == 1, "time went back by seconds: restart"
    assert join.resets == 1
    assert feed(join, 4_500_000_000, (JOINT, FORCE, DERIV))[0].stamp_ns == 4_500_000_000


def test_a_small_step_back_is_a_late_part_not_a_restart() -> None:
    join = TickJoin()
    feed(join, 2_000_000_000, (JOINT, FORCE, DERIV))
    assert feed(join, 1_500_000_000, (JOINT, FORCE, DERIV)) == []
    assert join.resets == 0 and join.dropped_late == 3


# ---- properties --------------------------------------------------------------------------------

# Arrivals: (tick stamp, part); any order, any losses, repeats allowed.
arrivals = st.lists(st.tuples(st.integers(1, 40), st.sampled_from((JOINT, FORCE, DERIV))), max_size=240)


@given(arrivals)
def test_every_complete_tick_is_emitted_exactly_once_in_order_unless_overtaken(parts) -> None:
    join = TickJoin(max_pending=64)  # more than the stamps here: nothing is pushed out of the window
    emitted: list[tuple[int, JoinedTick]] = []  # (arrival index, tick)
    seen: dict[int, set[int]] = {}
    completed_at: dict[int, int] = {}  # stamp -> arrival index of the part that completed it
    for i, (stamp, part) in enumerate(parts):
        tick = add(join, stamp, part)
        seen.setdefault(stamp, set()).add(part)
        if len(seen[stamp]) == 3 and stamp not in completed_at:
            completed_at[stamp] = i
        if tick is not None:
            emitted.append((i, tick))
            assert tick == JoinedTick(stamp // 10, stamp, 0.1 * stamp, 0.2 * stamp, -1.5, 5.0 * stamp)
    stamps = [t.stamp_ns for _, t in emitted]
    assert stamps == sorted(set(stamps)), "each tick once, in stamp order"
    for stamp, i in completed_at.items():
        overtaken = any(t.stamp_ns > stamp and j < i for j, t in emitted)
        # A complete tick comes out the moment its last part is in, unless a newer one came out first
        # (then its parts were late); and nothing comes out that was not complete.
        assert (i, stamp) in [(j, t.stamp_ns) for j, t in emitted] or overtaken, stamp
    assert set(stamps) <= set(completed_at)


@given(arrivals, st.integers(1, 8))
def test_pending_stays_bounded(parts, max_pending: int) -> None:
    join = TickJoin(max_pending=max_pending)
    for stamp, part in parts:
        add(join, stamp, part)
        assert join.pending <= max_pending


@given(st.lists(st.permutations((JOINT, FORCE, DERIV)), min_size=1, max_size=20),
       st.lists(st.permutations((JOINT, FORCE, DERIV)), min_size=1, max_size=20),
       st.integers(1_000_000_001, 10**12))
def test_a_clock_jump_back_resets_and_the_new_ticks_all_come_out(before, after, jump_ns: int) -> None:
    join = TickJoin()
    start_ns = 10**12 + 10**9
    old = [t for k, order in enumerate(before) for t in feed(join, start_ns + k * 10_000_000, tuple(order))]
    assert len(old) == len(before)
    new_start = start_ns + (len(before) - 1) * 10_000_000 - jump_ns
    new = [t for k, order in enumerate(after) for t in feed(join, new_start + k * 10_000_000, tuple(order))]
    assert [t.stamp_ns for t in new] == [new_start + k * 10_000_000 for k in range(len(after))]
    assert join.resets == 1
