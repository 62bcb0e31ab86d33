"""CAN maps: one TOML file says which DBC message and signal carries each component signal.

Like the SCPI profiles, the device's protocol is data: a lab maps its inverter, engine
controller, fuel-cell system controller or BMS from the DBC it already has. A map has

- `[map]`: name, component kind, the DBC file (relative to the map; a driver URL's `dbc=`
  overrides it);
- `[commands.<message>]`: `signals = { <component signal> = "<DBC signal>" }` (or
  `{ signal = ..., unit = ... }` when the DBC's unit string is not what pint reads), `cycle`
  (default: the DBC's GenMsgCycleTime), `counter` (alive counter signal), `checksum =
  { signal, method = crc8_j1850 | xor, data_id }`; sent periodically;
- `[measurements.<message>]`: the same, plus `timeout` (default three cycles) and `echo =
  { signal, of = <command message> }` where the device reports the alive counter of the last
  command frame it took; multiplexed messages work, each signal fresh when its page arrived;
- `[handshake]`: `request` and `status` (`Message.Signal`), the state `sequence` from standby to
  run (DBC value names or numbers), `fault` states, `timeout` per state;
- `[[safe]]`: the safe state as frames in order: `set` (component signals in SI, or DBC signals
  of a command message), `hold` before the next step, `until` a status state read back;
- `[faults]`: the device's fault message: `active`, `code` (named by its DBC values), `reset`;
- `[settings]`: defaults for the driver's URL settings.

Every name is checked against the DBC and the component's spec when the map loads, and every
unit against the signal it carries, so a map that names a signal the DBC lacks fails at start
with one line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools

from hilmesh.configfile.packaged import Shelf
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError

MAP_DIR = Path(__file__).with_name("maps")
MAPS = Shelf("CAN map", "hilmesh.stations.drivers.can", "maps")
SETTINGS = ("wait", "bad_limit", "timeout", "max_step", "handshake_timeout")


@dataclass(frozen=True)
class SignalMap:
    """A component signal on a DBC signal: SI = DBC physical value x factor."""

    name: str
    dbc: str
    factor: float
    unit: str  # the DBC-side unit it was read in


@dataclass(frozen=True)
class Protection:
    counter: str | None = None
    counter_bits: int = 0
    checksum: str | None = None
    method: str | None = None
    checksum_byte: int = 0
    data_id: int | None = None


@dataclass(frozen=True)
class MessageMap:
    name: str
    frame_id: int
    extended: bool
    length: int
    cycle: float  # s
    timeout: float  # s (measurements)
    signals: tuple[SignalMap, ...]
    protection: Protection
    multiplexed: bool
    echo: tuple[str, str] | None = None  # (DBC signal, command message whose counter it echoes)


@dataclass(frozen=True)
class Handshake:
    request: tuple[str, str]  # (message, signal) commanding the state
    status: tuple[str, str]  # (message, signal) reporting it
    sequence: tuple[int, ...]  # standby ... run
    fault: tuple[int, ...]
    timeout: float
    names: Mapping[int, str] = field(default_factory=dict)  # status value -> DBC name

    def name(self, value: int) -> str:
        return self.names.get(value, str(value))


@dataclass(frozen=True)
class SafeStep:
    values: Mapping[tuple[str, str], float]  # (command message, DBC signal) -> DBC value
    hold: float
    until: int | None


@dataclass(frozen=True)
class Faults:
    message: str
    active: str
    code: str | None
    reset: tuple[str, str] | None
    names: Mapping[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class CanMap:
    name: str
    origin: str
    component: str
    dbc_path: str
    db: Any  # cantools.database.can.Database
    commands: Mapping[str, MessageMap]
    measurements: Mapping[str, MessageMap]
    handshake: Handshake | None
    safe: tuple[SafeStep, ...]
    faults: Faults | None
    settings: Mapping[str, Any]

    def command_of(self, signal: str) -> tuple[MessageMap, SignalMap] | None:
        for message in self.commands.values():
            for sig in message.signals:
                if sig.name == signal:
                    return message, sig
        return None


def bare_message(message: Any) -> MessageMap:
    """A DBC message mapped with no signals and no protection: one a node reads or sends for
    its own sake (a device's fault message)."""
    cycle = (message.cycle_time or 100) / 1000.0
    return MessageMap(
        message.name,
        message.frame_id,
        bool(message.is_extended_frame),
        message.length,
        cycle,
        3 * cycle,
        (),
        Protection(),
        bool(message.is_multiplexed()),
    )


def builtin_maps() -> tuple[str, ...]:
    return MAPS.names()


def load_map(name_or_path: str, dbc: str | None = None) -> CanMap:
    """A built-in map by name or a map file by path, with its DBC (or `dbc`), checked."""
    found = MAPS.find(name_or_path)
    return map_from_dict(read_toml(found.source, "map"), found.where, dbc)


def map_from_dict(data: Mapping[str, Any], where: str, dbc: str | None = None) -> CanMap:
    from hilmesh.components import registry
    from hilmesh.stations.drivers.can.schema import Checker, only, safe_steps, table_of

    only(
        data, ("map", "settings", "commands", "measurements", "handshake", "safe", "faults"), where
    )
    head = table_of(data, "map", where)
    only(head, ("name", "description", "component", "dbc"), where, "map")
    component = head.get("component")
    if not isinstance(component, str):
        raise ConfigError(where, "names no component kind", "map.component")
    try:
        spec = registry.spec(component)
    except Exception as exc:
        raise ConfigError(where, f"unknown component: {exc}", "map.component") from None
    dbc_path = dbc or head.get("dbc")
    if not isinstance(dbc_path, str) or not dbc_path:
        raise ConfigError(where, "names no DBC file (dbc = ...)", "map.dbc")
    if dbc is None:
        dbc_path = str((Path(where).parent / dbc_path).resolve())
    db = _load_dbc(dbc_path)
    ctx = Checker(where, db, spec)
    commands = {
        n: ctx.message(n, t, "commands") for n, t in table_of(data, "commands", where).items()
    }
    measurements = {
        n: ctx.message(n, t, "measurements")
        for n, t in table_of(data, "measurements", where).items()
    }
    if not commands:
        raise ConfigError(where, "maps no command message", "commands")
    carried = {s.name for m in commands.values() for s in m.signals}
    missing = [s for s in spec.inputs if s not in carried]
    if missing:
        raise ConfigError(where, f"input(s) {', '.join(missing)} carried by no command", "commands")
    measured = {s.name for m in measurements.values() for s in m.signals}
    missing = [s for s in spec.outputs if s not in measured]
    if missing:
        raise ConfigError(
            where, f"output(s) {', '.join(missing)} in no measurement", "measurements"
        )
    for message in commands.values():
        if message.multiplexed:
            raise ConfigError(where, "a command message cannot be multiplexed", message.name)
    for message in measurements.values():
        if message.echo is not None:
            of = commands.get(message.echo[1])
            var = f"measurements.{message.name}.echo"
            if of is None or of.protection.counter is None:
                raise ConfigError(where, f"{message.echo[1]} is no command with a counter", var)
            bits = ctx.dbc_message(message.name, var).get_signal_by_name(message.echo[0]).length
            if bits != of.protection.counter_bits:
                raise ConfigError(
                    where, f"{bits} bits echo a {of.protection.counter_bits}-bit counter", var
                )
    handshake = ctx.handshake(data.get("handshake"), commands, measurements)
    faults = ctx.faults(data.get("faults"), commands)
    safe = tuple(
        ctx.safe_step(i, s, commands, handshake) for i, s in enumerate(safe_steps(data, where))
    )
    settings = table_of(data, "settings", where)
    for key in settings:
        if key not in SETTINGS:
            raise ConfigError(where, f"unknown setting (known: {', '.join(SETTINGS)})", key)
    return CanMap(
        name=str(head.get("name", Path(where).stem)),
        origin=where,
        component=component,
        dbc_path=dbc_path,
        db=db,
        commands=commands,
        measurements=measurements,
        handshake=handshake,
        safe=safe,
        faults=faults,
        settings=dict(settings),
    )


def _load_dbc(path: str) -> Any:
    try:
        return cantools.database.load_file(path, strict=True)
    except OSError as exc:
        raise ConfigError(path, f"cannot read DBC: {exc.strerror or exc}") from None
    except Exception as exc:  # cantools raises its own errors for every kind of bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(path, f"not a valid DBC: {first}") from None
