"""The Low-Level Controller stand-in: 400 Hz cycles around one SeaPlant, with the LLC's own protections.

Plain Python, no ROS and no sockets: the sim node feeds it datagrams and sends what it returns. One
LLC cycle, at LLC time t (``begin_cycle`` then ``end_cycle``, or ``cycle`` for both):

1. deliver the commands whose transport latency has elapsed (the newest one is applied, and each
   delivered command feeds the watchdog);
2. sample the sensors (what the plant measured at t);
3. protections, independent of anything on the PC: e-stop latch at |q| > estop_q_rad or
   |F| > estop_force_n on the *measured* signals (as the real LLC sees them, encoder slip included),
   cleared only by a delivered CMD_REARM command while both are within limits; a command watchdog
   (no delivered command for watchdog_s -> motor off, STATUS_WATCHDOG); the emergency stop switch
   (motor power severed); the power stage is on only with CMD_ENABLE and none of the above;
4. build the state datagram for t (it may be lost on the way: seeded packet loss);
5. ``end_cycle``: hold the applied setpoint on the plant for one cycle (the supply clips it to its
   current limit).

Incoming command datagrams are checked in ``receive_datagram``: wrong size, magic, version, CRC,
non-finite setpoint, duplicate or out-of-order sequence number are dropped and counted, and never
touch the motor or the watchdog. Loss is drawn per datagram in both directions from one seeded
stream, so a run is reproducible.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from sea_common import llc_protocol as proto
from sea_common.params import check_fields, param
from sea_sim.plant import PlantParams, SeaPlant, Truth

__all__ = ["CycleOutput", "LlcConfig", "LlcCounters", "LlcError", "Receipt", "ReceiveStatus", "SimulatedLlc"]


class LlcError(ValueError):
    """An invalid LLC configuration value; the message names it."""


@dataclass(frozen=True)
class LlcConfig:
    """The LLC's own settings: the numbers of the paper's safety mechanisms 1 (e-stop limits) and 3
    (current monitor, in the plant's supply) live here and in PlantParams (docs/sea_sim.md).

    Each field is one of the sim node's parameters (config/sim.yaml); construction checks them all.
    """

    cycle_s: float = param(0.0025, "LLC cycle (400 Hz, the stand's EtherCAT cycle)", "s", 0.0005, 0.01)
    estop_q_rad: float = param(0.35, "LLC e-stop limit on the measured joint angle", "rad", 0.0, 3.2)
    estop_force_n: float = param(1700.0, "LLC e-stop limit on the measured force", "N", 0.0, 1e5)
    watchdog_s: float = param(0.05, "No valid command for this long (LLC time) -> motor off", "s", 0.001, 10.0)
    command_latency_s: float = param(0.001, "Simulated PC -> LLC transport latency (LLC time)", "s", 0.0, 1.0)
    # 0.001 each way, as config/sim.yaml (paper: "minimal packet loss"); this default was 0.0 here
    # and 0.001 in the node. A lossless run says so: command_loss_prob=0.0, state_loss_prob=0.0.
    command_loss_prob: float = param(0.001, "Probability that a command datagram is lost", "", 0.0, 1.0)
    state_loss_prob: float = param(0.001, "Probability that a state datagram is lost", "", 0.0, 1.0)
    seed: int = param(0, "Seeds the plant's noise and events and the packet loss", "", 0, 2**31 - 1)

    def __post_init__(self) -> None:
        check_fields(self, LlcError)


class ReceiveStatus(enum.Enum):
    """What became of one incoming datagram."""

    QUEUED = "queued"  # valid and newer: applied once its latency has elapsed
    LOST = "lost"  # valid but lost in transport (simulated): never applied
    TRUNCATED = "truncated"
    OVERSIZED = "oversized"
    BAD_MAGIC = "bad_magic"
    WRONG_VERSION = "wrong_version"
    BAD_CRC = "bad_crc"
    NON_FINITE = "non_finite"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"


MALFORMED = frozenset({
    ReceiveStatus.TRUNCATED, ReceiveStatus.OVERSIZED, ReceiveStatus.BAD_MAGIC,
    ReceiveStatus.WRONG_VERSION, ReceiveStatus.BAD_CRC, ReceiveStatus.NON_FINITE,
})


@dataclass(frozen=True)
class Receipt:
    """The result of receiving one datagram; ``command`` is set whenever it parsed."""

    status: ReceiveStatus
    command: proto.CommandDatagram | None = None

    @property
    def answers(self) -> int | None:
        """The state seq this datagram answers for lockstep (queued or lost commands only)."""
        if self.command is not None and self.status in (ReceiveStatus.QUEUED, ReceiveStatus.LOST):
            return self.command.ack_state_seq
        return None


@dataclass
class LlcCounters:
    """Everything the LLC counted since it started (reported on /diagnostics)."""

    datagrams_received: int = 0
    commands_queued: int = 0
    commands_applied: int = 0
    commands_superseded: int = 0  # delivered in the same cycle as a newer one
    truncated: int = 0
    oversized: int = 0
    bad_magic: int = 0
    wrong_version: int = 0
    bad_crc: int = 0
    non_finite: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    commands_lost: int = 0
    states_sent: int = 0
    states_lost: int = 0
    watchdog_trips: int = 0
    estop_trips: int = 0
    rearms: int = 0
    rearms_refused: int = 0
    current_limit_cycles: int = 0
    stream_resyncs: int = 0  # sequence restarted after a watchdog trip (driver restart)
    reboots: int = 0  # injected LLC reboots (reboot()): seq and LLC clock from zero, latches lost

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def dropped(self) -> int:
        """Datagrams dropped as malformed, duplicate or out of order (loss not included)."""
        return (self.truncated + self.oversized + self.bad_magic + self.wrong_version + self.bad_crc
                + self.non_finite + self.duplicate + self.out_of_order)


@dataclass(frozen=True)
class CycleOutput:
    """One LLC cycle's state datagram and whether it reaches the PC."""

    state: proto.StateDatagram
    lost: bool
    world_time_s: float = 0.0  # the plant's time: the LLC clock (state.llc_time_s) restarts on a reboot

    @property
    def is_tick(self) -> bool:
        """A tick datagram (seq % 4 == 0): the driver publishes the sensors for it (100 Hz)."""
        return self.state.seq % 4 == 0


_HEADER = struct.Struct("<4sB")


@dataclass
class _Pending:
    due_s: float
    command: proto.CommandDatagram = field(compare=False)


class SimulatedLlc:
    """The LLC with its plant (batch 1), protections, latency and packet loss.

    Args:
        params: the plant's physical parameters.
        config: the LLC's settings (seed included).
        q0_rad: initial true joint angle.
        encoder_offset_rad: a fixed joint-encoder offset from the start (``SeaPlant.set_encoder_offset``;
            the encoder's own slips add to it). The sample of the first cycle was taken at the reset,
            before it: it shows from the second cycle (2.5 ms) on.
    """

    def __init__(self, params: PlantParams, config: LlcConfig | None = None, q0_rad: float = 0.0,
                 encoder_offset_rad: float = 0.0) -> None:
        self.config = config if config is not None else LlcConfig()
        steps = self.config.cycle_s / params.integration_step_s
        if abs(steps - round(steps)) > 1e-6:
            raise LlcError(
                f"LLC setting 'cycle_s' ({self.config.cycle_s}) must be a multiple of the plant's "
                f"integration_step_s ({params.integration_step_s})"
            )
        self.plant = SeaPlant(params, batch_size=1, seed=self.config.seed)
        self.plant.reset(q0_rad=q0_rad)
        if encoder_offset_rad:
            self.plant.set_encoder_offset(encoder_offset_rad)
        # Its own stream (spawn key apart from the plant's elements) so loss never shifts plant noise.
        loss_seed = np.random.SeedSequence(self.config.seed, spawn_key=(1 << 20,))
        self._loss_rng = np.random.Generator(np.random.PCG64(loss_seed))
        self.counters = LlcCounters()
        self._pending: deque[_Pending] = deque()
        self._time_s = 0.0
        self._cycle_index = 0
        self._boot_cycle = 0  # cycle index of the last (re)boot: the LLC clock counts from it
        self._state_seq = 0
        self._last_rx_seq: int | None = None  # newest accepted command seq (for duplicate/order checks)
        self._last_rx_time_s = 0.0  # LLC time it was accepted
        self._applied: proto.CommandDatagram | None = None
        self._last_delivery_s: float | None = None
        self._rearm_requested = False
        self._estop_latched = False
        self._estop_cause = 0
        self._watchdog = True
        self._power_switch_pressed = False
        self._motor_enabled = False
        self._status = proto.STATUS_SIMULATED | proto.STATUS_WATCHDOG
        self._in_cycle = False
        self._reboot_pending = False

    # ---- inputs ---------------------------------------------------------------------

    def receive_datagram(self, data: bytes) -> Receipt:
        """Check one raw datagram from the PC, count it, and queue it if it is a valid, newer command."""
        self.counters.datagrams_received += 1
        status = self._classify(data)
        if status is not None:
            self._count(status)
            return Receipt(status)
        cmd = proto.unpack_command(data)  # cannot fail: _classify checked every condition it checks
        return self.receive_command(cmd)

    def receive_command(self, cmd: proto.CommandDatagram) -> Receipt:
        """Queue an already parsed command (sequence check, simulated loss, latency)."""
        if not math.isfinite(cmd.current_a):
            self._count(ReceiveStatus.NON_FINITE)
            return Receipt(ReceiveStatus.NON_FINITE, cmd)
        seq = cmd.seq % proto.SEQ_MOD
        if self._last_rx_seq is not None and not proto.seq_newer(seq, self._last_rx_seq):
            silent_s = self._time_s - self._last_rx_time_s
            if seq != self._last_rx_seq and silent_s > self.config.watchdog_s:
                # Nothing accepted for longer than the watchdog: a restarted driver begins its
                # sequence anew, so accept it rather than lock it out until seq wraps.
                self.counters.stream_resyncs += 1
            else:
                status = ReceiveStatus.DUPLICATE if seq == self._last_rx_seq else ReceiveStatus.OUT_OF_ORDER
                self._count(status)
                return Receipt(status, cmd)
        if self.config.command_loss_prob > 0.0 and self._loss_rng.random() < self.config.command_loss_prob:
            self.counters.commands_lost += 1
            return Receipt(ReceiveStatus.LOST, cmd)
        self._last_rx_seq = seq
        self._last_rx_time_s = self._time_s
        self._pending.append(_Pending(self._time_s + self.config.command_latency_s, cmd))
        self.counters.commands_queued += 1
        return Receipt(ReceiveStatus.QUEUED, cmd)

    def set_power_switch(self, pressed: bool) -> None:
        """The emergency stop switch: pressed severs the motor's power at once (until released)."""
        self._power_switch_pressed = bool(pressed)
        if self._power_switch_pressed:
            self._motor_enabled = False
            self._status |= proto.STATUS_POWER_SWITCH_OFF
            self._status &= ~proto.STATUS_MOTOR_ENABLED

    # ---- the cycle ------------------------------------------------------------------

    def begin_cycle(self) -> CycleOutput:
        """Deliver due commands, run the protections on the sample at time_s, and build its state datagram."""
        if self._in_cycle:
            raise RuntimeError("begin_cycle called twice without end_cycle")
        self._in_cycle = True
        now = self._time_s
        self._deliver(now)
        q, q_motor, force, current = self.plant.sample()
        self._protect(q, force, now)
        cmd = self._applied
        enabled = (
            cmd is not None and cmd.enable and not self._watchdog and not self._estop_latched
            and not self._power_switch_pressed
        )
        self._motor_enabled = enabled
        limit = self.plant.params.supply_current_limit_a
        current_limited = enabled and cmd is not None and abs(cmd.current_a) > limit
        if current_limited:
            self.counters.current_limit_cycles += 1
        status = proto.STATUS_SIMULATED | self._estop_cause
        if enabled:
            status |= proto.STATUS_MOTOR_ENABLED
        if self._estop_latched:
            status |= proto.STATUS_ESTOP_LATCHED
        if self._watchdog:
            status |= proto.STATUS_WATCHDOG
        if current_limited:
            status |= proto.STATUS_CURRENT_LIMIT
        if self._power_switch_pressed:
            status |= proto.STATUS_POWER_SWITCH_OFF
        self._status = status
        return self._send_state(cmd, q, q_motor, force, current, status, now)

    def _protect(self, q: float, force: float, now: float) -> None:
        """The protections on this cycle's sample: the e-stop latch, a pending re-arm, the watchdog."""
        within = abs(q) <= self.config.estop_q_rad and abs(force) <= self.config.estop_force_n
        # E-stop: latch on the first sample beyond either limit; the cause bits stay until re-armed.
        cause = 0
        if abs(q) > self.config.estop_q_rad:
            cause |= proto.STATUS_ESTOP_Q
        if abs(force) > self.config.estop_force_n:
            cause |= proto.STATUS_ESTOP_F
        if cause:
            if not self._estop_latched:
                self.counters.estop_trips += 1
            self._estop_latched = True
            self._estop_cause |= cause
        if self._rearm_requested:
            self._rearm_requested = False
            if self._estop_latched:
                if within:
                    self._estop_latched = False
                    self._estop_cause = 0
                    self.counters.rearms += 1
                else:
                    self.counters.rearms_refused += 1
        # Watchdog: active until the first command, and whenever the last one is too old.
        stale = self._last_delivery_s is None or now - self._last_delivery_s > self.config.watchdog_s + 1e-12
        if stale and not self._watchdog:
            self.counters.watchdog_trips += 1
        self._watchdog = stale

    def _send_state(self, cmd: proto.CommandDatagram | None, q: float, q_motor: float, force: float,
                    current: float, status: int, now: float) -> CycleOutput:
        """This cycle's state datagram (its sequence advanced), and whether the simulated link loses it."""
        state = proto.StateDatagram(
            seq=self._state_seq,
            ack_cmd_seq=cmd.seq % proto.SEQ_MOD if cmd is not None else 0,
            llc_time_s=(self._cycle_index - self._boot_cycle) * self.config.cycle_s,
            q_joint_rad=q,
            q_motor_rad=q_motor,
            force_n=force,
            current_a=current,
            status_flags=status,
        )
        self._state_seq = (self._state_seq + 1) % proto.SEQ_MOD
        lost = self.config.state_loss_prob > 0.0 and self._loss_rng.random() < self.config.state_loss_prob
        if lost:
            self.counters.states_lost += 1
        else:
            self.counters.states_sent += 1
        return CycleOutput(state, lost, now)

    def reboot(self) -> None:
        """A fault: the LLC reboots between two cycles, as a real one can.

        Its state sequence and clock start again from zero, and what it held in memory is lost: the
        latched e-stop, the applied command, the command sequence it expected, the re-arm. It comes back
        with the watchdog active (motor off) until commands arrive again. The plant goes on unchanged.
        """
        if self._in_cycle:
            self._reboot_pending = True  # between this cycle's end and the next one's start
            return
        self._reboot_pending = False
        self.counters.reboots += 1
        self._boot_cycle = self._cycle_index
        self._state_seq = 0
        self._pending.clear()
        self._last_rx_seq = None
        self._applied = None
        self._last_delivery_s = None
        self._rearm_requested = False
        self._estop_latched = False
        self._estop_cause = 0
        self._watchdog = True
        self._motor_enabled = False

    def end_cycle(self) -> None:
        """Hold the applied setpoint (zero with the power stage off) for one cycle on the plant."""
        if not self._in_cycle:
            raise RuntimeError("end_cycle called without begin_cycle")
        setpoint = self._applied.current_a if (self._motor_enabled and self._applied is not None) else 0.0
        self.plant.step(setpoint, self.config.cycle_s, self._motor_enabled)
        self._cycle_index += 1
        self._time_s = self._cycle_index * self.config.cycle_s  # no accumulated rounding
        self._in_cycle = False
        if self._reboot_pending:
            self.reboot()

    def cycle(self) -> CycleOutput:
        """One whole LLC cycle (begin + end)."""
        out = self.begin_cycle()
        self.end_cycle()
        return out

    # ---- state ----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """LLC clock [s]: the time of the next (or current) cycle's sample."""
        return self._time_s

    @property
    def status_flags(self) -> int:
        return self._status

    @property
    def motor_enabled(self) -> bool:
        return self._motor_enabled

    @property
    def estop_latched(self) -> bool:
        return self._estop_latched

    @property
    def watchdog_active(self) -> bool:
        return self._watchdog

    @property
    def power_switch_on(self) -> bool:
        """True while the emergency stop switch is closed (motor power available)."""
        return not self._power_switch_pressed

    @property
    def commanded_current_a(self) -> float:
        """Setpoint of the last applied command (0 before any)."""
        return self._applied.current_a if self._applied is not None else 0.0

    def truth(self) -> Truth:
        return self.plant.truth()

    def diagnostics(self) -> dict[str, Any]:
        """Counters and state for /diagnostics."""
        return {
            **self.counters.as_dict(),
            "llc_time_s": self._time_s,
            "motor_enabled": self._motor_enabled,
            "estop_latched": self._estop_latched,
            "watchdog_active": self._watchdog,
            "power_switch_on": self.power_switch_on,
            "status_flags": self._status,
        }

    # ---- internals ------------------------------------------------------------------

    def _deliver(self, now: float) -> None:
        delivered = 0
        while self._pending and self._pending[0].due_s <= now + 1e-12:
            cmd = self._pending.popleft().command
            delivered += 1
            self._applied = cmd
            if cmd.rearm:
                self._rearm_requested = True
        if delivered:
            self.counters.commands_applied += 1
            self.counters.commands_superseded += delivered - 1
            self._last_delivery_s = now

    @staticmethod
    def _classify(data: bytes) -> ReceiveStatus | None:
        """The reason a datagram is not a valid command, or None if it is one."""
        n = len(data)
        if n < proto.COMMAND_SIZE:
            return ReceiveStatus.TRUNCATED
        if n > proto.COMMAND_SIZE:
            return ReceiveStatus.OVERSIZED
        magic, version = _HEADER.unpack_from(data)
        if magic != proto.COMMAND_MAGIC:
            return ReceiveStatus.BAD_MAGIC
        if version != proto.PROTOCOL_VERSION:
            return ReceiveStatus.WRONG_VERSION
        (crc,) = struct.unpack_from("<I", data, n - 4)
        if zlib.crc32(data[: n - 4]) != crc:
            return ReceiveStatus.BAD_CRC
        (current,) = struct.unpack_from("<d", data, 16)
        if not math.isfinite(current):
            return ReceiveStatus.NON_FINITE
        return None

    def _count(self, status: ReceiveStatus) -> None:
        name = status.value
        setattr(self.counters, name, getattr(self.counters, name) + 1)
