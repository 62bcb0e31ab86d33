"""Physical faults through a CAN device: declared only when the device announces them in the
vendor status frame (a real inverter sends none, so the station refuses every physical kind),
sent as vendor fault command frames (hilmesh.stations.drivers.physical_wire). A command is not
acknowledged on the wire; the status frame, every 100 ms, says which faults are active (info)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import can

from hilmesh.stations.drivers import physical, physical_wire
from hilmesh.stations.errors import DriverError


class FaultLink(can.Listener):
    """The device's last fault status, and the fault commands sent to it."""

    def __init__(self, bus: can.BusABC, component: str, url: str) -> None:
        self.bus, self.component, self.url = bus, component, url
        self.kinds: tuple[str, ...] = ()
        self.active: tuple[str, ...] = ()
        self.heard: float | None = None

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == physical_wire.FAULT_STATUS_ID and not msg.is_extended_id:
            kinds, active = physical_wire.can_parse_status(bytes(msg.data))
            allowed = physical.kinds_of(self.component)
            self.kinds = tuple(k for k in kinds if k in allowed)
            self.active, self.heard = active, time.monotonic()

    def send(self, op: int, kind: str | None, signal: str | None, value: float) -> None:
        data = physical_wire.can_command(op, self.component, kind, signal, value)
        msg = can.Message(arbitration_id=physical_wire.FAULT_COMMAND_ID, data=data)
        msg.is_extended_id = False
        try:
            self.bus.send(msg, timeout=0.1)
        except can.CanError as exc:
            raise DriverError(f"{self.url}: fault command not sent: {exc}") from None


class CanFaults:
    """The Driver's fault_kinds / inject / clear for a CAN device (a mixin of CanDriver)."""

    url: str
    fault_link: FaultLink | None = None
    n_cells = 1.0  # of the rating, from configure()

    def fault_kinds(self) -> Mapping[str, Mapping[str, str]]:
        link = self.fault_link
        return {k: physical.KINDS[k] for k in link.kinds} if link is not None else {}

    def inject(self, fault: str, signal: str | None, params: Mapping[str, float]) -> None:
        link = self.fault_link
        if link is None or fault not in link.kinds:
            raise DriverError(f"{self.url}: no physical fault {fault!r}")
        try:
            physical.check(link.component, fault, params, self.n_cells)
        except ValueError as exc:
            raise DriverError(f"{self.url}: {exc}") from None
        value = physical_wire.value_of(fault, params)
        link.send(physical_wire.INSERT, fault, signal, value)

    def clear(self, fault: str) -> None:
        link = self.fault_link
        if link is not None and fault in link.kinds:
            link.send(physical_wire.CLEAR, fault, None, 0.0)

    def fault_info(self) -> dict[str, Any]:
        link = self.fault_link
        if link is None or link.heard is None:
            return {}
        return {"physical_faults": list(link.kinds), "physical_active": list(link.active)}
