"""Precomputed step-message layouts: the bytes `encode` makes, read back as `decode` reads them."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hilmesh.mesh.codec import CodecError, Layout, Message, decode, encode

name = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,40}", fullmatch=True)
names = st.lists(name, max_size=12, unique=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
maps = st.dictionaries(name, finite, max_size=12)
steps = st.integers(min_value=0, max_value=2**64 - 1)
sources = st.one_of(st.just(""), st.from_regex(r"[a-z][a-z0-9_-]{0,63}", fullmatch=True))


@settings(max_examples=60, deadline=None)
@given(maps, steps, finite, sources)
def test_a_layout_packs_what_encode_makes_and_reads_what_decode_reads(
    drawn: dict[str, float], k: int, t: float, source: str
) -> None:
    signals, values = list(drawn), list(drawn.values())
    layout = Layout(signals, source)
    payload = layout.pack(k, t, values)
    message = Message(k, t, dict(zip(signals, values, strict=True)), source)
    assert payload == encode(message)
    assert layout.pack_map(k, t, message.signals) == payload
    assert decode(payload) == message
    assert layout.unpack(payload) == (k, t, *values)


def test_finite_values_whose_sum_overflows_are_read_and_an_infinity_is_not() -> None:
    layout = Layout(["A"], "")
    big = 8.98846567431158e307
    assert layout.unpack(layout.pack(0, big, [big])) == (0, big, big)
    nan_payload = encode(Message(0, 0.0, {"A": 1.0}, "")).replace(
        msgpack.packb(1.0, use_single_float=False), b"\xcb\x7f\xf8" + bytes(6)
    )
    assert layout.unpack(nan_payload) is None


@settings(max_examples=60, deadline=None)
@given(names, steps, finite, sources)
def test_a_layout_reads_no_other_layout(signals: list[str], k: int, t: float, source: str) -> None:
    layout = Layout(signals, source)
    others = [
        Message(k, t, dict.fromkeys([*signals, "extra"], 1.0), source),
        Message(k, t, dict.fromkeys(signals, 1.0), source + "x"),
        Message(k, t, dict.fromkeys(reversed(signals), 1.0), source),
    ]
    for other in others:
        payload = encode(other)
        got = layout.unpack(payload)
        assert got is None or (
            list(other.signals) == signals and got == (k, t, *[1.0] * len(signals))
        )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_value_not_finite_is_not_read(bad: float) -> None:
    layout = Layout(("V", "I"), "cycler")
    for body in (
        {"k": 1, "t": 0.01, "s": {"V": bad, "I": 1.0}, "src": "cycler"},
        {"k": 1, "t": bad, "s": {"V": 1.0, "I": 1.0}, "src": "cycler"},
    ):
        payload = msgpack.packb(body)
        assert layout.unpack(payload) is None
        with pytest.raises(CodecError):
            decode(payload)


def test_a_map_of_other_names_goes_through_encode_and_its_checks() -> None:
    layout = Layout(("V",), "model")
    assert decode(layout.pack_map(3, 0.03, {"V": 1.0, "SOC": 0.5})).signals == {
        "V": 1.0,
        "SOC": 0.5,
    }
    with pytest.raises(CodecError, match="not a finite number"):
        layout.pack_map(3, 0.03, {"W": math.nan})


def test_a_layout_refuses_names_and_sources_encode_refuses() -> None:
    for signals, source in ((("",), ""), (("x" * 65,), ""), (("a", "a"), ""), (("V",), "s" * 65)):
        with pytest.raises(CodecError):
            Layout(signals, source)


@pytest.mark.parametrize("byte", [0x80, 0xC0, 0xC2, 0xFF])
def test_a_one_byte_k_is_read_only_as_a_positive_fixint(byte: int) -> None:
    """Where a small k goes, a byte with its high bit set is another msgpack type (a map, nil,
    false, a negative int): `decode` refuses it, so the layout does not read it as a k."""
    layout = Layout(("A",), "cycler")
    payload = bytearray(layout.pack(5, 0.05, [1.0]))
    payload[payload.index(b"k") + 1] = byte
    assert layout.unpack(bytes(payload)) is None
    with pytest.raises(CodecError):
        decode(bytes(payload))
