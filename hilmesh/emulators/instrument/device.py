"""The simulated instrument: SCPI command table, setpoints, protections, error queue, watchdog.

It behaves the way real bidirectional supplies do: an out-of-range setpoint
goes to the error queue (-222) and leaves the setpoint as it was, protections trip the output
off and latch until cleared, a communication watchdog turns the output off when the host goes
quiet. Time comes from the wall clock (the model advances by the time since the last command)
or, with `clock="command"`, only from the non-standard `SIM:STEP <dt>`, which lets a lockstep
loop step the model exactly through the real serial path.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from hilmesh.emulators.instrument import scpi
from hilmesh.emulators.instrument.faults import FaultBox
from hilmesh.emulators.instrument.plant import Drive, Plant, PlantTrip, Port
from hilmesh.emulators.instrument.scpi import ScpiError
from hilmesh.stations.drivers.scpi_settings import Clock
from hilmesh.stations.links.scpi_profile import Emulation

QUEUE_SIZE = 10
MAX_WALL_STEP = 0.05  # s; long silences are integrated in pieces no longer than this
MAX_SIM_STEP = 3600.0  # s; the largest SIM:STEP accepted
MAX_WATCHDOG = 3600.0

Handler = Callable[[list[str], bool], str | None]


@dataclass
class Protections:
    ovp: float
    ocp: float
    opp: float
    sink_ocp: float


# Vendor-specific (positive) error codes for the latched alarms.
ALARMS = {
    "ovp": (201, "Overvoltage protection tripped"),
    "ocp": (202, "Overcurrent protection tripped"),
    "opp": (203, "Overpower protection tripped"),
    "sink_ocp": (204, "Sink overcurrent protection tripped"),
    "watchdog": (301, "Communication watchdog expired"),
    "plant": (205, "Battery protection tripped"),  # the unit cannot take the current (PlantTrip)
}


class Instrument:
    """One simulated supply/load with a component model on its terminals."""

    def __init__(
        self,
        plant: Plant,
        emulation: Emulation,
        *,
        measured_current: str = "source_positive",
        clock: str = Clock.WALL,
        watchdog: float = 0.0,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if clock not in tuple(Clock):
            raise ValueError(f"clock must be 'wall' or 'command', not {clock!r}")
        self.plant = plant
        self.emulation = emulation
        self.current_sign = -1.0 if measured_current == "source_positive" else 1.0
        self.clock = Clock(clock)
        self.now = now
        self.drive = Drive()
        self.protections = self._default_protections()
        self.errors: deque[tuple[int, str]] = deque()
        self.locked = False
        self.contactor = True  # closed: the terminals are connected
        self.alarm: str | None = None
        self.watchdog = watchdog
        self.trips = 0
        self.events: list[str] = []
        self.commands = 0
        self.faults = FaultBox(plant)  # physical faults, in-band: SIM:FAULt
        t = now()
        self._t_model = t
        self._t_heard = t
        self._table = self._build_table()
        self._resolved: dict[tuple[str, ...], Handler] = {}  # header spelling -> handler

    # -- the wire side -----------------------------------------------------------------------
    def handle(self, line: str) -> str | None:
        """One program message in, the response message out (None when nothing is queried)."""
        now = self.now()
        self._t_heard = now
        self.commands += 1
        self._advance_wall(now)
        replies: list[str] = []
        path: list[str] = []
        for text in scpi.split_units(line):
            try:
                unit, path = scpi.resolve_path(scpi.parse_unit(text), path)
                reply = self._execute(unit)
            except ScpiError as exc:
                self.push_error(exc.code, exc.message)
                if scpi.is_command_error(exc):
                    break  # the parser is lost: the rest of the line is discarded
                continue  # an execution error: the next unit still runs
            except Exception as exc:  # a model refusing its input must not kill the instrument
                self.push_error(-300, f"Device-specific error: {type(exc).__name__}")
                continue
            if reply is not None:
                replies.append(reply)
            self._check_protections()
        return ";".join(replies) if replies else None

    def poll(self) -> float | None:
        """Run timers (wall-clock model, watchdog); the seconds until they next need a poll."""
        now = self.now()
        self._advance_wall(now)
        self._check_protections()
        waits: list[float] = []
        if self.watchdog > 0 and self.drive.output:
            left = self._t_heard + self.watchdog - now
            if left <= 0:
                self._trip("watchdog")
            else:
                waits.append(left)
        if self.clock is Clock.WALL and self.drive.output:
            waits.append(0.1)  # protections follow the model while the output is on
        return min(waits) if waits else None

    # -- state -------------------------------------------------------------------------------
    def port(self) -> Port:
        try:
            return self.plant.port(self.drive)
        except PlantTrip as exc:
            self._trip("plant", str(exc))
        try:
            return self.plant.port(self.drive)  # output off: at rest
        except PlantTrip:
            return Port(math.nan, 0.0)

    def _advance(self, dt: float) -> bool:
        """One model step; a unit that cannot take it trips the output and keeps its state.
        False when it could not move (tripped again at rest: the trip stays, reported once)."""
        try:
            self.plant.advance(self.drive, dt)
        except PlantTrip as exc:
            if self.alarm == "plant" and not self.drive.output:
                return False
            self._trip("plant", str(exc))
        return True

    def _default_protections(self) -> Protections:
        e = self.emulation
        return Protections(e.max_voltage, e.max_current, e.max_power, e.max_current)

    def push_error(self, code: int, message: str) -> None:
        if len(self.errors) >= QUEUE_SIZE:
            self.errors[-1] = (-350, "Queue overflow")
        else:
            self.errors.append((code, message))

    def _advance_wall(self, now: float) -> None:
        if self.clock is not Clock.WALL:
            return
        dt = now - self._t_model
        self._t_model = now
        while dt > 0:
            piece = min(dt, MAX_WALL_STEP)
            if not self._advance(piece):
                break
            dt -= piece
            if self.drive.output:
                self._check_protections()

    def _check_protections(self) -> None:
        if not self.drive.output:
            return
        port = self.port()
        p = self.protections
        if port.V > p.ovp:
            self._trip("ovp")
        elif -port.I > p.ocp:
            self._trip("ocp")
        elif port.I > p.sink_ocp:
            self._trip("sink_ocp")
        elif abs(port.P) > p.opp:
            self._trip("opp")

    def _trip(self, alarm: str, detail: str = "") -> None:
        self.drive.output = False
        self.alarm = alarm
        self.trips += 1
        self.events.append(f"{alarm} tripped: output off" + (f" ({detail})" if detail else ""))
        code, message = ALARMS[alarm]
        if detail:
            message = f"{message}: {detail}".replace('"', "'")[:200]
        self.push_error(code, message)

    def reset(self) -> None:
        self.drive = Drive()
        self.contactor = True
        self.protections = self._default_protections()
        self.alarm = None
        self.watchdog = 0.0

    # -- commands ----------------------------------------------------------------------------
    def _execute(self, unit: scpi.Unit) -> str | None:
        key = tuple(t.upper() for t in unit.tokens)
        handler = self._resolved.get(key)
        if handler is None:
            for nodes, candidate in self._table:
                if scpi.header_matches(nodes, unit.tokens):
                    handler = self._resolved[key] = candidate
                    break
            else:
                raise scpi.UNDEFINED_HEADER
        return handler(unit.params, unit.query)

    def _build_table(self) -> list[tuple[tuple[scpi.Node, ...], Handler]]:
        e = self.emulation  # handlers look self.drive / self.protections up at call time
        entries: list[tuple[str, Handler]] = [
            ("*IDN", self._query_only(lambda: e.idn)),
            ("*RST", self._command_only(self.reset)),
            ("*CLS", self._command_only(self.errors.clear)),
            ("*OPC", self._query_only(lambda: "1")),
            ("SYSTem:ERRor[:NEXT]", self._query_only(self._next_error)),
            ("SYSTem:LOCK", self._lock),
            ("SYSTem:REMote", self._command_only(lambda: self._set_lock(True))),
            ("SYSTem:LOCal", self._command_only(lambda: self._set_lock(False))),
            (
                "[SOURce:]VOLTage:PROTection[:LEVel]",
                self._setting("prot", "ovp", "V", e.max_voltage * 1.1),
            ),
            (
                "[SOURce:]CURRent:PROTection[:LEVel]",
                self._setting("prot", "ocp", "A", e.max_current * 1.1),
            ),
            (
                "[SOURce:]POWer:PROTection[:LEVel]",
                self._setting("prot", "opp", "W", e.max_power * 1.1),
            ),
            (
                "SINK:CURRent:PROTection[:LEVel]",
                self._setting("prot", "sink_ocp", "A", e.max_current * 1.1),
            ),
            (
                "[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]",
                self._setting("drive", "voltage", "V", e.max_voltage),
            ),
            (
                "[SOURce:]CURRent[:LEVel][:IMMediate][:AMPLitude]",
                self._setting("drive", "source_current", "A", e.max_current),
            ),
            (
                "SINK:CURRent[:LEVel][:IMMediate][:AMPLitude]",
                self._setting("drive", "sink_current", "A", e.max_current),
            ),
            (
                "SINK:POWer[:LEVel][:IMMediate][:AMPLitude]",
                self._setting("drive", "sink_power", "W", e.max_power),
            ),
            ("OUTPut:PROTection:CLEar", self._command_only(self._clear_alarm)),
            ("OUTPut[:STATe]", self._output),
            ("OUTPut:CONTactor[:STATe]", self._contactor),
            ("MEASure[:SCALar]:VOLTage[:DC]", self._query_only(lambda: self._measure("V"))),
            ("MEASure[:SCALar]:CURRent[:DC]", self._query_only(lambda: self._measure("I"))),
            ("MEASure[:SCALar]:POWer[:DC]", self._query_only(lambda: self._measure("P"))),
            ("SYSTem:COMMunicate:WATChdog", self._watchdog),
            ("SYSTem:COMMunicate:WDOG", self._watchdog),
            ("SIMulation:STEP", self._step),
            ("SIMulation:STATe", self._query_only(self._observe)),
            *self.faults.entries(),
        ]
        return [(scpi.compile_header(pattern), handler) for pattern, handler in entries]

    def _measure(self, signal: str) -> str:
        """A measurement query's reply: the terminals as the unit's sensors read them."""
        value = self.faults.sensed(self.port())[signal]
        if signal == "I":
            return self._reply(self.current_sign * value + 0.0, "A")
        return self._reply(abs(value) if signal == "P" else value, "W" if signal == "P" else "V")

    def _reply(self, value: float, unit: str) -> str:
        return self.emulation.reply_format.format(value=value, unit=unit)

    @staticmethod
    def _query_only(answer: Callable[[], str]) -> Handler:
        def handler(params: list[str], query: bool) -> str | None:
            if not query:
                raise scpi.UNDEFINED_HEADER
            scpi.no_params(params)
            return answer()

        return handler

    @staticmethod
    def _command_only(action: Callable[[], object]) -> Handler:
        def handler(params: list[str], query: bool) -> str | None:
            if query:
                raise scpi.UNDEFINED_HEADER
            scpi.no_params(params)
            action()
            return None

        return handler

    def _guard(self) -> None:
        if self.emulation.require_lock and not self.locked:
            raise scpi.PROTECTED

    def _setting(self, where: str, name: str, unit: str, maximum: float) -> Handler:
        def handler(params: list[str], query: bool) -> str | None:
            target = self.drive if where == "drive" else self.protections
            if query:
                scpi.no_params(params)
                return self._reply(getattr(target, name), unit)
            value = scpi.number(params, unit, 0.0, maximum)  # -222 leaves the value as it was
            self._guard()
            setattr(target, name, value)
            return None

        return handler

    def _next_error(self) -> str:
        code, message = self.errors.popleft() if self.errors else (0, "No error")
        return f'{code},"{message}"'

    def _set_lock(self, on: bool) -> None:
        self.locked = on

    def _lock(self, params: list[str], query: bool) -> str | None:
        if query:
            scpi.no_params(params)
            return "1" if self.locked else "0"
        self._set_lock(scpi.boolean(params))
        return None

    def _clear_alarm(self) -> None:
        self._guard()
        self.alarm = None

    def _output(self, params: list[str], query: bool) -> str | None:
        if query:
            scpi.no_params(params)
            return "1" if self.drive.output else "0"
        on = scpi.boolean(params)
        self._guard()
        if on and (self.alarm is not None or not self.contactor):
            raise scpi.CONFLICT
        self.drive.output = on
        if on:
            self._t_heard = self.now()
        return None

    def _contactor(self, params: list[str], query: bool) -> str | None:
        """A cycler's DC contactor: opening it also switches the output off."""
        if query:
            scpi.no_params(params)
            return "1" if self.contactor else "0"
        closed = scpi.boolean(params)
        self._guard()
        self.contactor = closed
        if not closed:
            self.drive.output = False
        return None

    def _watchdog(self, params: list[str], query: bool) -> str | None:
        if query:
            scpi.no_params(params)
            return self._reply(self.watchdog, "s")
        value = scpi.number(params, "s", 0.0, MAX_WATCHDOG)
        self._guard()
        self.watchdog = value
        return None

    def _step(self, params: list[str], query: bool) -> str | None:
        if query:
            raise scpi.UNDEFINED_HEADER
        dt = scpi.number(params, "s", 0.0, MAX_SIM_STEP)
        if self.clock is not Clock.COMMAND:
            raise scpi.CONFLICT
        if dt > 0:
            self._advance(dt)  # one model step: the same trace as sim://
        return None

    def _observe(self) -> str:
        values = self.plant.observe()
        return ",".join(f"{k}={v:.12g}" for k, v in values.items() if math.isfinite(v))
