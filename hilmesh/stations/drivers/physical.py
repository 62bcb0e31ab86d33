"""Physical faults of an emulated unit: what breaks in the hardware itself, not in its sensing
at the station. The emulators take them (the `sim://` plant in the station, the instrument
simulator, the Modbus bench, the CAN device), so a rig is tested on the faults a bench can really
have. Here, on the driver side, because emulators import what both ends share from the drivers
and never the other way; how a fault travels to an emulator in its own protocol is in
`hilmesh.stations.drivers.physical_wire`.

    open      an open circuit: no current flows, whatever is commanded (battery, ultracap)
    short     `cells` cells shorted: the terminal voltage loses their share (battery, ultracap)
    sensor    a failed sensor: `signal` reads `value` (default 0) (every kind)
    stall     a stalled dyno: the shaft stops, whatever speed is commanded (motor, engine)
    starve    the hydrogen supply fails: the stack makes no power, its valve will not open
              (fuel cell)

Pure functions of (faults, signals): `drive` is what the unit really gets, `sense` what its
instrument reads. `faults` maps a kind to its SI parameters (and `signal` to a signal's name).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SIGNAL = "@"
KINDS: dict[str, dict[str, str]] = {
    "open": {},
    "short": {"cells": "1"},
    "sensor": {"signal": "", "value": SIGNAL},
    "stall": {},
    "starve": {},
}
"""Kind -> parameter -> unit ("@": the signal's unit; `signal`: the kind names one)."""
BY_COMPONENT: dict[str, tuple[str, ...]] = {
    "battery": ("open", "short", "sensor"),
    "ultracap": ("open", "short", "sensor"),
    "motor": ("stall", "sensor"),
    "engine": ("stall", "sensor"),
    "fuelcell": ("sensor", "starve"),
}
SPEED = {"motor": "Omega", "engine": "omega"}

Active = Mapping[str, Mapping[str, Any]]


def kinds_of(component: str) -> dict[str, dict[str, str]]:
    """The physical faults a unit of this kind can have, with their parameters' units."""
    return {k: KINDS[k] for k in BY_COMPONENT.get(component, ())}


def check(component: str, kind: str, params: Mapping[str, Any], n_cells: float) -> None:
    """ValueError (one line) for a fault this unit cannot have as given."""
    if kind not in BY_COMPONENT.get(component, ()):
        known = ", ".join(BY_COMPONENT.get(component, ())) or "none"
        raise ValueError(f"a {component} has no physical fault {kind!r} (faults: {known})")
    if kind == "short":
        cells = params.get("cells", 1.0)
        if cells != int(cells) or not 1 <= cells < n_cells:
            raise ValueError(f"short needs a whole number of cells from 1 to {n_cells - 1:g}")


def drive(component: str, faults: Active, inputs: Mapping[str, float]) -> dict[str, float]:
    """The inputs the unit really gets: an open circuit carries no current, a stalled shaft
    does not turn, a starved stack is asked for nothing it could give."""
    out = dict(inputs)
    if "open" in faults and "I" in out:
        out["I"] = 0.0
    if "starve" in faults and "P_ref" in out:
        out["P_ref"] = 0.0
    speed = SPEED.get(component)
    if "stall" in faults and speed in out:
        out[speed] = 0.0
    return out


def sense(faults: Active, measured: Mapping[str, float], n_cells: float) -> dict[str, float]:
    """What the unit's instrument reads: a shorted cell's share of the voltage is gone, a
    failed sensor reads its fixed value."""
    out = dict(measured)
    short = faults.get("short")
    if short is not None and "V" in out:
        out["V"] *= 1.0 - short.get("cells", 1.0) / n_cells
    sensor = faults.get("sensor")
    if sensor is not None and sensor.get("signal") in out:
        out[str(sensor["signal"])] = float(sensor.get("value", 0.0))
    return out
