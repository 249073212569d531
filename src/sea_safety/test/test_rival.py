"""One supervisor per domain: the rules that decide when a supervisor stops (sea_safety.rival)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from sea_safety.rival import ElderWatch, LeaseWatch, SupervisorStart, Verdict, must_give_way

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


SILENT_S = 3.5
OWN = SupervisorStart(5_000, "7@h/own")
# What reaches one supervisor, one thing after another: (seconds since the previous thing, what it is).
# An announcement from an earlier start, a later one, its own; or a look at the graph with N servers.
events = st.lists(st.tuples(st.floats(0.0, 5.0),
                            st.one_of(st.tuples(st.just("heard"), st.sampled_from(["earlier", "later", "own"])),
                                      st.tuples(st.just("decide"), st.integers(0, 3)))), max_size=80)


@settings(max_examples=400, deadline=None)
@given(events)
def test_a_supervisor_gives_way_only_to_an_earlier_one_heard_lately_and_listed_serving(script) -> None:
    watch = ElderWatch(OWN, SILENT_S)
    t_s, last_earlier_s = 0.0, None
    who = {"earlier": SupervisorStart(1_000, "1@h/old"), "later": SupervisorStart(9_000, "9@h/new"), "own": OWN}
    for dt_s, (kind, arg) in script:
        t_s += dt_s
        if kind == "heard":
            watch.heard(who[arg], t_s)
            if arg == "earlier":
                last_earlier_s = t_s
            continue
        verdict = watch.decide(t_s, arg)
        lately = last_earlier_s is not None and t_s - last_earlier_s <= SILENT_S
        assert (verdict is Verdict.GIVE_WAY) == (lately and arg >= 2), (t_s, last_earlier_s, arg, verdict)
        assert verdict is not Verdict.UNLISTED or (lately and arg < 2)
        if verdict is Verdict.FORGOTTEN:
            last_earlier_s = None  # forgotten until heard again


def test_a_forged_announcement_alone_stops_nothing_and_is_forgotten() -> None:
    watch = ElderWatch(OWN, SILENT_S)
    watch.heard(SupervisorStart(0, "forged"), 10.0)
    assert watch.decide(10.0, 1) is Verdict.UNLISTED  # only this supervisor serves /remote_shutoff
    assert watch.decide(10.0 + SILENT_S + 0.1, 1) is Verdict.FORGOTTEN
    assert watch.decide(20.0, 2) is Verdict.SERVE  # a real second supervisor later: not for the forgery
