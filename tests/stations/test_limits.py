"""The station's clamp and envelope rules: nothing outside a window or non-finite gets through."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from hilmesh.errors import ConfigError
from hilmesh.similitude.envelope import rating_windows
from hilmesh.stations.daemon.limits import (
    CommandLimiter,
    Envelope,
    first_non_finite,
    merge,
    outside,
)

any_float = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False)


@st.composite
def windows(draw: st.DrawFn) -> tuple[float, float]:
    lo = draw(finite)
    hi = draw(finite)
    assume(lo < hi)
    return lo, hi


@given(windows(), st.lists(any_float, min_size=1, max_size=20))
def test_clamped_always_inside_window(window: tuple[float, float], values: list[float]) -> None:
    limiter = CommandLimiter(Envelope({"I": window}))
    for value in values:
        out, clamps = limiter({"I": value}, 1.0)
        lo, hi = window
        assert lo <= out["I"] <= hi
        changed = not (value == value and lo <= value <= hi)
        assert bool(clamps) == changed
        if clamps:
            assert clamps[0].requested is value or math.isnan(value)
            assert clamps[0].applied == out["I"]


@given(st.lists(any_float, min_size=1, max_size=20))
def test_non_finite_never_passes_even_without_limits(values: list[float]) -> None:
    limiter = CommandLimiter(Envelope())
    for value in values:
        out, clamps = limiter({"x": value}, 1.0)
        assert math.isfinite(out["x"])
        assert bool(clamps) == (not math.isfinite(value))


@given(
    st.floats(min_value=1e-3, max_value=1e6),
    st.lists(st.tuples(any_float, finite), min_size=1, max_size=30),
)
def test_rate_limit_bounds_every_change(rate: float, steps: list[tuple[float, float]]) -> None:
    limiter = CommandLimiter(Envelope(rate_limits={"I": rate}))
    limiter.reset({"I": 0.0})
    prev = 0.0
    for dt, value in steps:
        out, _ = limiter({"I": value}, dt)
        granted = dt if 0.0 < dt < math.inf else 0.0  # NaN, negative, infinite: nothing
        ulp = 1e-12 * max(1.0, abs(prev))
        assert abs(out["I"] - prev) <= rate * granted * (1 + 1e-9) + ulp
        prev = out["I"]


@given(windows(), st.floats(min_value=1e-3, max_value=1e6), st.lists(any_float, max_size=20))
def test_window_wins_over_rate(
    window: tuple[float, float], rate: float, values: list[float]
) -> None:
    limiter = CommandLimiter(Envelope({"I": window}, {"I": rate}))
    for value in values:
        out, _ = limiter({"I": value}, 0.01)
        assert window[0] <= out["I"] <= window[1]


def test_ramps_from_safe_setpoint_after_reset() -> None:
    limiter = CommandLimiter(Envelope({"I": (-150.0, 150.0)}, {"I": 1000.0}))
    limiter.reset({"I": 0.0})
    out, clamps = limiter({"I": 100.0}, 0.0)  # no time granted: no change
    assert out == {"I": 0.0}
    assert clamps[0].reason == "rate"
    out, _ = limiter({"I": 100.0}, 0.01)
    assert out["I"] == pytest.approx(10.0)
    out, _ = limiter({"I": 100.0}, 0.02)
    assert out["I"] == pytest.approx(30.0)
    limiter.reset({"I": 0.0})
    out, _ = limiter({"I": 100.0}, 0.01)
    assert out["I"] == pytest.approx(10.0)


def test_no_time_granted_allows_no_change() -> None:
    limiter = CommandLimiter(Envelope(rate_limits={"I": 10.0}))
    limiter.reset({"I": 0.0})
    assert limiter({"I": 5.0}, 1.0)[0]["I"] == 5.0
    for dt in (-1.0, 0.0, math.nan, math.inf):
        assert limiter({"I": 50.0}, dt)[0]["I"] == 5.0


def test_untouched_signals_pass_and_reasons() -> None:
    limiter = CommandLimiter(Envelope({"I": (-1.0, 1.0)}))
    out, clamps = limiter({"I": 0.5, "T": 3.0}, 0.01)
    assert out == {"I": 0.5, "T": 3.0} and clamps == ()
    out, clamps = limiter({"I": math.nan}, 1.0)
    assert out == {"I": 0.5}  # NaN holds the last applied value
    assert clamps[0].reason == "not finite"
    out, clamps = limiter({"I": -math.inf}, 2.0)
    assert out == {"I": -1.0} and clamps[0].reason == "not finite"


def test_envelope_rejects_bad_windows() -> None:
    with pytest.raises(ConfigError):
        Envelope({"I": (1.0, -1.0)})
    with pytest.raises(ConfigError):
        Envelope({"I": (0.0, math.inf)})
    with pytest.raises(ConfigError):
        Envelope(rate_limits={"I": 0.0})


def test_rating_windows_forms() -> None:
    assert rating_windows({"V.lo": 7.2, "V.hi": 14.7, "I.lo": -100.0, "I.hi": 200.0}) == {
        "V": (7.2, 14.7),
        "I": (-100.0, 200.0),
    }
    assert rating_windows({"I_max": 150.0}) == {"I": (-150.0, 150.0)}
    assert rating_windows({"T_min": 0.0, "T_max": 3.0}) == {"T": (0.0, 3.0)}
    assert rating_windows({"P": [0.0, 5e3]}) == {"P": (0.0, 5e3)}
    assert rating_windows({"V.lo": 2.0}) == {}  # no high bound: not a window
    assert rating_windows({"V.lo": 9.0, "V.hi": 1.0}) == {}


def test_merge_rig_wins() -> None:
    assert merge({"I": (-150.0, 150.0)}, {"I": (-100.0, 200.0), "V": (7.2, 14.7)}) == {
        "I": (-150.0, 150.0),
        "V": (7.2, 14.7),
    }


def test_outside_and_non_finite() -> None:
    limits = {"V": (7.2, 14.7), "I": (-1.0, 1.0)}
    assert outside({"V": 12.0, "I": 5.0}, limits, ["V"]) is None  # only the named signals
    assert outside({"V": 15.0}, limits, ["V"]) == ("V", 15.0, (7.2, 14.7))
    assert outside({"V": 7.2}, limits, ["V"]) is None  # bounds are inside
    sig, value, _ = outside({"V": math.nan}, limits, ["V"])  # type: ignore[misc]
    assert sig == "V" and math.isnan(value)
    assert first_non_finite({"V": 1.0, "I": math.inf}) == ("I", math.inf)
    assert first_non_finite({"V": 1.0}) is None
