"""SCPI instrument driver: `scpi+serial:///dev/ttyUSB0?...`, `scpi+tcp://host:5025`, and VISA
resources `scpi+visa://TCPIP0::10.0.0.5::inst0::INSTR` (USB-TMC, GPIB, VXI-11, HiSLIP, SOCKET).

A battery or ultracapacitor cycler is a bidirectional supply: the sign of the hardware-domain
current decides whether it sinks (I > 0, battery discharges) or sources (I < 0, charges), and
the voltage setpoint is the discharge (`vmin`) or charge (`vmax`) limit of that direction (see
scpi_direction). The command strings come from a profile (see links.scpi_profile). Every
setpoint written is read back and compared, and the error queue is read after every change:
supplies may ignore an out-of-range value silently. Protections are armed and read back on every
connect. Every failure of the instrument (unplugged, frozen, refusing, babbling) is one
DriverError; `safe()` never raises, because it runs on every exit path.

A step (`exchange`) is one line where the profile allows compound messages: the setpoint, its
read-back, the error query and the measurements, `SINK:CURR 12.5;:SINK:CURR?;:SYST:ERR?;
:MEAS:VOLT?;:MEAS:CURR?`, answered by one line. A change of current direction takes two lines
(the old direction zeroed and verified first, so the instrument never holds both); the first
step after connecting, and every step with `compound=false`, goes command by command.

URL settings (URL query, else the profile's `[settings]`, else the default):
`profile` (generic), `baud` (115200), `timeout` per read (0.2 s), `timeouts` consecutive before
the instrument counts as frozen (3), `spacing` between lines (0.005 s), `watchdog` (s; armed
on connect when given), `clock` (wall | command: send `SIM:STEP <dt>` each step), `ovp`, `ocp`,
`opp`, `sink_ocp` (armed on connect when given, else only read back), `vmin` and `vmax` (the
discharge and charge voltage limits; default: the station's V limit, see `configure`),
`measure` (signals returned by measure(): V,I[,P]), `compound` (the profile's flag),
`trace` (serial only: a pyserial spy hex trace to this file), `backend` (VISA library, `@py`
for pyvisa-py; default PyVISA's choice, a vendor VISA when installed).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import Driver, DriverError, Window
from hilmesh.stations.drivers.scpi_direction import CURRENTS, direction_plan, validate
from hilmesh.stations.drivers.scpi_faults import ScpiFaults
from hilmesh.stations.drivers.scpi_settings import Clock, resolve
from hilmesh.stations.errors import LinkDown
from hilmesh.stations.links import scpi_line
from hilmesh.stations.links.line import LineLink
from hilmesh.stations.links.scpi_profile import PROTECTIONS, SIGNALS
from hilmesh.stations.links.transport import (
    STREAMS,
    Link,
    address_of,
    open_port,
    port_url,
    wire_time,
)
from hilmesh.stations.links.visa import VisaLink, open_visa

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

log = logging.getLogger(__name__)

TRANSPORTS = (*STREAMS, "visa")


class ScpiDriver(ScpiFaults, Driver):
    """One SCPI supply / load; see the module docstring for the URL settings."""

    def __init__(self, url: str, query: Mapping[str, str], transport: str) -> None:
        if transport not in TRANSPORTS:
            raise ConfigError(url, f"unknown transport (known: scpi+{'|'.join(TRANSPORTS)})")
        self.url = url
        self.transport = transport
        self.profile, self.settings = resolve(url, query)
        self.address = address_of(url, transport)
        self._target = (
            None if transport == "visa" else port_url(url, transport, self.settings.trace)
        )
        self.vmin = self.settings.vmin if self.settings.vmin is not None else 0.0
        self.vmax = self.settings.vmax
        self.link: LineLink | None = None
        self.identity = ""
        self.protections: dict[str, float] = {}
        self.safe_errors: list[str] = []
        self._written: dict[str, float] = {}  # last confirmed value of each setpoint
        self._output = False
        self._t_last: float | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self, limits: Mapping[str, Window], rating: Rating) -> None:
        """Discharge / charge voltage limits from the station's V window where the URL sets
        none; ConfigError when the component charges and no charge limit is known."""
        from hilmesh.components import registry

        inputs = registry.spec(rating.component).inputs
        self.kind = rating.component
        window = limits.get("V")
        if self.settings.vmin is None:
            self.vmin = max(0.0, window[0]) if window else 0.0
        if self.settings.vmax is None and window and window[1] > 0:
            self.vmax = window[1]
        needs = {"I": ("sink_current", "voltage"), "P_ref": ("sink_power",)}
        for signal, setpoints in needs.items():
            missing = [n for n in setpoints if signal in inputs and n not in self.profile.setpoints]
            if missing:
                raise ConfigError(
                    self.url, f"profile {self.profile.name} cannot set {', '.join(missing)}"
                )
        current = limits.get("I")
        if "I" in inputs and (current is None or current[0] < 0):
            if self.vmax is None:
                raise ConfigError(
                    self.url,
                    "charging (I < 0) needs a charge voltage limit: set a V limit on the "
                    "station or vmax=<volts> in the driver URL",
                    "vmax",
                )
            if "source_current" not in self.profile.setpoints:
                raise ConfigError(self.url, f"profile {self.profile.name} cannot source current")
        if self.vmax is not None and not self.vmin < self.vmax:
            raise ConfigError(self.url, f"vmin {self.vmin:g} V is not below vmax {self.vmax:g} V")

    def min_step(self) -> float:
        """Spacing times the lines of the slowest step, plus the wire time on a serial line
        whose `baud` was given (a pty or a USB CDC port ignores the baud rate, so the default
        one does not count); 0 with spacing 0 otherwise: only the round trip bounds it."""
        s, p = self.settings, self.profile
        lines = scpi_line.lines_per_step(s.compound, len(s.measure), s.clock == Clock.COMMAND)
        example = p.format(12.345)
        units = [p.setpoints[n].set.format(value=example) for n in ("sink_current", "voltage")]
        units += [p.setpoints[n].get for n in ("sink_current", "voltage")]
        units += [p.commands["error"], *(p.commands[SIGNALS[sig]] for sig in s.measure)]
        replies = 3 + len(s.measure)
        nbytes = scpi_line.bytes_per_step(units, replies) + 2 * len(units)
        return lines * s.spacing + (wire_time(nbytes, s.baud, self.transport) if s.wire else 0.0)

    def open(self) -> None:
        self._written.clear()
        self._output = False
        self._t_last = None
        self.identity = ""
        self.link = self._connect()
        try:
            self._handshake()
        except LinkDown as exc:
            self._drop_link()
            if self.identity:
                raise
            # VISA raw sockets connect lazily: a refused connection shows on the first write.
            raise DriverError(f"{self.url}: cannot open instrument: {exc}") from None
        except DriverError:
            self._drop_link()
            raise

    def _connect(self) -> LineLink:
        s = self.settings
        if self._target is None:
            resource = open_visa(self.url, self.address, s.backend, s.timeout)
            return VisaLink(
                resource, self.profile.terminator, s.timeout, s.spacing, s.timeouts, self.address
            )
        port = open_port(self.url, self._target, s.baud, s.timeout)
        return Link(port, self.profile.terminator, s.timeout, s.spacing, s.timeouts, self.address)

    def _handshake(self) -> None:
        commands = self.profile.commands
        if "clear" in commands:
            self._send("clear")
        self.identity = self._link().query(commands["identify"])
        if self.profile.identity and not self.profile.identity.search(self.identity):
            raise DriverError(
                f"{self.url}: instrument {self.identity!r} is not a {self.profile.name} instrument"
            )
        if "remote" in commands:
            self._send("remote")
        self._send("output_off")
        self._output = False
        self._confirm_output(False)
        if "contactor_close" in commands:
            self._send("contactor_close")
        self._written.clear()
        for name in ("source_current", "sink_current", "sink_power"):
            if name in self.profile.setpoints:
                self._set(name, 0.0)
        for name in PROTECTIONS:
            if name in self.settings.armed:
                self.protections[name] = self._set(name, self.settings.armed[name])
            elif name in self.profile.setpoints:  # not ours to arm: report what it holds
                self.protections[name] = self._read(self.profile.setpoints[name].get)
        if self.settings.watchdog is not None:
            self._set("watchdog", self.settings.watchdog)
        self._check_errors("connect")
        self._discover_faults()
        log.info("%s: %s, protections %s", self.url, self.identity, self.protections)

    def check(self) -> None:
        """The identity query: DriverError when nobody, or another instrument, answers."""
        reply = self._link().query(self.profile.commands["identify"])
        if reply != self.identity:
            raise DriverError(
                f"{self.url}: another instrument answers: {reply[:60]!r} (was {self.identity!r})"
            )

    # -- the step ----------------------------------------------------------------------------
    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        validate(self.url, setpoints)
        try:
            if self.settings.clock == Clock.COMMAND:
                step = self._step_unit(t)
                if step is not None:
                    self._link().send(step)
            for name, value in direction_plan(self.url, setpoints, self.vmin, self.vmax):
                self._set(name, value)
            if not self._output:
                self._send("output_on")
                self._output = True
                self._confirm_output(True)
            self._check_errors("setpoint")
        except DriverError:
            self._written.clear()  # the instrument's state is unknown now
            self._output = False
            raise

    def exchange(self, setpoints: Mapping[str, float], t: float) -> dict[str, float]:
        """One line per step where the profile allows it (two on a change of direction)."""
        if not self.settings.compound or not self._output:
            self.apply(setpoints, t)
            return self.measure()
        validate(self.url, setpoints)
        try:
            step = self._step_unit(t) if self.settings.clock == Clock.COMMAND else None
            fmt = self.profile.format
            writes = [
                (name, fmt(value))
                for name, value in direction_plan(self.url, setpoints, self.vmin, self.vmax)
                if self._written.get(name) != float(fmt(value))
            ]
            first = writes[0] if len(writes) > 1 else None
            if first is not None and first[0] in CURRENTS and float(first[1]) == 0.0:
                self._line([first], step, measure=False)  # the old direction off, verified
                writes, step = writes[1:], None
            return self._line(writes, step, measure=True)
        except DriverError:
            self._written.clear()
            self._output = False
            raise

    def measure(self) -> dict[str, float]:
        signals = self.settings.measure
        if self.settings.compound and len(signals) > 1:
            queries = [self.profile.commands[SIGNALS[sig]] for sig in signals]
            line = scpi_line.program(queries)
            fields = self._fields(line, len(queries))
            values = [self._number(f, line) for f in fields]
        else:
            values = [self.read_number(SIGNALS[sig]) for sig in signals]
        return {sig: self._signed(sig, v) for sig, v in zip(signals, values, strict=True)}

    def safe(self) -> None:
        """Current to zero, output off (and the contactor open); logs and records, never raises."""
        if self.link is None:
            return
        lines = [
            self.profile.setpoints[n].set.format(value=self.profile.format(0.0))
            for n in ("source_current", "sink_current", "sink_power")
            if n in self.profile.setpoints
        ]
        lines.append(self.profile.commands["output_off"])
        if "contactor_open" in self.profile.commands:
            lines.append(self.profile.commands["contactor_open"])
        self._written.clear()
        self._output = False
        for line in lines:
            try:
                self._link().send(line)
            except LinkDown as exc:
                self._safe_failed(f"{line!r}: {exc}")
                return
            except Exception as exc:  # whatever goes wrong, the next line is still tried
                self._safe_failed(f"{line!r}: {exc}")
        try:
            self._confirm_output(False)
        except Exception as exc:
            self._safe_failed(str(exc))

    def close(self) -> None:
        if self.link is None:
            return
        self.safe()
        if "local" in self.profile.commands:
            try:
                self._send("local")
            except DriverError as exc:
                log.warning("%s: could not return to local: %s", self.url, exc)
        self._drop_link()

    def reset_fault(self) -> None:
        """Clear a latched protection alarm and the error queue (an operator's reset); on a
        closed driver over a connection of its own."""
        commands = [c for c in ("protection_clear", "clear") if c in self.profile.commands]
        if not commands:
            return
        was_open = self.link is not None
        if not was_open:
            self.link = self._connect()
        try:
            for command in commands:
                self._send(command)
        finally:
            if not was_open:
                self._drop_link()

    def info(self) -> dict[str, Any]:
        counters = self.link.counters() if self.link is not None else {}
        return {
            "url": self.url,
            "driver": f"scpi+{self.transport}",
            "profile": self.profile.name,
            "identity": self.identity,
            "protections": dict(self.protections),
            "clock": self.settings.clock,
            "compound": self.settings.compound,
            "vmin": self.vmin,
            "vmax": self.vmax,
            "counters": counters,
            "safe_errors": list(self.safe_errors),
            "physical_faults": list(self.emulated),
        }

    def _line(
        self, writes: list[tuple[str, str]], step: str | None, measure: bool
    ) -> dict[str, float]:
        """Setpoints, their read-backs, the error query and (optionally) the measurements in
        one line; on a timeout only the queries are repeated."""
        p = self.profile
        gets = [p.setpoints[name].get for name, _ in writes]
        signals = self.settings.measure if measure else ()
        queries = [*gets, p.commands["error"], *(p.commands[SIGNALS[s]] for s in signals)]
        sets = [p.setpoints[name].set.format(value=text) for name, text in writes]
        line = scpi_line.program([*([step] if step else []), *sets, *queries])
        fields = self._fields(line, len(queries), retry=scpi_line.program(queries))
        errors = self._entries(fields[len(writes)])
        why = f" (instrument: {'; '.join(errors)})" if errors else ""
        for (name, text), field, get in zip(writes, fields, gets, strict=False):
            read = self._number(field, get)
            if not p.close_enough(float(text), read):
                raise DriverError(f"{self.url}: {name} set to {text}, reads back {read:g}{why}")
            self._written[name] = float(text)
        if errors:
            raise DriverError(f"{self.url}: instrument reports after setpoint: {'; '.join(errors)}")
        values = fields[len(writes) + 1 :]
        return {
            s: self._signed(s, self._number(v, line)) for s, v in zip(signals, values, strict=True)
        }

    def _step_unit(self, t: float) -> str | None:
        """The simulated instrument's `SIM:STEP dt` for time t (None when no time passed)."""
        last, self._t_last = self._t_last, t
        if last is None:
            return None
        if t < last:
            self._t_last = last
            raise DriverError(f"{self.url}: time went backwards ({last} -> {t})")
        return self.profile.command("step", t - last) if t > last else None

    def _drop_link(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None


def factory(url: str, query: Mapping[str, str]) -> ScpiDriver:
    """`scpi+<transport>://...`: serial, tcp, visa or a pyserial URL handler."""
    from hilmesh.stations.drivers import scheme_of

    return ScpiDriver(url, query, scheme_of(url).partition("+")[2])
