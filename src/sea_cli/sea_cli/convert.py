"""ROS interface types by name, and messages to/from YAML as ros2cli (rosidl_runtime_py) does it."""

from __future__ import annotations

import array
import importlib
import math
import sys
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy
import yaml
from rosidl_parser import definition as idl

# Integer field types and their ranges, for a clear error instead of rclpy's assertion.
_INT_RANGES: dict[str, tuple[int, int]] = {
    "int8": (-(2**7), 2**7 - 1), "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
    "short": (-(2**15), 2**15 - 1), "unsigned short": (0, 2**16 - 1),
    "long": (-(2**31), 2**31 - 1), "unsigned long": (0, 2**32 - 1),
    "long long": (-(2**63), 2**63 - 1), "unsigned long long": (0, 2**64 - 1),
}
_FLOAT_TYPES = {"float", "double", "long double"}
_FLOAT32_MAX = 3.4028234663852886e38

TimeSetter = Callable[[Any], None]


class InterfaceError(ValueError):
    """An interface type name that does not name an installed message or service."""


class FieldError(ValueError):
    """A YAML value that does not fit the message field; the message names the field."""


# ---- types by name -----------------------------------------------------------------


def _split_type(name: str, kind: str) -> tuple[str, str]:
    """Split 'pkg/kind/Name' or 'pkg/Name' into (pkg, Name), else raise InterfaceError."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == kind and all(parts):
        return parts[0], parts[2]
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    raise InterfaceError(f"'{name}' is not a {kind} type name: write it as package/{kind}/Name")


def _import_interface(name: str, kind: str) -> type:
    package, type_name = _split_type(name, kind)
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ImportError:
        raise InterfaceError(
            f"unknown {kind} type '{name}': no installed package '{package}' with {kind} types "
            "(is the workspace sourced: source install/setup.bash?)") from None
    found = getattr(module, type_name, None)
    if not isinstance(found, type):
        known = ", ".join(sorted(n for n in dir(module) if not n.startswith("_")
                                 and isinstance(getattr(module, n), type))) or "none"
        raise InterfaceError(f"unknown {kind} type '{name}': {package}/{kind} has {known}")
    return found


def get_message(name: str) -> type:
    """Message class for 'pkg/msg/Name' (or 'pkg/Name').

    Raises:
        InterfaceError: The name is malformed or names no installed message.
    """
    cls = _import_interface(name, "msg")
    if not hasattr(cls, "get_fields_and_field_types") or hasattr(cls, "Request"):
        raise InterfaceError(f"'{name}' is not a message type")
    return cls


def get_service(name: str) -> type:
    """Service class for 'pkg/srv/Name' (or 'pkg/Name').

    Raises:
        InterfaceError: The name is malformed or names no installed service.
    """
    cls = _import_interface(name, "srv")
    if not (hasattr(cls, "Request") and hasattr(cls, "Response")):
        raise InterfaceError(f"'{name}' is not a service type")
    return cls


def _fields(msg: Any) -> list[tuple[str, Any]]:
    """(field name, rosidl type) pairs in .msg order."""
    return list(zip(msg.get_fields_and_field_types().keys(), msg.SLOT_TYPES, strict=True))


def _namespaced_class(value_type: idl.NamespacedType) -> type:
    module = importlib.import_module(".".join(value_type.namespaces))
    return getattr(module, value_type.name)


# ---- message -> YAML (the output of `ros2 topic echo`) -------------------------------


def _type_name(value_type: Any) -> str:
    if isinstance(value_type, idl.BasicType):
        return value_type.typename
    if isinstance(value_type, idl.AbstractString):
        return "string"
    if isinstance(value_type, idl.AbstractWString):
        return "wstring"
    if isinstance(value_type, idl.NamespacedType):
        return "/".join(value_type.namespaced_name())
    return "unknown"


def _abbreviate_array(value: Any, field_type: Any) -> str:
    name = _type_name(field_type.value_type)
    if isinstance(field_type, idl.Array):
        return f"<array type: {name}[{field_type.size}]>"
    if isinstance(field_type, idl.BoundedSequence):
        return f"<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>"
    if isinstance(field_type, idl.UnboundedSequence):
        return f"<sequence type: {name}, length: {len(value)}>"
    return "unknown"


def _convert_value(value: Any, field_type: Any = None, truncate_length: int | None = None,
                   no_arr: bool = False, no_str: bool = False) -> Any:
    if isinstance(value, bytes):
        if truncate_length is not None and len(value) > truncate_length:
            return "".join(chr(c) for c in value[:truncate_length]) + "..."
        return "".join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        kind = tuple if isinstance(value, tuple) else list
        if no_arr and field_type is not None:
            return _abbreviate_array(value, field_type)
        items = list(value)
        cut = truncate_length is not None and len(items) > truncate_length
        if cut:
            items = items[:truncate_length]
        converted = [_convert_value(v, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
                     for v in items]
        return kind([*converted, "..."] if cut else converted)
    if isinstance(value, dict):
        return {_convert_value(k): _convert_value(v, truncate_length=truncate_length, no_arr=no_arr,
                                                  no_str=no_str) for k, v in value.items()}
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, (bool, float, int)):
        return value
    return message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)


def message_to_ordereddict(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                           no_str: bool = False) -> OrderedDict[str, Any]:
    """The message's fields in .msg order, as plain Python values."""
    out: OrderedDict[str, Any] = OrderedDict()
    for name, field_type in _fields(msg):
        out[name] = _convert_value(getattr(msg, name, None), field_type, truncate_length, no_arr, no_str)
    return out


class _OrderedDumper(yaml.SafeDumper):
    """A dumper that keeps field order (our own class: yaml's global Dumper stays untouched)."""


def _represent_ordereddict(dumper: yaml.SafeDumper, data: OrderedDict[str, Any]) -> yaml.Node:
    items = [(dumper.represent_data(k), dumper.represent_data(v)) for k, v in data.items()]
    return yaml.nodes.MappingNode("tag:yaml.org,2002:map", items)


_OrderedDumper.add_representer(OrderedDict, _represent_ordereddict)
_OrderedDumper.add_representer(tuple, lambda d, v: d.represent_list(list(v)))

# PyYAML with allow_unicode writes NEL and the Unicode line/paragraph separators raw inside
# quoted scalars, where a reader folds them to spaces: such strings go double-quoted (escaped).
_YAML_BREAKS = frozenset("\x85\u2028\u2029")


def _represent_str(dumper: yaml.Dumper, value: str) -> yaml.Node:
    if _YAML_BREAKS.intersection(value):
        return dumper.represent_scalar("tag:yaml.org,2002:str", value, style='"')
    return dumper.represent_str(value)


_OrderedDumper.add_representer(str, _represent_str)


def message_to_yaml(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False) -> str:
    """YAML text of a message, as `ros2 topic echo` prints it (block style, fields in order)."""
    return yaml.dump(
        message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str),
        Dumper=_OrderedDumper, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style,
    )


def message_to_csv(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                   no_str: bool = False) -> str:
    """Comma-separated values of every field, recursively, as `ros2 topic echo --csv` prints them."""

    def to_string(value: Any, field_type: Any = None) -> str:
        if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
            if no_arr and field_type is not None:
                return _abbreviate_array(value, field_type)
            parts: list[str] = []
            for i, item in enumerate(value):
                if truncate_length is not None and i >= truncate_length:
                    parts.append("...")
                    break
                parts.append(to_string(item))
            return ",".join(parts)
        if isinstance(value, (bool, bytes, float, int, str, numpy.number)):
            if no_str and isinstance(value, str):
                value = f"<string length: <{len(value)}>>"
            elif (isinstance(value, (bytes, str)) and truncate_length is not None
                  and len(value) > truncate_length):
                value = value[:truncate_length] + (b"..." if isinstance(value, bytes) else "...")
            return str(value)
        return message_to_csv(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)

    return ",".join(to_string(getattr(msg, name), field_type) for name, field_type in _fields(msg))


# ---- YAML -> message (the request argument of `ros2 service call`) ------------------


def parse_yaml_mapping(text: str, what: str = "request") -> dict[str, Any]:
    """Parse a YAML mapping such as "{area_clear: true}"; an empty text gives {}.

    Raises:
        FieldError: The text is not YAML, or not a mapping.
    """
    try:
        values = yaml.safe_load(text) if text.strip() else {}
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise FieldError(f"the {what} is not valid YAML ({problem}): {text!r}") from None
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise FieldError(f"the {what} must be a YAML mapping such as \"{{field: value}}\", got {text!r}")
    return values


def _describe(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def _basic_value(path: str, value: Any, typename: str) -> Any:
    if typename == "boolean":
        if not isinstance(value, bool):
            raise FieldError(f"{path}: expected true or false, got {_describe(value)}")
        return value
    if typename in _INT_RANGES:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldError(f"{path}: expected an integer ({typename}), got {_describe(value)}")
        low, high = _INT_RANGES[typename]
        if not low <= value <= high:
            raise FieldError(f"{path}: {value} is out of range for {typename} [{low}, {high}]")
        return value
    if typename in _FLOAT_TYPES:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FieldError(f"{path}: expected a number ({typename}), got {_describe(value)}")
        value = float(value)
        if typename == "float" and math.isfinite(value) and abs(value) > _FLOAT32_MAX:
            raise FieldError(f"{path}: {value} is out of range for float (32 bit)")
        return value
    if typename == "octet":
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
            raise FieldError(f"{path}: expected a byte value 0..255, got {_describe(value)}")
        return bytes([value])
    if typename in ("char", "wchar"):
        if isinstance(value, str) and len(value) == 1:
            return value
        raise FieldError(f"{path}: expected a single character, got {_describe(value)}")
    raise FieldError(f"{path}: fields of type {typename} are not supported")


def _element_value(path: str, value: Any, value_type: Any, stamp_setters: list[TimeSetter]) -> Any:
    if isinstance(value_type, idl.BasicType):
        return _basic_value(path, value, value_type.typename)
    if isinstance(value_type, (idl.AbstractString, idl.AbstractWString)):
        if not isinstance(value, str):
            raise FieldError(f"{path}: expected a string, got {_describe(value)} (quote it in the YAML)")
        limit = getattr(value_type, "maximum_size", None)
        if limit is not None and len(value) > limit:
            raise FieldError(f"{path}: string longer than its bound of {limit} characters")
        return value
    if isinstance(value_type, idl.NamespacedType):
        sub = _namespaced_class(value_type)()
        _set_fields(sub, value, path, stamp_setters)
        return sub
    raise FieldError(f"{path}: unsupported field type")


def _set_field(msg: Any, name: str, field_type: Any, value: Any, path: str,
               stamp_setters: list[TimeSetter]) -> None:
    current = getattr(msg, name)
    qualified = f"{type(current).__module__}.{type(current).__name__}"
    if value == "auto" and qualified == "std_msgs.msg._header.Header":
        # `ros2 service call` fills 'auto' headers with an empty frame and the current time.
        stamp_setters.append(lambda stamp, header=current: setattr(header, "stamp", stamp))
        return
    if value == "now" and qualified == "builtin_interfaces.msg._time.Time":
        stamp_setters.append(lambda stamp, owner=msg, field=name: setattr(owner, field, stamp))
        return
    if isinstance(field_type, idl.AbstractNestedType):
        if not isinstance(value, list):
            raise FieldError(f"{path}: expected a list, got {_describe(value)}")
        if isinstance(field_type, idl.Array) and len(value) != field_type.size:
            raise FieldError(f"{path}: expected exactly {field_type.size} elements, got {len(value)}")
        if isinstance(field_type, idl.BoundedSequence) and len(value) > field_type.maximum_size:
            raise FieldError(f"{path}: at most {field_type.maximum_size} elements, got {len(value)}")
        converted = [_element_value(f"{path}[{i}]", item, field_type.value_type, stamp_setters)
                     for i, item in enumerate(value)]
        if isinstance(field_type.value_type, idl.BasicType) and field_type.value_type.typename == "octet":
            converted = [b[0] for b in converted]
        value = converted
    else:
        value = _element_value(path, value, field_type, stamp_setters)
    try:
        setattr(msg, name, value)
    except (AssertionError, TypeError, ValueError) as exc:
        raise FieldError(f"{path}: {exc}") from None


def _set_fields(msg: Any, values: Any, prefix: str, stamp_setters: list[TimeSetter]) -> None:
    if not isinstance(values, dict):
        where = prefix or "the request"
        raise FieldError(f"{where}: expected a mapping of field names to values, got {_describe(values)}")
    fields = dict(_fields(msg))
    for name, value in values.items():
        path = f"{prefix}.{name}" if prefix else str(name)
        if name not in fields:
            known = ", ".join(fields) or "none"
            raise FieldError(f"{path}: {type(msg).__name__} has no field '{name}' (fields: {known})")
        _set_field(msg, name, fields[name], value, path, stamp_setters)


def set_message_fields(msg: Any, values: dict[str, Any]) -> list[TimeSetter]:
    """Fill a message from a mapping, checking every name and type.

    A std_msgs/Header given as 'auto' or a builtin_interfaces/Time given as 'now' is left for
    the caller: call each returned setter with a builtin_interfaces/Time just before sending.

    Raises:
        FieldError: A field that does not exist or a value that does not fit; the message
            names the field path (e.g. "header.stamp.sec").
    """
    stamp_setters: list[TimeSetter] = []
    _set_fields(msg, values, "", stamp_setters)
    return stamp_setters
