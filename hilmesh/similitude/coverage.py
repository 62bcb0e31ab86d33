"""Does the hardware's map cover what the scaling asks of it? Checked before a run.

A rating's `maps` are the input ranges its curves are defined over (a motor's speed range, an
engine's). The scaling asks the hardware for the prototype's range times the input gain (the
prototype's maps, else its limits), held inside the hardware's window when there is one. Where
that reaches beyond the hardware's map, the model would be read outside its data: the run is
refused with one line, rather than predicted from a curve held flat or extrapolated. Pure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from hilmesh.errors import ConfigError
from hilmesh.similitude.envelope import rating_windows
from hilmesh.similitude.law import ScalingLaw

Window = tuple[float, float]
_RPM = 30.0 / math.pi


def asked(law: ScalingLaw, signal: str, window: Mapping[str, Window] | None) -> Window | None:
    """The range of `signal` the run asks of the hardware (None: unbounded on both counts)."""
    proto = law.prototype.maps.get(signal) or rating_windows(law.prototype.limits).get(signal)
    lo, hi = -math.inf, math.inf
    if proto is not None:
        g = float(law.input_gains[signal])
        lo, hi = sorted((proto[0] * g, proto[1] * g))
    w = (window or {}).get(signal)
    if w is not None:
        lo, hi = max(lo, w[0]), min(hi, w[1])
    return None if (lo, hi) == (-math.inf, math.inf) else (lo, hi)


def uncovered(law: ScalingLaw, window: Mapping[str, Window] | None) -> str | None:
    """What the hardware's map falls short of (None: it covers the run)."""
    for signal, (m_lo, m_hi) in law.hardware.maps.items():
        if signal not in law.input_gains:
            continue
        need = asked(law, signal, window)
        lo, hi = need if need is not None else (-math.inf, math.inf)
        slack = 1e-9 * max(abs(m_lo), abs(m_hi), 1e-300)
        if lo >= m_lo - slack and hi <= m_hi + slack:
            continue
        unit = law.spec.variable(signal).unit
        w = (window or {}).get(signal)
        held = f"within the window {_range(w, unit)}" if w is not None else "with no window"
        return (
            f"{signal} {_range((lo, hi), unit)} asked of it (the range of "
            f"prototype {law.prototype.name} x{float(law.input_gains[signal]):.4g}, {held}) "
            f"is beyond its map's range {_range((m_lo, m_hi), unit)}; narrow the window "
            f"(--limit or the station's limits) to the map, or give a rating whose map covers it"
        )
    return None


def check_coverage(law: ScalingLaw, window: Mapping[str, Window] | None) -> None:
    """Refuse (ConfigError, one line) a run the hardware's map does not cover."""
    line = uncovered(law, window)
    if line is not None:
        raise ConfigError(f"rating {law.hardware.name}", line)


def _range(w: Window, unit: str) -> str:
    text = f"{w[0]:.6g}..{w[1]:.6g} {unit}"
    if unit == "rad/s":
        text += f" ({w[0] * _RPM:.5g}..{w[1] * _RPM:.5g} rpm)"
    return text
