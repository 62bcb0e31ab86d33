"""The clock offset between two sites' recordings: synthetic offsets, delays and noise."""

from __future__ import annotations

import random

import pytest

from hilmesh.record.offset import Pair, estimate_offset

MS = 1_000_000


def exchange(
    offset_ms: float,
    delay_ms: float,
    jitter_ms: float,
    n: int = 2000,
    seed: int = 1,
    stamp_ms: float = 2.0,
) -> list[Pair]:
    """Steps going A -> B (`in`) and back (`out`); each recorder stamps late by up to
    `stamp_ms`, the link adds `delay_ms` +- `jitter_ms`."""
    rnd = random.Random(seed)
    out: list[Pair] = []
    for k in range(n):
        t = k * 10 * MS

        def late() -> float:
            return rnd.uniform(0, stamp_ms) * MS

        link = (delay_ms + rnd.uniform(-jitter_ms, jitter_ms)) * MS
        out.append(("hil/r/sim/c/in", round(t + late()), round(t + offset_ms * MS + link + late())))
        t2 = t + 5 * MS  # at B, on B's clock minus the offset
        link = (delay_ms + rnd.uniform(-jitter_ms, jitter_ms)) * MS
        out.append(
            ("hil/r/sim/c/out", round(t2 + link + late()), round(t2 + offset_ms * MS + late()))
        )
    return out


@pytest.mark.parametrize("offset_ms", [0.0, 3.7, -250.0, 86_400_000.0])
def test_the_offset_comes_back_through_delay_and_noise(offset_ms: float) -> None:
    got = estimate_offset(exchange(offset_ms, delay_ms=25.0, jitter_ms=5.0))
    assert got.method == "exchange" and got.pairs == 4000
    assert abs(got.offset_ns / MS - offset_ms) < 0.5, got
    assert got.delay_ns is not None and abs(got.delay_ns / MS - 25.0) < 0.5, got


def test_the_sides_may_be_told() -> None:
    pairs = exchange(-12.0, delay_ms=0.3, jitter_ms=0.1)  # a delay below the stamping noise
    told = estimate_offset(pairs, {"hil/r/sim/c/in": "a", "hil/r/sim/c/out": "b"})
    assert abs(told.offset_ns / MS + 12.0) < 0.3, told


def test_asymmetric_noise_moves_it_by_half_the_asymmetry_at_most() -> None:
    pairs = [(t, a, b + (2 * MS if t.endswith("/in") else 0)) for t, a, b in exchange(7.0, 25, 5)]
    got = estimate_offset(pairs)
    assert 7.0 < got.offset_ns / MS < 7.0 + 1.0 + 0.5, got


def test_one_way_only_holds_the_delay_and_says_so() -> None:
    pairs = [p for p in exchange(4.0, 25.0, 0.0, stamp_ms=0.0) if p[0].endswith("/in")]
    got = estimate_offset(pairs)
    assert got.method == "one-way" and got.delay_ns is None
    assert abs(got.offset_ns / MS - 29.0) < 0.01


def test_nothing_shared_is_no_offset() -> None:
    got = estimate_offset([])
    assert (got.offset_ns, got.pairs) == (0, 0) and got.method.startswith("none")
