"""Physical faults of a simulated CAN device, reached in-band on its own bus: it announces the
kinds it takes (and those active) in the vendor status frame and takes the host's fault command
frames (hilmesh.stations.drivers.physical_wire). What a fault does is physical's: the model gets
`drive` (a stalled dyno's shaft does not turn, an open circuit carries no current), the frames
it sends carry `sense` (shorted cells, a failed sensor).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import can

from hilmesh.stations.drivers import physical, physical_wire

log = logging.getLogger(__name__)


class FaultPort(can.Listener):
    """The device's active physical faults, its status frame and the command frames it takes."""

    def __init__(
        self,
        bus: can.BusABC,
        component: str,
        n_cells: float,
        lock: threading.Condition,
        event: Callable[[str], None],
    ) -> None:
        self.bus = bus
        self.component = component
        self.n_cells = n_cells
        self.lock = lock
        self.event = event
        self.kinds = tuple(physical.kinds_of(component))
        self.active: dict[str, dict[str, Any]] = {}
        self.refused = 0
        self._task: Any = None

    def start(self) -> None:
        self._task = self.bus.send_periodic(self._status(), physical_wire.STATUS_CYCLE_S)

    def stop(self) -> None:
        if self._task is not None:
            self._task.stop()
            self._task = None

    def drive(self, inputs: dict[str, float]) -> dict[str, float]:
        return physical.drive(self.component, self.active, inputs) if self.active else inputs

    def sense(self, measured: dict[str, float]) -> dict[str, float]:
        return physical.sense(self.active, measured, self.n_cells) if self.active else measured

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != physical_wire.FAULT_COMMAND_ID or msg.is_extended_id:
            return
        try:
            op, kind, params = physical_wire.can_parse_command(self.component, bytes(msg.data))
            if kind is not None and op == physical_wire.INSERT:
                physical.check(self.component, kind, params, self.n_cells)
        except ValueError as exc:  # counted and reported; the device goes on
            self.refused += 1
            self.event(f"fault command refused: {exc}")
            return
        with self.lock:
            if op == physical_wire.CLEAR_ALL:
                self.active.clear()
            elif op == physical_wire.CLEAR and kind is not None:
                self.active.pop(kind, None)
            elif kind is not None:
                self.active[kind] = params
        self.event(f"physical faults now: {', '.join(self.active) or 'none'}")
        if self._task is not None:
            self._task.modify_data(self._status())

    def _status(self) -> can.Message:
        data = physical_wire.can_status(self.kinds, tuple(self.active))
        return can.Message(
            arbitration_id=physical_wire.FAULT_STATUS_ID, data=data, is_extended_id=False
        )
