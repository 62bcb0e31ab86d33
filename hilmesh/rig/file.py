"""Rig: one TOML file naming the stations, bindings, ratings, step, cycle and sync mode.

Every daemon of a run reads the same rig file. Loading checks everything that can be checked
without the mesh (names, units, ranges, references between sections) so a broken rig fails at
start with one line naming the file and the entry, never mid-run.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from hilmesh.configfile.check import flag, name_of, only, quantity, share, string, table
from hilmesh.errors import ConfigError
from hilmesh.mesh.vocab import MeshMode, one_of
from hilmesh.realtime.config import RealtimeConfig, realtime_entry
from hilmesh.rig.entries import (
    BindingConfig,
    StationConfig,
    TransferMethod,
    binding_entry,
    processes_entry,
    station_entry,
)
from hilmesh.rig.sites import Site, sites_entry
from hilmesh.rig.tunables import binding_catalogue, check_declared, station_catalogue

__all__ = [
    "DEFAULT_CONNECT",
    "BindingConfig",
    "Rig",
    "StationConfig",
    "TransferMethod",
    "check",
    "load_rig",
    "rig_from_dict",
]


class SyncMode(StrEnum):
    """How a rig's time advances: each step waits for every answer, or keeps the wall clock."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True)
class Rig:
    """A whole run: who takes part, how they are bound, how time advances."""

    name: str
    path: str
    text: str
    step: float = 0.01
    sync: SyncMode = SyncMode.LOCKSTEP
    time_scaling: bool = False
    cycle: str = "us06"
    vehicle: str = "insight"
    duration: float | None = None
    start: float = 0.0
    max_late: float | None = None  # the share of late steps a run may have (None: no bound)
    require_hardware: bool = False  # every bound binding on the hardware, from on line to end
    connect: tuple[str, ...] = DEFAULT_CONNECT
    lease_ms: int | None = None
    mode: MeshMode = MeshMode.CLIENT  # PEER: daemons also talk directly (one trusted lab)
    listen: tuple[str, ...] = ()
    stations: Mapping[str, StationConfig] = field(default_factory=dict)
    bindings: Mapping[str, BindingConfig] = field(default_factory=dict)
    record: bool = True
    out_dir: str = "hilmesh-out"
    processes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    raw: Mapping[str, Any] = field(default_factory=dict)
    sites: Mapping[str, Site] = field(default_factory=dict)  # [sites]: none, one router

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

    def station_groups(self) -> dict[str, tuple[str, ...]]:
        """Process name -> its stations, for every process of the layout that runs two or more:
        their commands and measurements travel together, one message a step (`group/<p>/*`)."""
        out: dict[str, tuple[str, ...]] = {}
        for process, nodes in self.layout().items():
            stations = tuple(n.split(":", 1)[1] for n in nodes if n.startswith("station:"))
            if len(stations) >= 2:
                out[process] = stations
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
        if self.mode is MeshMode.PEER:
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
    sections = {"rig", "mesh", "stations", "bindings", "record", "processes", "realtime", "sites"}
    only(data, sections, where, "")
    head = table(data, "rig", where, required=True)
    only(
        head,
        {
            "name",
            "step",
            "sync",
            "time_scaling",
            "cycle",
            "vehicle",
            "duration",
            "start",
            "max_late",
            "require_hardware",
        },
        where,
        "rig",
    )
    name = name_of(head.get("name"), where, "rig.name")
    step = quantity(head.get("step", 0.01), "s", where, "rig.step")
    if not 1e-5 <= step <= 10.0:
        raise ConfigError(where, f"must be between 10 us and 10 s, got {step} s", "rig.step")
    raw_sync = head.get("sync", "lockstep")
    if raw_sync not in tuple(SyncMode):
        raise ConfigError(where, one_of(SyncMode, raw_sync), "rig.sync")
    sync = SyncMode(raw_sync)
    time_scaling = flag(head.get("time_scaling", False), where, "rig.time_scaling")
    cycle = string(head.get("cycle", "us06"), where, "rig.cycle")
    vehicle = string(head.get("vehicle", "insight"), where, "rig.vehicle")
    duration = None
    if "duration" in head:
        duration = quantity(head["duration"], "s", where, "rig.duration")
        if duration <= 0:
            raise ConfigError(where, "must be positive", "rig.duration")

    start = quantity(head.get("start", 0.0), "s", where, "rig.start")
    if start < 0:
        raise ConfigError(where, "must not be negative", "rig.start")

    max_late = share(head["max_late"], where, "rig.max_late") if "max_late" in head else None
    require_hardware = flag(head.get("require_hardware", False), where, "rig.require_hardware")

    mesh = table(data, "mesh", where)
    only(mesh, {"connect", "lease", "mode", "listen"}, where, "mesh")
    raw_mode = mesh.get("mode", "client")
    if raw_mode not in (MeshMode.CLIENT, MeshMode.PEER):  # a rig's daemons are never routers
        raise ConfigError(where, f"must be 'client' or 'peer', got {raw_mode!r}", "mesh.mode")
    mode = MeshMode(raw_mode)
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
        lease_ms = round(quantity(mesh["lease"], "s", where, "mesh.lease") * 1000)

    stations: dict[str, StationConfig] = {}
    for sname, sdata in table(data, "stations", where).items():
        stations[sname] = station_entry(sname, sdata, where)
    bindings: dict[str, BindingConfig] = {}
    for bname, bdata in table(data, "bindings", where).items():
        b = binding_entry(bname, bdata, where)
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

    rec = table(data, "record", where)
    only(rec, {"enabled", "out_dir"}, where, "record")
    record = flag(rec.get("enabled", True), where, "record.enabled")
    processes = processes_entry(table(data, "processes", where), stations, record, where)
    realtime = realtime_entry(table(data, "realtime", where), where)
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
        max_late=max_late,
        require_hardware=require_hardware,
        connect=tuple(connect_raw),
        lease_ms=lease_ms,
        mode=mode,
        listen=tuple(listen_raw),
        stations=stations,
        bindings=bindings,
        record=record,
        out_dir=string(rec.get("out_dir", "hilmesh-out"), where, "record.out_dir"),
        processes=processes,
        realtime=realtime,
        raw=dict(data),
        sites=sites_entry(table(data, "sites", where), where),
    )


def _replace(rig: Rig, **changes: Any) -> Rig:
    from dataclasses import replace

    return replace(rig, **changes)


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
        units = {v.name: v.unit for v in spec.variables if v.role in ("input", "output")}
        known = station_catalogue(units, spec.inputs)
        check_declared(s.tunable, known, where, f"stations.{s.name}.tunable")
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
        proto = registry.rating(b.prototype, b.component)
        known = binding_catalogue(spec, proto)
        check_declared(b.tunable, known, where, f"bindings.{b.name}.tunable")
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
