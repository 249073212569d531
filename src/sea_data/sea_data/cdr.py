"""Reading a stamp or an llc_seq straight from serialized (CDR) bytes, without deserializing."""

from __future__ import annotations

import struct

from rosbags.typesys.store import Typestore

from sea_data.typestore import default_typestore

# Types whose serialized form begins with a std_msgs/Header or a builtin_interfaces/Time,
# so their stamp sits at a fixed offset of the CDR bytes (read without deserializing).
_STAMP_FIRST = {"std_msgs/msg/Header", "builtin_interfaces/msg/Time"}


def stamp_first(msgtype: str, typestore: Typestore | None = None) -> bool:
    """Whether the type's first field is a Header or a Time (see header_stamp_ns)."""
    store = typestore or default_typestore()
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    _, (kind, name) = fields[1][0]
    # rosbags: (Nodetype.NAME, "std_msgs/msg/Header") for a nested message field.
    return isinstance(name, str) and name in _STAMP_FIRST and int(kind) == 2


def seq_after_header(msgtype: str, typestore: Typestore | None = None) -> bool:
    """Whether the type is a Header followed by `uint32 llc_seq` (ForceStamped, CurrentCommand, ...)."""
    store = typestore or default_typestore()
    fields = store.fielddefs.get(msgtype)
    if not fields or len(fields[1]) < 2 or not stamp_first(msgtype, store):
        return False
    name, (kind, detail) = fields[1][1]
    return name == "llc_seq" and int(kind) == 1 and detail[0] == "uint32"


def llc_seq_of(data: bytes | memoryview) -> int | None:
    """llc_seq of a CDR message laid out as Header, uint32 llc_seq (see seq_after_header).

    After the 4-byte encapsulation header: int32 sec, uint32 nanosec, the frame_id string
    (uint32 length with its NUL, then the bytes), padding to 4, then llc_seq.
    """
    if len(data) < 16:
        return None
    fmt = "<I" if data[1] & 1 else ">I"
    (length,) = struct.unpack_from(fmt, data, 12)
    offset = 4 + ((12 + length + 3) & ~3)  # CDR aligns relative to the end of the encapsulation header
    if offset + 4 > len(data):
        return None
    return int(struct.unpack_from(fmt, data, offset)[0])


def header_stamp_ns(data: bytes | memoryview) -> int | None:
    """Stamp of a CDR message whose first field is a Header/Time, or None when absent or zero.

    CDR: a 4-byte encapsulation header (byte 1: 0 big endian, 1 little endian), then
    int32 sec and uint32 nanosec.
    """
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    if sec < 0 or nanosec >= 1_000_000_000 or (sec == 0 and nanosec == 0):
        return None
    return sec * 1_000_000_000 + nanosec
