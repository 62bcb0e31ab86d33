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

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools

from hilmesh.errors import ConfigError
from hilmesh.stations.can.checksum import METHODS

MAP_DIR = Path(__file__).with_name("maps")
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
    return tuple(sorted(p.stem for p in MAP_DIR.glob("*.toml")))


def load_map(name_or_path: str, dbc: str | None = None) -> CanMap:
    """A built-in map by name or a map file by path, with its DBC (or `dbc`), checked."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and "/" not in name_or_path:
        path = MAP_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            known = ", ".join(builtin_maps())
            raise ConfigError(f"map {name_or_path!r}", f"no built-in CAN map (known: {known})")
    where = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(where, f"cannot read map: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(where, f"not valid TOML: {exc}") from None
    return map_from_dict(data, where, dbc)


def map_from_dict(data: Mapping[str, Any], where: str, dbc: str | None = None) -> CanMap:
    from hilmesh.components import registry

    _only(
        data, ("map", "settings", "commands", "measurements", "handshake", "safe", "faults"), where
    )
    head = _table(data, "map", where)
    _only(head, ("name", "description", "component", "dbc"), where, "map")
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
    ctx = _Context(where, db, spec)
    commands = {
        n: ctx.message(n, t, "commands") for n, t in _table(data, "commands", where).items()
    }
    measurements = {
        n: ctx.message(n, t, "measurements") for n, t in _table(data, "measurements", where).items()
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
    safe = tuple(ctx.safe_step(i, s, commands, handshake) for i, s in enumerate(_list(data, where)))
    settings = _table(data, "settings", where)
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


class _Context:
    """Checks names against one DBC and one spec, for error messages that name the key."""

    def __init__(self, where: str, db: Any, spec: Any) -> None:
        self.where = where
        self.db = db
        self.spec = spec

    def dbc_message(self, name: str, var: str) -> Any:
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            known = ", ".join(m.name for m in self.db.messages)
            raise ConfigError(
                self.where, f"the DBC has no message {name!r} (messages: {known})", var
            ) from None

    def dbc_signal(self, message: Any, name: str, var: str) -> Any:
        try:
            return message.get_signal_by_name(name)
        except KeyError:
            known = ", ".join(s.name for s in message.signals)
            raise ConfigError(
                self.where,
                f"the DBC has no signal {name!r} in {message.name} (signals: {known})",
                var,
            ) from None

    def message(self, name: str, table: Any, kind: str) -> MessageMap:
        var = f"{kind}.{name}"
        if not isinstance(table, dict):
            raise ConfigError(self.where, "must be a table", var)
        allowed = ("signals", "cycle", "counter", "checksum", "timeout", "echo")
        _only(table, allowed if kind == "measurements" else allowed[:4], self.where, var)
        msg = self.dbc_message(name, var)
        cycle = _seconds(table.get("cycle"), self.where, f"{var}.cycle")
        if cycle is None:
            if not msg.cycle_time:
                raise ConfigError(self.where, "the DBC gives no cycle time: set cycle", var)
            cycle = msg.cycle_time / 1000.0
        timeout = _seconds(table.get("timeout"), self.where, f"{var}.timeout") or 3 * cycle
        signals = tuple(
            self.signal(msg, sig, text, f"{var}.signals.{sig}")
            for sig, text in _sub(table, "signals", self.where, var).items()
        )
        return MessageMap(
            name=name,
            frame_id=msg.frame_id,
            extended=bool(msg.is_extended_frame),
            length=msg.length,
            cycle=cycle,
            timeout=timeout,
            signals=signals,
            protection=self.protection(msg, table, var),
            multiplexed=bool(msg.is_multiplexed()),
            echo=self.echo(msg, table.get("echo"), f"{var}.echo"),
        )

    def echo(self, msg: Any, table: Any, var: str) -> tuple[str, str] | None:
        if table is None:
            return None
        if not isinstance(table, dict) or set(table) != {"signal", "of"}:
            raise ConfigError(self.where, "must be { signal = ..., of = <command message> }", var)
        return self.dbc_signal(msg, str(table["signal"]), var).name, str(table["of"])

    def signal(self, msg: Any, name: str, entry: Any, var: str) -> SignalMap:
        from hilmesh.similitude.units import UnitError, dimension_of, to_si

        unit: Any = None
        dbc_name: Any = None
        if isinstance(entry, str):
            dbc_name = entry
        elif isinstance(entry, dict):
            _only(entry, ("signal", "unit"), self.where, var)
            dbc_name, unit = entry.get("signal"), entry.get("unit")
            if not isinstance(dbc_name, str) or not (unit is None or isinstance(unit, str)):
                raise ConfigError(self.where, "needs signal = NAME (unit = TEXT)", var)
        else:
            raise ConfigError(self.where, "must be a DBC signal name or a table", var)
        try:
            variable = self.spec.variable(name)
        except KeyError:
            known = ", ".join(v.name for v in self.spec.variables if v.role != "parameter")
            raise ConfigError(
                self.where, f"{self.spec.name} has no signal {name!r} (signals: {known})", var
            ) from None
        dbc_signal = self.dbc_signal(msg, dbc_name, var)
        unit = unit if unit is not None else (dbc_signal.unit or "1")
        try:
            factor = to_si(1.0, unit)
            zero = to_si(0.0, unit)
            same = dimension_of(unit) == dimension_of(variable.unit)
        except UnitError as exc:
            raise ConfigError(self.where, f"{exc} (set unit = ...)", var) from None
        if not same or zero != 0.0:
            raise ConfigError(
                self.where,
                f"{dbc_name} is in {unit!r}, which does not carry {name} ({variable.unit}); "
                "set unit = ... to the DBC value's real unit",
                var,
            )
        return SignalMap(name, dbc_name, factor, unit)

    def protection(self, msg: Any, table: Mapping[str, Any], var: str) -> Protection:
        counter = table.get("counter")
        bits = 0
        if counter is not None:
            sig = self.dbc_signal(msg, str(counter), f"{var}.counter")
            if sig.is_signed or not 1 <= sig.length <= 8 or sig.scale != 1 or sig.offset != 0:
                raise ConfigError(
                    self.where, "an alive counter is unsigned, 1-8 bits", f"{var}.counter"
                )
            bits = sig.length
        checksum = table.get("checksum")
        if checksum is None:
            return Protection(None if counter is None else str(counter), bits)
        cvar = f"{var}.checksum"
        if not isinstance(checksum, dict):
            raise ConfigError(self.where, "must be { signal = ..., method = ... }", cvar)
        _only(checksum, ("signal", "method", "data_id"), self.where, cvar)
        method = checksum.get("method")
        if method not in METHODS:
            raise ConfigError(self.where, f"method must be one of {', '.join(METHODS)}", cvar)
        sig = self.dbc_signal(msg, str(checksum.get("signal")), cvar)
        if sig.length != 8 or sig.start % 8 or sig.byte_order != "little_endian" or sig.is_signed:
            raise ConfigError(self.where, "a checksum is one unsigned, byte-aligned byte", cvar)
        data_id = checksum.get("data_id")
        if data_id is not None and not (isinstance(data_id, int) and 0 <= data_id < 65536):
            raise ConfigError(self.where, "data_id must be 0..65535", cvar)
        return Protection(
            None if counter is None else str(counter),
            bits,
            sig.name,
            method,
            sig.start // 8,
            data_id,
        )

    def state_value(self, message: str, signal: str, text: Any, var: str) -> int:
        sig = self.dbc_signal(self.dbc_message(message, var), signal, var)
        if isinstance(text, bool) or not isinstance(text, int | str):
            raise ConfigError(self.where, "a state is a DBC value name or a number", var)
        if isinstance(text, int):
            return text
        for value, name in (sig.choices or {}).items():
            if str(name) == text:
                return int(value)
        known = ", ".join(str(n) for n in (sig.choices or {}).values()) or "none"
        raise ConfigError(self.where, f"{signal} has no value {text!r} (values: {known})", var)

    def handshake(
        self, table: Any, commands: Mapping[str, MessageMap], measured: Mapping[str, MessageMap]
    ) -> Handshake | None:
        if table is None:
            return None
        var = "handshake"
        if not isinstance(table, dict):
            raise ConfigError(self.where, "must be a table", var)
        _only(table, ("request", "status", "sequence", "fault", "timeout"), self.where, var)
        request = self.ref(table.get("request"), f"{var}.request", commands)
        status = self.ref(table.get("status"), f"{var}.status", measured)
        seq = table.get("sequence")
        if not isinstance(seq, list) or len(seq) < 2:
            raise ConfigError(self.where, "needs at least [standby, run]", f"{var}.sequence")
        sequence = tuple(self.state_value(*status, s, f"{var}.sequence") for s in seq)
        requests = tuple(self.state_value(*request, s, f"{var}.sequence") for s in seq)
        if requests != sequence:
            raise ConfigError(
                self.where, "request and status name the states differently", f"{var}.sequence"
            )
        fault = tuple(self.state_value(*status, s, f"{var}.fault") for s in table.get("fault", []))
        sig = self.dbc_message(status[0], var).get_signal_by_name(status[1])
        names = {int(v): str(n) for v, n in (sig.choices or {}).items()}
        timeout = _seconds(table.get("timeout", "1 s"), self.where, f"{var}.timeout") or 1.0
        return Handshake(request, status, sequence, fault, timeout, names)

    def ref(self, text: Any, var: str, messages: Mapping[str, MessageMap]) -> tuple[str, str]:
        """`Message.Signal` of a mapped message."""
        if not isinstance(text, str) or text.count(".") != 1:
            raise ConfigError(self.where, "must be Message.Signal", var)
        message, signal = text.split(".")
        if message not in messages:
            raise ConfigError(self.where, f"{message} is not mapped here", var)
        self.dbc_signal(self.dbc_message(message, var), signal, var)
        return message, signal

    def faults(self, table: Any, commands: Mapping[str, MessageMap]) -> Faults | None:
        if table is None:
            return None
        var = "faults"
        if not isinstance(table, dict):
            raise ConfigError(self.where, "must be a table", var)
        _only(table, ("message", "active", "code", "reset"), self.where, var)
        msg = self.dbc_message(str(table.get("message")), f"{var}.message")
        active = self.dbc_signal(msg, str(table.get("active")), f"{var}.active").name
        code = table.get("code")
        names: dict[int, str] = {}
        if code is not None:
            sig = self.dbc_signal(msg, str(code), f"{var}.code")
            names = {int(v): str(n) for v, n in (sig.choices or {}).items()}
        reset = table.get("reset")
        where = None if reset is None else self.ref(reset, f"{var}.reset", commands)
        return Faults(msg.name, active, None if code is None else str(code), where, names)

    def safe_step(
        self,
        index: int,
        table: Any,
        commands: Mapping[str, MessageMap],
        handshake: Handshake | None,
    ) -> SafeStep:
        var = f"safe[{index}]"
        if not isinstance(table, dict):
            raise ConfigError(self.where, "must be a table", var)
        _only(table, ("set", "hold", "until"), self.where, var)
        values: dict[tuple[str, str], float] = {}
        for name, value in _sub(table, "set", self.where, var).items():
            values.update(self.safe_value(name, value, commands, f"{var}.set.{name}"))
        hold = _seconds(table.get("hold", 0.0), self.where, f"{var}.hold") or 0.0
        until = table.get("until")
        if until is not None:
            if handshake is None:
                raise ConfigError(self.where, "until needs a [handshake] status", f"{var}.until")
            until = self.state_value(*handshake.status, until, f"{var}.until")
        return SafeStep(values, hold, until)

    def safe_value(
        self, name: str, value: Any, commands: Mapping[str, MessageMap], var: str
    ) -> dict[tuple[str, str], float]:
        for message in commands.values():
            for sig in message.signals:
                if sig.name == name:
                    if isinstance(value, bool) or not isinstance(value, int | float):
                        raise ConfigError(self.where, "must be a number (SI)", var)
                    return {(message.name, sig.dbc): float(value) / sig.factor}
        for message in commands.values():
            dbc_msg = self.dbc_message(message.name, var)
            if name in (s.name for s in dbc_msg.signals):
                number = self.state_value(message.name, name, value, var)
                return {(message.name, name): float(number)}
        raise ConfigError(self.where, "not a signal of a command message", var)


def _seconds(raw: Any, where: str, var: str) -> float | None:
    if raw is None:
        return None
    from hilmesh.similitude.units import UnitError, to_si

    try:
        value = to_si(raw, "s")
    except UnitError as exc:
        raise ConfigError(where, str(exc), var) from None
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(where, "must be a duration >= 0", var)
    return value


def _table(data: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ConfigError(where, "must be a table", key)
    return table


def _sub(table: Mapping[str, Any], key: str, where: str, var: str) -> Mapping[str, Any]:
    sub = table.get(key, {})
    if not isinstance(sub, dict):
        raise ConfigError(where, "must be a table", f"{var}.{key}")
    return sub


def _list(data: Mapping[str, Any], where: str) -> list[Any]:
    steps = data.get("safe", [])
    if not isinstance(steps, list):
        raise ConfigError(where, "must be an array of tables ([[safe]])", "safe")
    return steps


def _only(table: Mapping[str, Any], allowed: tuple[str, ...], where: str, prefix: str = "") -> None:
    for key in table:
        if key not in allowed:
            var = f"{prefix}.{key}" if prefix else key
            raise ConfigError(where, f"unknown key (allowed: {', '.join(allowed)})", var)
