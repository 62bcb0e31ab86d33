"""The entries of a rig file, each read and checked on its own: stations, bindings, processes,
and the values they hold (names, flags, quantities with units).

`hilmesh.rig` assembles them into a Rig; everything here is pure (no mesh, no files).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, cast

from hilmesh.configfile.check import (
    choice,
    flag,
    integer,
    name_of,
    only,
    quantity,
    string,
    strings,
    table,
)
from hilmesh.errors import ConfigError

TransferMethod = Literal["offset", "crossfade"]
Align = Literal["rest", "none"]


@dataclass(frozen=True)
class StationConfig:
    """A station of the rig: its component kind, driver URL and safe envelope (hardware, SI)."""

    name: str
    component: str
    driver: str
    rating: str | None = None
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    rate_limits: Mapping[str, float] = field(default_factory=dict)
    miss_limit: int = 5
    cmd_timeout: float = 2.0
    units: Mapping[str, str] = field(default_factory=dict)  # "limits.I" -> the unit text given
    # The instrument simulators `hilmesh up` starts beside the station, by name, in order:
    # (name, program, arguments); program is "instrument-sim" or "modbus-sim".
    simulators: tuple[tuple[str, str, tuple[str, ...]], ...] = ()
    tunable: tuple[str, ...] = ()  # own limits that may change running (stations.daemon.tunables)

    @property
    def needs_simulator(self) -> bool:
        """The driver URL has a `{pty}`, `{port}`, ... that a simulator fills in."""
        return "{" in self.driver


@dataclass(frozen=True)
class BindingConfig:
    """One component of the vehicle bound to a station (or, without one, to its model)."""

    name: str
    component: str
    prototype: str
    station: str | None = None
    initial: Mapping[str, float] = field(default_factory=dict)
    transfer_method: TransferMethod = "offset"
    T_b: float = 0.5
    auto_return: bool = False
    return_hold: float = 1.0  # a communication fault clears after the station answers this long
    online: bool = True
    compensate: bool = False  # real time across sites: answer each step from a prediction
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # prototype inputs
    units: Mapping[str, str] = field(default_factory=dict)
    from_model: tuple[str, ...] = ()  # outputs the hardware does not measure (the shadow's)
    align: Align = "rest"  # on line: the shadow's state from the rest measurement, or kept
    tunable: tuple[str, ...] = ()  # what may change while running (hilmesh.coordinator.tunables)


def _entry(section: str, name: str, data: Any, where: str, allowed: set[str]) -> str:
    """Check one `[section.name]` table: a valid name, a table, only the allowed entries.
    Returns where it stands (`section.name`) for the messages about its values."""
    at = f"{section}.{name}"
    name_of(name, where, at)
    if not isinstance(data, Mapping):
        raise ConfigError(where, "must be a table", at)
    only(data, allowed, where, at)
    return at


def station_entry(name: str, data: Any, where: str) -> StationConfig:
    at = _entry(
        "stations",
        name,
        data,
        where,
        {
            "component",
            "driver",
            "rating",
            "limits",
            "rate_limits",
            "miss_limit",
            "cmd_timeout",
            "simulator",
            "tunable",
        },
    )
    component = string(data.get("component"), where, f"{at}.component")
    driver = string(data.get("driver"), where, f"{at}.driver")
    if "://" not in driver:
        raise ConfigError(
            where,
            f"driver must be a URL like sim://battery?rating=NAME, got {driver!r}",
            f"{at}.driver",
        )
    rating = data.get("rating")
    if rating is not None:
        rating = string(rating, where, f"{at}.rating")
    units: dict[str, str] = {}
    limits = _windows(data.get("limits", {}), where, f"{at}.limits", units)
    rate_limits: dict[str, float] = {}
    raw_rates = data.get("rate_limits", {})
    if not isinstance(raw_rates, Mapping):
        raise ConfigError(where, "must be a table of signal = rate", f"{at}.rate_limits")
    for sig, val in raw_rates.items():
        r = quantity(val, None, where, f"{at}.rate_limits.{sig}")
        if isinstance(val, str):
            units[f"rate_limits.{sig}"] = val
        if r <= 0:
            raise ConfigError(where, "must be positive", f"{at}.rate_limits.{sig}")
        rate_limits[sig] = r
    miss_limit = integer(data.get("miss_limit", 5), where, f"{at}.miss_limit", lo=1)
    cmd_timeout = quantity(data.get("cmd_timeout", 2.0), "s", where, f"{at}.cmd_timeout")
    simulators = _simulators(data.get("simulator"), where, f"{at}.simulator")
    tunable = strings(data.get("tunable", []), where, f"{at}.tunable", "tunable names")
    return StationConfig(
        name=name,
        component=component,
        driver=driver,
        rating=rating,
        limits=limits,
        rate_limits=rate_limits,
        miss_limit=miss_limit,
        cmd_timeout=cmd_timeout,
        units=units,
        simulators=simulators,
        tunable=tuple(dict.fromkeys(tunable)),
    )


SIMULATORS = ("instrument-sim", "modbus-sim")


def _simulators(raw: Any, where: str, at: str) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    """`simulator = [args of instrument-sim]`, or `simulator = { NAME = ["instrument-sim" |
    "modbus-sim", args...], ... }` for several (a fuel-cell bench: its load and its Modbus
    side). The driver URL names what they open: `{pty}`, `{host}`, `{port}`, or
    `{NAME.port}` for a named one; a later simulator's arguments may name an earlier one's."""
    if raw is None:
        return ()
    if isinstance(raw, list):
        raw = {"": ["instrument-sim", *raw]}
    if not isinstance(raw, Mapping):
        raise ConfigError(where, "must be a list of instrument-sim arguments or a table", at)
    out = []
    for name, args in raw.items():
        if name:
            name_of(name, where, f"{at}.{name}")
        if not isinstance(args, list) or not args or not all(isinstance(a, str) for a in args):
            raise ConfigError(where, "must be a non-empty list of strings", f"{at}.{name}")
        if args[0] not in SIMULATORS:
            raise ConfigError(
                where,
                f"starts with {args[0]!r}; a simulator is one of {', '.join(SIMULATORS)}",
                f"{at}.{name}",
            )
        out.append((name, args[0], tuple(args[1:])))
    return tuple(out)


def _windows(
    raw: Any, where: str, at: str, units: dict[str, str]
) -> dict[str, tuple[float, float]]:
    """`{signal = ["lo unit", "hi unit"]}` in SI; the unit texts are kept to check them
    against the signals' dimensions once the component is known."""
    if not isinstance(raw, Mapping):
        raise ConfigError(where, "must be a table of signal = [lo, hi]", at)
    out: dict[str, tuple[float, float]] = {}
    for sig, pair in raw.items():
        lat = f"{at}.{sig}"
        if not isinstance(pair, list) or len(pair) != 2:
            raise ConfigError(where, "must be a pair [lo, hi]", lat)
        lo = quantity(pair[0], None, where, lat)
        hi = quantity(pair[1], None, where, lat)
        if not lo < hi:
            raise ConfigError(where, f"low {lo} must be below high {hi}", lat)
        for end in pair:
            if isinstance(end, str):
                units[f"{at.rsplit('.', 1)[-1]}.{sig}"] = end
        out[sig] = (lo, hi)
    return out


NODE_KINDS = ("coordinator", "simhost", "recorder", "view")


def processes_entry(
    raw: Mapping[str, Any], stations: Mapping[str, Any], record: bool, where: str
) -> dict[str, tuple[str, ...]]:
    """`[processes] name = ["simhost", "coordinator", "station:cycler", ...]`: which nodes
    share a process. Unknown nodes, or a node placed twice, are refused at load."""
    known = {*NODE_KINDS, *(f"station:{s}" for s in stations)}
    if not record:
        known.discard("recorder")
    seen: dict[str, str] = {}
    out: dict[str, tuple[str, ...]] = {}
    for name, group in raw.items():
        at = f"processes.{name}"
        name_of(name, where, at)
        if not strings(group, where, at, "node names"):
            raise ConfigError(where, "must be a non-empty list of node names", at)
        for node in group:
            if node not in known:
                raise ConfigError(
                    where, f"unknown node {node!r} (nodes: {', '.join(sorted(known))})", at
                )
            if node in seen:
                raise ConfigError(
                    where, f"node {node!r} is placed twice (also in {seen[node]})", at
                )
            seen[node] = name
        out[name] = tuple(group)
    return out


def binding_entry(name: str, data: Any, where: str) -> BindingConfig:
    at = _entry(
        "bindings",
        name,
        data,
        where,
        {
            "component",
            "prototype",
            "station",
            "initial",
            "transfer",
            "auto_return",
            "return_hold",
            "online",
            "compensate",
            "limits",
            "from_model",
            "align",
            "tunable",
        },
    )
    component = string(data.get("component"), where, f"{at}.component")
    prototype = string(data.get("prototype"), where, f"{at}.prototype")
    station = data.get("station")
    if station is not None:
        station = name_of(station, where, f"{at}.station")
    initial: dict[str, float] = {}
    for key, val in table(data, "initial", where, at=at).items():
        initial[key] = quantity(val, None, where, f"{at}.initial.{key}")
    transfer = table(data, "transfer", where, at=at)
    only(transfer, {"method", "T_b"}, where, f"{at}.transfer")
    method = choice(
        transfer.get("method", "offset"), ("offset", "crossfade"), where, f"{at}.transfer.method"
    )
    t_b = quantity(transfer.get("T_b", 0.5), "s", where, f"{at}.transfer.T_b")
    if t_b < 0:
        raise ConfigError(where, "must not be negative", f"{at}.transfer.T_b")
    units: dict[str, str] = {}
    limits = _windows(data.get("limits", {}), where, f"{at}.limits", units)
    from_model = strings(data.get("from_model", []), where, f"{at}.from_model", "output names")
    tunable = strings(data.get("tunable", []), where, f"{at}.tunable", "tunable names")
    align = choice(data.get("align", "rest"), ("rest", "none"), where, f"{at}.align")
    hold = quantity(data.get("return_hold", "1 s"), "s", where, f"{at}.return_hold")
    if not 0 <= hold <= 3600:
        raise ConfigError(
            where, f"must be between 0 and 3600 s, got {hold:g} s", f"{at}.return_hold"
        )
    return BindingConfig(
        name=name,
        component=component,
        align=cast(Align, align),
        prototype=prototype,
        limits=limits,
        units=units,
        from_model=tuple(from_model),
        tunable=tuple(dict.fromkeys(tunable)),
        station=station,
        initial=initial,
        transfer_method=cast(TransferMethod, method),
        T_b=t_b,
        auto_return=flag(data.get("auto_return", False), where, f"{at}.auto_return"),
        return_hold=hold,
        compensate=flag(data.get("compensate", False), where, f"{at}.compensate"),
        online=flag(data.get("online", True), where, f"{at}.online"),
    )
