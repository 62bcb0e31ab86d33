"""Physical faults of the simulated SCPI instrument's unit, reached in-band through the vendor
subsystem `SIMulation:FAULt` (hilmesh.stations.drivers.physical_wire): an open circuit, shorted
cells, a failed sensor. What they do is hilmesh.stations.drivers.physical's, as in a `sim://`
plant: the plant gets `drive` (no current through an open circuit), the measurement queries
read `sense` (a shorted cell's share of the voltage gone, a failed sensor's fixed value). The
protections still watch the true terminals.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hilmesh.emulators.instrument import scpi
from hilmesh.emulators.instrument.plant import Port
from hilmesh.stations.drivers import physical, physical_wire

TAKEN = ("open", "short", "sensor")
"""The kinds an instrument's unit can be given here (of those its component can have)."""
MEASURED = ("V", "I", "P")
Handler = Callable[[list[str], bool], str | None]


class FaultBox:
    """The active faults of one instrument's unit and the handlers of `SIM:FAULt`."""

    def __init__(self, plant: Any) -> None:
        model = getattr(plant, "model", None)
        self.component = model.spec.name if model is not None else ""
        values = model.rating.values if model is not None else {}
        self.n_cells = float(values.get("n_cells", 1.0))
        self.kinds = tuple(k for k in physical.kinds_of(self.component) if k in TAKEN)
        self.active: dict[str, dict[str, Any]] = {}
        if hasattr(plant, "faults"):
            plant.faults = self.active  # the plant reads `drive` through the same table

    def sensed(self, port: Port) -> dict[str, float]:
        """What the instrument reads at its terminals under the active faults."""
        values = {"V": port.V, "I": port.I, "P": port.P}
        return physical.sense(self.active, values, self.n_cells) if self.active else values

    def entries(self) -> list[tuple[str, Handler]]:
        return [
            ("SIMulation:FAULt:CATalog", self._query(lambda: self.kinds)),
            ("SIMulation:FAULt:INSert", self._insert),
            ("SIMulation:FAULt:CLEar", self._clear),
            ("SIMulation:FAULt[:STATe]", self._query(lambda: tuple(self.active))),
        ]

    @staticmethod
    def _query(kinds: Any) -> Handler:
        def handler(params: list[str], query: bool) -> str | None:
            if not query:
                raise scpi.UNDEFINED_HEADER
            scpi.no_params(params)
            return physical_wire.kinds_text(kinds())

        return handler

    def _insert(self, params: list[str], query: bool) -> str | None:
        if query:
            raise scpi.UNDEFINED_HEADER
        try:
            kind, given = physical_wire.scpi_parse(params)
            if kind not in self.kinds:
                raise ValueError(f"this unit takes no {kind} (faults: {', '.join(self.kinds)})")
            physical.check(self.component, kind, given, self.n_cells)
            signal = given.get("signal")
            if "signal" in physical.KINDS[kind] and signal not in MEASURED:
                raise ValueError(f"{kind}: no sensor {signal!r} (sensors: V, I, P)")
        except ValueError as exc:
            text = str(exc).replace('"', "'")
            raise scpi.ScpiError(-222, f"Data out of range: {text}"[:120]) from None
        self.active[kind] = given
        return None

    def _clear(self, params: list[str], query: bool) -> str | None:
        if query:
            raise scpi.UNDEFINED_HEADER
        if not params:
            self.active.clear()
        for word in params:
            self.active.pop(word.lower(), None)
        return None
