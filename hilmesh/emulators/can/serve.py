"""Serve a simulated CAN device on a python-can bus until stopped (`hilmesh instrument-sim --can`).

`virtual` buses reach only other buses of the same process. Across processes: `socketcand`
(this process serves socketcand's protocol on loopback TCP, `port` 0 by default: a free one,
named on the ready line `tcp HOST:PORT`, so `hilmesh up` fills it into the driver's URL),
`udp_multicast` (inside a network namespace whose loopback carries the multicast group, never
on a machine's outside interface), or a real interface such as socketcan.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any, TextIO

import can

from hilmesh.emulators.can.device import CanDevice
from hilmesh.emulators.can.socketcand import DEFAULT_CHANNEL, SocketcandBus
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.stations.drivers.can.mapping import load_map

DEFAULT_MAPS = {"motor": "motor-inverter", "battery": "bms-battery"}
DEFAULT_CHANNELS = {
    "udp_multicast": "239.74.163.2",
    "virtual": "hilmesh",
    "socketcand": DEFAULT_CHANNEL,
}


def serve(
    interface: str,
    channel: str | None,
    rating: Any,
    *,
    map_name: str | None = None,
    dbc: str | None = None,
    conditions: Mapping[str, float] | None = None,
    bus_options: Mapping[str, Any] | None = None,
    cmd_timeout: float = 0.1,
    stop: threading.Event,
    ready: Callable[[str], None],
    trace: TextIO | None = None,
) -> CanDevice:
    """Run one device until `stop` is set; `ready(where)` once frames flow. Returns the device
    (its events) after the bus is shut down."""
    from hilmesh.components import registry

    name = map_name or DEFAULT_MAPS.get(rating.component)
    if name is None:
        known = ", ".join(DEFAULT_MAPS)
        raise ConfigError("--can", f"no CAN device for kind {rating.component} (built-in: {known})")
    canmap = load_map(name, dbc)
    if canmap.component != rating.component:
        raise ConfigError(canmap.origin, f"maps a {canmap.component}, not a {rating.component}")
    channel = channel or DEFAULT_CHANNELS.get(interface)
    bus, where = _open(interface, channel, dict(bus_options or {}))
    try:
        try:
            device = CanDevice(
                bus,
                canmap,
                registry.model(rating),
                cmd_timeout=cmd_timeout,
                conditions=conditions,
            )
        except (TypeError, ValueError, KeyError) as exc:
            raise HilmeshError(f"instrument-sim: {exc}") from None
        device.start()
        ready(f"{where} ({canmap.name})")
        shown = 0
        while not stop.wait(0.1):
            shown = _show(device, shown, trace)
        _show(device, shown, trace)
        device.stop()
    finally:
        bus.shutdown()
    return device


def _open(interface: str, channel: str | None, options: dict[str, Any]) -> tuple[can.BusABC, str]:
    """The device's bus and where it is, for the ready line."""
    try:
        if interface == "socketcand":
            server = SocketcandBus(channel or DEFAULT_CHANNEL, **options)
            host, port = server.address
            return server, f"tcp {host}:{port} socketcand {server.channel}"
        bus = can.Bus(interface=interface, channel=channel, **options)
        return bus, f"can {interface} {channel}"
    except Exception as exc:  # python-can raises many kinds for a missing interface
        text = str(exc).strip().splitlines()
        raise HilmeshError(
            f"cannot open CAN interface {interface} {channel}: {text[0] if text else exc}"
        ) from None


def _show(device: CanDevice, shown: int, trace: TextIO | None) -> int:
    events = device.events
    if trace is not None and len(events) > shown:
        trace.write("".join(f"! {e}\n" for e in events[shown:]))
        trace.flush()
    return len(events)
