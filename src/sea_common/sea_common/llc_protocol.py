"""The LLC's UDP datagram protocol (version 1), shared by the driver and the simulated LLC.

Both datagrams are little-endian, fixed size, and end in a CRC-32 of everything
before it, so a corrupted, truncated or foreign datagram is detected and dropped.

State datagram, LLC -> PC, sent every LLC cycle (400 Hz), 64 bytes::

    offset size  field
     0     4     magic b"SEAS"
     4     1     version (1)
     5     3     reserved (0)
     8     4     seq            u32, +1 per datagram, wraps
    12     4     ack_cmd_seq    u32, seq of the last command the LLC applied
    16     8     llc_time_s     f64, LLC clock [s] (simulated time in sim mode)
    24     8     q_joint_rad    f64, absolute joint encoder [rad]
    32     8     q_motor_rad    f64, motor encoder, motor shaft angle [rad]
    40     8     force_n        f64, inline force sensor [N]
    48     8     current_a      f64, measured motor current [A]
    56     4     status_flags   u32, STATUS_* bits
    60     4     crc32          u32 of bytes 0..59

Command datagram, PC -> LLC, 40 bytes::

    offset size  field
     0     4     magic b"SEAC"
     4     1     version (1)
     5     3     reserved (0)
     8     4     seq            u32, +1 per command, wraps
    12     4     ack_state_seq  u32, seq of the state datagram this command answers
    16     8     current_a      f64, current setpoint [A]
    24     4     flags          u32, CMD_* bits
    28     8     sent_time_s    f64, PC clock when sent [s] (for latency measurement)
    36     4     crc32          u32 of bytes 0..35

Sequence numbers compare modulo 2**32 (RFC 1982 style): a datagram whose seq is
not newer than the last accepted one is a duplicate or out of order and is dropped.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

PROTOCOL_VERSION = 1
STATE_MAGIC = b"SEAS"
COMMAND_MAGIC = b"SEAC"

_STATE_BODY = struct.Struct("<4sB3xIIddddd I")
_COMMAND_BODY = struct.Struct("<4sB3xIIdId")
_CRC = struct.Struct("<I")

STATE_SIZE = _STATE_BODY.size + _CRC.size
COMMAND_SIZE = _COMMAND_BODY.size + _CRC.size

# State status flags.
STATUS_MOTOR_ENABLED = 1 << 0  # power stage on
STATUS_ESTOP_LATCHED = 1 << 1  # e-stop tripped, latched until CMD_REARM
STATUS_ESTOP_Q = 1 << 2  # cause: |q| above the joint limit
STATUS_ESTOP_F = 1 << 3  # cause: |F| above the force limit
STATUS_WATCHDOG = 1 << 4  # no valid command within the watchdog time: motor off
STATUS_CURRENT_LIMIT = 1 << 5  # the supply's current limit is active
STATUS_POWER_SWITCH_OFF = 1 << 6  # emergency stop switch open: no motor power
STATUS_SIMULATED = 1 << 7  # this LLC is the simulator

# Command flags.
CMD_ENABLE = 1 << 0  # motor may be powered; without it the LLC disables the power stage
CMD_REARM = 1 << 1  # clear a latched e-stop (refused by the LLC while a limit is exceeded)

SEQ_MOD = 1 << 32


class ProtocolError(ValueError):
    """A datagram that is not a valid version-1 LLC datagram; drop it and count it."""


@dataclass(frozen=True, slots=True)
class StateDatagram:
    """One LLC state sample."""

    seq: int
    ack_cmd_seq: int
    llc_time_s: float
    q_joint_rad: float
    q_motor_rad: float
    force_n: float
    current_a: float
    status_flags: int

    def pack(self) -> bytes:
        """Serialize to the 64-byte wire format."""
        body = _STATE_BODY.pack(
            STATE_MAGIC,
            PROTOCOL_VERSION,
            self.seq % SEQ_MOD,
            self.ack_cmd_seq % SEQ_MOD,
            self.llc_time_s,
            self.q_joint_rad,
            self.q_motor_rad,
            self.force_n,
            self.current_a,
            self.status_flags & 0xFFFFFFFF,
        )
        return body + _CRC.pack(zlib.crc32(body))


@dataclass(frozen=True, slots=True)
class CommandDatagram:
    """One current command to the LLC."""

    seq: int
    ack_state_seq: int
    current_a: float
    flags: int
    sent_time_s: float = 0.0

    @property
    def enable(self) -> bool:
        return bool(self.flags & CMD_ENABLE)

    @property
    def rearm(self) -> bool:
        return bool(self.flags & CMD_REARM)

    def pack(self) -> bytes:
        """Serialize to the 40-byte wire format."""
        body = _COMMAND_BODY.pack(
            COMMAND_MAGIC,
            PROTOCOL_VERSION,
            self.seq % SEQ_MOD,
            self.ack_state_seq % SEQ_MOD,
            self.current_a,
            self.flags & 0xFFFFFFFF,
            self.sent_time_s,
        )
        return body + _CRC.pack(zlib.crc32(body))


def _check_frame(data: bytes, size: int, magic: bytes, what: str) -> None:
    if len(data) != size:
        raise ProtocolError(f"{what} datagram has {len(data)} bytes, expected {size}")
    if data[:4] != magic:
        raise ProtocolError(f"{what} datagram has magic {data[:4]!r}, expected {magic!r}")
    if data[4] != PROTOCOL_VERSION:
        raise ProtocolError(f"{what} datagram has version {data[4]}, this side speaks {PROTOCOL_VERSION}")
    (crc,) = _CRC.unpack_from(data, size - _CRC.size)
    if zlib.crc32(data[: size - _CRC.size]) != crc:
        raise ProtocolError(f"{what} datagram fails its CRC-32")


def unpack_state(data: bytes) -> StateDatagram:
    """Parse a state datagram; raise ProtocolError if it is not a valid one."""
    _check_frame(data, STATE_SIZE, STATE_MAGIC, "state")
    _, _, seq, ack, t, q, qm, f, i, flags = _STATE_BODY.unpack_from(data)
    if not all(math.isfinite(v) for v in (t, q, qm, f, i)):
        raise ProtocolError("state datagram carries a non-finite value")
    return StateDatagram(seq, ack, t, q, qm, f, i, flags)


def unpack_command(data: bytes) -> CommandDatagram:
    """Parse a command datagram; raise ProtocolError if it is not a valid one.

    A NaN or infinite setpoint is a protocol error: the LLC must never apply it.
    """
    _check_frame(data, COMMAND_SIZE, COMMAND_MAGIC, "command")
    _, _, seq, ack, current, flags, sent = _COMMAND_BODY.unpack_from(data)
    if not math.isfinite(current):
        raise ProtocolError("command datagram carries a non-finite current")
    return CommandDatagram(seq, ack, current, flags, sent)


def seq_newer(seq: int, than: int) -> bool:
    """True if ``seq`` comes after ``than`` modulo 2**32 (less than half the ring ahead)."""
    diff = (seq - than) % SEQ_MOD
    return 0 < diff < SEQ_MOD // 2


def seq_diff(seq: int, than: int) -> int:
    """Signed distance from ``than`` to ``seq`` modulo 2**32."""
    diff = (seq - than) % SEQ_MOD
    return diff - SEQ_MOD if diff >= SEQ_MOD // 2 else diff
