"""MAVSDK's MavlinkDirect JSON <-> pymavlink message objects, checked against the dialect.

MavlinkDirect delivers each message as its name, ids and the fields as JSON (libmav writes
NaN as ``null``) and sends a message from JSON the same way. :func:`message_from_json` /
:func:`message_from_fields` turn what arrives into the pymavlink message object the rest of
the companion reads (:func:`companion.mavlink.message`), or a :class:`DirectMessage` for a
message pymavlink's dialect does not know; :func:`fields_to_json` checks and types the
fields of an outgoing message against pymavlink's definition first, because libmav silently
zeroes a field it cannot set. Used by the MAVSDK transport both ways and by the library API
for dict and JSON input.
"""

from __future__ import annotations

import inspect
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from companion.mavlink import Message, dialect, message

# --------------------------------------------------------------------------------------------
FLOAT32_MAX = 3.4028234663852886e38


@dataclass(slots=True, frozen=True)
class FieldSpec:
    name: str
    kind: str  # "float", "int", "char"
    length: int  # 0: scalar
    required: bool  # not a MAVLink 2 extension field


@cache
def message_spec(name: str) -> tuple[type, tuple[FieldSpec, ...]] | None:
    """pymavlink's class and field layout for message ``name`` (None: unknown)."""
    cls = getattr(dialect, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        return None
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    params = inspect.signature(cls.__init__).parameters
    specs = []
    for f in cls.fieldnames:
        t = types[f]
        kind = "float" if t in ("float", "double") else ("char" if t == "char" else "int")
        p = params.get(f)
        required = p is None or p.default is inspect.Parameter.empty
        specs.append(FieldSpec(f, kind, lengths.get(f, 0), required))
    return cls, tuple(specs)


@runtime_checkable
class MavlinkDirectMessage(Protocol):
    """MAVSDK's ``mavsdk.plugins.mavlink_direct.MavlinkMessage``, as its subscription gives."""

    message_name: str
    system_id: int
    component_id: int
    fields_json: str


class DirectMessage:
    """A message pymavlink's dialect does not know: same accessors, fields as attributes."""

    if TYPE_CHECKING:
        def __getattr__(self, name: str) -> Any: ...  # the fields

    def __init__(self, name: str, msg_id: int, sysid: int, compid: int,
                 fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self._type = name
        self._id = msg_id
        self._src = (sysid, compid)

    def get_type(self) -> str:
        return self._type

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self._id

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[1]

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        d["mavpackettype"] = self._type
        return d


def _in_float(v: Any) -> float:
    return math.nan if v is None else float(v)


def _in_int(v: Any) -> int:
    if v is None:
        return 0
    if isinstance(v, float) and not v.is_integer():  # ±inf and NaN included
        raise ValueError(f"expected an integer, got {v!r}")
    return int(v)


def _in_char(v: Any) -> str:
    return "" if v is None else (v if isinstance(v, str) else str(v))


_IN_SCALAR: dict[str, Callable[[Any], Any]] = {"float": _in_float, "int": _in_int,
                                               "char": _in_char}


def _in_converter(spec: FieldSpec) -> Callable[[Any], Any]:
    """JSON value → pymavlink's Python value for one field (null → NaN / 0; arrays are
    lists of exactly the field's length, char arrays strings)."""
    elem = _IN_SCALAR[spec.kind]
    if not spec.length or spec.kind == "char":
        return elem
    n = spec.length
    pad = math.nan if spec.kind == "float" else 0

    def conv(v: Any) -> list[Any]:
        seq = v if isinstance(v, list) else [v]
        out = [elem(x) for x in seq[:n]]
        if len(out) < n:
            out += [pad] * (n - len(out))
        return out

    return conv


@cache
def _in_converters(name: str) -> tuple[type, tuple[tuple[str, Callable[[Any], Any]], ...]] | None:
    spec = message_spec(name)
    if spec is None:
        return None
    cls, specs = spec
    return cls, tuple((s.name, _in_converter(s)) for s in specs)


def integer(value: Any) -> int:
    """An id given as JSON or a dict: an int, a float without a fraction or a numeric
    string → int; ValueError for anything else (a bool, a fraction, ±inf, NaN, a list)."""
    why = f"expected an integer, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ValueError(why)
    try:
        i = int(value)
    except (ValueError, OverflowError) as exc:
        raise ValueError(why) from exc
    if isinstance(value, float) and value != i:
        raise ValueError(why)
    return i


def _message_id(value: Any) -> int:
    """The ``message_id`` key (only a :class:`DirectMessage` keeps it): an integer in
    MAVLink's 24-bit range, else -1 (absent, or not an id at all)."""
    try:
        i = integer(value)
    except ValueError:
        return -1
    return i if 0 <= i < 1 << 24 else -1


def message_from_fields(name: str, sysid: int, compid: int, data: dict[str, Any],
                        wall_time: float | None = None) -> Message:
    """MAVLink fields (MavlinkDirect's names and units; None = NaN) → a pymavlink message
    object of the ardupilotmega dialect, or a :class:`DirectMessage` for a message that
    dialect does not know. Extra keys (``message_id``, ``message_name``, fields newer than
    pymavlink's definition) are ignored; missing ones take pymavlink's defaults (0 / NaN).
    Raises ValueError, and only that, for a field of the wrong type (a fraction or ±inf for
    an integer, an integer too large for a float included)."""
    msg_id = _message_id(data.get("message_id"))
    conv = _in_converters(name)
    if conv is None:
        return DirectMessage(name, msg_id, sysid, compid,
                             {k: (math.nan if v is None else v) for k, v in data.items()})
    _, fields = conv
    get = data.get
    try:
        kwargs = {f: c(get(f)) for f, c in fields}
    except (TypeError, ValueError, OverflowError) as exc:  # Overflow: 10**400 as a float
        raise ValueError(f"{name}: bad field value: {exc}") from exc
    built = message(name, sysid, compid, **kwargs)
    built._timestamp = time.time() if wall_time is None else wall_time
    msg: Message = built
    return msg


def message_from_json(name: str, sysid: int, compid: int, fields_json: str,
                      wall_time: float | None = None) -> Message:
    """One MavlinkDirect message (its JSON fields) → a pymavlink message object (see
    :func:`message_from_fields`). Raises ValueError, and only that, for JSON that does not parse
    (nesting too deep for the parser included) or fields that do not fit."""
    try:
        data = json.loads(fields_json) if fields_json else {}
    except (json.JSONDecodeError, RecursionError) as exc:  # Recursion: nesting thousands deep
        raise ValueError(f"{name}: bad JSON from MAVSDK: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{name}: JSON fields are not an object")
    return message_from_fields(name, sysid, compid, data, wall_time)


def _out_scalar(value: Any, kind: str, where: str) -> Any:
    if kind == "float":
        try:
            x = float(value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: expected a number, got {value!r}") from exc
        if math.isnan(x):
            return None  # libmav reads null as NaN (it cannot parse a NaN token)
        if math.isinf(x):
            return math.copysign(FLOAT32_MAX, x)
        return x
    if kind == "char":
        if isinstance(value, bytes | bytearray):
            return bytes(value).split(b"\0", 1)[0].decode("latin-1")
        return str(value)
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    try:
        return int(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: expected an integer, got {value!r}") from exc


def fields_to_json(name: str, fields: dict[str, Any]) -> str:
    """Check ``fields`` against pymavlink's definition of ``name`` and write the JSON
    MavlinkDirect wants. Raises ValueError like pymavlink's encoder would (unknown message,
    unknown or missing field, wrong type or array length)."""
    spec = message_spec(name)
    if spec is None:
        raise ValueError(f"unknown MAVLink message {name!r}")
    _, specs = spec
    known = {s.name for s in specs}
    unknown = set(fields) - known
    if unknown:
        raise ValueError(f"{name}: unknown field(s) {sorted(unknown)}")
    out: dict[str, Any] = {}
    for s in specs:
        if s.name not in fields:
            if s.required:
                raise ValueError(f"{name}: missing field {s.name!r}")
            continue
        value = fields[s.name]
        where = f"{name}.{s.name}"
        if s.length and s.kind != "char":
            seq = list(value) if isinstance(value, list | tuple | bytes | bytearray) else None
            if seq is None:
                raise ValueError(f"{where}: expected {s.length} values, got {value!r}")
            if len(seq) > s.length:
                raise ValueError(f"{where}: {len(seq)} values, at most {s.length}")
            out[s.name] = [_out_scalar(v, s.kind, where) for v in seq]
        else:
            out[s.name] = _out_scalar(value, s.kind, where)
    return json.dumps(out, allow_nan=False)
