"""LLC protocol v1: exact round trips, and every corrupted datagram is rejected with ProtocolError."""

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sea_common import llc_protocol as p

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(0, 2**32 - 1)
states = st.builds(p.StateDatagram, u32, u32, finite, finite, finite, finite, finite, u32)
commands = st.builds(p.CommandDatagram, u32, u32, finite, u32, finite)


@given(states)
def test_state_round_trip(state: p.StateDatagram) -> None:
    data = state.pack()
    assert len(data) == p.STATE_SIZE
    assert p.unpack_state(data) == state


@given(commands)
def test_command_round_trip(cmd: p.CommandDatagram) -> None:
    data = cmd.pack()
    assert len(data) == p.COMMAND_SIZE
    assert p.unpack_command(data) == cmd


@given(commands, st.data())
def test_any_single_byte_change_or_truncation_is_rejected(cmd: p.CommandDatagram, data: st.DataObject) -> None:
    raw = bytearray(cmd.pack())
    if data.draw(st.booleans()):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    else:
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))] + bytes(data.draw(st.integers(0, 1)) * 50)
    with pytest.raises(p.ProtocolError):
        p.unpack_command(bytes(raw))


@given(st.binary(max_size=200))
def test_garbage_never_raises_anything_but_protocol_error(raw: bytes) -> None:
    for unpack in (p.unpack_state, p.unpack_command):
        with pytest.raises(p.ProtocolError):
            unpack(raw)


def test_wrong_version_and_non_finite_current_are_rejected() -> None:
    good = p.CommandDatagram(1, 2, 0.5, p.CMD_ENABLE).pack()
    body = bytearray(good[:-4])
    body[4] = 2
    with pytest.raises(p.ProtocolError, match="version"):
        p.unpack_command(bytes(body) + struct.pack("<I", __import__("zlib").crc32(bytes(body))))
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(p.ProtocolError, match="non-finite"):
            p.unpack_command(p.CommandDatagram(1, 2, bad, p.CMD_ENABLE).pack())


@pytest.mark.parametrize(("seq", "than", "newer"), [
    (1, 0, True), (0, 1, False), (5, 5, False), (0, 2**32 - 1, True), (2**32 - 1, 0, False), (2**31 - 1, 0, True),
])
def test_sequence_comparison_wraps(seq: int, than: int, newer: bool) -> None:
    assert p.seq_newer(seq, than) is newer
    assert (p.seq_diff(seq, than) > 0) is newer
