"""The msgpack codec of step messages, events and replies.

One message per component per step: `{"k": step, "t": prototype time, "s": {signal: value},
"src"?: sender}`. Decoding is strict because whatever it lets through may end up as a setpoint on
real hardware: anything that is not exactly that shape with finite numbers raises CodecError, so
a daemon can count and log the bad sample instead of crashing or acting on it.
"""

from __future__ import annotations

import functools
import math
import numbers
import struct
import threading
import time
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import msgpack

from hilmesh.errors import HilmeshError

MAX_PAYLOAD = 64 * 1024
"""Largest payload accepted either way (bytes); a step message is about 70 bytes."""

MAX_SIGNALS = 256
MAX_NAME = 64

_UNPACK_LIMITS: dict[str, Any] = {
    "raw": False,
    "strict_map_key": True,
    "use_list": True,
    "max_str_len": MAX_PAYLOAD,
    "max_bin_len": MAX_PAYLOAD,
    "max_array_len": 4096,
    "max_map_len": 4096,
    "max_ext_len": 0,
}
_FIELDS = frozenset(("k", "t", "s", "src"))
_unpackb = functools.partial(msgpack.unpackb, **_UNPACK_LIMITS)
_int_of = int.from_bytes  # a payload as one int: its constant bytes compared at once
_local = threading.local()


def _packer() -> msgpack.Packer:
    """This thread's Packer (one per thread: a Packer keeps a buffer between calls)."""
    packer = getattr(_local, "packer", None)
    if packer is None:
        packer = _local.packer = msgpack.Packer(use_bin_type=True)
    return packer


def _plain(signals: object, allowed: Collection[str] | None) -> bool:
    """The step path's check, in one pass: a dict of at most MAX_SIGNALS finite floats under
    plain names (allowed ones, if given). False sends the signals through `_signals`, which says
    what is wrong (or converts ints and numpy scalars)."""
    if type(signals) is not dict or len(signals) > MAX_SIGNALS:
        return False
    total = 0.0
    for name, value in signals.items():
        if type(value) is not float or type(name) is not str or not 0 < len(name) <= MAX_NAME:
            return False
        if allowed is not None and name not in allowed:
            return False
        total += value
    return total - total == 0.0  # a NaN or an infinity anywhere makes the sum NaN or infinite


class CodecError(HilmeshError):
    """A payload could not be encoded or decoded; the message says what was wrong."""


class Message(NamedTuple):
    """The signals of one component at one step.

    `k` is the step index, `t` the prototype time (s), `signals` maps signal names to SI values,
    `source` names the sender ("" when not told). A named tuple: one is made for every message
    on the step path, and a tuple costs a tenth of a frozen dataclass to make.
    """

    k: int
    t: float
    signals: dict[str, float]
    source: str = ""


def _finite(value: object, what: str) -> float:
    # Exact type checks first (the hot path); bool is an int subclass and must not pass as a number.
    kind = type(value)
    if kind is float:
        if math.isfinite(value):  # type: ignore[arg-type]
            return value  # type: ignore[return-value]
        raise CodecError(f"{what} is {value!r}, not a finite number")
    if kind is int:
        return float(value)  # type: ignore[arg-type]
    if isinstance(value, numbers.Real) and not isinstance(value, bool):  # numpy scalars, ...
        number = float(value)
        if math.isfinite(number):
            return number
        raise CodecError(f"{what} is {number!r}, not a finite number")
    raise CodecError(f"{what} must be a number, got {kind.__name__} {value!r:.40}")


def _step(value: object) -> int:
    if type(value) is int and value >= 0:
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, bool) and int(value) >= 0:
        return int(value)
    got = f"{type(value).__name__} {value!r:.40}"
    raise CodecError(f"step k must be an integer >= 0, got {got}")


def _signals(raw: object, allowed: Collection[str] | None) -> dict[str, float]:
    if not isinstance(raw, Mapping):
        raise CodecError(f"signals 's' must be a map, got {type(raw).__name__}")
    if len(raw) > MAX_SIGNALS:
        raise CodecError(f"{len(raw)} signals, more than {MAX_SIGNALS}")
    out: dict[str, float] = {}
    for name, value in raw.items():
        if type(name) is not str or not name or len(name) > MAX_NAME:
            raise CodecError(f"signal name {name!r:.70} is not a string of 1..{MAX_NAME} chars")
        if allowed is not None and name not in allowed:
            raise CodecError(
                f"unknown signal {name!r}; expected one of {', '.join(sorted(allowed)) or '(none)'}"
            )
        if type(value) is float and value - value == 0.0:  # finite: inf - inf and nan are nan
            out[name] = value
        else:
            out[name] = _finite(value, f"signal {name!r}")
    return out


def _check_required(signals: dict[str, float], required: Collection[str]) -> None:
    missing = [name for name in required if name not in signals]
    if missing:
        raise CodecError(f"missing signal(s) {', '.join(sorted(missing))}")


def encode(msg: Message) -> bytes:
    """Pack a Message, refusing what `decode` would refuse: bad values never leave the sender."""
    k, t, signals, source = msg.k, msg.t, msg.signals, msg.source
    if type(k) is not int or k < 0:
        k = _step(k)
    if type(t) is not float or t - t != 0.0:
        t = _finite(t, "time t")
    if not _plain(signals, None):
        signals = _signals(signals, None)
    body: dict[str, Any] = {"k": k, "t": t, "s": signals}
    if source:
        if not isinstance(source, str):
            raise CodecError(f"source must be a string, got {type(source).__name__}")
        body["src"] = source if type(source) is str else str(source)  # a Source: its word
    payload: bytes = _packer().pack(body)
    if len(payload) > MAX_PAYLOAD:
        raise CodecError(f"message of {len(payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    return payload


def _as_bytes(payload: object) -> bytes | bytearray | memoryview:
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return payload
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if callable(to_bytes):
        data = to_bytes()
        if isinstance(data, bytes | bytearray | memoryview):
            return data
    raise CodecError(f"payload must be bytes, got {type(payload).__name__}")


def _unpack(payload: object) -> object:
    data = _as_bytes(payload)
    if len(data) > MAX_PAYLOAD:
        raise CodecError(f"payload of {len(data)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    if not data:
        raise CodecError("empty payload")
    try:
        return _unpackb(data)
    except msgpack.ExtraData:
        raise CodecError("not msgpack: trailing bytes after the first object") from None
    except Exception as exc:  # every unpacker failure (FormatError, ValueError, ...) is bad input
        why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise CodecError(f"not msgpack ({why})"[:200]) from None


def decode(
    payload: object,
    signals: Collection[str] | None = None,
    required: Collection[str] | None = None,
) -> Message:
    """Unpack and validate a step message.

    `signals`: the names allowed (others raise); `required`: names that must be present.
    Accepts bytes, bytearray, memoryview or a zenoh.ZBytes.
    """
    body = unpack_step(payload, signals, required)
    return Message(body["k"], body["t"], body["s"], body.get("src", ""))


def unpack_step(
    payload: object,
    signals: Collection[str] | None = None,
    required: Collection[str] | None = None,
) -> dict[str, Any]:
    """`decode` without the Message: the unpacked map itself, checked as `decode` checks it
    (its "k" an int >= 0, "t" a finite float, "s" finite floats under plain names, "src" a
    string if there), for the step path that reads three fields and keeps none of the rest."""
    body = _unpack(payload)
    if type(body) is not dict:
        raise CodecError(f"message must be a map, got {type(body).__name__}")
    if not body.keys() <= _FIELDS:
        extra = sorted(str(key) for key in body.keys() - _FIELDS)
        raise CodecError(f"unexpected field(s) {', '.join(extra)}; a message has k, t, s, src")
    try:
        k = body["k"]
        t = body["t"]
        raw = body["s"]
    except KeyError as exc:
        raise CodecError(f"message has no {exc.args[0]!r} field") from None
    if not _plain(raw, signals):  # raw: just unpacked, ours
        body["s"] = raw = _signals(raw, signals)
    if required is not None:
        for name in required:
            if name not in raw:
                _check_required(raw, required)
    source = body.get("src", "")
    if type(source) is not str or len(source) > MAX_NAME:
        raise CodecError(f"source 'src' must be a string of <= {MAX_NAME} chars")
    if type(k) is not int or k < 0:
        body["k"] = _step(k)
    if type(t) is not float or t - t != 0.0:
        body["t"] = _finite(t, "time t")
    return body


_K_FORMS: tuple[tuple[int, bytes, str], ...] = (
    (7, b"", "B"),
    (8, b"\xcc", "B"),
    (16, b"\xcd", "H"),
    (32, b"\xce", "I"),
    (64, b"\xcf", "Q"),
)
"""How msgpack packs an int k >= 0: (bits, marker, struct code), the first with bits enough."""


_MAKERS: dict[int, Any] = {}


def _maker(n: int) -> Any:
    """What makes a Layout's `pack` and `pack_map` of n signals, written out once per n (as
    `collections.namedtuple` writes its class; only counts and indices are written): the values
    go straight into the struct's arguments, between the constants c1..cn, with no list to fill
    on every step (a list's extended slice assignment costs as much as the pack itself)."""
    if n not in _MAKERS:
        vs, ns = [f"v{i}" for i in range(n)], [f"n{i}" for i in range(n)]
        cs = [f"c{i}" for i in range(n + 2)]
        given = "".join(f", c{i + 1}, {v}" for i, v in enumerate(vs))
        named = "".join(f", c{i + 1}, s[{x}]" for i, x in enumerate(ns))
        source = f"""
def make(by_bits, slow, {", ".join([*cs, *ns])}):
    def pack(k, t, values):
        [{", ".join(vs)}] = values
        head, form = by_bits[k.bit_length()]
        return form(head, k, c0, t{given}, c{n + 1})
    def pack_map(k, t, s):
        if len(s) == {n}:
            head, form = by_bits[k.bit_length()]
            try:
                return form(head, k, c0, t{named}, c{n + 1})
            except KeyError:
                pass
        return slow(k, t, s)
    return pack, pack_map
"""
        space: dict[str, Any] = {}
        exec(source, space)
        _MAKERS[n] = space["make"]
    return _MAKERS[n]


class Layout:
    """Step messages of fixed signal names and source, packed by one precomputed struct.

    The bytes are those `encode` makes of the same message, map for map (k, t, s, src in that
    order, the signals in `names` order, every number a float64): a recording or a decoder
    cannot tell them apart. What it saves on the step path is the maps, the Message and a
    second pass of checks: `pack` trusts its caller, whose own single pass proved k an int in
    [0, 2^64), t a finite number and every value a finite float (the binding's checks of its
    inputs and measurements, its gains and clamps); `encode` checks what it is given.

    `pack(k, t, values)`: the message of step k at time t with `values` in `names` order.
    `pack_map(k, t, signals)`: the same, the values taken by name from `signals`; a map of other
    names than this layout's goes through `encode` (as it is, its values checked there)."""

    __slots__ = ("_by_size", "names", "pack", "pack_map", "source")

    pack: Callable[[int, float, Iterable[float]], bytes]
    pack_map: Callable[[int, float, Mapping[str, float]], bytes]

    def __init__(self, names: Sequence[str], source: str = "") -> None:
        self.names = tuple(names)
        self.source = source = str(source) if isinstance(source, str) else source  # a Source
        _signals(dict.fromkeys(self.names, 0.0), None)  # the names `encode` would refuse
        if len(set(self.names)) != len(self.names):
            raise CodecError(f"signal names repeat in {self.names}")
        if type(source) is not str or len(source) > MAX_NAME:
            raise CodecError(f"source must be a string of <= {MAX_NAME} chars")
        pack = msgpack.Packer(use_bin_type=True).pack
        header = msgpack.Packer().pack_map_header
        # Constant bytes, with None where a value goes: k, t, then one per signal.
        parts: list[bytes | None] = [header(4 if source else 3) + pack("k"), None]
        parts += [pack("t") + b"\xcb", None, pack("s") + header(len(self.names))]
        for name in self.names:
            parts += [pack(name) + b"\xcb", None]
        parts.append(pack("src") + pack(source) if source else b"")
        merged: list[bytes | None] = []
        for part in parts:  # adjacent constants as one: head, k, c, t, c, v, c, v, ..., tail
            if part is not None and merged and merged[-1] is not None:
                merged[-1] += part
            else:
                merged.append(part)
        head = merged[0] or b""
        forms: list[tuple[bytes, Any]] = []
        self._by_size: dict[int, tuple[int, int, Any]] = {}
        for bits, marker, code in _K_FORMS:
            k_size = struct.calcsize(code)
            sizes = [f"{len(part)}s" if part is not None else "d" for part in merged[2:]]
            form = struct.Struct(f">{len(head) + len(marker)}s{code}" + "".join(sizes))
            forms += [(head + marker, form.pack)] * (bits + 1 - len(forms))
            # Read: every constant byte compared at once (the payload as an int, masked), the
            # values by a struct that skips the constants. A one-byte k must be a positive
            # fixint (high bit clear): any other byte there is another msgpack type.
            template = [head + marker, bytes(k_size)]
            mask = [b"\xff" * len(template[0]), b"\x80" if bits == 7 else bytes(k_size)]
            for part in merged[2:]:
                template.append(bytes(8) if part is None else part)
                mask.append(bytes(8) if part is None else b"\xff" * len(part))
            skip = "".join(f"{len(part)}x" if part is not None else "d" for part in merged[2:])
            read = struct.Struct(f">{len(template[0])}x{code}{skip}").unpack
            want = int.from_bytes(b"".join(template), "big")
            self._by_size[form.size] = (int.from_bytes(b"".join(mask), "big"), want, read)
        consts = [part for part in merged[2:] if part is not None]
        make = _maker(len(self.names))
        self.pack, self.pack_map = make(tuple(forms), self._encode, *consts, *self.names)

    def unpack(self, payload: bytes) -> tuple[Any, ...] | None:
        """(k, t, *values) of a message of this layout, exactly as `decode` reads it; None if
        `payload` is not one (another layout, a value not finite, not msgpack...: `decode`
        then says what it is). Each constant byte is compared, every value proven finite."""
        form = self._by_size.get(len(payload))
        if form is None:
            return None
        mask, want, read = form
        if _int_of(payload, "big") & mask != want:
            return None
        values: tuple[Any, ...] = read(payload)
        total = sum(values)  # k an unsigned int; a NaN or an infinity makes the sum one
        if total - total == 0.0:
            return values
        # so do finite values whose sum overflows: then each is looked at
        return values if all(v - v == 0.0 for v in values) else None

    def _encode(self, k: int, t: float, signals: Mapping[str, float]) -> bytes:
        return encode(Message(k, t, dict(signals), self.source))


def encode_obj(obj: Mapping[str, Any]) -> bytes:
    """Pack an event, info or ctl reply (a map with string keys of plain msgpack values)."""
    if not isinstance(obj, Mapping):
        raise CodecError(f"object must be a map, got {type(obj).__name__}")
    try:
        payload: bytes = msgpack.packb(dict(obj), use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"cannot encode object: {exc}") from None
    if len(payload) > MAX_PAYLOAD:
        raise CodecError(f"object of {len(payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    return payload


def decode_obj(payload: object) -> dict[str, Any]:
    """Unpack an event, info or ctl reply; raise CodecError unless it is a map with string keys."""
    body = _unpack(payload)
    if type(body) is not dict:
        raise CodecError(f"object must be a map, got {type(body).__name__}")
    return body


def make_event(kind: str, source: str, k: int | None = None, **detail: Any) -> dict[str, Any]:
    """An event map `{"kind", "source", "k", "wall", ...detail}`; `wall` is Unix time (s)."""
    if type(kind) is not str or not kind:
        raise CodecError(f"event kind must be a non-empty string, got {kind!r:.40}")
    if type(source) is not str or not source:
        raise CodecError(f"event source must be a non-empty string, got {source!r:.40}")
    if k is not None:
        k = _step(k)
    if "wall" in detail:
        raise CodecError("event detail must not be called 'wall' (reserved for the timestamp)")
    return {"kind": kind, "source": source, "k": k, "wall": time.time(), **detail}
