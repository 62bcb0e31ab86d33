"""The envelope of a component, from its rating: the windows of its signals, computed once.

A rating stores flat bounds (`V.lo`, `I_max`, pairs); `rating_windows` reads them as windows,
`output_envelope` widens the prototype's output windows into the physical envelope a model leaves
only when it has diverged, and `violation` is the one check of signals against windows that the
sim host, the coordinator and the stations share (`outside` names only the signal). Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

Window = tuple[float, float]


def rating_windows(limits: Mapping[str, object]) -> dict[str, Window]:
    """A rating's `limits` as windows.

    Ratings store flat floats, `{"V.lo": 7.2, "V.hi": 14.7}`; `sig_min`/`sig_max` and pairs
    `{sig: [lo, hi]}` are read too. A high bound alone gives a symmetric window (a bidirectional
    signal such as a cycler current).
    """
    out: dict[str, Window] = {}
    lows: dict[str, float] = {}
    highs: dict[str, float] = {}
    for key, value in limits.items():
        if isinstance(value, list | tuple) and len(value) == 2:
            out[key] = (float(value[0]), float(value[1]))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            for lo_end, hi_end in ((".lo", ".hi"), ("_min", "_max")):
                if key.endswith(lo_end) and len(key) > len(lo_end):
                    lows[key[: -len(lo_end)]] = float(value)
                elif key.endswith(hi_end) and len(key) > len(hi_end):
                    highs[key[: -len(hi_end)]] = float(value)
    for sig in lows.keys() | highs.keys():
        hi = highs.get(sig, math.inf)
        lo = lows.get(sig, -hi)
        if math.isfinite(lo) and math.isfinite(hi) and lo < hi:
            out.setdefault(sig, (lo, hi))
    return out


def physical_windows(windows: Mapping[str, Window], widen: float = 0.5) -> dict[str, Window]:
    """A rating's windows widened by `widen` of their span on each side: the envelope a model's
    outputs leave only when it has diverged, not when it is loaded hard."""
    out = {}
    for name, (lo, hi) in windows.items():
        span = hi - lo
        out[name] = (lo - widen * span, hi + widen * span)
    return out


def output_envelope(prototype: Any, outputs: Sequence[str]) -> dict[str, Window]:
    """The prototype's physical envelope of its outputs: its rating's windows, widened."""
    windows = rating_windows(prototype.limits)
    return physical_windows({n: w for n, w in windows.items() if n in outputs})


Violation = tuple[str, float, Window | None]
"""A signal that failed its check: its name, its value, its window (None: no window, not finite)."""


def violation(
    values: Mapping[str, float],
    windows: Mapping[str, Window],
    names: Iterable[str] | None = None,
) -> Violation | None:
    """The first of `names` (default: every value given) that is not finite or lies outside its
    window; a name without a value is skipped, a value without a window only has to be finite.

    Every envelope check of the mesh is this one loop: the station's measurement, the
    coordinator's shadow outputs, the sim host's answers. Each says the reason its own way."""
    for name in values if names is None else names:
        v = values.get(name)
        if v is None:
            continue
        w = windows.get(name)
        if not math.isfinite(v):
            return name, v, w
        if w is not None and not w[0] <= v <= w[1]:
            return name, v, w
    return None


def worded(bad: Violation | None, not_finite: str, out: str) -> str | None:
    """A violation in a check's own words: `not_finite` or `out`, formatted with `name`, `v`
    and (for `out`) the window's `lo` and `hi`; None for no violation."""
    if bad is None:
        return None
    name, v, w = bad
    if w is None or not math.isfinite(v):
        return not_finite.format(name=name, v=v)
    return out.format(name=name, v=v, lo=w[0], hi=w[1])


def outside(signals: Mapping[str, float], windows: Mapping[str, Window]) -> str | None:
    """The first windowed signal outside its window (None when all are inside; NaN is
    outside)."""
    bad = violation(signals, windows, windows)
    return None if bad is None else bad[0]
