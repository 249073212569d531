"""The simulated LLC: its protections, the datagram checks, latency, loss, and their invariants."""

from __future__ import annotations

import math
import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sea_common import llc_protocol as proto
from sea_sim.llc import LlcConfig, LlcError, ReceiveStatus, SimulatedLlc
from sea_sim.plant import S_EOFF, PlantParams

QUIET = PlantParams(force_noise_enabled=False, motor_vibration_enabled=False, current_noise_enabled=False,
                    encoder_slip_enabled=False)


class Pc:
    """A minimal PC side: numbers its commands, answers the LLC's states."""

    def __init__(self, llc: SimulatedLlc) -> None:
        self.llc = llc
        self.seq = 0

    def send(self, current_a: float, flags: int = proto.CMD_ENABLE, ack: int = 0) -> ReceiveStatus:
        receipt = self.llc.receive_datagram(proto.CommandDatagram(self.seq, ack, current_a, flags).pack())
        self.seq += 1
        return receipt.status

    def run(self, cycles: int, current_a: float = 0.0, flags: int = proto.CMD_ENABLE,
            every: int = 4) -> list[proto.StateDatagram]:
        """Answer every `every`-th cycle (0: never) and return the states."""
        states = []
        for k in range(cycles):
            out = self.llc.begin_cycle()
            states.append(out.state)
            if every and k % every == 0:
                self.send(current_a, flags, out.state.seq)
            self.llc.end_cycle()
        return states


def make(params: PlantParams = QUIET, **config: object) -> tuple[SimulatedLlc, Pc]:
    llc = SimulatedLlc(params, LlcConfig(**config))  # type: ignore[arg-type]
    return llc, Pc(llc)


# ---- configuration -----------------------------------------------------------------------


@pytest.mark.parametrize(("name", "value"), [("watchdog_s", 0.0), ("command_loss_prob", 1.5),
                                             ("cycle_s", math.nan), ("seed", -1), ("estop_force_n", True)])
def test_bad_config_is_named(name: str, value: object) -> None:
    with pytest.raises(LlcError, match=name):
        LlcConfig(**{name: value})  # type: ignore[arg-type]


def test_cycle_must_be_whole_plant_steps() -> None:
    with pytest.raises(LlcError, match="cycle_s"):
        SimulatedLlc(QUIET, LlcConfig(cycle_s=0.00251))


# ---- normal operation ----------------------------------------------------------------------


def test_state_datagrams_count_up_with_llc_time_and_flag_the_simulator() -> None:
    _, pc = make()
    states = pc.run(8)
    assert [s.seq for s in states] == list(range(8))
    assert [s.llc_time_s for s in states] == pytest.approx([k * 0.0025 for k in range(8)])
    assert all(s.status_flags & proto.STATUS_SIMULATED for s in states)
    assert all(len(s.pack()) == proto.STATE_SIZE for s in states)


def test_motor_is_off_until_the_first_command_then_on() -> None:
    llc, pc = make()
    first = llc.cycle().state
    assert first.status_flags & proto.STATUS_WATCHDOG
    assert not first.status_flags & proto.STATUS_MOTOR_ENABLED
    states = pc.run(12, 0.3)
    assert states[-1].status_flags & proto.STATUS_MOTOR_ENABLED
    assert not states[-1].status_flags & proto.STATUS_WATCHDOG
    assert states[-1].ack_cmd_seq == pc.seq - 1 or states[-1].ack_cmd_seq == pc.seq - 2


def test_command_without_enable_keeps_the_power_stage_off() -> None:
    llc, pc = make()
    pc.run(40, 0.5, flags=0)
    assert not llc.motor_enabled
    assert abs(llc.truth().motor_current_a[0]) < 1e-9


def test_command_applies_after_the_latency_at_the_next_cycle() -> None:
    llc, pc = make(command_latency_s=0.004)  # more than one cycle
    llc.begin_cycle()
    pc.send(0.4)
    llc.end_cycle()
    applied = []
    for _ in range(4):
        llc.begin_cycle()
        applied.append(llc.commanded_current_a)
        llc.end_cycle()
    # Received at t = 0, due at 4 ms: cycles at 2.5 ms still hold nothing, 5 ms applies it.
    assert applied == [0.0, 0.4, 0.4, 0.4]


def test_current_beyond_the_supply_limit_is_flagged_and_clipped() -> None:
    llc, pc = make(PlantParams(force_noise_enabled=False, back_emf_limit_enabled=False))
    states = pc.run(8, 3.0)
    assert states[-1].status_flags & proto.STATUS_CURRENT_LIMIT
    assert llc.truth().current_setpoint_a[0] == pytest.approx(1.5)
    assert llc.counters.current_limit_cycles > 0


# ---- e-stop -------------------------------------------------------------------------------------


def test_estop_trips_and_latches_at_the_joint_limit() -> None:
    llc = SimulatedLlc(QUIET, LlcConfig(), q0_rad=0.36)
    pc = Pc(llc)
    states = pc.run(8, 0.2)
    assert states[0].status_flags & proto.STATUS_ESTOP_LATCHED
    assert states[0].status_flags & proto.STATUS_ESTOP_Q
    assert not any(s.status_flags & proto.STATUS_MOTOR_ENABLED for s in states)
    assert llc.counters.estop_trips == 1


def test_estop_trips_at_the_force_limit_and_latches_after_the_force_is_gone() -> None:
    llc, pc = make(estop_force_n=30.0)  # the limit is the LLC's threshold; a low one trips on ordinary driving
    tripped = None
    for k in range(400):
        out = llc.begin_cycle()
        if out.state.status_flags & proto.STATUS_ESTOP_LATCHED:
            tripped = out.state
            break
        if k % 4 == 0:
            pc.send(0.4, ack=out.state.seq)
        llc.end_cycle()
    assert tripped is not None and tripped.status_flags & proto.STATUS_ESTOP_F
    assert abs(tripped.force_n) > 30.0
    llc.end_cycle()
    states = pc.run(800, 0.4)  # keeps asking for current while the force decays: stays off
    assert all(s.status_flags & proto.STATUS_ESTOP_LATCHED for s in states)
    assert not any(s.status_flags & proto.STATUS_MOTOR_ENABLED for s in states)


def test_rearm_is_refused_beyond_the_limit_and_accepted_within() -> None:
    llc = SimulatedLlc(QUIET, LlcConfig(), q0_rad=0.36)
    pc = Pc(llc)
    pc.run(4, 0.0)
    pc.run(4, 0.0, flags=proto.CMD_ENABLE | proto.CMD_REARM)
    assert llc.estop_latched and llc.counters.rearms_refused >= 1
    # The arm swings back inside (motor off): a re-arm now clears the latch.
    for _ in range(2000):
        llc.cycle()
        if abs(llc.truth().q_true_rad[0]) < 0.1:
            break
    states = pc.run(8, 0.0, flags=proto.CMD_ENABLE | proto.CMD_REARM)
    assert not llc.estop_latched and llc.counters.rearms == 1
    assert states[-1].status_flags & proto.STATUS_MOTOR_ENABLED
    assert not states[-1].status_flags & (proto.STATUS_ESTOP_Q | proto.STATUS_ESTOP_F)


def test_estop_uses_the_measured_angle_so_an_encoder_offset_counts() -> None:
    llc, pc = make()
    llc.plant._x[0, S_EOFF] = 0.4  # a slipped encoder reads 0.4 rad at the bottom of the swing
    llc.plant.step(0.0, 0.0025)
    pc.run(4)
    assert llc.estop_latched and abs(llc.truth().q_true_rad[0]) < 0.01


def test_an_encoder_offset_from_the_start_is_in_every_state_after_the_first() -> None:
    llc = SimulatedLlc(QUIET, LlcConfig(), encoder_offset_rad=0.1)
    pc = Pc(llc)
    states = pc.run(12)
    assert abs(states[0].q_joint_rad) < 1e-3  # sampled at the reset, before the offset
    assert all(s.q_joint_rad == pytest.approx(0.1, abs=1e-3) for s in states[1:])
    assert llc.truth().encoder_offset_rad[0] == pytest.approx(0.1)
    assert abs(llc.truth().q_true_rad[0]) < 1e-3  # the pendulum did not move: only the reading is off


# ---- watchdog, switch -------------------------------------------------------------------------


def test_watchdog_stops_the_motor_when_commands_stop() -> None:
    llc, pc = make()
    pc.run(40, 0.3)
    assert llc.motor_enabled
    states = pc.run(40, every=0)  # silence: 100 ms
    off = [k for k, s in enumerate(states) if not s.status_flags & proto.STATUS_MOTOR_ENABLED]
    # Last send in cycle 36, delivered in cycle 37 (1 ms latency); off at the first cycle more than
    # 50 ms (20 cycles) later: cycle 58, the 19th of the silent run.
    assert off and off[0] == 18
    assert all(s.status_flags & proto.STATUS_WATCHDOG for s in states[off[0]:])
    assert abs(llc.truth().motor_current_a[0]) < 1e-6
    assert llc.counters.watchdog_trips == 1
    # A fresh command brings it back without any re-arm.
    pc.run(8, 0.3)
    assert llc.motor_enabled


def test_emergency_stop_switch_severs_power_until_released() -> None:
    llc, pc = make()
    pc.run(20, 0.3)
    llc.set_power_switch(True)
    states = pc.run(20, 0.3)
    assert all(s.status_flags & proto.STATUS_POWER_SWITCH_OFF for s in states)
    assert not any(s.status_flags & proto.STATUS_MOTOR_ENABLED for s in states)
    assert abs(llc.truth().motor_current_a[0]) < 1e-6
    llc.set_power_switch(False)
    assert pc.run(8, 0.3)[-1].status_flags & proto.STATUS_MOTOR_ENABLED


# ---- datagram checks ------------------------------------------------------------------------------


def _valid(seq: int = 0, current: float = 0.2) -> bytes:
    return proto.CommandDatagram(seq, 0, current, proto.CMD_ENABLE).pack()


def _recrc(body: bytes) -> bytes:
    return body[:-4] + struct.pack("<I", zlib.crc32(body[:-4]))


@pytest.mark.parametrize(
    ("data", "status"),
    [
        (_valid()[:20], ReceiveStatus.TRUNCATED),
        (b"", ReceiveStatus.TRUNCATED),
        (_valid() + b"\0", ReceiveStatus.OVERSIZED),
        (_recrc(b"SEAX" + _valid()[4:]), ReceiveStatus.BAD_MAGIC),
        (proto.StateDatagram(0, 0, 0, 0, 0, 0, 0, 0).pack()[:proto.COMMAND_SIZE], ReceiveStatus.BAD_MAGIC),
        (_recrc(_valid()[:4] + b"\x02" + _valid()[5:]), ReceiveStatus.WRONG_VERSION),
        (_valid()[:-1] + bytes([_valid()[-1] ^ 1]), ReceiveStatus.BAD_CRC),
        (_recrc(_valid()[:16] + struct.pack("<d", math.nan) + _valid()[24:]), ReceiveStatus.NON_FINITE),
        (_recrc(_valid()[:16] + struct.pack("<d", -math.inf) + _valid()[24:]), ReceiveStatus.NON_FINITE),
    ],
)
def test_malformed_datagrams_are_classified_counted_and_ignored(data: bytes, status: ReceiveStatus) -> None:
    llc, pc = make()
    pc.run(8, 0.1)
    before = llc.commanded_current_a
    assert llc.receive_datagram(data).status is status
    assert getattr(llc.counters, status.value) == 1
    pc.llc.cycle()
    assert llc.commanded_current_a == before


def test_duplicate_and_out_of_order_commands_are_dropped() -> None:
    llc, _ = make()
    assert llc.receive_datagram(_valid(10, 0.1)).status is ReceiveStatus.QUEUED
    assert llc.receive_datagram(_valid(10, 0.9)).status is ReceiveStatus.DUPLICATE
    assert llc.receive_datagram(_valid(9, 0.9)).status is ReceiveStatus.OUT_OF_ORDER
    assert llc.receive_datagram(_valid(11, 0.2)).status is ReceiveStatus.QUEUED
    llc.cycle()
    llc.cycle()
    assert llc.commanded_current_a == 0.2
    assert (llc.counters.duplicate, llc.counters.out_of_order, llc.counters.commands_superseded) == (1, 1, 1)


def test_sequence_wraps_modulo_2_32() -> None:
    llc, _ = make()
    assert llc.receive_datagram(_valid(2**32 - 1)).status is ReceiveStatus.QUEUED
    assert llc.receive_datagram(_valid(0)).status is ReceiveStatus.QUEUED


def test_a_restarted_driver_is_accepted_after_the_watchdog_tripped() -> None:
    llc, pc = make()
    pc.seq = 5000
    pc.run(20, 0.2)
    pc.run(40, every=0)  # the driver is gone long enough to trip the watchdog
    pc.seq = 0  # a new driver process numbers from zero
    pc.run(8, 0.2)
    assert llc.motor_enabled and llc.counters.stream_resyncs == 1


def test_packet_loss_is_seeded_and_counted_in_both_directions() -> None:
    def lossy(seed: int) -> tuple[list[bool], list[ReceiveStatus]]:
        llc, pc = make(command_loss_prob=0.3, state_loss_prob=0.3, seed=seed)
        lost, rx = [], []
        for _ in range(200):
            out = llc.begin_cycle()
            lost.append(out.lost)
            rx.append(pc.send(0.1, ack=out.state.seq))
            llc.end_cycle()
        assert llc.counters.states_lost == sum(lost)
        assert llc.counters.commands_lost == rx.count(ReceiveStatus.LOST)
        return lost, rx

    a, b, c = lossy(1), lossy(1), lossy(2)
    assert a == b and a != c
    assert 30 < sum(a[0]) < 90 and 30 < a[1].count(ReceiveStatus.LOST) < 90


# ---- properties -------------------------------------------------------------------------------------

action = st.one_of(
    st.tuples(st.just("cmd"), st.integers(-3, 3), st.floats(-3.0, 3.0), st.sampled_from([0, 1, 2, 3])),
    st.tuples(st.just("garbage"), st.binary(max_size=80), st.just(0.0), st.just(0)),
    st.tuples(st.just("switch"), st.booleans(), st.just(0.0), st.just(0)),
    st.tuples(st.just("wait"), st.integers(1, 30), st.just(0.0), st.just(0)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(action, min_size=1, max_size=40), st.floats(-0.4, 0.4))
def test_protections_hold_for_any_input_sequence(actions: list[tuple], q0: float) -> None:
    """Whatever arrives: no power without a fresh enabled command, while latched, or with the switch pressed;
    a latch clears only through an accepted re-arm within the limits; garbage changes nothing."""
    llc = SimulatedLlc(PlantParams(encoder_slip_enabled=False), LlcConfig(estop_force_n=200.0), q0_rad=q0)
    seq = 100
    last_delivery: float | None = None
    for kind, a, b, c in actions:
        before_applied = llc.commanded_current_a
        if kind == "cmd":
            seq += a  # may repeat or go backwards: duplicates and reordering
            llc.receive_datagram(proto.CommandDatagram(seq, 0, b, c).pack())
        elif kind == "garbage":
            status = llc.receive_datagram(a).status
            if status not in (ReceiveStatus.QUEUED, ReceiveStatus.LOST):
                assert llc.commanded_current_a == before_applied
        elif kind == "switch":
            llc.set_power_switch(a)
        for _ in range(a if kind == "wait" else 1):
            latched_before = llc.estop_latched
            applied_before = llc.counters.commands_applied
            rearms_before = llc.counters.rearms
            out = llc.begin_cycle()
            if llc.counters.commands_applied != applied_before:
                last_delivery = out.state.llc_time_s
            flags = out.state.status_flags
            if llc.motor_enabled:
                assert last_delivery is not None and out.state.llc_time_s - last_delivery <= 0.05 + 1e-9
                assert not llc.estop_latched and llc.power_switch_on
                assert llc.commanded_current_a is not None
            assert bool(flags & proto.STATUS_MOTOR_ENABLED) == llc.motor_enabled
            assert bool(flags & proto.STATUS_ESTOP_LATCHED) == llc.estop_latched
            if abs(out.state.q_joint_rad) > 0.35 or abs(out.state.force_n) > 200.0:
                assert llc.estop_latched
            if latched_before and not llc.estop_latched:
                assert llc.counters.rearms == rearms_before + 1
                assert abs(out.state.q_joint_rad) <= 0.35 and abs(out.state.force_n) <= 200.0
            llc.end_cycle()
            if not llc.motor_enabled:
                assert llc.truth().current_setpoint_a[0] == 0.0


@pytest.mark.parametrize("cycles_before", [1, 9, 4000, 40_000])
def test_a_reboot_restarts_seq_and_clock_and_loses_the_latches(cycles_before: int) -> None:
    llc = SimulatedLlc(PlantParams(), LlcConfig(command_loss_prob=0.0, state_loss_prob=0.0, seed=1))
    for _ in range(cycles_before):
        out = llc.cycle()
    world_s = out.world_time_s
    llc._estop_latched = True  # as after a trip: the reboot forgets it
    out = llc.begin_cycle()
    llc.reboot()  # inside a cycle: takes effect before the next one
    llc.end_cycle()
    out = llc.cycle()
    assert out.state.seq == 0 and out.state.llc_time_s == 0.0 and out.world_time_s > world_s
    assert not llc.estop_latched and not llc.motor_enabled and llc.watchdog_active
    assert llc.counters.reboots == 1
    assert llc.cycle().state.seq == 1
