"""The envelope's one check, `violation`: what every node's envelope check is made of."""

from __future__ import annotations

import math
from types import SimpleNamespace

from hilmesh.similitude.envelope import (
    output_envelope,
    outside,
    rating_windows,
    violation,
    worded,
)

WINDOWS = {"V": (7.2, 14.7), "I": (-100.0, 100.0)}


def test_inside_every_window_is_no_violation() -> None:
    assert violation({"V": 12.0, "I": 0.0}, WINDOWS) is None
    assert outside({"V": 12.0, "I": 0.0}, WINDOWS) is None


def test_the_first_signal_outside_is_named_with_its_value_and_window() -> None:
    assert violation({"V": 15.0, "I": 500.0}, WINDOWS) == ("V", 15.0, (7.2, 14.7))
    assert violation({"V": 15.0, "I": 500.0}, WINDOWS, ["I", "V"]) == ("I", 500.0, (-100.0, 100.0))
    assert outside({"V": 15.0}, WINDOWS) == "V"


def test_not_finite_fails_with_or_without_a_window() -> None:
    bad = violation({"T": math.nan}, WINDOWS)
    assert bad is not None and bad[0] == "T" and math.isnan(bad[1]) and bad[2] is None
    inf = violation({"V": math.inf}, WINDOWS)
    assert inf == ("V", math.inf, (7.2, 14.7))
    assert outside({"V": math.nan}, WINDOWS) == "V"
    assert outside({"T": math.nan}, WINDOWS) is None  # `outside` looks at windowed signals only


def test_names_pick_what_is_checked_and_a_missing_value_is_skipped() -> None:
    assert violation({"V": 99.0}, WINDOWS, ["I"]) is None
    assert violation({}, WINDOWS, ["V", "I"]) is None


def test_the_edges_are_inside() -> None:
    assert violation({"V": 7.2, "I": 100.0}, WINDOWS) is None


def test_a_rating_read_as_windows_and_widened_into_the_physical_envelope() -> None:
    windows = rating_windows({"V.lo": 7.2, "V.hi": 14.7, "I_max": 100.0, "P": [0, 5]})
    assert windows == {"V": (7.2, 14.7), "I": (-100.0, 100.0), "P": (0.0, 5.0)}

    proto = SimpleNamespace(limits={"V.lo": 10.0, "V.hi": 14.0})
    assert output_envelope(proto, ["V"]) == {"V": (8.0, 16.0)}


def test_a_violation_worded_by_its_check() -> None:
    words = ("{name} = {v!r} is not finite", "{name} = {v:.3g} outside [{lo:.3g}, {hi:.3g}]")
    assert worded(violation({"V": 12.0}, WINDOWS), *words) is None
    assert worded(violation({"V": 15.0}, WINDOWS), *words) == "V = 15 outside [7.2, 14.7]"
    assert worded(violation({"V": math.inf}, WINDOWS), *words) == "V = inf is not finite"
    assert worded(violation({"T": math.nan}, WINDOWS), *words) == "T = nan is not finite"
