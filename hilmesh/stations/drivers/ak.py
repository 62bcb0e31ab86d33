"""AK-protocol dyno driver over pyserial: `ak+serial:///dev/ttyS0?component=engine` and `ak+tcp://`
(or any pyserial URL handler, see links.transport).

Dyno controllers speak the AK protocol: STX, a don't-care byte, a
4-letter function code, ` K0`, optional data, ETX; every command is answered with the code and
an error status digit. The driver takes the controller from manual into remote on connect and
parks it in standby (drive disabled); the first setpoint enables the drive (SREM); safe() sets
the torque command to zero and drops to standby; close() hands the controller back to manual.
A latched fault at connect is not reset by the driver: an operator resets it at the controller.

Setpoints and readings are hardware-domain SI by signal name; the wire carries rpm, percent,
N*m, V, A. Every setpoint is acknowledged (status 0) and read back. The code table below is the
one `hilmesh instrument-sim --model engine|motor` speaks; map a controller's manual onto it.

URL settings: `component` (engine | motor), `baud` (9600), `timeout` (0.5 s), `timeouts` (3),
`spacing` (0.01 s), `watchdog` (s, the controller's EWDG; off by default), `measure` (signals),
`trace` (serial only: a pyserial spy hex trace to this file).

Every frame waits `spacing` after the last reply, so a step (a set and its read-back per
setpoint, a read per measured signal) takes at least spacing x frames: `min_step()`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
from collections.abc import Mapping
from typing import Any

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import Driver, DriverError, scheme_of
from hilmesh.stations.drivers.ak_wire import AkCode, AkMode
from hilmesh.stations.drivers.settings import number_setting, seconds_setting
from hilmesh.stations.errors import LinkDown
from hilmesh.stations.links.scpi_profile import DEFAULT_NUMBER
from hilmesh.stations.links.transport import (
    STREAMS,
    Link,
    address_of,
    open_port,
    port_url,
    wire_time,
)

log = logging.getLogger(__name__)

RPM = 2.0 * math.pi / 60.0
PERCENT = 0.01
# signal -> (set code, read code, SI per wire unit), per component on the dyno.
CODES: dict[str, dict[str, tuple[str, str, float]]] = {
    "engine": {"omega": ("EDRZ", "ADRZ", RPM), "theta_cmd": ("EGAS", "AGAS", PERCENT)},
    "motor": {
        "Omega": ("EDRZ", "ADRZ", RPM),
        "theta": ("EGAS", "AGAS", PERCENT),
        "V": ("EUBS", "AUBS", 1.0),
    },
}
READS: dict[str, dict[str, tuple[str, float]]] = {
    "engine": {"T": ("ADRM", 1.0), "omega": ("ADRZ", RPM), "theta_cmd": ("AGAS", PERCENT)},
    "motor": {
        "T": ("ADRM", 1.0),
        "I": ("AIBS", 1.0),
        "Omega": ("ADRZ", RPM),
        "theta": ("AGAS", PERCENT),
        "V": ("AUBS", 1.0),
    },
}
MEASURE = {"engine": "T,omega", "motor": "I,T,Omega"}
TORQUE_COMMAND = {"engine": "theta_cmd", "motor": "theta"}
SETTINGS = ("component", "baud", "timeout", "timeouts", "spacing", "watchdog", "measure", "trace")
FRAME_BYTES = 24  # a typical frame with its data, and its reply, for the wire-time estimate
STATUS = {
    1: "not in remote",
    2: "drive disabled",
    3: "out of range",
    4: "unknown function",
    5: "bad data",
    9: "fault latched",
}
_REPLY = re.compile(r"^.(?P<code>[A-Z]{4}) (?P<status>\d)(?: (?P<data>.*))?$")
_NUMBER = re.compile(DEFAULT_NUMBER)


class AkDriver(Driver):
    """One dyno controller; see the module docstring."""

    def __init__(self, url: str, query: Mapping[str, str], transport: str) -> None:
        if transport not in STREAMS:
            raise ConfigError(url, f"unknown transport (known: ak+{'|'.join(STREAMS)})")
        self.url = url
        self.transport = transport
        for key in query:
            if key not in SETTINGS:
                raise ConfigError(url, f"unknown setting (known: {', '.join(SETTINGS)})", key)
        self.component: str = query.get("component", "engine")
        if self.component not in CODES:
            raise ConfigError(url, f"must be one of {', '.join(CODES)}", "component")
        self.baud = int(number_setting(url, "baud", query.get("baud", 9600), 1, 10_000_000))
        self.wire = "baud" in query
        self.timeout = seconds_setting(url, "timeout", query.get("timeout", 0.5), 1e-3, 60.0)
        self.timeouts = int(number_setting(url, "timeouts", query.get("timeouts", 3), 1, 1000))
        self.spacing = seconds_setting(url, "spacing", query.get("spacing", 0.01), 0.0, 10.0)
        wd = query.get("watchdog")
        self.watchdog = None if wd is None else seconds_setting(url, "watchdog", wd, 0.0, 3600.0)
        self.signals = tuple(
            s.strip() for s in query.get("measure", MEASURE[self.component]).split(",") if s
        )
        for signal in self.signals:
            if signal not in READS[self.component]:
                raise ConfigError(
                    url, f"a {self.component} dyno cannot measure {signal!r}", "measure"
                )
        self.address = address_of(url, transport)
        self._target = port_url(url, transport, query.get("trace"))
        self.link: Link | None = None
        self.mode = ""
        self.enabled = False
        self.safe_errors: list[str] = []

    def min_step(self) -> float:
        """Spacing times the frames of one step: a set and its read-back per setpoint of the
        component, one read per measured signal, plus the wire time on a serial line whose
        `baud` was given (a pty or USB CDC port ignores the default one)."""
        frames = 2 * len(CODES[self.component]) + len(self.signals)
        wire = wire_time(2 * FRAME_BYTES * frames, self.baud, self.transport)
        return frames * self.spacing + (wire if self.wire else 0.0)

    def check(self) -> None:
        """The status query: DriverError when the controller is gone or reports a fault."""
        status = self._ask(AkCode.STATUS)
        if "FAULT" in status.split():
            raise DriverError(f"{self.url}: the controller reports a latched fault ({status!r})")

    def open(self) -> None:
        self.enabled = False
        port = open_port(self.url, self._target, self.baud, self.timeout)
        self.link = Link(
            port, "\x03", self.timeout, self.spacing, self.timeouts, self.address, start="\x02"
        )
        try:
            status = self._ask(AkCode.STATUS)
            if "FAULT" in status.split():
                raise DriverError(
                    f"{self.url}: the controller reports a latched fault "
                    f"({status!r}); an operator must reset it"
                )
            self._ask(AkMode.REMOTE)  # take control from the front panel
            if self.watchdog is not None:
                self._ask(AkCode.WATCHDOG, format(self.watchdog, ".6g"))
            self._ask(AkMode.STANDBY)  # drive disabled until the first setpoint
            self.enabled = False
            self.mode = self._ask(AkCode.STATUS).split()[0]
            if self.mode != AkMode.STANDBY:
                raise DriverError(f"{self.url}: controller did not go to standby: {self.mode!r}")
        except DriverError:
            self._drop()
            raise

    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        codes = CODES[self.component]
        for name, value in setpoints.items():
            if name not in codes:
                raise DriverError(
                    f"{self.url}: no setpoint {name!r} on a {self.component} dyno "
                    f"(takes {', '.join(codes)})"
                )
            if not math.isfinite(value):
                raise DriverError(f"{self.url}: setpoint {name} = {value!r} is not finite")
        if not self.enabled:
            self._ask(AkMode.REMOTE)  # drive enable
            self.enabled = True
        try:
            for name, value in setpoints.items():
                set_code, read_code, scale = codes[name]
                wire = float(format(value / scale, ".6g"))
                self._ask(set_code, format(wire, ".6g"))
                read = self._number(read_code)
                if abs(read - wire) > 1e-6 + 1e-5 * abs(wire):
                    raise DriverError(f"{self.url}: {name} set to {wire:g}, reads back {read:g}")
        except DriverError:
            self.enabled = False
            raise

    def measure(self) -> dict[str, float]:
        reads = READS[self.component]
        return {sig: self._number(reads[sig][0]) * reads[sig][1] for sig in self.signals}

    def safe(self) -> None:
        """Torque command to zero, drive disabled (standby); logs and records, never raises."""
        if self.link is None:
            return
        self.enabled = False
        set_code = CODES[self.component][TORQUE_COMMAND[self.component]][0]
        for code, data in ((set_code, "0"), (AkMode.STANDBY, "")):
            try:
                self._ask(code, data)
            except LinkDown as exc:
                self._safe_failed(f"{code}: {exc}")
                return
            except Exception as exc:  # whatever goes wrong, the next step is still tried
                self._safe_failed(f"{code}: {exc}")

    def close(self) -> None:
        if self.link is None:
            return
        self.safe()
        try:
            self._ask(AkMode.MANUAL)  # hand the controller back to the front panel
        except DriverError as exc:
            log.warning("%s: could not hand back to manual: %s", self.url, exc)
        self._drop()

    def reset_fault(self) -> None:
        """Clear the controller's latched fault (an operator's reset); on a closed driver over
        a link of its own, since `open()` refuses a controller that reports one."""
        if self.link is not None:
            self._ask(AkCode.RESET)
            return
        port = open_port(self.url, self._target, self.baud, self.timeout)
        self.link = Link(
            port, "\x03", self.timeout, self.spacing, self.timeouts, self.address, start="\x02"
        )
        try:
            self._ask(AkCode.RESET)
        finally:
            self._drop()

    def info(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "driver": f"ak+{self.transport}",
            "component": self.component,
            "mode": self.mode,
            "counters": self.link.counters() if self.link is not None else {},
            "safe_errors": list(self.safe_errors),
        }

    def _ask(self, code: str, data: str = "") -> str:
        """Send one frame, check the echo and the status; the reply's data."""
        if self.link is None:
            raise DriverError(f"{self.url}: not open")
        link = self.link
        reply = link.query(f" {code} K0" + (f" {data}" if data else ""))
        match = _REPLY.fullmatch(reply)
        if match is None or match.group("code") != code:
            link.garbage += 1
            raise DriverError(f"{self.url}: garbage reply to {code}: {reply[:60]!r}")
        status = int(match.group("status"))
        if status != 0:
            errors = ""
            if code != AkCode.ERRORS:
                with contextlib.suppress(DriverError):
                    errors = f"; error list {self._ask(AkCode.ERRORS)!r}"
            why = STATUS.get(status, "error")
            raise DriverError(f"{self.url}: {code} {data} refused: status {status} ({why}){errors}")
        return match.group("data") or ""

    def _number(self, code: str) -> float:
        data = self._ask(code)
        match = _NUMBER.fullmatch(data)
        value = float(match.group(1)) if match else math.nan
        if not math.isfinite(value):
            if self.link is not None:
                self.link.garbage += 1
            raise DriverError(f"{self.url}: garbage value from {code}: {data[:60]!r}")
        return value

    def _drop(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None


def factory(url: str, query: Mapping[str, str]) -> AkDriver:
    """`ak+<transport>://...`: serial, tcp or a pyserial URL handler."""
    return AkDriver(url, query, scheme_of(url).partition("+")[2])
