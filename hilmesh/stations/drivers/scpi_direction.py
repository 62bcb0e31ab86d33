"""What one step asks of a bidirectional supply / load, as pure functions of the setpoints.

The sign of the hardware-domain current decides the direction: I > 0 the instrument sinks (a
battery discharges) against the discharge voltage limit `vmin`, I < 0 it sources (charges)
up to the charge limit `vmax`. The opposite direction is zeroed first, so the instrument never
holds both; a load in power mode takes P_ref >= 0. The SCPI driver writes what these return.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from hilmesh.stations.errors import DriverError

CURRENTS = ("source_current", "sink_current")
TAKES = ("I", "P_ref")


def validate(url: str, setpoints: Mapping[str, float]) -> None:
    """DriverError for a setpoint the driver does not take, one not finite, or P_ref < 0."""
    for name, value in setpoints.items():
        if name not in TAKES:
            raise DriverError(f"{url}: no setpoint {name!r} (this driver takes I, P_ref)")
        if not math.isfinite(value):
            raise DriverError(f"{url}: setpoint {name} = {value!r} is not finite")
    if setpoints.get("P_ref", 0.0) < 0:
        raise DriverError(f"{url}: a load cannot source P_ref < 0")


def direction_plan(
    url: str, setpoints: Mapping[str, float], vmin: float, vmax: float | None
) -> list[tuple[str, float]]:
    """The profile setpoints to hold, in order: the opposite direction zeroed first."""
    plan: list[tuple[str, float]] = []
    if "I" in setpoints:
        current = float(setpoints["I"])
        if current > 0:
            plan += [("source_current", 0.0), ("voltage", vmin), ("sink_current", current)]
        elif current < 0:
            if vmax is None:
                raise DriverError(
                    f"{url}: charging (I < 0) needs a charge voltage limit: "
                    "add vmax=<volts> to the driver URL"
                )
            plan += [("sink_current", 0.0), ("voltage", vmax), ("source_current", -current)]
        else:
            plan += [("source_current", 0.0), ("sink_current", 0.0)]
    if "P_ref" in setpoints:
        plan.append(("sink_power", float(setpoints["P_ref"])))
    return plan
