"""What sits on the simulated instrument's terminals: a component Model seen through its port.

A bidirectional supply connected to a battery regulates toward its voltage setpoint within its
current limits (constant current until the voltage limit, then constant voltage). The plant
finds that operating point from the model's own algebraic output: a two-terminal model's
terminal voltage is affine in current within one instant (V = E - r*I), so two evaluations at
dt = 0 give E and r. An electrochemical model (`linear_port = False`, see hilmesh.plants) is not:
its operating point is found by bisection on V(I), which falls with I. A fuel cell bench is
driven through its load in power mode.

Which model stands behind the terminals is chosen by `hilmesh.plants.plant_model`: the rating's
own Model (`1rc`) or PyBaMM's lead-acid battery (`pybamm`, LOQS or Full). A model that cannot take
a step raises PlantTrip; the instrument trips its output on it, as a cycler does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from hilmesh.components.base import Model
from hilmesh.plants import PlantTrip
from hilmesh.stations.drivers import physical

__all__ = ["Drive", "Plant", "PlantTrip", "Port", "PowerLoad", "TwoTerminal", "plant_for"]

BISECTIONS = 48  # of the current range: below a nanoampere for any instrument


@dataclass
class Drive:
    """The instrument's setpoints as they act on the terminals (SI, all limits >= 0)."""

    output: bool = False
    voltage: float = 0.0
    source_current: float = 0.0
    sink_current: float = 0.0
    sink_power: float = 0.0


@dataclass(frozen=True)
class Port:
    """Terminal quantities now, battery convention: I > 0 flows out of the component."""

    V: float
    I: float  # noqa: E741 (the signal name)

    @property
    def P(self) -> float:
        return self.V * self.I


class Plant(Protocol):
    def port(self, drive: Drive) -> Port:
        """Terminal voltage and current at this instant under the drive."""
        ...

    def advance(self, drive: Drive, dt: float) -> None:
        """Move the model forward by dt seconds with the drive held."""
        ...

    def observe(self) -> dict[str, float]: ...


class TwoTerminal:
    """A battery or ultracapacitor (input I, output V) on a CC/CV bidirectional supply.

    E and r are found once per model state and the port once per (state, drive): a query costs
    one model evaluation, not several.
    """

    def __init__(self, model: Model, **conditions: float) -> None:
        self.model = model
        self.state: Any = model.initial(**conditions)
        self.linear = bool(getattr(model, "linear_port", True))
        self.faults: physical.Active = {}  # the unit's physical faults (the instrument's table)
        self._line: tuple[float, float] | None = None
        self._port: tuple[tuple[object, ...], Port] | None = None

    def _voltage(self, current: float) -> float:
        _, out = self.model.step(self.state, {"I": current}, 0.0)
        return float(out["V"])

    def current(self, drive: Drive) -> float:
        """The current through the terminals under the drive (physical.drive: none through an
        open circuit)."""
        asked = {"I": self._regulated(drive)}
        return (
            physical.drive(self.model.spec.name, self.faults, asked)["I"]
            if self.faults
            else asked["I"]
        )

    def _regulated(self, drive: Drive) -> float:
        if not drive.output:
            return 0.0
        lo, hi = -drive.source_current, drive.sink_current
        if lo == hi:
            return lo
        if not self.linear:
            return self._operating_point(lo, hi, drive.voltage)
        if self._line is None:
            e = self._voltage(0.0)
            self._line = (e, e - self._voltage(1.0))
        e, r = self._line
        if r > 0.0:
            wanted = (e - drive.voltage) / r  # the current that holds V at the setpoint
        else:
            wanted = math.inf if e > drive.voltage else -math.inf
        return min(hi, max(lo, wanted))

    def _operating_point(self, lo: float, hi: float, setpoint: float) -> float:
        """CC at a current limit while the voltage allows it, else the current that holds V at
        the setpoint (V(I) falls with I: discharge lowers the terminal voltage)."""
        if self._voltage(hi) >= setpoint:
            return hi
        if self._voltage(lo) <= setpoint:
            return lo
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self._voltage(mid) >= setpoint:
                lo = mid
            else:
                hi = mid
        return lo

    def port(self, drive: Drive) -> Port:
        key = (drive.output, drive.voltage, drive.source_current, drive.sink_current, *self.faults)
        if self._port is not None and self._port[0] == key:
            return self._port[1]
        current = self.current(drive)
        port = Port(self._voltage(current), current + 0.0)
        self._port = (key, port)
        return port

    def advance(self, drive: Drive, dt: float) -> None:
        try:
            self.state, _ = self.model.step(self.state, {"I": self.current(drive)}, dt)
        except PlantTrip as exc:
            if exc.state is not None:  # the unit got as far as its limit
                self.state = exc.state
            raise
        finally:
            self._line = None
            self._port = None

    def observe(self) -> dict[str, float]:
        return dict(self.model.observe(self.state))


class PowerLoad:
    """A fuel cell (input P_ref, output P) drawn by an electronic load in power mode.

    The fuel-cell model has no electrical port voltage, so the load reports a fixed stack
    voltage and I = P / V.
    """

    def __init__(self, model: Model, stack_voltage: float = 48.0, **conditions: float) -> None:
        self.model = model
        self.stack_voltage = stack_voltage
        self.state: Any = model.initial(**conditions)
        self.faults: physical.Active = {}

    def _reference(self, drive: Drive) -> float:
        asked = {"P_ref": drive.sink_power if drive.output else 0.0}
        return physical.drive(self.model.spec.name, self.faults, asked)["P_ref"]

    def port(self, drive: Drive) -> Port:
        _, out = self.model.step(self.state, {"P_ref": self._reference(drive)}, 0.0)
        return Port(self.stack_voltage, float(out["P"]) / self.stack_voltage)

    def advance(self, drive: Drive, dt: float) -> None:
        self.state, _ = self.model.step(self.state, {"P_ref": self._reference(drive)}, dt)

    def observe(self) -> dict[str, float]:
        return dict(self.model.observe(self.state))


def plant_for(model: Model, **conditions: float) -> Plant:
    """The port adapter for a model's kind, from its spec's inputs."""
    inputs = tuple(model.spec.inputs)
    if inputs == ("I",):
        return TwoTerminal(model, **conditions)
    if inputs == ("P_ref",):
        return PowerLoad(model, **conditions)
    raise ValueError(f"no instrument port for a {model.spec.name} model (inputs {inputs})")
