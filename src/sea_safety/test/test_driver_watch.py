"""DriverWatch: a writer of the sensor topic not seen before, after the first, is a restarted driver."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from sea_safety.driver_watch import DriverWatch

gids = st.binary(min_size=16, max_size=16)


def test_the_first_writer_is_the_driver_and_a_new_one_after_it_a_restart() -> None:
    watch = DriverWatch()
    assert not watch.new_writer([])  # nobody yet
    assert not watch.new_writer([b"a" * 16]) and watch.known
    assert not watch.new_writer([b"a" * 16])
    assert not watch.new_writer([])  # the driver died: its writer expired, no new one yet
    assert watch.new_writer([b"b" * 16])  # the restarted driver
    assert not watch.new_writer([b"b" * 16])  # reported once
    assert watch.new_writer([b"b" * 16, b"c" * 16])  # a second writer beside it (a replayed bag, a rogue)


@given(st.lists(st.lists(gids, max_size=3), max_size=30))
def test_a_restart_is_reported_exactly_when_an_unseen_writer_follows_a_seen_one(listings: list[list[bytes]]) -> None:
    watch, seen = DriverWatch(), set()
    for listing in listings:
        expected = bool(seen) and bool(set(listing) - seen)
        assert watch.new_writer(listing) == expected
        seen |= set(listing)
