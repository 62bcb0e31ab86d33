"""How a physical fault reaches an emulated unit: in-band, in the unit's own protocol, the way a
lab reaches a fault insertion unit wired into a real bench. Both ends import this (the drivers
to send, the emulators in hilmesh.emulators to take), so the two cannot drift apart.

The driver declares a physical kind only when the unit says it takes it, and asks in a way a
real instrument never minds:

- SCPI (instrument-sim): only when the instrument identifies as its profile's emulator (its
  `*IDN?` is the profile's `[instrument] idn`), the vendor subsystem `SIMulation:FAULt`:
  `SIM:FAUL:CAT?` (the kinds it takes, `open,short,sensor` or `NONE`), `SIM:FAUL:INS KIND[,P...]`
  (the parameters in the order of `physical.KINDS`, SI), `SIM:FAUL:CLE KIND`, `SIM:FAUL?`;
  a fault the unit cannot have is an error in its queue (-222), read back at once;
- Modbus (the fuel-cell bench): registers of the map's test block (hilmesh.stations.drivers.
  fcbench_map); a device without it answers the read with exception 2 and declares nothing;
- CAN: two vendor frames outside any map, `FAULT_STATUS_ID` from the device every
  `STATUS_CYCLE_S` (the kinds it takes and those active, one bit each) and `FAULT_COMMAND_ID`
  from the host (insert, clear, clear all); a device that sends no status declares nothing.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from typing import Any

from hilmesh.stations.drivers import physical

ORDER = tuple(physical.KINDS)
"""Every physical kind, in the order of their bit (CAN) and code (1 + index)."""

# -- SCPI -----------------------------------------------------------------------------------------
SCPI_CATALOG = "SIM:FAUL:CAT?"
NONE = "NONE"


def scpi_insert(kind: str, signal: str | None, params: Mapping[str, float]) -> str:
    """The line that inserts `kind`: its parameters in the order physical.KINDS gives them."""
    words = [kind]
    for name, unit in physical.KINDS[kind].items():
        if name == "signal":
            words.append(signal or "")
        else:
            default = 0.0 if unit == physical.SIGNAL else 1.0
            words.append(format(float(params.get(name, default)), ".9g"))
    return "SIM:FAUL:INS " + ",".join(words)


def scpi_clear(kind: str) -> str:
    return f"SIM:FAUL:CLE {kind}"


def scpi_parse(words: Sequence[str]) -> tuple[str, dict[str, Any]]:
    """(kind, parameters with `signal`) from the words of an insert; ValueError if wrong."""
    if not words or words[0].lower() not in physical.KINDS:
        raise ValueError(f"no physical fault {(words or [''])[0]!r} (faults: {', '.join(ORDER)})")
    kind = words[0].lower()
    names = list(physical.KINDS[kind])
    given = list(words[1:])
    if len(given) > len(names):
        raise ValueError(f"{kind} takes {len(names)} parameter(s), got {len(given)}")
    out: dict[str, Any] = {}
    for name, word in zip(names, given, strict=False):
        out[name] = word if name == "signal" else float(word)
    return kind, out


def kinds_text(kinds: Sequence[str]) -> str:
    return ",".join(kinds) if kinds else NONE


def kinds_from(text: str) -> tuple[str, ...]:
    """The kinds of a catalogue or active reply (unknown words are left out)."""
    words = [w.strip().strip('"').lower() for w in text.split(",")]
    return tuple(w for w in words if w in physical.KINDS)


# -- CAN ------------------------------------------------------------------------------------------
FAULT_COMMAND_ID = 0x7F0
FAULT_STATUS_ID = 0x7F1
STATUS_CYCLE_S = 0.1
INSERT, CLEAR, CLEAR_ALL = 1, 2, 3
NO_SIGNAL = 0xFF
_COMMAND = struct.Struct("<BBBxf")
_STATUS = struct.Struct("<BBxxxxxx")


def signals_of(component: str) -> tuple[str, ...]:
    """A component's inputs then outputs: a signal's index on the wire."""
    from hilmesh.components import registry

    spec = registry.spec(component)
    return (*spec.inputs, *spec.outputs)


def mask(kinds: Sequence[str]) -> int:
    return sum(1 << ORDER.index(k) for k in kinds if k in ORDER)


def unmask(bits: int) -> tuple[str, ...]:
    return tuple(k for i, k in enumerate(ORDER) if bits >> i & 1)


def can_command(
    op: int, component: str, kind: str | None = None, signal: str | None = None, value: float = 0
) -> bytes:
    """A FAULT_COMMAND_ID frame's data: op, kind code, signal index, the one number (float32)."""
    code = ORDER.index(kind) + 1 if kind is not None else 0
    index = signals_of(component).index(signal) if signal else NO_SIGNAL
    return _COMMAND.pack(op, code, index, float(value))


def can_parse_command(component: str, data: bytes) -> tuple[int, str | None, dict[str, Any]]:
    """(op, kind, parameters with `signal`) of a FAULT_COMMAND_ID frame; ValueError if wrong."""
    if len(data) != _COMMAND.size:
        raise ValueError(f"fault command of {len(data)} bytes, not {_COMMAND.size}")
    op, code, index, value = _COMMAND.unpack(data)
    if op == CLEAR_ALL:
        return op, None, {}
    if op not in (INSERT, CLEAR) or not 1 <= code <= len(ORDER):
        raise ValueError(f"fault command op {op} kind {code} unknown")
    kind = ORDER[code - 1]
    params: dict[str, Any] = {}
    if op == CLEAR:
        return op, kind, params
    names = physical.KINDS[kind]
    if "signal" in names:
        signals = signals_of(component)
        if index >= len(signals):
            raise ValueError(f"{kind}: no signal number {index}")
        params["signal"] = signals[index]
    for name in names:
        if name != "signal":
            params[name] = float(value)
    return op, kind, params


def can_status(kinds: Sequence[str], active: Sequence[str]) -> bytes:
    return _STATUS.pack(mask(kinds), mask(active))


def can_parse_status(data: bytes) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(kinds the device takes, kinds active) of a FAULT_STATUS_ID frame."""
    if len(data) != _STATUS.size:
        return (), ()
    kinds, active = _STATUS.unpack(data)
    return unmask(kinds), unmask(active)


def value_of(kind: str, params: Mapping[str, float]) -> float:
    """The one number a kind carries on CAN (a sensor's value, a short's cells), or 0."""
    for name in physical.KINDS[kind]:
        if name != "signal":
            return float(params.get(name, 0.0 if name == "value" else 1.0))
    return 0.0
