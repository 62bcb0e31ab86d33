"""The checks of a CAN map: every name against the DBC and the component's spec, every unit
against the signal it carries, so a map fails at start with one line naming file and key."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hilmesh.configfile.check import integer, only, quantity, table
from hilmesh.errors import ConfigError
from hilmesh.stations.drivers.can.checksum import METHODS
from hilmesh.stations.drivers.can.mapping import (
    Faults,
    Handshake,
    MessageMap,
    Protection,
    SafeStep,
    SignalMap,
)


class Checker:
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
        if not isinstance(table, Mapping):
            raise ConfigError(self.where, "must be a table", var)
        allowed = ("signals", "cycle", "counter", "checksum", "timeout", "echo")
        only(table, allowed if kind == "measurements" else allowed[:4], self.where, var)
        msg = self.dbc_message(name, var)
        cycle = seconds(table.get("cycle"), self.where, f"{var}.cycle")
        if cycle is None:
            if not msg.cycle_time:
                raise ConfigError(self.where, "the DBC gives no cycle time: set cycle", var)
            cycle = msg.cycle_time / 1000.0
        timeout = seconds(table.get("timeout"), self.where, f"{var}.timeout") or 3 * cycle
        signals = tuple(
            self.signal(msg, sig, text, f"{var}.signals.{sig}")
            for sig, text in sub_table(table, "signals", self.where, var).items()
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
            only(entry, ("signal", "unit"), self.where, var)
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
        only(checksum, ("signal", "method", "data_id"), self.where, cvar)
        method = checksum.get("method")
        if method not in METHODS:
            raise ConfigError(self.where, f"method must be one of {', '.join(METHODS)}", cvar)
        sig = self.dbc_signal(msg, str(checksum.get("signal")), cvar)
        if sig.length != 8 or sig.start % 8 or sig.byte_order != "little_endian" or sig.is_signed:
            raise ConfigError(self.where, "a checksum is one unsigned, byte-aligned byte", cvar)
        data_id = checksum.get("data_id")
        if data_id is not None:
            data_id = integer(data_id, self.where, f"{cvar}.data_id", lo=0, hi=65535)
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
        only(table, ("request", "status", "sequence", "fault", "timeout"), self.where, var)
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
        timeout = seconds(table.get("timeout", "1 s"), self.where, f"{var}.timeout") or 1.0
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
        only(table, ("message", "active", "code", "reset"), self.where, var)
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
        only(table, ("set", "hold", "until"), self.where, var)
        values: dict[tuple[str, str], float] = {}
        for name, value in sub_table(table, "set", self.where, var).items():
            values.update(self.safe_value(name, value, commands, f"{var}.set.{name}"))
        hold = seconds(table.get("hold", 0.0), self.where, f"{var}.hold") or 0.0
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


def seconds(raw: Any, where: str, var: str) -> float | None:
    if raw is None:
        return None
    value = quantity(raw, "s", where, var)
    if value < 0:
        raise ConfigError(where, "must be a duration >= 0", var)
    return value


def table_of(data: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    return table(data, key, where)


def sub_table(entries: Mapping[str, Any], key: str, where: str, var: str) -> Mapping[str, Any]:
    return table(entries, key, where, at=var)


def safe_steps(data: Mapping[str, Any], where: str) -> list[Any]:
    steps = data.get("safe", [])
    if not isinstance(steps, list):
        raise ConfigError(where, "must be an array of tables ([[safe]])", "safe")
    return steps
