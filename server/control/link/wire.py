"""The command socket's wire format: size-capped, typed binary frames (no pickle).

A frame::

    u32  L: byte length of what follows (little-endian), 2 <= L <= the codec's cap
    u16  kind code: which dataclass (a hash of its name and field layout)
    ...  its fields, in declaration order

Each field is encoded from its type hint, so a field added to a command later needs no code
here: ``bool`` -> u8 (0 or 1); ``int`` -> ``<i8`` (a value beyond ±2**63 is refused, the
field named); ``float`` -> ``<f8``; ``str`` and ``Literal[...]`` -> u16 byte length + UTF-8
(capped); ``tuple[X, Y, Z]`` -> its items; ``tuple[X, ...]`` -> u8 count (capped) + items;
``X | None`` -> u8 presence + X; a dataclass -> its fields (built with its constructor); a
class with ``to_json()``/``from_json()`` -> u32 length + UTF-8 JSON; a field of any other type
(``Any``) is in-process only: it must hold its default to be sent and decodes as its default.

Decoding checks every length against the bytes that remain before reading, never allocates
more than the frame holds, and builds the object with its constructor (so its validation
runs); every problem is a :class:`~server.errors.WireError` naming the field, with the
command's ``id`` and ``kind`` once they were read. A reply codec truncates long strings with
a marker instead of refusing them (an answer is never refused for its length).
"""

from __future__ import annotations

import dataclasses
import struct
import types
import typing
import zlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Literal

from server.control.link import commands
from server.errors import InputTypeError, WireError

__all__ = ["COMMAND_CODEC", "Codec", "HEADER", "MAX_COMMAND_FRAME", "MAX_ITEMS", "MAX_REASON",
           "MAX_REPLY_FRAME", "MAX_STRING", "REPLY_CODEC", "frame_length"]

HEADER = struct.Struct("<IH")
"""Length (u32) and kind code (u16) at the start of every frame."""
MAX_COMMAND_FRAME = 4096
"""Largest command frame L [bytes]."""
MAX_REPLY_FRAME = 65536
"""Largest reply frame L [bytes]."""
MAX_STRING = 1024
"""Longest string of a command [bytes of UTF-8]."""
MAX_REASON = 1024
"""A rejection's reason is cut to this many bytes [UTF-8], with a marker."""
MAX_ITEMS = 16
"""Most items of a variable-length tuple (e.g. the gains of one SetGains)."""

_U8, _U16, _U32 = struct.Struct("<B"), struct.Struct("<H"), struct.Struct("<I")
_I64, _F64 = struct.Struct("<q"), struct.Struct("<d")
_I64_RANGE = (-(1 << 63), (1 << 63) - 1)

Encoder = Callable[[Any, bytearray, str], None]
Decoder = Callable[["_Reader", str], Any]


class _Reader:
    """Bounds-checked cursor over one frame's payload."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def take(self, n: int, path: str) -> bytes:
        left = len(self.data) - self.pos
        if n > left:
            raise WireError(f"{path}: needs {n} byte(s), the frame has {left} left (truncated frame)")
        start = self.pos
        self.pos = start + n
        return self.data[start:self.pos]

    def unpack(self, st: struct.Struct, path: str) -> Any:
        return st.unpack(self.take(st.size, path))[0]


def frame_length(header: bytes, cap: int) -> int:
    """The length L of a frame from its first 4 bytes; :class:`WireError` if L is not in [2, cap]."""
    (n,) = _U32.unpack_from(header)
    if n < 2 or n > cap:
        raise WireError(f"frame length {n} bytes is outside [2, {cap}]")
    return int(n)


def _truncate(raw: bytes, cap: int) -> bytes:
    marker = f" ...[{len(raw)} bytes, cut to {cap}]".encode()
    keep = raw[:max(0, cap - len(marker))].decode("utf-8", "ignore").encode()
    return keep + marker


class Codec:
    """Encoder and decoder of frames for a fixed set of dataclasses.

    Args:
        classes: the dataclasses this codec carries (kind codes must not collide).
        max_frame: cap of a frame's length L [bytes].
        max_string: cap of one string [bytes of UTF-8].
        max_items: cap of a variable-length tuple's count.
        truncate: cut strings beyond their cap (with a marker) instead of refusing them.
        field_caps: tighter string caps by field name (e.g. ``{"reason": 1024}``).
    """

    def __init__(self, classes: Iterable[type], *, max_frame: int, max_string: int, max_items: int = MAX_ITEMS,
                 truncate: bool = False, field_caps: Mapping[str, int] | None = None) -> None:
        self.max_frame = int(max_frame)
        self.max_string = min(int(max_string), 0xFFFF)
        self.max_items = min(int(max_items), 0xFF)
        self.truncate = truncate
        self.field_caps = dict(field_caps or {})
        self._by_code: dict[int, tuple[type, list[tuple[str, Encoder, Decoder]]]] = {}
        self._code: dict[type, int] = {}
        for cls in classes:
            plan, signature = self._plan_of(cls)
            code = zlib.crc32(signature.encode()) & 0xFFFF
            if code in self._by_code:
                other = self._by_code[code][0].__name__
                raise InputTypeError(f"wire kind code {code} of {cls.__name__} collides with {other}")
            self._by_code[code] = (cls, plan)
            self._code[cls] = code

    @property
    def classes(self) -> tuple[type, ...]:
        """The dataclasses this codec carries."""
        return tuple(self._code)

    def code(self, cls: type) -> int:
        """Kind code of ``cls``."""
        return self._code[cls]

    def kind_of(self, frame: bytes) -> type | None:
        """The class a frame (kind code + payload, no length) claims to carry, or None."""
        if len(frame) < 2:
            return None
        entry = self._by_code.get(_U16.unpack_from(frame)[0])
        return entry[0] if entry else None

    # -- encoding ----------------------------------------------------------------------------
    def encode(self, obj: Any) -> bytes:
        """The whole frame of ``obj`` (length prefix included); :class:`WireError` naming the field."""
        code = self._code.get(type(obj))
        if code is None:
            raise WireError(f"{type(obj).__name__} is not carried by this socket")
        out = bytearray(HEADER.size)
        name = _label(obj)
        for field, enc, _ in self._by_code[code][1]:
            enc(getattr(obj, field), out, f"{name}.{field}")
        n = len(out) - 4
        if n > self.max_frame:
            raise WireError(f"{name}: frame of {n} bytes exceeds the cap of {self.max_frame} bytes")
        HEADER.pack_into(out, 0, n, code)
        return bytes(out)

    # -- decoding ----------------------------------------------------------------------------
    def decode(self, frame: bytes) -> Any:
        """The object of a frame (kind code + payload, without its length prefix).

        Raises:
            WireError: unknown kind, truncated or trailing bytes, a bad value (field named), or
                the constructor's own validation message; ``id``/``kind`` set once read.
        """
        if len(frame) > self.max_frame:
            raise WireError(f"frame of {len(frame)} bytes exceeds the cap of {self.max_frame} bytes")
        reader = _Reader(bytes(frame))
        code = reader.unpack(_U16, "kind code")
        entry = self._by_code.get(code)
        if entry is None:
            raise WireError(f"unknown kind code {code} (not a command of this prs3 version)")
        cls, plan = entry
        kind = str(getattr(cls, "kind", cls.__name__)) if not _is_reply(cls) else "reply"
        ident = -1
        values: dict[str, Any] = {}
        try:
            for field, _, dec in plan:
                values[field] = value = dec(reader, f"{kind}.{field}")
                if field == "id" and isinstance(value, int):
                    ident = value
            if reader.pos != len(reader.data):
                raise WireError(f"{kind}: {len(reader.data) - reader.pos} trailing byte(s) after the last field")
            return _construct(cls, values, kind)
        except WireError as exc:
            raise WireError(str(exc), id=ident, kind=kind) from None

    # -- per-type plans ----------------------------------------------------------------------
    def _plan_of(self, cls: type) -> tuple[list[tuple[str, Encoder, Decoder]], str]:
        if not dataclasses.is_dataclass(cls):
            raise InputTypeError(f"{cls.__name__} is not a dataclass")
        hints = typing.get_type_hints(cls)
        plan: list[tuple[str, Encoder, Decoder]] = []
        parts = []
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            coded = self._coder(hints[f.name], f.name)
            if coded is None:
                enc, dec, sig = _local_field(cls, f)
            else:
                enc, dec, sig = coded
            plan.append((f.name, enc, dec))
            parts.append(f"{f.name}:{sig}")
        return plan, f"{cls.__name__}({','.join(parts)})"

    def _coder(self, hint: Any, name: str) -> tuple[Encoder, Decoder, str] | None:
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            return _enc_bool, _dec_bool, "bool"
        if hint is int:
            return _enc_int, _dec_int, "int"
        if hint is float:
            return _enc_float, _dec_float, "float"
        if hint is str:
            return (*self._string(name, None), "str")
        if origin is Literal and all(isinstance(a, str) for a in args):
            return (*self._string(name, tuple(args)), f"literal{list(args)}")
        if origin in (typing.Union, types.UnionType) and len(args) == 2 and type(None) in args:
            inner = self._coder(next(a for a in args if a is not type(None)), name)
            return None if inner is None else _optional(*inner)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            inner = self._coder(args[0], name)
            return None if inner is None else _variadic(*inner, self.max_items)
        if origin is tuple and args and Ellipsis not in args:
            items = [self._coder(a, name) for a in args]
            if any(i is None for i in items):
                return None
            return _fixed(items)  # type: ignore[arg-type]
        json_codec = callable(getattr(hint, "to_json", None)) and callable(getattr(hint, "from_json", None))
        if isinstance(hint, type) and json_codec:
            # before dataclasses: a typed payload (LoopStatus) says how it goes
            return _json_field(hint, self.max_frame)
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            plan, sig = self._plan_of(hint)
            return _nested(hint, plan, sig)
        return None

    def _string(self, name: str, options: tuple[str, ...] | None) -> tuple[Encoder, Decoder]:
        cap = min(self.field_caps.get(name, self.max_string), self.max_string)
        truncate = self.truncate

        def enc(value: Any, out: bytearray, path: str) -> None:
            if not isinstance(value, str):
                raise WireError(f"{path} must be a string, got {type(value).__name__}")
            try:
                raw = value.encode("utf-8")
            except UnicodeEncodeError as exc:
                raise WireError(f"{path} is not encodable as UTF-8 (character {exc.start})") from None
            if len(raw) > cap:
                if not truncate:
                    raise WireError(f"{path} is {len(raw)} bytes of UTF-8, more than the cap of {cap} bytes")
                raw = _truncate(raw, cap)
            out += _U16.pack(len(raw))
            out += raw

        def dec(reader: _Reader, path: str) -> str:
            n = reader.unpack(_U16, path)
            if n > cap:
                raise WireError(f"{path} is {n} bytes, more than the cap of {cap} bytes")
            raw = reader.take(n, path)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise WireError(f"{path} is not valid UTF-8 (byte {exc.start})") from None
            if options is not None and text not in options:
                raise WireError(f"{path} must be one of {', '.join(map(repr, options))}, got {text[:64]!r}")
            return text

        return enc, dec


def _label(obj: Any) -> str:
    return "reply" if _is_reply(type(obj)) else str(getattr(obj, "kind", type(obj).__name__))


def _is_reply(cls: type) -> bool:
    return not (isinstance(cls, type) and issubclass(cls, commands.Command))


def _construct(cls: type, values: dict[str, Any], kind: str) -> Any:
    try:
        return cls(**values)
    except WireError:
        raise
    except Exception as exc:  # the constructor's validation names the field
        message = str(exc) if isinstance(exc, (ValueError, TypeError)) else f"{type(exc).__name__}: {exc}"
        raise WireError(message if kind in message else f"{kind}: {message}") from None


def _enc_bool(value: Any, out: bytearray, path: str) -> None:
    if not isinstance(value, bool):
        raise WireError(f"{path} must be True or False, got {type(value).__name__}")
    out += _U8.pack(1 if value else 0)


def _dec_bool(reader: _Reader, path: str) -> bool:
    b = reader.unpack(_U8, path)
    if b > 1:
        raise WireError(f"{path} must be 0 or 1 (a bool), got {b}")
    return bool(b)


def _enc_int(value: Any, out: bytearray, path: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError(f"{path} must be an integer, got {type(value).__name__}")
    if not _I64_RANGE[0] <= value <= _I64_RANGE[1]:
        raise WireError(f"{path} = {'-' if value < 0 else ''}{len(str(abs(value)))}-digit integer is outside the "
                        f"64-bit range [-2**63, 2**63 - 1]")
    out += _I64.pack(value)


def _dec_int(reader: _Reader, path: str) -> int:
    return int(reader.unpack(_I64, path))


def _enc_float(value: Any, out: bytearray, path: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError(f"{path} must be a number, got {type(value).__name__}")
    try:
        out += _F64.pack(float(value))
    except OverflowError:
        raise WireError(f"{path} = {len(str(abs(int(value))))}-digit integer is beyond the float range "
                        f"(|x| < {1.8e308:g})") from None


def _dec_float(reader: _Reader, path: str) -> float:
    return float(reader.unpack(_F64, path))


def _optional(enc: Encoder, dec: Decoder, sig: str) -> tuple[Encoder, Decoder, str]:
    def enc_opt(value: Any, out: bytearray, path: str) -> None:
        if value is None:
            out += b"\x00"
            return
        out += b"\x01"
        enc(value, out, path)

    def dec_opt(reader: _Reader, path: str) -> Any:
        flag = reader.unpack(_U8, path)
        if flag > 1:
            raise WireError(f"{path}: presence byte must be 0 or 1, got {flag}")
        return dec(reader, path) if flag else None

    return enc_opt, dec_opt, f"optional[{sig}]"


def _variadic(enc: Encoder, dec: Decoder, sig: str, cap: int) -> tuple[Encoder, Decoder, str]:
    def enc_var(value: Any, out: bytearray, path: str) -> None:
        if not isinstance(value, (tuple, list)):
            raise WireError(f"{path} must be a tuple, got {type(value).__name__}")
        if len(value) > cap:
            raise WireError(f"{path} has {len(value)} items, more than the cap of {cap}")
        out += _U8.pack(len(value))
        for i, item in enumerate(value):
            enc(item, out, f"{path}[{i}]")

    def dec_var(reader: _Reader, path: str) -> tuple[Any, ...]:
        n = reader.unpack(_U8, path)
        if n > cap:
            raise WireError(f"{path} has {n} items, more than the cap of {cap}")
        return tuple(dec(reader, f"{path}[{i}]") for i in range(n))

    return enc_var, dec_var, f"tuple[{sig},...]"


def _fixed(items: list[tuple[Encoder, Decoder, str]]) -> tuple[Encoder, Decoder, str]:
    n = len(items)
    if all(sig == "float" for *_, sig in items):  # 3-vectors: one struct call
        st = struct.Struct(f"<{n}d")

        def enc_vec(value: Any, out: bytearray, path: str) -> None:
            if not isinstance(value, (tuple, list)) or len(value) != n:
                raise WireError(f"{path} must be {n} numbers, got {_shape(value)}")
            for i, v in enumerate(value):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise WireError(f"{path}[{i}] must be a number, got {type(v).__name__}")
            try:
                out += st.pack(*(float(v) for v in value))
            except OverflowError:
                raise WireError(f"{path}: an integer beyond the float range (|x| < 1.8e308)") from None

        def dec_vec(reader: _Reader, path: str) -> tuple[float, ...]:
            return tuple(st.unpack(reader.take(st.size, path)))

        return enc_vec, dec_vec, f"float[{n}]"

    def enc_tuple(value: Any, out: bytearray, path: str) -> None:
        if not isinstance(value, (tuple, list)) or len(value) != n:
            raise WireError(f"{path} must be a tuple of {n}, got {_shape(value)}")
        for i, ((enc, _, _), v) in enumerate(zip(items, value, strict=True)):
            enc(v, out, f"{path}[{i}]")

    def dec_tuple(reader: _Reader, path: str) -> tuple[Any, ...]:
        return tuple(dec(reader, f"{path}[{i}]") for i, (_, dec, _) in enumerate(items))

    return enc_tuple, dec_tuple, f"tuple[{','.join(sig for *_, sig in items)}]"


def _shape(value: Any) -> str:
    return f"{len(value)} item(s)" if isinstance(value, (tuple, list)) else type(value).__name__


def _nested(cls: type, plan: list[tuple[str, Encoder, Decoder]], sig: str) -> tuple[Encoder, Decoder, str]:
    def enc_dc(value: Any, out: bytearray, path: str) -> None:
        if type(value) is not cls:
            raise WireError(f"{path} must be a {cls.__name__}, got {type(value).__name__}")
        for field, enc, _ in plan:
            enc(getattr(value, field), out, f"{path}.{field}")

    def dec_dc(reader: _Reader, path: str) -> Any:
        values = {field: dec(reader, f"{path}.{field}") for field, _, dec in plan}
        return _construct(cls, values, path)

    return enc_dc, dec_dc, sig


def _json_field(cls: Any, cap: int) -> tuple[Encoder, Decoder, str]:
    def enc_json(value: Any, out: bytearray, path: str) -> None:
        if not isinstance(value, cls):
            raise WireError(f"{path} must be a {cls.__name__}, got {type(value).__name__}")
        raw = value.to_json().encode("utf-8")
        if len(raw) > cap:
            raise WireError(f"{path}: {len(raw)} bytes of JSON exceed the cap of {cap} bytes")
        out += _U32.pack(len(raw))
        out += raw

    def dec_json(reader: _Reader, path: str) -> Any:
        n = reader.unpack(_U32, path)
        raw = reader.take(n, path)
        try:
            return cls.from_json(raw.decode("utf-8"))
        except Exception as exc:  # any parse failure is a malformed field
            raise WireError(f"{path}: malformed {cls.__name__} JSON: {type(exc).__name__}: {str(exc)[:200]}") from None

    return enc_json, dec_json, f"json[{cls.__name__}]"


def _local_field(cls: type, f: dataclasses.Field[Any]) -> tuple[Encoder, Decoder, str]:
    """A field that never crosses the socket (``Any``): sent only at its default."""
    if f.default is dataclasses.MISSING:
        raise InputTypeError(f"{cls.__name__}.{f.name}: a field of a type the wire cannot carry needs a default")
    default = f.default

    def enc_local(value: Any, out: bytearray, path: str) -> None:
        if value is not default and value != default:
            raise WireError(f"{path} ({type(value).__name__}) is in-process only and cannot cross the socket"
                            + (_LOCAL_HINTS.get(path.rsplit(".", 1)[-1], "")))

    def dec_local(reader: _Reader, path: str) -> Any:
        return default

    return enc_local, dec_local, "local"


_LOCAL_HINTS = {"trajectory": ": it is not planned data; LoopClient.run_trajectory plans it and sends the plan "
                              "through shared memory (RunTrajectory.plan)"}

COMMAND_CODEC = Codec(commands.COMMANDS.values(), max_frame=MAX_COMMAND_FRAME, max_string=MAX_STRING)
"""Front end -> loop."""
REPLY_CODEC = Codec(typing.get_args(commands.Reply) or (commands.Ack, commands.Reject), max_frame=MAX_REPLY_FRAME,
                    max_string=MAX_REPLY_FRAME - 1024, truncate=True, field_caps={"reason": MAX_REASON})
"""Loop -> front end (strings truncated with a marker; a reason to :data:`MAX_REASON` bytes)."""

