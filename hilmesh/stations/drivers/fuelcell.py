"""Fuel-cell bench driver: `fc+tcp://LOAD_HOST:PORT?modbus=HOST:PORT&unit=1&temp_max=90`.

A fuel-cell bench is driven through its electronic load (SCPI, power mode) and a Modbus
sub-device for the H2 valve and the stack temperature. The load is a
`ScpiDriver` over `scpi+tcp` (composition: its read-backs, error-queue checks and safe state
are reused as they are); the sub-device is read with pymodbus. Register map: the table in
hilmesh.stations.drivers.fcbench_map, which the bench's emulator serves.

The H2 valve is opened on open() and read back; every apply() first confirms on the device
that it is open and that the stack temperature is at most `temp_max`, so power is never drawn
from a starved or overheated stack. Safe state: load setpoint 0 and output off,
then the H2 valve closed and read back; safe() never raises and records what failed.

Physical faults (an emulated bench only): the load's (`sensor` on P, from its emulator, see
scpi_faults) and the sub-device's test block (`starve`: the H2 supply fails), read at open;
a bench without that block answers exception 2 and takes none.

URL settings: `modbus` host:port of the sub-device (required), `unit` (1), `temp_max` (degC,
90), `modbus_timeout` (s, 0.5); every other setting goes to the load (see scpi), with
`measure` defaulting to P.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any
from urllib.parse import urlencode, urlsplit

from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import Driver, DriverError, Window, physical, physical_wire
from hilmesh.stations.drivers import fcbench_map as regmap
from hilmesh.stations.drivers.scpi import ScpiDriver
from hilmesh.stations.drivers.settings import number_setting

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

log = logging.getLogger(__name__)

VALVE_COIL = regmap.VALVE.address
TEMPERATURE_REGISTER = regmap.TEMPERATURE.address  # the H2 pressure follows it
assert regmap.PRESSURE.address == TEMPERATURE_REGISTER + 1
OWN_SETTINGS = ("modbus", "unit", "temp_max", "modbus_timeout")


class FuelCellDriver(Driver):
    """Electronic load (SCPI) + Modbus sub-device (H2 valve, stack temperature)."""

    def __init__(self, url: str, query: Mapping[str, str]) -> None:
        self.url = url
        parts = urlsplit(url)
        if not parts.hostname or not parts.port:
            raise ConfigError(url, "the load needs host:port")
        target = query.get("modbus", "")
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(url, f"needs modbus=HOST:PORT, got {target!r}", "modbus")
        self.modbus_host, self.modbus_port = host, int(port)
        self.unit = int(number_setting(url, "unit", query.get("unit", "1"), 0, 247))
        self.temp_max = number_setting(url, "temp_max", query.get("temp_max", "90"), -50, 1000)
        self.modbus_timeout = number_setting(
            url, "modbus_timeout", query.get("modbus_timeout", "0.5"), 0.01, 60
        )
        rest = {k: v for k, v in query.items() if k not in OWN_SETTINGS}
        rest.setdefault("measure", "P")
        load_url = f"scpi+tcp://{parts.hostname}:{parts.port}"
        if rest:
            load_url += "?" + urlencode(rest)
        self.load = ScpiDriver(load_url, rest, "tcp")
        self.client: ModbusTcpClient | None = None
        self.valve_open = False
        self.temperature = math.nan
        self.pressure = math.nan
        self.errors: list[str] = []
        self.bench_kinds: tuple[str, ...] = ()  # physical faults of the sub-device
        self.bench_active: tuple[str, ...] = ()

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        self.load.open()
        try:
            client = ModbusTcpClient(
                self.modbus_host,
                port=self.modbus_port,
                timeout=self.modbus_timeout,
                retries=0,
                reconnect_delay=0,
            )
            if not client.connect():
                raise DriverError(
                    f"{self.url}: cannot connect to the Modbus sub-device at "
                    f"{self.modbus_host}:{self.modbus_port}"
                )
            self.client = client
            self.valve_open = self._read_valve()
            self._read_temperature()
            self._discover_faults()
            self._set_valve(True)
        except Exception:
            self._drop_modbus()
            self.load.close()
            raise

    def configure(self, limits: Mapping[str, Window], rating: Rating) -> None:
        self.load.configure(limits, rating)

    def min_step(self) -> float:
        """The load's; the Modbus reads of a step have no spacing of their own."""
        return self.load.min_step()

    def check(self) -> None:
        """The load's identity and a Modbus read: both devices still answer."""
        self.load.check()
        self._read_temperature()

    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        self._may_draw()
        self.load.apply(setpoints, t)

    def exchange(self, setpoints: Mapping[str, float], t: float) -> dict[str, float]:
        self._may_draw()
        out = self.load.exchange(setpoints, t)
        out["T_stack"] = self._read_temperature()
        return out

    def _may_draw(self) -> None:
        """Power only from a stack whose H2 valve is open and whose temperature is in range."""
        if not self._read_valve():
            raise DriverError(f"{self.url}: H2 valve is not open: power refused")
        temperature = self._read_temperature()
        if temperature > self.temp_max:
            raise DriverError(
                f"{self.url}: stack temperature {temperature:.1f} degC above "
                f"temp_max {self.temp_max:g} degC: power refused"
            )

    def measure(self) -> dict[str, float]:
        out = self.load.measure()
        out["T_stack"] = self._read_temperature()
        return out

    def safe(self) -> None:
        """Load to 0 and off, then the H2 valve closed; never raises (errors go to info())."""
        before = len(self.load.safe_errors)
        self.load.safe()
        self.errors.extend(f"load: {e}" for e in self.load.safe_errors[before:])
        if self.client is None:
            return
        try:
            self._set_valve(False)
        except Exception as exc:  # the safe state runs on every exit path: record, go on
            log.error("%s: H2 valve not confirmed closed: %s", self.url, exc)
            self.errors.append(f"valve: {exc}")

    def close(self) -> None:
        self.safe()
        self._drop_modbus()
        self.load.close()

    # -- physical faults ---------------------------------------------------------------------
    def fault_kinds(self) -> Mapping[str, Mapping[str, str]]:
        kinds = dict(self.load.fault_kinds())
        kinds.update({k: physical.KINDS[k] for k in self.bench_kinds})
        return kinds

    def inject(self, fault: str, signal: str | None, params: Mapping[str, float]) -> None:
        if fault not in self.bench_kinds:
            self.load.inject(fault, signal, params)
            return
        self._write_faults((*self.bench_active, fault))

    def clear(self, fault: str) -> None:
        if fault in self.bench_kinds:
            self._write_faults(tuple(k for k in self.bench_active if k != fault))
        else:
            self.load.clear(fault)

    def _discover_faults(self) -> None:
        self.bench_kinds = self.bench_active = ()
        block = regmap.FAULT_KINDS.address
        assert regmap.FAULT_ACTIVE.address == block + 1
        try:
            reply = self._call("read of the test block", "read_holding_registers", block, count=2)
        except DriverError:  # a bench without a test block: no physical faults of its own
            return
        allowed = physical.kinds_of("fuelcell")
        kinds = physical_wire.unmask(reply.registers[0])
        self.bench_kinds = tuple(k for k in kinds if k in allowed)
        self.bench_active = physical_wire.unmask(reply.registers[1])

    def _write_faults(self, active: tuple[str, ...]) -> None:
        address = regmap.FAULT_ACTIVE.address
        self._call("write of the test block", "write_register", address, physical_wire.mask(active))
        self.bench_active = tuple(dict.fromkeys(active))

    def info(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "driver": "fc+tcp",
            "load": self.load.info(),
            "modbus": f"{self.modbus_host}:{self.modbus_port}",
            "unit": self.unit,
            "valve_open": self.valve_open,
            "T_stack": self.temperature,
            "p_h2": self.pressure,
            "temp_max": self.temp_max,
            "errors": list(self.errors),
            "physical_faults": [*self.load.emulated, *self.bench_kinds],
            "physical_active": list(self.bench_active),
        }

    # -- Modbus ------------------------------------------------------------------------------
    def _modbus(self) -> ModbusTcpClient:
        if self.client is None:
            raise DriverError(f"{self.url}: Modbus sub-device not connected")
        return self.client

    def _call(self, what: str, method: str, *args: Any, **kwargs: Any) -> Any:
        try:
            reply = getattr(self._modbus(), method)(*args, device_id=self.unit, **kwargs)
        except (ModbusException, OSError) as exc:
            raise DriverError(f"{self.url}: Modbus {what} failed: {exc}") from None
        if reply.isError():
            raise DriverError(f"{self.url}: Modbus {what} refused: {reply}")
        return reply

    def _read_valve(self) -> bool:
        reply = self._call("read of the H2 valve coil", "read_coils", VALVE_COIL, count=1)
        self.valve_open = bool(reply.bits[0])
        return self.valve_open

    def _read_temperature(self) -> float:
        reply = self._call(
            "read of the stack temperature", "read_holding_registers", TEMPERATURE_REGISTER, count=2
        )
        if len(reply.registers) != 2:
            raise DriverError(f"{self.url}: Modbus temperature reply too short: {reply}")
        self.temperature = reply.registers[0] / 10.0
        self.pressure = reply.registers[1] / 100.0
        return self.temperature

    def _set_valve(self, open_: bool) -> None:
        word = "open" if open_ else "close"
        self._call(f"write of the H2 valve ({word})", "write_coil", VALVE_COIL, open_)
        if self._read_valve() != open_:
            raise DriverError(f"{self.url}: H2 valve did not {word} (coil reads back wrong)")

    def _drop_modbus(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception as exc:
                log.debug("%s: Modbus close: %s", self.url, exc)
            self.client = None


def factory(url: str, query: Mapping[str, str]) -> FuelCellDriver:
    return FuelCellDriver(url, query)
