"""The Modbus register map of the fuel-cell bench's sub-device: one table, read by the `fc+tcp`
driver and served by its emulator (hilmesh.emulators.modbus), so an address or a scale cannot
differ between the two ends.

Input registers mirror the holding registers of the same address (function 4 reads what 3
reads). A value on the wire is `round(value / scale)`, an unsigned 16-bit word.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Register:
    """One coil or holding register: where it is, its scale (value per count) and who writes."""

    name: str
    table: str  # "coil" or "holding"
    address: int
    scale: float
    unit: str
    writable: bool
    doc: str

    def value(self, word: int) -> float:
        return word * self.scale

    def word(self, value: float) -> int:
        return max(0, min(0xFFFF, round(value / self.scale)))


MAP: tuple[Register, ...] = (
    Register("valve", "coil", 0, 1.0, "", True, "H2 valve open"),
    Register("follow", "coil", 1, 1.0, "", True, "temperature follows the ratio feed"),
    Register("temperature", "holding", 0, 0.1, "degC", False, "stack temperature"),
    Register("pressure", "holding", 1, 0.01, "bar", False, "H2 inlet pressure after the valve"),
    Register("load_feed", "holding", 10, 10.0, "W", True, "load power feed (a harness)"),
    Register("ratio_feed", "holding", 11, 1e-4, "1", True, "the model's temperature ratio feed"),
    # The test block (an emulator's only; a real bench answers exception 2): physical faults.
    Register("fault_kinds", "holding", 20, 1.0, "", False, "physical faults taken (bits)"),
    Register("fault_active", "holding", 21, 1.0, "", True, "physical faults active (bits)"),
)
"""Every register of the sub-device (bits of the test block: physical_wire.ORDER)."""

BY_NAME = {r.name: r for r in MAP}
VALVE = BY_NAME["valve"]
FOLLOW = BY_NAME["follow"]
TEMPERATURE = BY_NAME["temperature"]
PRESSURE = BY_NAME["pressure"]
LOAD_FEED = BY_NAME["load_feed"]
RATIO_FEED = BY_NAME["ratio_feed"]
FAULT_KINDS = BY_NAME["fault_kinds"]
FAULT_ACTIVE = BY_NAME["fault_active"]
N_COILS = 1 + max(r.address for r in MAP if r.table == "coil")
N_REGISTERS = 1 + max(r.address for r in MAP if r.table == "holding")
WRITABLE = tuple(r.address for r in MAP if r.table == "holding" and r.writable)


def describe() -> str:
    """The map as the documentation lists it, one register a line."""
    lines = []
    for r in MAP:
        scale = f", {r.scale:g} {r.unit}" if r.unit else ""
        rw = "read/write" if r.writable else "read-only"
        lines.append(f"{r.table} {r.address}: {r.doc}{scale} ({rw})")
    return "\n".join(lines)
