"""The driver's core without ROS: datagram accounting, command forwarding, the watchdog (Euler: sea_common)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_common.latency import LatencyStats
from sea_common.llc_protocol import (
    CMD_ENABLE,
    CMD_REARM,
    STATUS_ESTOP_LATCHED,
    STATUS_MOTOR_ENABLED,
    STATUS_POWER_SWITCH_OFF,
    STATUS_SIMULATED,
    StateDatagram,
)
from sea_driver.driver_core import (
    REORDER_SEQ,
    DriverConfig,
    DriverCore,
    decode_status_flags,
)

CYCLE_S = 0.0025


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def monotonic(self) -> float:
        return self.now_s

    def time(self) -> float:
        return 1.7e9 + self.now_s


def state(seq: int, q: float = 0.0, t: float | None = None, ack: int = 0, flags: int = 0,
          force: float = 0.0) -> bytes:
    return StateDatagram(seq, ack, seq * CYCLE_S if t is None else t, q, 0.0, force, 0.0, flags).pack()


def make(**config: float) -> tuple[DriverCore, FakeClock]:
    clock = FakeClock()
    return DriverCore(DriverConfig(**config), clock=clock), clock  # type: ignore[arg-type]


# ---- state datagrams ---------------------------------------------------------------------------------
def test_only_tick_datagrams_make_samples() -> None:
    core, _ = make()
    ticks = [core.on_state(state(seq)).tick for seq in range(12)]
    assert [t.seq for t in ticks if t is not None] == [0, 4, 8]
    assert core.counters.received == 12 and core.counters.ticks == 3


def test_tick_sample_carries_the_datagram_and_euler() -> None:
    core, clock = make()
    core.on_state(state(0, q=0.1))
    clock.now_s += 0.01
    tick = core.on_state(state(4, q=0.12, force=55.0, flags=STATUS_MOTOR_ENABLED)).tick
    assert tick is not None
    assert (tick.seq, tick.q_rad, tick.force_n, tick.status_flags) == (4, 0.12, 55.0, STATUS_MOTOR_ENABLED)
    assert tick.q_dot_rad_s == pytest.approx(2.0) and tick.arrival_s == clock.now_s


@pytest.mark.parametrize("data", [
    b"", b"SEAS", b"\x00" * 64, state(4)[:-1], state(4) + b"\x00", state(4)[:60] + b"\x00\x00\x00\x00",
    b"SEAC" + state(4)[4:], b"x" * 2048,
])
def test_malformed_datagrams_are_counted_and_dropped(data: bytes) -> None:
    core, _ = make()
    result = core.on_state(data)
    assert result.tick is None and result.command is None
    assert core.counters.malformed == 1 and core.counters.received == 0


def test_non_finite_state_is_malformed() -> None:
    core, _ = make()
    bad = StateDatagram(4, 0, 0.01, 0.0, 0.0, 0.0, 0.0, 0)
    data = bytearray(bad.pack())
    struct.pack_into("<d", data, 24, math.nan)  # q_joint_rad, CRC now wrong too: either way malformed
    assert core.on_state(bytes(data)).tick is None and core.counters.malformed == 1


def test_lost_late_duplicate_and_missed_ticks_are_counted() -> None:
    core, _ = make()
    for seq in [0, 1, 2, 3, 9, 9, 5, 10, 11, 12]:
        core.on_state(state(seq))
    c = core.counters
    assert c.received == 8  # 0 1 2 3 9 10 11 12
    assert c.lost == 5  # 4..8 skipped
    assert c.duplicates == 1  # the second 9
    assert c.late == 1  # 5 after 9
    assert c.ticks_missed == 2  # 4 and 8
    assert c.ticks == 2  # 0 and 12


def test_sequence_wraps_without_loss() -> None:
    core, _ = make()
    for seq in [2**32 - 4, 2**32 - 3, 2**32 - 2, 2**32 - 1, 0, 1]:
        core.on_state(state(seq, t=100.0 + (seq % 100) * CYCLE_S if seq < 100 else 99.99))
    assert core.counters.lost == 0 and core.counters.late == 0 and core.counters.received == 6


def test_llc_restart_resynchronises() -> None:
    core, _ = make()
    for seq in range(100_000, 100_010):
        core.on_state(state(seq))
    assert core.on_state(state(0)).tick is not None  # far behind: the LLC restarted
    assert core.counters.resyncs == 1 and core.counters.late == 0


# ---- commands and the watchdog ----------------------------------------------------------------------
def test_watchdog_zero_before_any_command_and_after_the_timeout_in_llc_time() -> None:
    core, _ = make(cmd_timeout_s=0.05)
    result = core.on_state(state(0))
    assert result.command is not None and result.command.current_a == 0.0 and result.command.flags == 0
    assert result.command.ack_state_seq == 0
    cmd = core.on_command(0, 0.4, True, False)
    assert cmd is not None and cmd.current_a == 0.4 and cmd.flags == CMD_ENABLE and cmd.ack_state_seq == 0
    zeros = []
    for seq in range(1, 40):
        result = core.on_state(state(seq))
        if result.command is not None:
            zeros.append(seq)
    # 50 ms after tick 0 is tick 20 (not yet older than the timeout); tick 24 is.
    assert zeros == [24, 28, 32, 36]
    assert core.counters.watchdog_zeros == 5 and core.counters.watchdog_engaged == 2


def test_watchdog_counts_llc_time_not_sequence_numbers() -> None:
    core, _ = make(cmd_timeout_s=0.05)
    core.on_state(state(0, t=10.0))
    core.on_command(0, 0.4, True, False)
    assert core.on_state(state(4, t=10.04)).command is None
    assert core.on_state(state(8, t=10.0501)).command is not None  # 2 ticks, but 50.1 ms of LLC time


def test_fresh_commands_keep_the_watchdog_quiet_and_count_latency() -> None:
    core, clock = make()
    for seq in range(0, 400, 4):
        result = core.on_state(state(seq))
        assert result.command is None or seq == 0
        clock.now_s += 0.0012
        assert core.on_command(seq, 0.1, True, False) is not None
        clock.now_s += 0.0088
    assert core.counters.tick_overruns == 0 and core.latency.count == 100
    assert core.latency.percentile_s(50) == pytest.approx(0.0012, abs=1.01 * LatencyStats.BIN_S)


def test_unanswered_tick_is_an_overrun_and_a_late_answer_is_counted() -> None:
    core, _ = make()
    core.on_state(state(0))
    core.on_state(state(4))  # tick 0 unanswered
    assert core.counters.tick_overruns == 1
    assert core.on_command(0, 0.1, True, False) is not None
    assert core.counters.commands_late == 1


def test_unknown_and_stale_commands_are_dropped() -> None:
    core, _ = make(cmd_timeout_s=0.05)
    core.on_state(state(0))
    assert core.on_command(4, 0.1, True, False) is None  # a tick never published
    assert core.on_command(2, 0.1, True, False) is None  # not a tick
    for seq in range(1, 25):
        core.on_state(state(seq))
    assert core.on_command(0, 0.1, True, False) is None  # 60 ms old
    assert core.counters.commands_unknown == 2 and core.counters.commands_stale == 1


@pytest.mark.parametrize("current, expected, flags", [
    (math.nan, 0.0, 0), (math.inf, 0.0, 0), (2.0, 1.5, CMD_ENABLE), (-1e308, -1.5, CMD_ENABLE),
    (1.5, 1.5, CMD_ENABLE), (-0.3, -0.3, CMD_ENABLE),
])
def test_command_values_are_made_safe(current: float, expected: float, flags: int) -> None:
    core, _ = make()
    core.on_state(state(0))
    cmd = core.on_command(0, current, True, False)
    assert cmd is not None and cmd.current_a == expected and cmd.flags == flags
    assert cmd.pack()  # and it packs: a non-finite value would be refused by the LLC


def test_motor_enable_maps_to_the_enable_flag() -> None:
    core, _ = make()
    core.on_state(state(0))
    cmd = core.on_command(0, 0.0, False, False)
    assert cmd is not None and cmd.flags == 0


def test_rearm_rides_along_until_the_llc_applied_a_command_carrying_it() -> None:
    core, _ = make()
    core.on_state(state(0))
    first = core.on_command(0, 0.0, True, True)
    assert first is not None and first.flags == CMD_ENABLE | CMD_REARM
    core.on_state(state(4, ack=first.seq - 1))  # the LLC has not applied it (lost)
    second = core.on_command(4, 0.0, True, False)
    assert second is not None and second.flags & CMD_REARM
    core.on_state(state(8, ack=second.seq))  # applied now
    third = core.on_command(8, 0.0, True, False)
    assert third is not None and not third.flags & CMD_REARM
    assert core.counters.rearm_requests == 1 and core.counters.rearm_unconfirmed == 0


def test_rearm_gives_up_after_the_retry_time_and_stops_on_estop() -> None:
    core, _ = make(rearm_retry_s=0.02)
    core.on_state(state(0))
    core.on_command(0, 0.0, True, True)
    for seq in range(1, 13):
        core.on_state(state(seq, ack=0))  # the LLC never confirms
    cmd = core.on_command(12, 0.0, True, False)
    assert cmd is not None and not cmd.flags & CMD_REARM and core.counters.rearm_unconfirmed == 1
    core.on_command(12, 0.0, True, True)
    core.on_state(state(16, ack=0))
    cmd = core.on_command(16, 0.0, True, False, stop_rearm=True)
    assert cmd is not None and not cmd.flags & CMD_REARM


def test_shutdown_command_is_zero_and_disabled() -> None:
    core, _ = make()
    assert core.shutdown_command() is None
    core.on_state(state(0))
    core.on_state(state(1))
    cmd = core.shutdown_command()
    assert cmd is not None and cmd.current_a == 0.0 and cmd.flags == 0 and cmd.ack_state_seq == 1


def test_command_sequence_numbers_increase_by_one() -> None:
    core, _ = make()
    seqs = []
    for seq in range(0, 40, 4):
        result = core.on_state(state(seq))
        if result.command is not None:
            seqs.append(result.command.seq)
        seqs.append(core.on_command(seq, 0.0, True, False).seq)  # type: ignore[union-attr]
    assert seqs == list(range(len(seqs)))


def test_status_flags_decoded() -> None:
    flags = decode_status_flags(STATUS_ESTOP_LATCHED | STATUS_SIMULATED)
    assert flags["estop_latched"] and flags["simulated"] and not flags["motor_enabled"]
    core, _ = make()
    core.on_state(state(0, flags=STATUS_ESTOP_LATCHED))
    snap = core.snapshot()
    assert snap["flags"]["estop_latched"] and snap["status_flags"] == STATUS_ESTOP_LATCHED  # type: ignore[index]


# ---- never crash, whatever arrives ------------------------------------------------------------------
@given(st.lists(st.one_of(
    st.binary(max_size=100),
    st.builds(lambda s, q: state(s, q=q), st.integers(0, 2**32 - 1), st.floats(-1.0, 1.0)),
    st.builds(lambda s: state(s), st.integers(0, 64)),
), max_size=60))
@settings(max_examples=200, deadline=None)
def test_any_byte_stream_is_accounted_for_and_never_raises(stream: list[bytes]) -> None:
    core, _ = make()
    for data in stream:
        result = core.on_state(data)
        if result.tick is not None:
            assert result.tick.seq % 4 == 0
            assert math.isfinite(result.tick.q_dot_rad_s) and math.isfinite(result.tick.q_ddot_rad_s2)
        if result.command is not None:
            assert result.command.current_a == 0.0 and result.command.flags == 0
    c = core.counters
    assert c.received + c.malformed + c.late + c.duplicates == len(stream)


@given(st.lists(st.tuples(st.integers(0, 200), st.floats(allow_nan=True, allow_infinity=True),
                          st.booleans(), st.booleans()), max_size=40))
@settings(max_examples=200, deadline=None)
def test_any_command_is_finite_and_within_the_supply_limit(
        commands: list[tuple[int, float, bool, bool]]) -> None:
    core, _ = make()
    for seq in range(0, 200):
        core.on_state(state(seq))
    for seq, current, enable, rearm in commands:
        cmd = core.on_command(seq, current, enable, rearm)
        if cmd is not None:
            assert math.isfinite(cmd.current_a) and abs(cmd.current_a) <= 1.5
            assert bool(cmd.flags & CMD_ENABLE) == (enable and math.isfinite(current))


# ---- LLC restarts and a second commander --------------------------------------------------------------
@settings(max_examples=60, deadline=None)
# Within REORDER_SEQ of the LLC's own start, a clock that counts seq x cycle repeats itself exactly: that
# early a reboot reads as duplicates for at most 20 ms (the new seq then passes the old).
@given(old_seqs=st.integers(REORDER_SEQ + 5, 200_000), new_start=st.integers(0, 3))
def test_an_llc_restart_early_or_late_resynchronises_at_once_and_stamps_run_on(old_seqs: int,
                                                                               new_start: int) -> None:
    core, _ = make()
    for seq in range(max(0, old_seqs - 12), old_seqs):
        core.on_state(state(seq))
    last_t = (old_seqs - 1) * CYCLE_S
    first = core.on_state(state(new_start))
    assert first.llc_restarted and core.counters.resyncs == 1 and core.counters.late == 0
    ticks = [core.on_state(state(seq)).tick for seq in range(new_start + 1, new_start + 9)]
    samples = [t for t in [first.tick, *ticks] if t is not None]
    assert samples and all(s.llc_time_s > last_t for s in samples)  # time never runs back for ROS
    assert core.counters.resyncs == 1  # the new epoch is accepted as it goes


@given(back=st.integers(1, REORDER_SEQ))
def test_a_late_or_duplicate_datagram_is_no_restart(back: int) -> None:
    core, _ = make()
    for seq in range(1000, 1020):
        core.on_state(state(seq))
    late = core.on_state(state(1019 - back))  # seen before, same clock: a duplicate
    assert not late.llc_restarted and core.counters.resyncs == 0 and core.counters.duplicates == 1


def test_a_restart_within_the_reorder_window_is_seen_by_its_clock() -> None:
    core, _ = make()
    for seq in range(0, 20):
        core.on_state(state(seq, t=5.0 + seq * CYCLE_S))  # an LLC clock that did not start at seq 0
    result = core.on_state(state(16, t=16 * CYCLE_S))  # seq seen, another clock: rebooted
    assert result.llc_restarted and core.counters.resyncs == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.floats(-2.0, 2.0)), min_size=1, max_size=60))
def test_while_contested_every_tick_gets_zero_and_nothing_is_forwarded(steps) -> None:
    core, _ = make()
    seq = 0
    for contested, current_a in steps:
        core.set_contested(contested)
        result = core.on_state(state(seq))
        cmd = core.on_command(seq, current_a, True, True)
        if contested:
            assert result.command is not None and result.command.current_a == 0.0
            assert result.command.flags == 0 and cmd is None
        seq += 4


@given(pressed=st.lists(st.booleans(), min_size=1, max_size=60))
@settings(max_examples=100, deadline=None)
def test_the_estop_switch_is_reported_with_the_first_datagram_and_on_every_change(pressed: list[bool]) -> None:
    core, _ = make()
    reported = []
    for seq, p in enumerate(pressed):
        result = core.on_state(state(seq, flags=STATUS_POWER_SWITCH_OFF if p else 0))
        reported.append(result.estop_switch)
    expected = [p if i == 0 or p != pressed[i - 1] else None for i, p in enumerate(pressed)]
    assert reported == expected  # every change, on any datagram (not only ticks): a short press is never missed
