"""Physical faults through a SCPI instrument: declared only when the instrument is its
profile's emulator (`*IDN?` is the profile's `[instrument] idn`), which says which kinds it
takes (`SIM:FAUL:CAT?`); then sent in-band and the error queue read back at once, so a fault the
unit cannot have is refused in the operator's reply (hilmesh.stations.drivers.physical_wire).
A real instrument is never asked: it declares none, and the station refuses every physical kind.
"""

from __future__ import annotations

from collections.abc import Mapping

from hilmesh.stations.drivers import physical, physical_wire
from hilmesh.stations.errors import DriverError
from hilmesh.stations.links.scpi_session import ScpiSession


class ScpiFaults(ScpiSession):
    """The Driver's fault_kinds / inject / clear for an SCPI unit (a mixin of ScpiDriver)."""

    identity: str
    kind: str | None = None  # the component kind, known from configure()
    emulated: tuple[str, ...] = ()

    def _discover_faults(self) -> None:
        """At connect: the kinds the emulator takes (none from a real instrument)."""
        self.emulated = ()
        if self.identity != self.profile.emulation.idn:
            return
        kinds = physical_wire.kinds_from(self._link().query(physical_wire.SCPI_CATALOG))
        allowed = physical.kinds_of(self.kind) if self.kind else physical.KINDS
        self.emulated = tuple(k for k in kinds if k in allowed)

    def fault_kinds(self) -> Mapping[str, Mapping[str, str]]:
        return {k: physical.KINDS[k] for k in self.emulated}

    def inject(self, fault: str, signal: str | None, params: Mapping[str, float]) -> None:
        if fault not in self.emulated:
            raise DriverError(f"{self.url}: no physical fault {fault!r}")
        self._fault_line(physical_wire.scpi_insert(fault, signal, params), f"inserting {fault}")

    def clear(self, fault: str) -> None:
        if fault in self.emulated and self.link is not None:
            self._fault_line(physical_wire.scpi_clear(fault), f"clearing {fault}")

    def _fault_line(self, line: str, what: str) -> None:
        self._link().send(line)
        self._check_errors(what)
