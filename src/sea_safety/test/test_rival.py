"""One supervisor per domain: the rules that decide when a supervisor stops (sea_safety.rival)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from sea_safety.rival import LeaseWatch, SupervisorStart, must_give_way

LEASE_S = 5.0
LOOK_S = 0.05

starts = st.builds(SupervisorStart, st.integers(0, 10**19), st.sampled_from(["1@a/x", "2@a/y", "1@b/z"]))


@settings(max_examples=500, deadline=None)
@given(st.lists(starts, min_size=1, max_size=6, unique_by=lambda s: s.token))
def test_of_supervisors_that_hear_each_other_exactly_the_earliest_serves(group) -> None:
    serving = [own for own in group if not any(must_give_way(own, other) for other in group)]
    assert serving == [min(group)]
    assert not must_give_way(group[0], group[0])  # its own announcement, heard back


def test_the_later_start_gives_way_and_a_tie_is_broken_by_the_token() -> None:
    old, new = SupervisorStart(1_000, "9@h/a"), SupervisorStart(2_000, "1@h/b")
    assert must_give_way(new, old) and not must_give_way(old, new)
    same_a, same_b = SupervisorStart(5, "1@h/a"), SupervisorStart(5, "1@h/b")
    assert must_give_way(same_b, same_a) != must_give_way(same_a, same_b)


# One look at the graph after another: (seconds since the previous look, a rival listed).
looks = st.lists(st.tuples(st.floats(0.01, 3.0), st.booleans()), max_size=200)


@settings(max_examples=300, deadline=None)
@given(looks)
def test_a_rival_is_alive_exactly_when_listed_without_a_break_past_the_lease(script) -> None:
    watch = LeaseWatch(LEASE_S)
    t_s, since_s = 100.0, None
    for dt_s, present in script:
        t_s += dt_s
        since_s = (since_s if since_s is not None else t_s) if present else None
        assert watch.observe(t_s, present) == (since_s is not None and t_s - since_s > LEASE_S), (t_s, since_s)


def test_a_dead_supervisor_listed_for_its_lease_does_not_stop_its_respawn() -> None:
    watch, t_s = LeaseWatch(LEASE_S), 0.0
    while t_s < 3.0:  # the dead one's 3 s DDS lease
        assert not watch.observe(t_s, True)
        t_s += LOOK_S
    assert not watch.observe(t_s, False)
    assert not watch.observe(t_s + LEASE_S, True)  # listed again later: its own lease starts over
