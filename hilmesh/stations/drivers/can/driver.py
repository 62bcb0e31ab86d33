"""CAN station driver: `can+<interface>://<channel>?map=NAME|FILE[&dbc=FILE]` on python-can.

Any python-can interface works (socketcan, pcan, kvaser, vector, virtual, udp_multicast, ...):
`can+socketcan://can0?map=motor-inverter`, `can+pcan://PCAN_USBBUS1?map=my.toml&bitrate=500000`.
A socketcand server (a real one, or `hilmesh instrument-sim --can socketcand`) is named by its
address, the interface it serves by `channel` (default can0):
`can+socketcand://127.0.0.1:29536?channel=can0&map=motor-inverter`.
The map (see mapping) says which DBC message and signal carries each component signal.

Commands go out periodically at their cycle time with their alive counter and checksum (see
bus); a step (`exchange`) swaps in the new setpoints and returns the newest measurement of every
mapped signal: with `wait=latest` the newest within its message's timeout, with `wait=next` the
first frames that arrived after the frames carrying this step's setpoints went out (causal, for
lockstep; a step then takes up to one command and one measurement cycle). A measurement older
than its timeout is a DriverError, as are a latched device fault (its fault message or a fault
state), bad frames in a row, bus-off and error-passive.

The enable handshake walks the map's state sequence (e.g. STANDBY -> READY -> RUN), each state
requested and read back from the status message, before the first setpoint; `safe()` sends the
map's safe frames in order (torque 0, then standby read back) and never raises. A device fault
latches until an operator resets it (`reset_fault()` pulses the map's reset signal); `open()`
refuses a device that reports one.

URL settings (URL, else the map's `[settings]`, else the default): `map` (required), `dbc`,
`channel` (socketcand only),
`wait` (latest | next), `bad_limit` (3), `max_step` (largest alive-counter step accepted, 2),
`timeout` (every measurement's timeout, default the map's), `handshake_timeout` (the map's),
`bitrate`, and `bus_<name>=<value>` passed to `can.Bus` (e.g. `bus_port=43114`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import can

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import Driver, DriverError, Window, scheme_of
from hilmesh.stations.drivers.can import fresh
from hilmesh.stations.drivers.can.bus import Inbox, Outbox
from hilmesh.stations.drivers.can.faults import CanFaults, FaultLink
from hilmesh.stations.drivers.can.frames import FrameCodec
from hilmesh.stations.drivers.can.mapping import bare_message, load_map
from hilmesh.stations.drivers.can.socketcand import client_args, reachable
from hilmesh.stations.drivers.can.states import DeviceStates
from hilmesh.stations.drivers.settings import number_setting, seconds_setting

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

log = logging.getLogger(__name__)

SETTINGS = (
    "map",
    "channel",
    "dbc",
    "wait",
    "bad_limit",
    "max_step",
    "timeout",
    "handshake_timeout",
    "bitrate",
)


def bus_kwargs(url: str, query: Mapping[str, str]) -> dict[str, Any]:
    """`bitrate` and `bus_<name>` settings as python-can keyword arguments (numbers as numbers)."""
    out: dict[str, Any] = {}
    for key, text in query.items():
        if key == "bitrate" or key.startswith("bus_"):
            name = key.removeprefix("bus_")
            try:
                out[name] = int(text)
            except ValueError:
                try:
                    out[name] = float(text)
                except ValueError:
                    out[name] = {"true": True, "false": False}.get(text.lower(), text)
        elif key not in SETTINGS:
            raise ConfigError(url, f"unknown setting (known: {', '.join(SETTINGS)}, bus_*)", key)
    return out


class Wait(StrEnum):
    """How fresh a measurement must be (the URL's `wait`)."""

    LATEST = "latest"  # the newest frame within its message's timeout
    NEXT = "next"  # a frame that arrived after the step's commands went out


class CanDriver(CanFaults, DeviceStates, Driver):
    """One CAN device (inverter, engine or fuel-cell controller, BMS) through a map and a DBC."""

    def __init__(self, url: str, query: Mapping[str, str]) -> None:
        self.url = url
        self.interface = scheme_of(url).partition("+")[2]
        if not self.interface:
            raise ConfigError(url, "names no python-can interface (can+socketcan://can0 ...)")
        self.channel = url.partition("://")[2].split("?", 1)[0] or None
        self.kwargs = bus_kwargs(url, query)
        if self.interface == "socketcand":  # the URL names the server; `channel` its interface
            found = client_args(url, self.channel or "", query)
            self.channel = found.pop("channel")
            self.kwargs = {**found, **self.kwargs}
        elif "channel" in query:
            raise ConfigError(url, "is for socketcand; the URL names the channel", "channel")
        if not query.get("map"):
            raise ConfigError(url, "needs map=NAME or a map file", "map")
        self.map = load_map(query["map"], query.get("dbc") or None)
        self.component = self.map.component
        merged: dict[str, Any] = {**self.map.settings, **query}
        wait = str(merged.get("wait", Wait.LATEST))
        if wait not in tuple(Wait):
            raise ConfigError(url, "must be latest or next", "wait")
        self.wait = Wait(wait)
        self.bad_limit = int(number_setting(url, "bad_limit", merged.get("bad_limit", 3), 1, 1000))
        self.max_step = int(number_setting(url, "max_step", merged.get("max_step", 2), 1, 255))
        timeout = merged.get("timeout")
        self.timeout = (
            None if timeout is None else seconds_setting(url, "timeout", timeout, 1e-3, 60)
        )
        hs = self.map.handshake
        self.handshake_timeout = seconds_setting(
            url,
            "handshake_timeout",
            merged.get("handshake_timeout", hs.timeout if hs else 1.0),
            0.01,
            600,
        )
        self.inputs = tuple(s.name for m in self.map.commands.values() for s in m.signals)
        self.lock = threading.Condition()
        self.bus: can.BusABC | None = None
        self.notifier: can.Notifier | None = None
        self.inbox: Inbox | None = None
        self.outbox: Outbox | None = None
        self.running = False
        self.status: int | None = None
        self.safe_errors: list[str] = []
        self._opened = 0.0

    # -- start ---------------------------------------------------------------------------------
    def configure(self, limits: Mapping[str, Window], rating: Rating) -> None:
        """Every commanded window must fit its DBC signal's range, or a clamped setpoint could
        still not be encoded."""
        self.n_cells = float(rating.values.get("n_cells", 1.0))
        for name in self.inputs:
            window = limits.get(name)
            found = self.map.command_of(name)
            if window is None or found is None:
                continue
            message, sig = found
            dbc = self.map.db.get_message_by_name(message.name).get_signal_by_name(sig.dbc)
            if dbc.minimum is None or dbc.maximum is None:
                continue
            lo, hi = sorted((dbc.minimum * sig.factor, dbc.maximum * sig.factor))
            if window[0] < lo - 1e-12 or window[1] > hi + 1e-12:
                raise ConfigError(
                    self.url,
                    f"the station's {name} window [{window[0]:g}, {window[1]:g}] is wider than "
                    f"{sig.dbc}'s range [{lo:g}, {hi:g}] (SI)",
                    "limits",
                )

    def min_step(self) -> float:
        """The slowest command cycle (a step shorter than it never reaches the device), plus the
        slowest measurement cycle when each step waits for the frames that follow it."""
        command = max(m.cycle for m in self.map.commands.values())
        if self.wait is Wait.LATEST:
            return command
        return command + max((m.cycle for m in self.map.measurements.values()), default=0.0)

    def open(self) -> None:
        """Bus up, command frames flowing with the standby request, the device's standby read
        back; a device that reports a fault is refused (an operator resets it)."""
        self._connect()
        try:
            hs = self.map.handshake
            if hs is not None:
                self._await_state(hs.sequence[0], "standby")
            else:
                self._await(lambda: bool(self.inbox and self.inbox.arrived), "any measurement")
        except Exception:
            self._shutdown()
            raise

    def _connect(self) -> None:
        self.running = False
        self.status = None
        db = self.map.db
        codecs = {n: FrameCodec(db, m, self.max_step) for n, m in self.map.commands.items()}
        values = {n: c.defaults() for n, c in codecs.items()}
        hs = self.map.handshake
        if hs is not None:
            values[hs.request[0]][hs.request[1]] = hs.sequence[0]
        received = [FrameCodec(db, m, self.max_step) for m in self.map.measurements.values()]
        faults = self.map.faults
        if faults is not None and faults.message not in self.map.measurements:
            fault_msg = db.get_message_by_name(faults.message)
            received.append(FrameCodec(db, bare_message(fault_msg), self.max_step))
        if self.interface == "socketcand":
            why = reachable(self.kwargs["host"], self.kwargs["port"])
            if why is not None:
                raise DriverError(f"{self.url}: {why}")
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, **self.kwargs)
        except Exception as exc:  # python-can raises many kinds for a missing or busy interface
            raise DriverError(
                f"{self.url}: cannot open CAN interface {self.interface} {self.channel}: "
                f"{_first_line(exc)}"
            ) from None
        self.inbox = Inbox(received, self.bad_limit, self.lock, self._on_frame)
        self.outbox = Outbox(self.bus, codecs, values, self.lock)
        self._opened = time.monotonic()
        try:
            self.fault_link = FaultLink(self.bus, self.map.component, self.url)
            self.notifier = can.Notifier(self.bus, [self.inbox, self.fault_link], timeout=0.05)
            self.outbox.start()
        except Exception as exc:
            self._shutdown()
            raise DriverError(f"{self.url}: cannot start CAN traffic: {_first_line(exc)}") from None

    def check(self) -> None:
        """Health while idle: no latched fault, the bus up, the device's frames still coming."""
        self._healthy()
        assert self.inbox is not None
        now = time.monotonic()
        with self.lock:
            for name, mapped in self.map.measurements.items():
                timeout = self.timeout or mapped.timeout
                age = now - self.inbox.arrived.get(name, self._opened)
                if age > timeout:
                    raise DriverError(
                        f"{self.url}: no {name} for {_ms(age)} (timeout {_ms(timeout)}): "
                        "device or bus gone?"
                    )

    # -- the step ------------------------------------------------------------------------------
    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        self._send(setpoints)

    def measure(self) -> dict[str, float]:
        return self._collect(0)

    def exchange(self, setpoints: Mapping[str, float], t: float) -> dict[str, float]:
        return self._collect(self._send(setpoints))

    def _send(self, setpoints: Mapping[str, float]) -> int:
        self._healthy()
        changes: dict[str, dict[str, float]] = {}
        for name, value in setpoints.items():
            found = self.map.command_of(name)
            if found is None:
                raise DriverError(
                    f"{self.url}: no setpoint {name!r} (takes {', '.join(self.inputs)})"
                )
            if not math.isfinite(value):
                raise DriverError(f"{self.url}: setpoint {name} = {value!r} is not finite")
            mapped, sig = found
            changes.setdefault(mapped.name, {})[sig.dbc] = value / sig.factor
        assert self.outbox is not None
        for message, values in changes.items():  # refuse a value the DBC cannot carry, here
            dbc = self.map.db.get_message_by_name(message)
            for signal, value in values.items():
                s = dbc.get_signal_by_name(signal)
                if (s.minimum is not None and value < s.minimum) or (
                    s.maximum is not None and value > s.maximum
                ):
                    raise DriverError(
                        f"{self.url}: {signal} = {value:g} outside its DBC range "
                        f"[{s.minimum:g}, {s.maximum:g}] {s.unit or ''}".rstrip()
                    )
        if not self.running:
            self._enable()
        return self.outbox.update(changes)

    def _collect(self, generation: int) -> dict[str, float]:
        """The measurement of every mapped signal, fresh as `wait` asks; DriverError on timeout."""
        assert self.inbox is not None
        inbox = self.inbox
        signals = {s.name: m for m in self.map.measurements.values() for s in m.signals}
        longest = max((self.timeout or m.timeout) for m in self.map.measurements.values())
        if self.wait is Wait.NEXT:  # the command's own frames go out first, at their cycle
            longest += max(m.cycle for m in self.map.commands.values())
        deadline = time.monotonic() + longest
        since = math.inf if self.wait is Wait.NEXT and generation else -math.inf
        with self.lock:
            while True:
                if inbox.fault is not None:
                    raise DriverError(f"{self.url}: {inbox.fault}")
                now = time.monotonic()
                if since == math.inf:  # fixed once known: later frames move nothing
                    assert self.outbox is not None
                    since = fresh.since(self.map, inbox, self.outbox, generation)
                stale = fresh.stale(signals, inbox.values, since, now, self.timeout)
                if not stale:
                    return {name: inbox.values[name][0] for name in signals}
                if now >= deadline:
                    name, m = stale[0]
                    raise DriverError(
                        f"{self.url}: no fresh {m.name} ({name}) within "
                        f"{_ms(self.timeout or m.timeout)} (measurement timeout)"
                    )
                self.lock.wait(deadline - now)

    def _healthy(self) -> None:
        if self.bus is None or self.inbox is None or self.outbox is None:
            raise DriverError(f"{self.url}: not open")
        if self.inbox.fault is not None:
            raise DriverError(f"{self.url}: {self.inbox.fault}")
        state = self.bus.state
        if state != can.BusState.ACTIVE:
            problem = "bus off" if state == can.BusState.ERROR else "error passive"
            self.inbox.latch(f"CAN {problem} on {self.interface} {self.channel}")
            raise DriverError(f"{self.url}: {self.inbox.fault}")
        if self.outbox.errors or not self.outbox.alive():
            why = "; ".join(self.outbox.errors[-1:]) or "periodic send stopped"
            self.inbox.latch(f"command frames no longer sent: {why}")
            raise DriverError(f"{self.url}: {self.inbox.fault}")

    def close(self) -> None:
        if self.bus is None:
            return
        self.safe()
        self._shutdown()

    def info(self) -> dict[str, Any]:
        inbox, outbox = self.inbox, self.outbox
        hs = self.map.handshake
        return {
            "url": self.url,
            "driver": f"can+{self.interface}",
            "map": self.map.name,
            "dbc": self.map.dbc_path,
            "wait": self.wait,
            "state": None if self.status is None or hs is None else hs.name(self.status),
            "running": self.running,
            "fault": inbox.fault if inbox else None,
            "counters": {
                **(dict(inbox.counters) if inbox else {}),
                "sent": outbox.frames if outbox else 0,
            },
            "safe_errors": list(self.safe_errors),
            **self.fault_info(),
        }

    def _shutdown(self) -> None:
        if self.outbox is not None:
            self.outbox.stop()
        if self.notifier is not None:
            self.notifier.stop(timeout=1.0)
            self.notifier = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:
                log.debug("%s: bus shutdown: %s", self.url, exc)
            self.bus = None
        self.running = False


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _ms(seconds: float) -> str:
    return "never" if not math.isfinite(seconds) else f"{seconds * 1000:.0f} ms"


def factory(url: str, query: Mapping[str, str]) -> CanDriver:
    return CanDriver(url, query)
