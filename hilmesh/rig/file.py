"""Rig: one TOML file naming the stations, bindings, ratings, step, cycle and sync mode.

Every daemon of a run reads the same rig file. Loading checks everything that can be checked
without the mesh (names, units, ranges, references between sections) so a broken rig fails at
start with one line naming the file and the entry, never mid-run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from hilmesh.configfile.check import (
    choice,
    flag,
    name_of,
    only,
    quantity,
    share,
    string,
    strings,
    table,
)
from hilmesh.configfile.read import parse_toml
from hilmesh.errors import ConfigError
from hilmesh.mesh.vocab import MeshMode
from hilmesh.realtime.config import RealtimeConfig, realtime_entry
from hilmesh.rig.entries import (
    BindingConfig,
    StationConfig,
    TransferMethod,
    binding_entry,
    processes_entry,
    station_entry,
)
from hilmesh.rig.refs import check
from hilmesh.rig.sites import Site, sites_entry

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
    where = str(Path(path))
    text = _text_of(Path(path), where)
    rig = rig_from_dict(parse_toml(text, where), where, text)
    if connect:
        rig = _replace(rig, connect=tuple(connect))
    return rig


def _text_of(path: Path, where: str) -> str:
    """The rig file's text (kept in the Rig: the recorder attaches it to the recording)."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(where, f"cannot read rig file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(where, "not valid TOML (not UTF-8 text)") from None


SECTIONS = {"rig", "mesh", "stations", "bindings", "record", "processes", "realtime", "sites"}
HEAD = {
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
}


def rig_from_dict(data: Mapping[str, Any], where: str, text: str = "") -> Rig:
    """Build a Rig from parsed TOML, checking every entry: the sections are read one by one
    (`[rig]`, `[mesh]`, the stations and bindings, `[record]`), then the references between
    them (a binding's station, a process's nodes)."""
    only(data, SECTIONS, where, "")
    head = _head(table(data, "rig", where, required=True), where)
    mesh = _mesh(table(data, "mesh", where), where)
    stations = {n: station_entry(n, t, where) for n, t in table(data, "stations", where).items()}
    bindings = {n: binding_entry(n, t, where) for n, t in table(data, "bindings", where).items()}
    _check_bound(stations, bindings, where)
    rec = table(data, "record", where)
    only(rec, {"enabled", "out_dir"}, where, "record")
    record = flag(rec.get("enabled", True), where, "record.enabled")
    return Rig(
        **head,
        **mesh,
        path=where,
        text=text,
        stations=stations,
        bindings=bindings,
        record=record,
        out_dir=string(rec.get("out_dir", "hilmesh-out"), where, "record.out_dir"),
        processes=processes_entry(table(data, "processes", where), stations, record, where),
        realtime=realtime_entry(table(data, "realtime", where), where),
        raw=dict(data),
        sites=sites_entry(table(data, "sites", where), where),
    )


def _head(head: Mapping[str, Any], where: str) -> dict[str, Any]:
    """`[rig]`: the run's name, step, sync mode, vehicle and cycle, its length and its bounds."""
    only(head, HEAD, where, "rig")
    name = name_of(head.get("name"), where, "rig.name")
    step = quantity(head.get("step", 0.01), "s", where, "rig.step")
    if not 1e-5 <= step <= 10.0:
        raise ConfigError(where, f"must be between 10 us and 10 s, got {step} s", "rig.step")
    duration = None
    if "duration" in head:
        duration = quantity(head["duration"], "s", where, "rig.duration")
        if duration <= 0:
            raise ConfigError(where, "must be positive", "rig.duration")
    start = quantity(head.get("start", 0.0), "s", where, "rig.start")
    if start < 0:
        raise ConfigError(where, "must not be negative", "rig.start")
    return {
        "name": name,
        "step": step,
        "sync": SyncMode(choice(head.get("sync", "lockstep"), tuple(SyncMode), where, "rig.sync")),
        "time_scaling": flag(head.get("time_scaling", False), where, "rig.time_scaling"),
        "cycle": string(head.get("cycle", "us06"), where, "rig.cycle"),
        "vehicle": string(head.get("vehicle", "insight"), where, "rig.vehicle"),
        "duration": duration,
        "start": start,
        "max_late": share(head["max_late"], where, "rig.max_late") if "max_late" in head else None,
        "require_hardware": flag(
            head.get("require_hardware", False), where, "rig.require_hardware"
        ),
    }


def _mesh(mesh: Mapping[str, Any], where: str) -> dict[str, Any]:
    """`[mesh]`: the routers to connect to, the session's mode and lease, where peers listen."""
    only(mesh, {"connect", "lease", "mode", "listen"}, where, "mesh")
    modes = (MeshMode.CLIENT, MeshMode.PEER)  # a rig's daemons are never routers
    mode = MeshMode(choice(mesh.get("mode", "client"), modes, where, "mesh.mode"))
    connect = mesh.get("connect", list(DEFAULT_CONNECT))
    lease_ms = None
    if "lease" in mesh:
        lease_ms = round(quantity(mesh["lease"], "s", where, "mesh.lease") * 1000)
    return {
        "connect": strings(connect, where, "mesh.connect", "endpoint strings", one=True),
        "listen": strings(mesh.get("listen", []), where, "mesh.listen", "endpoint strings", True),
        "lease_ms": lease_ms,
        "mode": mode,
    }


def _check_bound(
    stations: Mapping[str, StationConfig], bindings: Mapping[str, BindingConfig], where: str
) -> None:
    """Each binding's station exists, is of the binding's kind, and is bound once."""
    for b in bindings.values():
        if b.station is None:
            continue
        at = f"bindings.{b.name}.station"
        if b.station not in stations:
            known = ", ".join(sorted(stations)) or "none"
            raise ConfigError(where, f"unknown station {b.station!r} (stations: {known})", at)
        if stations[b.station].component != b.component:
            raise ConfigError(
                where,
                f"station {b.station!r} is a {stations[b.station].component}, "
                f"binding is a {b.component}",
                at,
            )
    used = [b.station for b in bindings.values() if b.station]
    for s in used:
        if used.count(s) > 1:
            raise ConfigError(where, f"station {s!r} is bound twice", "bindings")


def _replace(rig: Rig, **changes: Any) -> Rig:
    from dataclasses import replace

    return replace(rig, **changes)
