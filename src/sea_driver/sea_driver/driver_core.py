"""The driver's ROS-free core: LLC datagrams in, 100 Hz tick samples and command datagrams out.

``DriverCore`` is fed raw state datagrams (from the receive thread) and the supervisor's
``/current_cmd`` (from the executor thread); it is guarded by one lock so the two may call it
concurrently. It decides, per docs/architecture.md "Timing: one control tick":

- which datagrams are accepted (valid, newer than the last) and which are ticks (``seq % 4 == 0``);
- q_dot and q_ddot of each tick by forward Euler on the LLC's own timestamps
  (``sea_common.derivatives.ForwardEuler``);
- the command datagram for each ``/current_cmd`` (``ack_state_seq = llc_seq``);
- the watchdog zero: on a tick, if the newest forwarded command answers a state older than
  ``cmd_timeout_s`` of LLC time (or none came yet), zero current with the motor disabled;
- the link counters and latency figures reported on /diagnostics.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, fields, replace
from typing import Protocol

from sea_common.derivatives import ForwardEuler
from sea_common.latency import LatencyStats
from sea_common.llc_protocol import (
    CMD_ENABLE,
    CMD_REARM,
    STATUS_CURRENT_LIMIT,
    STATUS_ESTOP_F,
    STATUS_ESTOP_LATCHED,
    STATUS_ESTOP_Q,
    STATUS_MOTOR_ENABLED,
    STATUS_POWER_SWITCH_OFF,
    STATUS_SIMULATED,
    STATUS_WATCHDOG,
    CommandDatagram,
    ProtocolError,
    StateDatagram,
    seq_diff,
    unpack_state,
)
from sea_common.params import check_fields, param

# One control tick every 4 LLC cycles (400 Hz -> 100 Hz).
TICK_DIVISOR = 4
# A state seq this far behind the newest one means the LLC restarted, whatever its clock: resynchronise.
RESYNC_SEQ = 4000
# A datagram later than this many seqs (20 ms at 400 Hz) is no reordering a network does: together with
# the LLC clock going back too, the LLC restarted (docs/safety.md "LLC restarts").
REORDER_SEQ = 8
# The LLC's cycle, to continue the stamps across a restart (one cycle after the last old one) [s].
LLC_CYCLE_S = 0.0025
# Tick arrival times and LLC stamps kept for command ageing and latency (0.64 s at 100 Hz).
_TICK_RING = 64
# Seqs remembered to tell a duplicate from a late (out-of-order) datagram.
_SEEN_WINDOW = 256
# Float slack when comparing an age made of whole LLC cycles with a timeout.
_TIME_EPS_S = 1e-9

STATUS_FLAG_NAMES: dict[int, str] = {
    STATUS_MOTOR_ENABLED: "motor_enabled",
    STATUS_ESTOP_LATCHED: "estop_latched",
    STATUS_ESTOP_Q: "estop_q",
    STATUS_ESTOP_F: "estop_f",
    STATUS_WATCHDOG: "llc_watchdog",
    STATUS_CURRENT_LIMIT: "current_limit",
    STATUS_POWER_SWITCH_OFF: "power_switch_off",
    STATUS_SIMULATED: "simulated",
}


def decode_status_flags(flags: int) -> dict[str, bool]:
    """The LLC status flags by name."""
    return {name: bool(flags & bit) for bit, name in STATUS_FLAG_NAMES.items()}


@dataclass(frozen=True)
class DriverConfig:
    """The core's settings (a subset of the node's parameters, config/driver.yaml); checked on construction."""

    cmd_timeout_s: float = param(0.05, "Watchdog: zero current when the newest /current_cmd answers a state "
                                 "older than this, in LLC time", "s", 0.01, 1.0)
    max_current_a: float = param(1.5, "Commands beyond this are clamped before they go out (the supply's "
                                 "limit)", "A", 0.0, 1.5)
    derivative_max_gap_s: float = param(0.1, "Ticks further apart than this (LLC time) restart the Euler "
                                        "derivatives", "s", 0.01, 10.0)
    rearm_retry_s: float = param(0.1, "A re-arm rides on the commands until the LLC applied one, at most this "
                                 "long in LLC time", "s", 0.0, 1.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class LinkCounters:
    """Counters since start (all reported on /diagnostics)."""

    received: int = 0  # valid state datagrams accepted
    malformed: int = 0  # wrong size, magic, version, CRC or a non-finite value
    lost: int = 0  # sequence numbers skipped (datagrams that never came, or came too late)
    late: int = 0  # arrived after a newer one (out of order): dropped
    duplicates: int = 0  # a seq already accepted: dropped
    resyncs: int = 0  # the LLC restarted (seq and clock back, or seq far back): resynchronised
    ticks: int = 0  # tick datagrams published
    ticks_missed: int = 0  # tick seqs (seq % 4 == 0) never published
    tick_overruns: int = 0  # a tick not answered by /current_cmd before the next tick arrived
    commands_forwarded: int = 0  # /current_cmd sent on as command datagrams
    commands_late: int = 0  # /current_cmd answering a tick older than the newest (still forwarded)
    commands_stale: int = 0  # /current_cmd older than cmd_timeout_s: dropped
    commands_unknown: int = 0  # /current_cmd for a tick this driver never published: dropped
    commands_invalid: int = 0  # non-finite current: zero sent instead
    commands_clamped: int = 0  # |current| above max_current_a: clamped
    watchdog_zeros: int = 0  # zero-current commands the driver sent on its own
    watchdog_engaged: int = 0  # times the watchdog took over (from forwarding to zeroing)
    contested_zeros: int = 0  # zero-current commands sent because /current_cmd had more than one writer
    rearm_requests: int = 0  # /current_cmd with llc_rearm set
    rearm_unconfirmed: int = 0  # re-arm requests the LLC did not apply within rearm_retry_s
    derivative_restarts: int = 0  # Euler restarted after a gap or a clock that did not advance

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, slots=True)
class TickSample:
    """One 100 Hz tick, ready to publish."""

    seq: int
    llc_time_s: float
    q_rad: float
    q_dot_rad_s: float
    q_ddot_rad_s2: float
    force_n: float
    current_a: float
    status_flags: int
    arrival_s: float  # monotonic clock at arrival [s]


@dataclass(frozen=True, slots=True)
class StateResult:
    """What one received datagram asks the node to do."""

    tick: TickSample | None = None  # publish the three sensor topics
    command: CommandDatagram | None = None  # send this (the watchdog's zero) after publishing
    llc_restarted: bool = False  # this datagram is the first of a restarted LLC: tell the supervisor
    estop_switch: bool | None = None  # the LLC's e-stop switch changed (or is first reported): pressed?


@dataclass
class _Tick:
    llc_time_s: float
    arrival_s: float
    answered: bool = False


class Clock(Protocol):
    """Where the core reads time: ``time`` itself, or a fake in tests."""

    def monotonic(self) -> float: ...

    def time(self) -> float: ...


@dataclass
class DriverCore:
    """Thread-safe: ``on_state`` (receive thread) and ``on_command`` (executor) may run concurrently."""

    config: DriverConfig = field(default_factory=DriverConfig)
    clock: Clock = time  # type: ignore[assignment]  # the module satisfies the protocol

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self.counters = LinkCounters()
        self.latency = LatencyStats()
        self._euler = ForwardEuler(self.config.derivative_max_gap_s)
        self._newest: StateDatagram | None = None
        self._seen: OrderedDict[int, float] = OrderedDict()  # seq -> its raw LLC time
        self._ticks: OrderedDict[int, _Tick] = OrderedDict()
        self._newest_tick_seq: int | None = None
        self._cmd_seq = 0
        self._forwarded_ack: int | None = None  # llc_seq of the newest forwarded /current_cmd
        self._watchdog_active = False
        self._contested = False  # /current_cmd has more than one writer: zero on every tick
        self._rearm_until_s: float | None = None  # LLC time until which CMD_REARM rides along
        self._rearm_first_cmd: int | None = None  # first command seq that carried it
        self.last_status_flags = 0
        self.estop_switch_pressed: bool | None = None  # None until the first datagram says
        self.last_ack_cmd_seq = 0
        self.last_llc_time_s = math.nan
        self.last_arrival_s = math.nan
        # Added to the LLC clock so that the times handed on (stamps, ages) run on across LLC restarts.
        self._epoch_offset_s = 0.0

    # ---- state datagrams -----------------------------------------------------------------------------
    def on_state(self, data: bytes, arrival_s: float | None = None) -> StateResult:
        """Take one received datagram. Never raises: bad input is counted and dropped."""
        arrival = self.clock.monotonic() if arrival_s is None else arrival_s
        try:
            state = unpack_state(data)
        except ProtocolError:
            with self._lock:
                self.counters.malformed += 1
            return StateResult()
        with self._lock:
            resyncs = self.counters.resyncs
            raw_time_s = state.llc_time_s
            if not self._accept(state):
                return StateResult()
            restarted = self.counters.resyncs != resyncs
            state = replace(state, llc_time_s=raw_time_s + self._epoch_offset_s)
            self.counters.received += 1
            self._newest = state
            self.last_status_flags = state.status_flags
            pressed = bool(state.status_flags & STATUS_POWER_SWITCH_OFF)
            switch = pressed if pressed != self.estop_switch_pressed else None
            self.estop_switch_pressed = pressed
            self.last_ack_cmd_seq = state.ack_cmd_seq
            self.last_llc_time_s = state.llc_time_s
            self.last_arrival_s = arrival
            self._check_rearm(state)
            if state.seq % TICK_DIVISOR != 0:
                return StateResult(llc_restarted=restarted, estop_switch=switch)
            return replace(self._on_tick(state, arrival), llc_restarted=restarted, estop_switch=switch)

    def _accept(self, state: StateDatagram) -> bool:
        newest = self._newest
        if newest is not None:
            step = seq_diff(state.seq, newest.seq)
            if step <= -RESYNC_SEQ or (step < 0 and self._restarted(state, step)):
                self._resync(newest, state)
            elif step <= 0:
                if state.seq in self._seen:
                    self.counters.duplicates += 1
                else:
                    self.counters.late += 1
                return False
            else:
                self.counters.lost += step - 1
                # Tick seqs strictly inside the gap never get published (unwrapped ints: 2**32 % 4 == 0).
                last_skipped = newest.seq + step - 1
                self.counters.ticks_missed += last_skipped // TICK_DIVISOR - newest.seq // TICK_DIVISOR
        self._seen[state.seq] = state.llc_time_s
        while len(self._seen) > _SEEN_WINDOW:
            self._seen.popitem(last=False)
        return True

    def _restarted(self, state: StateDatagram, step: int) -> bool:
        """A valid datagram behind the newest: a restarted LLC, or only a late one?

        Restarted when its clock went back too and either it is further behind than any reordering
        (REORDER_SEQ), or its seq was seen before with another clock (a duplicate repeats both).
        """
        newest_raw_s = self._seen.get(self._newest.seq) if self._newest is not None else None
        if newest_raw_s is None or not state.llc_time_s < newest_raw_s:
            return False
        if -step > REORDER_SEQ:
            return True
        seen_s = self._seen.get(state.seq)
        return seen_s is not None and seen_s != state.llc_time_s

    def _resync(self, newest: StateDatagram, first: StateDatagram) -> None:
        self.counters.resyncs += 1
        # The restarted LLC's clock starts again near zero; the times handed on continue one cycle after
        # the old newest (the reboot's own duration is unknown here and not invented).
        self._epoch_offset_s = newest.llc_time_s + LLC_CYCLE_S - first.llc_time_s
        self._newest = None
        self._seen.clear()
        self._ticks.clear()
        self._newest_tick_seq = None
        self._forwarded_ack = None
        self._euler.reset()
        self._rearm_until_s = None
        self._rearm_first_cmd = None

    def _on_tick(self, state: StateDatagram, arrival: float) -> StateResult:
        prev_seq = self._newest_tick_seq
        if prev_seq is not None and not self._ticks[prev_seq].answered:
            self.counters.tick_overruns += 1
        restarts = self._euler.restarts
        q_dot, q_ddot = self._euler.update(state.llc_time_s, state.q_joint_rad)
        self.counters.derivative_restarts += self._euler.restarts - restarts
        self._ticks[state.seq] = _Tick(state.llc_time_s, arrival)
        while len(self._ticks) > _TICK_RING:
            self._ticks.popitem(last=False)
        self._newest_tick_seq = state.seq
        self.counters.ticks += 1
        sample = TickSample(state.seq, state.llc_time_s, state.q_joint_rad, q_dot, q_ddot, state.force_n,
                            state.current_a, state.status_flags, arrival)
        command = None
        if self._contested:
            # A second commander exists: nobody's command is trusted, the motor gets zero at every tick.
            self.counters.contested_zeros += 1
            self._forwarded_ack = None
            self._rearm_until_s = self._rearm_first_cmd = None
            command = self._make_command(state.seq, 0.0, 0)
        elif self._command_age_s(state.llc_time_s) > self.config.cmd_timeout_s + _TIME_EPS_S:
            if not self._watchdog_active:
                self._watchdog_active = True
                self.counters.watchdog_engaged += 1
            self.counters.watchdog_zeros += 1
            # Zero current and no CMD_ENABLE: nobody upstream is commanding, so the power stage goes off.
            command = self._make_command(state.seq, 0.0, 0)
        return StateResult(sample, command)

    def _command_age_s(self, now_llc_s: float) -> float:
        """LLC time from the state the newest forwarded command answers to ``now_llc_s``."""
        if self._forwarded_ack is None:
            return math.inf
        tick = self._ticks.get(self._forwarded_ack)
        return math.inf if tick is None else now_llc_s - tick.llc_time_s

    def _check_rearm(self, state: StateDatagram) -> None:
        if self._rearm_until_s is None:
            return
        first = self._rearm_first_cmd
        if first is not None and seq_diff(state.ack_cmd_seq, first) >= 0:
            self._rearm_until_s = self._rearm_first_cmd = None  # the LLC applied a command carrying it
        elif state.llc_time_s > self._rearm_until_s:
            self.counters.rearm_unconfirmed += 1
            self._rearm_until_s = self._rearm_first_cmd = None

    # ---- commands --------------------------------------------------------------------------------------
    def on_command(self, llc_seq: int, current_a: float, motor_enable: bool, llc_rearm: bool,
                   stop_rearm: bool = False) -> CommandDatagram | None:
        """A /current_cmd: the datagram to send, or None if it must not go out.

        Args:
            llc_seq: the tick it answers.
            current_a: the setpoint [A].
            motor_enable: False disables the LLC's power stage.
            llc_rearm: the supervisor re-armed: clear the LLC's latched e-stop.
            stop_rearm: the supervisor latched ESTOP or SHUTOFF: a pending re-arm must not ride on.
        """
        now = self.clock.monotonic()
        with self._lock:
            if self._contested:
                return None  # the node's gate drops these already; this holds whatever calls the core
            tick = self._ticks.get(llc_seq)
            if tick is None:
                self.counters.commands_unknown += 1
                return None
            newest_tick = self._ticks[self._newest_tick_seq] if self._newest_tick_seq is not None else tick
            if newest_tick.llc_time_s - tick.llc_time_s > self.config.cmd_timeout_s + _TIME_EPS_S:
                self.counters.commands_stale += 1
                return None
            if llc_seq != self._newest_tick_seq:
                self.counters.commands_late += 1
            if not math.isfinite(current_a):
                self.counters.commands_invalid += 1
                current_a, motor_enable = 0.0, False
            elif abs(current_a) > self.config.max_current_a:
                self.counters.commands_clamped += 1
                current_a = math.copysign(self.config.max_current_a, current_a)
            flags = CMD_ENABLE if motor_enable else 0
            if stop_rearm:
                self._rearm_until_s = self._rearm_first_cmd = None
            elif llc_rearm:
                self.counters.rearm_requests += 1
                self._rearm_until_s = newest_tick.llc_time_s + self.config.rearm_retry_s
                self._rearm_first_cmd = None
            if self._rearm_until_s is not None:
                flags |= CMD_REARM
                if self._rearm_first_cmd is None:
                    self._rearm_first_cmd = self._cmd_seq
            if not tick.answered:
                tick.answered = True
                self.latency.add(now - tick.arrival_s)
            if self._forwarded_ack is None or seq_diff(llc_seq, self._forwarded_ack) > 0:
                self._forwarded_ack = llc_seq
            self._watchdog_active = False
            self.counters.commands_forwarded += 1
            return self._make_command(llc_seq, current_a, flags)

    def set_contested(self, contested: bool) -> None:
        """More than one writer on /current_cmd (sea_common.commanders): zero current while so."""
        with self._lock:
            self._contested = contested

    def shutdown_command(self) -> CommandDatagram | None:
        """A last zero-current, motor-disabled command for a clean shutdown (None before any tick)."""
        with self._lock:
            if self._newest is None:
                return None
            return self._make_command(self._newest.seq, 0.0, 0)

    def _make_command(self, ack_seq: int, current_a: float, flags: int) -> CommandDatagram:
        command = CommandDatagram(self._cmd_seq, ack_seq, current_a, flags, self.clock.time())
        self._cmd_seq = (self._cmd_seq + 1) % (1 << 32)
        return command

    # ---- reporting -------------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, object]:
        """Counters, latency and the LLC's last status, for /diagnostics."""
        with self._lock:
            return {
                "counters": self.counters.as_dict(),
                "latency": self.latency.summary_ms(),
                "status_flags": self.last_status_flags,
                "flags": decode_status_flags(self.last_status_flags),
                "ack_cmd_seq": self.last_ack_cmd_seq,
                "llc_time_s": self.last_llc_time_s,
                "last_arrival_s": self.last_arrival_s,
                "watchdog_active": self._watchdog_active,
                "contested": self._contested,
                "rearm_pending": self._rearm_until_s is not None,
            }
