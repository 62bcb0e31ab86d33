"""The rig's references checked against the libraries: each station and binding against its
kind's spec and ratings (signals, units, states, tunables), then the vehicle and the cycle.

Apart from loading (`hilmesh.rig.file`), which checks what the file alone can say: these need
the component registry, the presets and the cycles.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.rig.tunables import binding_catalogue, check_declared, station_catalogue

if TYPE_CHECKING:
    from hilmesh.rig.entries import BindingConfig, StationConfig
    from hilmesh.rig.file import Rig


def check(rig: Rig) -> None:
    """Check the rig's references against the libraries: component kinds, ratings, signal and
    state names, the vehicle and the cycle. One ConfigError naming the entry on the first miss.

    Each station, then each binding, is checked against its kind's spec and its ratings; the
    vehicle and the cycle last."""
    from hilmesh.errors import HilmeshError
    from hilmesh.vehicle.cycles import load_cycle
    from hilmesh.vehicle.presets import load_vehicle

    for s in rig.stations.values():
        _check_station(s, rig.path)
    for b in rig.bindings.values():
        _check_binding(b, rig.path)
    for load, name, at in (
        (load_vehicle, rig.vehicle, "rig.vehicle"),
        (load_cycle, rig.cycle, "rig.cycle"),
    ):
        try:
            load(name)
        except HilmeshError as exc:
            raise ConfigError(rig.path, str(exc), at) from None


def _spec_of(kind: str, where: str, at: str) -> Any:
    from hilmesh.components import registry

    if kind not in registry.kinds():
        raise ConfigError(
            where, f"unknown component {kind!r} (kinds: {', '.join(registry.kinds())})", at
        )
    return registry.spec(kind)


def _rating_of(name: str, component: str, where: str, at: str) -> Any:
    from hilmesh.components import registry
    from hilmesh.errors import HilmeshError

    try:
        return registry.rating(name, component)
    except HilmeshError as exc:
        raise ConfigError(where, str(exc), at) from None


def _check_station(s: StationConfig, where: str) -> None:
    """A station's limits name signals of its kind in their units; its tunables and rating exist."""

    spec = _spec_of(s.component, where, f"stations.{s.name}.component")
    signals = set(spec.inputs) | set(spec.outputs)
    for sig in (*s.limits, *s.rate_limits):
        if sig not in signals:
            raise ConfigError(
                where,
                f"unknown signal {sig!r} of a {s.component} (signals: "
                f"{', '.join(sorted(signals))})",
                f"stations.{s.name}",
            )
    _check_units(spec, s.units, where, f"stations.{s.name}")
    units = {v.name: v.unit for v in spec.variables if v.role in ("input", "output")}
    known = station_catalogue(units, spec.inputs)
    check_declared(s.tunable, known, where, f"stations.{s.name}.tunable")
    if s.rating is not None:
        _rating_of(s.rating, s.component, where, f"stations.{s.name}.rating")


def _check_binding(b: BindingConfig, where: str) -> None:
    """A binding's prototype is a rating of its kind; its limits, model outputs, tunables and
    initial states name what its kind has."""

    at = f"bindings.{b.name}"
    spec = _spec_of(b.component, where, f"{at}.component")
    proto = _rating_of(b.prototype, b.component, where, f"{at}.prototype")
    for sig in b.limits:
        if sig not in spec.inputs:
            raise ConfigError(
                where,
                f"not an input of a {b.component} (inputs: {', '.join(spec.inputs)})",
                f"{at}.limits.{sig}",
            )
    _check_units(spec, b.units, where, at)
    for sig in b.from_model:
        if sig not in spec.outputs:
            raise ConfigError(
                where,
                f"not an output of a {b.component} (outputs: {', '.join(spec.outputs)})",
                f"{at}.from_model",
            )
    check_declared(b.tunable, binding_catalogue(spec, proto), where, f"{at}.tunable")
    states = set(spec.names("state"))
    for name in b.initial:
        if name not in states:
            raise ConfigError(
                where,
                f"unknown state {name!r} of a {b.component} (states: "
                f"{', '.join(sorted(states)) or 'none'})",
                f"{at}.initial",
            )


def _check_units(spec: Any, units: Mapping[str, str], where: str, at: str) -> None:
    """Each unit given for a limit has the dimension of its signal (per second for a rate)."""
    from hilmesh.similitude.units import UnitError, format_dimension, parse_quantity

    for entry, text in units.items():
        table, sig = entry.split(".", 1)
        if sig not in {v.name for v in spec.variables}:
            continue  # reported as an unknown signal
        var = spec.variable(sig)
        want = tuple(var.dimension)
        if table == "rate_limits":
            want = tuple(e - (1 if i == 2 else 0) for i, e in enumerate(want))
        try:
            _, got = parse_quantity(text)
        except UnitError as exc:
            raise ConfigError(where, str(exc), f"{at}.{entry}") from None
        if tuple(got) != want:
            unit = f"{var.unit}/s" if table == "rate_limits" else var.unit
            raise ConfigError(
                where,
                f"{text!r} is {format_dimension(got)}, but {sig} is in {unit} "
                f"({format_dimension(want)})",
                f"{at}.{entry}",
            )
