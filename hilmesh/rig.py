"""Rig: one TOML file naming the stations, bindings, ratings, step, cycle and sync mode.

Every daemon of a run reads the same rig file. Loading checks everything that can be checked
without the mesh (names, units, ranges, references between sections) so a broken rig fails at
start with one line naming the file and the entry, never mid-run.
"""

from __future__ import annotations

import functools
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hilmesh.errors import ConfigError

SyncMode = Literal["lockstep", "realtime"]
TransferMethod = Literal["offset", "crossfade"]
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")
DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)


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
    online: bool = True
    compensate: bool = False  # real time across sites: answer each step from a prediction
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # prototype inputs
    units: Mapping[str, str] = field(default_factory=dict)
    from_model: tuple[str, ...] = ()  # outputs the hardware does not measure (the shadow's)


@dataclass(frozen=True)
class Rig:
    """A whole run: who takes part, how they are bound, how time advances."""

    name: str
    path: str
    text: str
    step: float = 0.01
    sync: SyncMode = "lockstep"
    time_scaling: bool = False
    cycle: str = "us06"
    vehicle: str = "insight"
    duration: float | None = None
    start: float = 0.0
    connect: tuple[str, ...] = DEFAULT_CONNECT
    lease_ms: int | None = None
    mode: str = "client"  # "peer": daemons also talk directly (one trusted lab, fewer hops)
    listen: tuple[str, ...] = ()
    stations: Mapping[str, StationConfig] = field(default_factory=dict)
    bindings: Mapping[str, BindingConfig] = field(default_factory=dict)
    record: bool = True
    out_dir: str = "hilmesh-out"
    processes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict)

    def nodes(self) -> tuple[str, ...]:
        """Every node of the rig: its stations, the coordinator, the recorder, the sim host."""
        out = [f"station:{name}" for name in self.stations]
        out += ["coordinator", *(["recorder"] if self.record else []), "simhost"]
        return (*out, *(n for group in self.processes.values() for n in group if n == "view"))

    def layout(self) -> dict[str, tuple[str, ...]]:
        """Process name -> the nodes it runs; nodes `[processes]` does not place run alone."""
        placed = {n for group in self.processes.values() for n in group}
        out = {name: tuple(group) for name, group in self.processes.items()}
        for node in self.nodes():
            if node not in placed:
                out[node.replace(":", "-")] = (node,)
        return out

    def session_args(self) -> dict[str, Any]:
        """Keyword arguments of `hilmesh.mesh.config.session_config` for a daemon of this rig.

        Client mode (the default) sends everything through the router, which enforces access
        control; peer mode lets daemons connect to each other directly (each listens on a free
        port of `listen`), which halves the hops of a step but bypasses the router's access
        control, so it is for one trusted lab."""
        args: dict[str, Any] = {
            "mode": self.mode,
            "connect": self.connect,
            "lease_ms": self.lease_ms,
        }
        if self.mode == "peer":
            args["listen"] = self.listen or ("tcp/127.0.0.1:0",)
        return args

    def station_of(self, binding: str) -> StationConfig | None:
        b = self.bindings[binding]
        return self.stations[b.station] if b.station else None


def load_rig(path: str | Path, connect: tuple[str, ...] | None = None) -> Rig:
    """Read and check a rig file; `connect` overrides the rig's router endpoints."""
    p = Path(path)
    where = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(where, f"cannot read rig file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(where, f"not valid TOML ({exc})") from None
    rig = rig_from_dict(data, where, text)
    if connect:
        rig = _replace(rig, connect=tuple(connect))
    return rig


def rig_from_dict(data: Mapping[str, Any], where: str, text: str = "") -> Rig:
    """Build a Rig from parsed TOML, checking every entry."""
    _only(data, {"rig", "mesh", "stations", "bindings", "record", "processes"}, where, "")
    head = _table(data, "rig", where, required=True)
    _only(
        head,
        {"name", "step", "sync", "time_scaling", "cycle", "vehicle", "duration", "start"},
        where,
        "rig",
    )
    name = _name(head.get("name"), where, "rig.name")
    step = _quantity(head.get("step", 0.01), "s", where, "rig.step")
    if not 1e-5 <= step <= 10.0:
        raise ConfigError(where, f"must be between 10 us and 10 s, got {step} s", "rig.step")
    sync = head.get("sync", "lockstep")
    if sync not in ("lockstep", "realtime"):
        raise ConfigError(where, f"must be 'lockstep' or 'realtime', got {sync!r}", "rig.sync")
    time_scaling = _bool(head.get("time_scaling", False), where, "rig.time_scaling")
    cycle = _str(head.get("cycle", "us06"), where, "rig.cycle")
    vehicle = _str(head.get("vehicle", "insight"), where, "rig.vehicle")
    duration = None
    if "duration" in head:
        duration = _quantity(head["duration"], "s", where, "rig.duration")
        if duration <= 0:
            raise ConfigError(where, "must be positive", "rig.duration")

    start = _quantity(head.get("start", 0.0), "s", where, "rig.start")
    if start < 0:
        raise ConfigError(where, "must not be negative", "rig.start")

    mesh = _table(data, "mesh", where)
    _only(mesh, {"connect", "lease", "mode", "listen"}, where, "mesh")
    mode = mesh.get("mode", "client")
    if mode not in ("client", "peer"):
        raise ConfigError(where, f"must be 'client' or 'peer', got {mode!r}", "mesh.mode")
    listen_raw = mesh.get("listen", [])
    if isinstance(listen_raw, str):
        listen_raw = [listen_raw]
    if not isinstance(listen_raw, list) or not all(isinstance(c, str) for c in listen_raw):
        raise ConfigError(where, "must be a list of endpoint strings", "mesh.listen")
    connect_raw = mesh.get("connect", list(DEFAULT_CONNECT))
    if isinstance(connect_raw, str):
        connect_raw = [connect_raw]
    if not isinstance(connect_raw, list) or not all(isinstance(c, str) for c in connect_raw):
        raise ConfigError(where, "must be a list of endpoint strings", "mesh.connect")
    lease_ms = None
    if "lease" in mesh:
        lease_ms = round(_quantity(mesh["lease"], "s", where, "mesh.lease") * 1000)

    stations: dict[str, StationConfig] = {}
    for sname, sdata in _table(data, "stations", where).items():
        stations[sname] = _station(sname, sdata, where)
    bindings: dict[str, BindingConfig] = {}
    for bname, bdata in _table(data, "bindings", where).items():
        b = _binding(bname, bdata, where)
        if b.station is not None:
            if b.station not in stations:
                known = ", ".join(sorted(stations)) or "none"
                raise ConfigError(
                    where,
                    f"unknown station {b.station!r} (stations: {known})",
                    f"bindings.{bname}.station",
                )
            if stations[b.station].component != b.component:
                raise ConfigError(
                    where,
                    f"station {b.station!r} is a {stations[b.station].component}, "
                    f"binding is a {b.component}",
                    f"bindings.{bname}.station",
                )
        bindings[bname] = b
    used = [b.station for b in bindings.values() if b.station]
    for s in used:
        if used.count(s) > 1:
            raise ConfigError(where, f"station {s!r} is bound twice", "bindings")

    rec = _table(data, "record", where)
    _only(rec, {"enabled", "out_dir"}, where, "record")
    record = _bool(rec.get("enabled", True), where, "record.enabled")
    processes = _processes(_table(data, "processes", where), stations, record, where)
    return Rig(
        name=name,
        path=where,
        text=text,
        step=step,
        sync=sync,
        time_scaling=time_scaling,
        cycle=cycle,
        vehicle=vehicle,
        duration=duration,
        start=start,
        connect=tuple(connect_raw),
        lease_ms=lease_ms,
        mode=mode,
        listen=tuple(listen_raw),
        stations=stations,
        bindings=bindings,
        record=record,
        out_dir=_str(rec.get("out_dir", "hilmesh-out"), where, "record.out_dir"),
        processes=processes,
        raw=dict(data),
    )


def _station(name: str, data: Any, where: str) -> StationConfig:
    at = f"stations.{name}"
    _name(name, where, at)
    if not isinstance(data, Mapping):
        raise ConfigError(where, "must be a table", at)
    _only(
        data,
        {
            "component",
            "driver",
            "rating",
            "limits",
            "rate_limits",
            "miss_limit",
            "cmd_timeout",
            "simulator",
        },
        where,
        at,
    )
    component = _str(data.get("component"), where, f"{at}.component")
    driver = _str(data.get("driver"), where, f"{at}.driver")
    if "://" not in driver:
        raise ConfigError(
            where,
            f"driver must be a URL like sim://battery?rating=NAME, got {driver!r}",
            f"{at}.driver",
        )
    rating = data.get("rating")
    if rating is not None:
        rating = _str(rating, where, f"{at}.rating")
    units: dict[str, str] = {}
    limits = _windows(data.get("limits", {}), where, f"{at}.limits", units)
    rate_limits: dict[str, float] = {}
    raw_rates = data.get("rate_limits", {})
    if not isinstance(raw_rates, Mapping):
        raise ConfigError(where, "must be a table of signal = rate", f"{at}.rate_limits")
    for sig, val in raw_rates.items():
        r = _quantity(val, None, where, f"{at}.rate_limits.{sig}")
        if isinstance(val, str):
            units[f"rate_limits.{sig}"] = val
        if r <= 0:
            raise ConfigError(where, "must be positive", f"{at}.rate_limits.{sig}")
        rate_limits[sig] = r
    miss_limit = data.get("miss_limit", 5)
    if not isinstance(miss_limit, int) or isinstance(miss_limit, bool) or miss_limit < 1:
        raise ConfigError(where, "must be a whole number >= 1", f"{at}.miss_limit")
    cmd_timeout = _quantity(data.get("cmd_timeout", 2.0), "s", where, f"{at}.cmd_timeout")
    simulators = _simulators(data.get("simulator"), where, f"{at}.simulator")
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
            _name(name, where, f"{at}.{name}")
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
        lo = _quantity(pair[0], None, where, lat)
        hi = _quantity(pair[1], None, where, lat)
        if not lo < hi:
            raise ConfigError(where, f"low {lo} must be below high {hi}", lat)
        for end in pair:
            if isinstance(end, str):
                units[f"{at.rsplit('.', 1)[-1]}.{sig}"] = end
        out[sig] = (lo, hi)
    return out


NODE_KINDS = ("coordinator", "simhost", "recorder", "view")


def _processes(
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
        _name(name, where, at)
        if not isinstance(group, list) or not group or not all(isinstance(n, str) for n in group):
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


def _binding(name: str, data: Any, where: str) -> BindingConfig:
    at = f"bindings.{name}"
    _name(name, where, at)
    if not isinstance(data, Mapping):
        raise ConfigError(where, "must be a table", at)
    _only(
        data,
        {
            "component",
            "prototype",
            "station",
            "initial",
            "transfer",
            "auto_return",
            "online",
            "compensate",
            "limits",
            "from_model",
        },
        where,
        at,
    )
    component = _str(data.get("component"), where, f"{at}.component")
    prototype = _str(data.get("prototype"), where, f"{at}.prototype")
    station = data.get("station")
    if station is not None:
        station = _name(station, where, f"{at}.station")
    initial: dict[str, float] = {}
    raw_init = data.get("initial", {})
    if not isinstance(raw_init, Mapping):
        raise ConfigError(where, "must be a table", f"{at}.initial")
    for key, val in raw_init.items():
        initial[key] = _quantity(val, None, where, f"{at}.initial.{key}")
    transfer = data.get("transfer", {})
    if not isinstance(transfer, Mapping):
        raise ConfigError(where, "must be a table", f"{at}.transfer")
    _only(transfer, {"method", "T_b"}, where, f"{at}.transfer")
    method = transfer.get("method", "offset")
    if method not in ("offset", "crossfade"):
        raise ConfigError(
            where, f"must be 'offset' or 'crossfade', got {method!r}", f"{at}.transfer.method"
        )
    t_b = _quantity(transfer.get("T_b", 0.5), "s", where, f"{at}.transfer.T_b")
    if t_b < 0:
        raise ConfigError(where, "must not be negative", f"{at}.transfer.T_b")
    units: dict[str, str] = {}
    limits = _windows(data.get("limits", {}), where, f"{at}.limits", units)
    from_model = data.get("from_model", [])
    if not isinstance(from_model, list) or not all(isinstance(n, str) for n in from_model):
        raise ConfigError(where, "must be a list of output names", f"{at}.from_model")
    return BindingConfig(
        name=name,
        component=component,
        prototype=prototype,
        limits=limits,
        units=units,
        from_model=tuple(from_model),
        station=station,
        initial=initial,
        transfer_method=method,
        T_b=t_b,
        auto_return=_bool(data.get("auto_return", False), where, f"{at}.auto_return"),
        compensate=_bool(data.get("compensate", False), where, f"{at}.compensate"),
        online=_bool(data.get("online", True), where, f"{at}.online"),
    )


def _replace(rig: Rig, **changes: Any) -> Rig:
    from dataclasses import replace

    return replace(rig, **changes)


def _only(data: Mapping[str, Any], allowed: set[str], where: str, at: str) -> None:
    for key in data:
        if key not in allowed:
            prefix = f"{at}." if at else ""
            raise ConfigError(
                where, f"unknown entry (allowed: {', '.join(sorted(allowed))})", prefix + key
            )


def _table(data: Mapping[str, Any], key: str, where: str, required: bool = False) -> Mapping:
    if key not in data:
        if required:
            raise ConfigError(where, "missing section", f"[{key}]")
        return {}
    value = data[key]
    if not isinstance(value, Mapping):
        raise ConfigError(where, "must be a table", key)
    return value


def _name(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise ConfigError(
            where, f"must be a name of letters, digits, '-' or '_', got {value!r}", at
        )
    return value


def _str(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(where, "missing or not a string", at)
    return value


def _bool(value: Any, where: str, at: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(where, f"must be true or false, got {value!r}", at)
    return value


def _quantity(value: Any, unit: str | None, where: str, at: str) -> float:
    """A number (already SI) or a string with units, converted to SI base units."""
    if isinstance(value, bool):
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        number = _parse(value, unit, where, at)
    else:
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if not math.isfinite(number):
        raise ConfigError(where, "must be finite", at)
    return number


@functools.cache
def _registry() -> Any:
    import pint

    return pint.UnitRegistry()


def _parse(text: str, unit: str | None, where: str, at: str) -> float:
    import pint

    try:
        q = _registry().Quantity(text)
        if unit is not None:
            q = q.to(unit)
        return float(q.to_base_units().magnitude)
    except (pint.errors.PintError, ValueError, TypeError, AttributeError) as exc:
        expect = f" in {unit}" if unit else ""
        raise ConfigError(
            where, f"cannot read {text!r} as a quantity{expect} ({exc})", at
        ) from None


def check(rig: Rig) -> None:
    """Check the rig's references against the libraries: component kinds, ratings, signal and
    state names, the vehicle and the cycle. One ConfigError naming the entry on the first miss."""
    from hilmesh.components import registry
    from hilmesh.errors import HilmeshError
    from hilmesh.vehicle.cycles import load_cycle
    from hilmesh.vehicle.presets import load_vehicle

    where = rig.path

    def kind(name: str, at: str) -> Any:
        if name not in registry.kinds():
            raise ConfigError(
                where, f"unknown component {name!r} (kinds: {', '.join(registry.kinds())})", at
            )
        return registry.spec(name)

    def rating(name: str, component: str, at: str) -> None:
        try:
            registry.rating(name, component)
        except HilmeshError as exc:
            raise ConfigError(where, str(exc), at) from None

    for s in rig.stations.values():
        spec = kind(s.component, f"stations.{s.name}.component")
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
        if s.rating is not None:
            rating(s.rating, s.component, f"stations.{s.name}.rating")
    for b in rig.bindings.values():
        spec = kind(b.component, f"bindings.{b.name}.component")
        rating(b.prototype, b.component, f"bindings.{b.name}.prototype")
        for sig in b.limits:
            if sig not in spec.inputs:
                raise ConfigError(
                    where,
                    f"not an input of a {b.component} (inputs: {', '.join(spec.inputs)})",
                    f"bindings.{b.name}.limits.{sig}",
                )
        _check_units(spec, b.units, where, f"bindings.{b.name}")
        for sig in b.from_model:
            if sig not in spec.outputs:
                raise ConfigError(
                    where,
                    f"not an output of a {b.component} (outputs: {', '.join(spec.outputs)})",
                    f"bindings.{b.name}.from_model",
                )
        states = set(spec.names("state"))
        for name in b.initial:
            if name not in states:
                raise ConfigError(
                    where,
                    f"unknown state {name!r} of a {b.component} (states: "
                    f"{', '.join(sorted(states)) or 'none'})",
                    f"bindings.{b.name}.initial",
                )
    try:
        load_vehicle(rig.vehicle)
    except HilmeshError as exc:
        raise ConfigError(where, str(exc), "rig.vehicle") from None
    try:
        load_cycle(rig.cycle)
    except HilmeshError as exc:
        raise ConfigError(where, str(exc), "rig.cycle") from None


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
