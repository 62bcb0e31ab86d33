"""A station's plan: everything it needs resolved from the rig before anything is opened.

`plan()` is pure resolution (no I/O): the driver is built, not opened; its `configure()` and
`min_step()` run here, so a driver that lacks a limit or cannot keep the rig's step refuses
at start with one line instead of faulting at step 100. The plan also fixes the station's own
clock: its hardware step dt_H, which its rate limits and command checks use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hilmesh.components import registry
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.rig import Rig, StationConfig
from hilmesh.similitude.envelope import rating_windows
from hilmesh.similitude.law import ScalingLaw
from hilmesh.similitude.spec import Rating, Spec
from hilmesh.stations.daemon import tunables
from hilmesh.stations.daemon.limits import Envelope, limit_signals, merge
from hilmesh.stations.drivers import Driver, driver_for_url


@dataclass(frozen=True)
class Plan:
    """Everything a station needs, checked before anything is opened.

    `step` is the station's hardware step dt_H (s): the rig's step times `time_factor`, the
    time factor of the binding that uses the station when the rig scales time (else 1).
    """

    config: StationConfig
    spec: Spec
    rating: Rating
    driver: Driver
    driver_url: str
    envelope: Envelope
    step: float
    time_factor: float = 1.0


def plan(rig: Rig, name: str, driver_url: str | None = None) -> Plan:
    """Resolve station `name` of a rig: driver, rating, spec, envelope; ConfigError if broken."""
    cfg = rig.stations.get(name)
    if cfg is None:
        known = ", ".join(sorted(rig.stations)) or "none"
        raise ConfigError(rig.path, f"no such station (stations: {known})", f"stations.{name}")
    at = f"stations.{name}"
    spec = registry.spec(cfg.component)
    url = driver_url or cfg.driver
    driver = driver_for_url(url)
    drv_component = driver.component
    if drv_component is not None and drv_component != cfg.component:
        raise ConfigError(
            rig.path,
            f"driver {url!r} simulates a {drv_component}, the station is a {cfg.component}",
            f"{at}.driver",
        )
    drv_rating = driver.rating
    if cfg.rating is not None:
        rating = registry.rating(cfg.rating, kind=cfg.component)
        if drv_rating is not None and drv_rating.name != rating.name:
            raise ConfigError(
                rig.path,
                f"rating {rating.name!r} disagrees with the driver's {drv_rating.name!r}",
                f"{at}.rating",
            )
    elif drv_rating is not None:
        rating = drv_rating
    else:
        raise ConfigError(rig.path, "no rating: set rating = NAME for this driver", f"{at}.rating")
    unknown = limit_signals(cfg.limits, spec.inputs, spec.outputs)
    if unknown:
        raise ConfigError(
            rig.path,
            f"unknown signal(s) {', '.join(unknown)} (signals: "
            f"{', '.join(spec.inputs + spec.outputs)})",
            f"{at}.limits",
        )
    unknown = limit_signals(cfg.rate_limits, spec.inputs, ())
    if unknown:
        raise ConfigError(
            rig.path,
            f"not an input: {', '.join(unknown)} (inputs: {', '.join(spec.inputs)})",
            f"{at}.rate_limits",
        )
    if not cfg.cmd_timeout > 0:
        raise ConfigError(rig.path, "must be positive", f"{at}.cmd_timeout")
    signal_units = {v.name: v.unit for v in spec.variables if v.role in ("input", "output")}
    own = tunables.catalogue(signal_units, spec.inputs)
    tunables.check_declared(cfg.tunable, own, rig.path, f"{at}.tunable")
    signals = set(spec.inputs) | set(spec.outputs)
    from_rating = {s: w for s, w in rating_windows(rating.limits).items() if s in signals}
    envelope = Envelope(merge(cfg.limits, from_rating), dict(cfg.rate_limits))
    factor = time_factor(rig, name, spec, rating)
    step = rig.step * factor
    _configure(rig, at, driver, url, envelope, rating)
    _check_min_step(rig, driver, url, step, factor)
    return Plan(cfg, spec, rating, driver, url, envelope, step, factor)


def time_factor(rig: Rig, name: str, spec: Spec, rating: Rating) -> float:
    """Hardware time per prototype time for station `name`: the ScalingLaw's time factor of
    the binding that uses it when the rig scales time, else 1."""
    if not rig.time_scaling:
        return 1.0
    users = [b for b in rig.bindings.values() if b.station == name]
    if not users:
        return 1.0
    factors = {
        ScalingLaw(spec, registry.rating(b.prototype, kind=b.component), rating).time_factor
        for b in users
    }
    if len(factors) > 1:
        raise ConfigError(
            rig.path,
            f"bindings {', '.join(b.name for b in users)} share station {name} with different "
            "time factors; one station keeps one clock",
            f"stations.{name}",
        )
    factor = float(factors.pop())
    if not (math.isfinite(factor) and factor > 0):
        raise ConfigError(rig.path, f"time factor {factor!r} is not positive", f"stations.{name}")
    return factor


def _configure(
    rig: Rig, at: str, driver: Driver, url: str, envelope: Envelope, rating: Rating
) -> None:
    """Hand the driver the station's windows and rating; what it still lacks is a refusal."""
    try:
        driver.configure(dict(envelope.limits), rating)
    except ConfigError:
        raise
    except HilmeshError as exc:
        raise ConfigError(rig.path, f"driver {url!r}: {exc}", f"{at}.driver") from None


def _check_min_step(rig: Rig, driver: Driver, url: str, step: float, factor: float) -> None:
    need = driver.min_step()
    if need is None or not (isinstance(need, int | float) and math.isfinite(need) and need > 0):
        return
    if need <= step * (1.0 + 1e-9):
        return
    hw = f" ({step * 1e3:.4g} ms in hardware time)" if factor != 1.0 else ""
    raise ConfigError(
        rig.path,
        f"driver {url!r} needs {need * 1e3:.4g} ms per step, the rig's step is "
        f"{rig.step * 1e3:.4g} ms{hw}: the highest rate it can keep is {1.0 / need:.4g} Hz "
        "(lengthen the step or shorten the driver's spacing)",
        "rig.step",
    )
