"""The step-message codec: round trips, and every malformed payload refused with CodecError."""

from __future__ import annotations

import contextlib
import math
import timeit
from collections.abc import Callable

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import (
    MAX_PAYLOAD,
    CodecError,
    Message,
    decode,
    decode_obj,
    encode,
    encode_obj,
    make_event,
)

names = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,15}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
messages = st.builds(
    Message,
    k=st.integers(min_value=0, max_value=2**63 - 1),
    t=finite,
    signals=st.dictionaries(names, finite, max_size=12),
    source=st.one_of(st.just(""), names),
)
# Anything msgpack can carry, nested.
plain = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text()
    | st.binary(),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4)
    ),
    max_leaves=12,
)


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


@given(messages)
def test_round_trip(msg: Message) -> None:
    assert decode(encode(msg)) == msg
    assert decode(encode(msg), signals=set(msg.signals)) == msg


@given(st.binary(max_size=200))
def test_garbage_bytes_raise_only_codec_error(data: bytes) -> None:
    try:
        msg = decode(data)
    except CodecError:
        return
    assert isinstance(msg, Message)  # a few byte strings are valid messages


@given(plain)
def test_any_msgpack_value_raises_only_codec_error(obj: object) -> None:
    data = pack(obj)
    for fn in (decode, decode_obj):
        with contextlib.suppress(CodecError):
            fn(data)


@given(st.dictionaries(st.sampled_from(["k", "t", "s", "src"]), plain, max_size=4))
def test_near_miss_messages_raise_only_codec_error(obj: dict[str, object]) -> None:
    try:
        msg = decode(pack(obj))
    except CodecError:
        return
    assert math.isfinite(msg.t) and msg.k >= 0


def good(**change: object) -> dict[str, object]:
    body: dict[str, object] = {"k": 3, "t": 0.03, "s": {"I": 1.0, "V": 12.0}}
    body.update(change)
    return body


@pytest.mark.parametrize(
    ("payload", "says"),
    [
        (b"", "empty"),
        (b"\xc1", "not msgpack"),
        (pack(good()) + b"\x00", "trailing"),
        (pack([1, 2]), "must be a map"),
        (pack({1: 2}), "not msgpack"),
        (pack(good(k=True)), "step k"),
        (pack(good(k=-1)), "step k"),
        (pack(good(k=1.0)), "step k"),
        (pack(good(k="1")), "step k"),
        (pack(good(t=math.nan)), "time t is nan"),
        (pack(good(t=math.inf)), "time t is inf"),
        (pack(good(t="0")), "time t must be a number"),
        (pack(good(t=None)), "time t must be a number"),
        (pack(good(s={"I": math.nan})), "signal 'I' is nan"),
        (pack(good(s={"I": -math.inf})), "signal 'I' is -inf"),
        (pack(good(s={"I": True})), "signal 'I' must be a number, got bool"),
        (pack(good(s={"I": "1"})), "signal 'I' must be a number, got str"),
        (pack(good(s={"I": [1.0]})), "signal 'I' must be a number"),
        (pack(good(s=[1.0])), "signals 's' must be a map"),
        (pack(good(s={"": 1.0})), "signal name"),
        (pack(good(s={"X": 1.0})), "unknown signal 'X'"),
        (pack(good(src=3)), "source"),
        (pack(good(extra=1)), "unexpected field(s) extra"),
        (pack({"k": 1, "t": 0.0}), "no 's' field"),
        (pack({"s": {}, "t": 0.0}), "no 'k' field"),
        (b"\x00" * (MAX_PAYLOAD + 1), "exceeds MAX_PAYLOAD"),
        (pack(good(s={"I": 1.0, "pad": b"x" * 100})), "unknown signal 'pad'"),
    ],
)
def test_rejections_say_what_is_wrong(payload: bytes, says: str) -> None:
    with pytest.raises(CodecError) as info:
        decode(payload, signals=("I", "V"))
    assert says in str(info.value)
    assert isinstance(info.value, HilmeshError)


def test_ints_become_floats_and_zbytes_like_payloads_decode() -> None:
    msg = decode(pack(good(t=1, s={"I": 2, "V": -3})))
    assert msg.t == 1.0 and type(msg.t) is float
    assert msg.signals == {"I": 2.0, "V": -3.0}
    assert all(type(v) is float for v in msg.signals.values())

    class FakeZBytes:
        def to_bytes(self) -> bytes:
            return encode(Message(1, 0.5, {"I": 1.0}))

    assert decode(FakeZBytes()).k == 1
    with pytest.raises(CodecError, match="must be bytes"):
        decode("a string")


def test_required_signals() -> None:
    payload = encode(Message(1, 0.0, {"I": 1.0}))
    assert decode(payload, required=("I",)).signals == {"I": 1.0}
    with pytest.raises(CodecError, match="missing signal"):
        decode(payload, required=("I", "V"))


def test_encode_refuses_what_decode_refuses() -> None:
    for bad in (
        Message(-1, 0.0, {}),
        Message(True, 0.0, {}),
        Message(0, math.nan, {}),
        Message(0, 0.0, {"I": math.inf}),
        Message(0, 0.0, {"I": np.bool_(True)}),  # type: ignore[dict-item]
        Message(0, 0.0, {"I": "1"}),  # type: ignore[dict-item]
        Message(0, 0.0, {f"s{i}": 0.0 for i in range(300)}),
    ):
        with pytest.raises(CodecError):
            encode(bad)


def test_numpy_scalars_are_accepted_as_numbers() -> None:
    sent = Message(np.int64(4), np.float64(0.04), {"I": np.float32(1.5)})  # type: ignore[arg-type,dict-item]
    msg = decode(encode(sent))
    assert msg == Message(4, 0.04, {"I": 1.5})


def test_payload_is_small() -> None:
    payload = encode(Message(123456, 1234.56, {"I": 12.5, "V": 13.2, "SOC": 0.45}, "cycler"))
    assert len(payload) < 80


def test_objects_and_events() -> None:
    event = make_event("fault", "cycler", 12, signal="V", value=15.1)
    assert set(event) == {"kind", "source", "k", "wall", "signal", "value"}
    assert decode_obj(encode_obj(event)) == event
    assert make_event("transfer", "coordinator")["k"] is None
    with pytest.raises(CodecError):
        make_event("", "x")
    with pytest.raises(CodecError):
        make_event("fault", "x", k=-2)
    with pytest.raises(CodecError, match="reserved"):
        make_event("fault", "x", wall=1.0)
    with pytest.raises(CodecError, match="cannot encode"):
        encode_obj({"x": object()})
    with pytest.raises(CodecError, match="must be a map"):
        decode_obj(pack([1]))
    with pytest.raises(CodecError, match="exceeds"):
        encode_obj({"x": b"0" * MAX_PAYLOAD})


def test_codec_cost_fits_a_1khz_loop() -> None:
    """encode + decode of a 3-signal message, against raw msgpack in the same run."""
    msg = Message(123456, 1234.56, {"I": 12.5, "V": 13.2, "SOC": 0.45}, "cycler")
    allowed = ("I", "V", "SOC")
    raw = {"k": msg.k, "t": msg.t, "s": dict(msg.signals), "src": msg.source}
    n = 20000

    def best(fn: Callable[[], object]) -> float:
        return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6

    ours = best(lambda: decode(encode(msg), allowed))
    bare = best(lambda: msgpack.unpackb(msgpack.packb(raw)))
    print(f"\ncodec encode+decode: {ours:.2f} us (raw msgpack {bare:.2f} us, x{ours / bare:.1f})")
    assert ours < 100.0  # a tenth of a 1 ms step; typically ~10 us


def test_a_source_member_goes_on_the_wire_as_its_word() -> None:
    from hilmesh.mesh.vocab import Source

    for member in Source:
        payload = encode(Message(3, 0.03, {"V": 1.0}, member))
        assert payload == encode(Message(3, 0.03, {"V": 1.0}, member.value))
        back = decode(payload)
        assert back.source == member and type(back.source) is str
