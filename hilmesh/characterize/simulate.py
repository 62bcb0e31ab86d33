"""One HIL run simulated from ratings alone: the vehicle, the prototype and the hardware's Model.

Any component kind: the vehicle drives its cycle with the component bound (sized from the
prototype rating, as the sim host sizes it), the hardware's Model is driven with the scaled inputs
(ScalingLaw input gains, held inside the hardware's window as the coordinator holds them; stepped
at dt*time_factor only when the run scales time, erratum 18) and its outputs are rescaled.
`loop="prototype"` closes the vehicle's loop on the prototype model, so one vehicle run serves
every hardware variant; `loop="hardware"` closes it on the rescaled hardware, as the mesh does
(the coordinator's shadow model is then the prototype, open loop, corrected by the measured
inputs as the coordinator corrects it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hilmesh.characterize.signals import SignalError, signal_error
from hilmesh.characterize.window import Limits, Trip, Window, windows
from hilmesh.components import registry
from hilmesh.coordinator import shadow
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.record.analysis import Comparison, compare
from hilmesh.similitude.law import ScalingLaw
from hilmesh.similitude.spec import Rating, Spec
from hilmesh.vehicle.cycles import Cycle
from hilmesh.vehicle.params import VehicleParams
from hilmesh.vehicle.powertrain import VehicleSim
from hilmesh.vehicle.presets import load_vehicle, vehicle_names
from hilmesh.vehicle.sizing import sized_for

Loop = Literal["prototype", "hardware"]
LOOPS: tuple[str, ...] = ("prototype", "hardware")
STORAGE = ("battery", "ultracap")
# The output a kind's report leads with (the others follow); default: the spec's first output.
PRIMARY = {"motor": "T"}


def a(kind: str) -> str:
    """The kind with its article: "a battery", "an ultracap"."""
    return f"{'an' if kind[:1] in 'aeiou' else 'a'} {kind}"


def primary(spec: Spec) -> str:
    return PRIMARY.get(spec.name, spec.outputs[0])


def vehicles_with(kind: str) -> tuple[str, ...]:
    """The packaged vehicles that have a part of this kind (storage: that stores in it)."""
    out = []
    for name in vehicle_names():
        p = load_vehicle(name)
        if (p.storage_kind == kind) if kind in STORAGE else kind in p.components:
            out.append(name)
    return tuple(out)


def sized_part(
    params: VehicleParams, prototype: Rating, initial: Mapping[str, float]
) -> VehicleParams:
    """The vehicle with the prototype's part sized from its rating, as the sim host sizes it; a
    vehicle without such a part is a configuration error that names the vehicles that have one."""
    kind = prototype.component
    has = params.storage_kind == kind if kind in STORAGE else kind in params.components
    if not has:
        what = (
            f"stores energy in {a(params.storage_kind)}"
            if kind in STORAGE
            else f"has no {kind} (it has {', '.join(params.components)})"
        )
        choices = ", ".join(vehicles_with(kind)) or "none packaged"
        raise ConfigError(
            "--vehicle",
            f"vehicle {params.name} {what}, the prototype {prototype.name} is {a(kind)}: "
            f"choose --vehicle with {a(kind)} ({choices})",
        )
    return sized_for(params, prototype, initial)


def sized_storage(
    params: VehicleParams, prototype: Rating, initial: Mapping[str, float]
) -> VehicleParams:
    """The vehicle with its storage sized from the prototype rating, as the sim host sizes it."""
    if prototype.component not in STORAGE:
        raise HilmeshError(f"{prototype.name} is a {prototype.component}, not a storage rating")
    return sized_part(params, prototype, initial)


def repeated(cycle: Cycle, times: int, pause: float = 1.0) -> Cycle:
    """`times` copies of a cycle back to back, `pause` s apart (a longer drive of the same kind:
    what a charge-depleting error accumulates to)."""
    if times < 1:
        raise HilmeshError(f"a cycle repeats at least once, got {times}")
    if times == 1:
        return cycle
    period = cycle.duration + pause
    t = np.concatenate([cycle.t - cycle.t[0] + i * period for i in range(times)])
    return Cycle(
        f"{cycle.name}x{times}", t, np.tile(cycle.speed, times), np.tile(cycle.grade, times)
    )


@dataclass(frozen=True)
class Setup:
    """One HIL run to predict: vehicle (part sized), cycle, step, initial prototype state, and
    the hardware's window (`window=False`: none, as in the thesis's simulations; `limits`: a
    rig's windows in place of the rating's)."""

    params: VehicleParams
    cycle: Cycle
    dt: float = 0.01
    initial: Mapping[str, float] = field(default_factory=dict)
    duration: float | None = None
    time_scaling: bool = False
    loop: Loop = "prototype"
    window: bool = True
    limits: Limits | None = None

    def steps(self, sim: VehicleSim) -> int:
        n = sim.n_steps
        if self.duration is not None:
            n = min(n, round(self.duration / self.dt))
        return n


@dataclass
class Trace:
    """A run by step: the prototype-domain inputs, the prototype's outputs and the hardware's
    outputs rescaled to the prototype domain, one array per signal."""

    t: np.ndarray
    inputs: dict[str, np.ndarray]
    prototype: dict[str, np.ndarray]
    hardware: dict[str, np.ndarray]
    primary: str
    clamps: dict[str, int] = field(default_factory=dict)  # commands held, per input signal
    trip: Trip | None = None

    @property
    def clamped(self) -> int:
        """Hardware commands held at the hardware's window (all inputs)."""
        return sum(self.clamps.values())

    @property
    def current(self) -> np.ndarray:
        return self.inputs["I"]

    @property
    def error(self) -> np.ndarray:
        """The leading output's error, rescaled hardware minus prototype."""
        return self.errors(self.primary)

    def errors(self, signal: str) -> np.ndarray:
        return self.hardware[signal] - self.prototype[signal]

    def drift(self, signal: str | None = None) -> float:
        """The error's linear trend over the run, end minus start: what accumulates, as the EV
        run's error did in thesis Sec. 5.2, as opposed to what follows the input."""
        if len(self.t) < 2:
            return 0.0
        slope = float(np.polyfit(self.t, self.errors(signal or self.primary), 1)[0])
        return slope * float(self.t[-1] - self.t[0])

    def stats(self, signal: str | None = None) -> Comparison:
        s = signal or self.primary
        k = np.arange(len(self.t))
        return compare(k, self.hardware[s], k, self.prototype[s])

    def signal_errors(self, spec: Spec, scales: Mapping[str, float]) -> dict[str, SignalError]:
        """Every output's error statistics (prototype units), the leading output first."""
        names = (self.primary, *(s for s in spec.outputs if s != self.primary))
        return {
            s: signal_error(
                s, spec.variable(s).unit, self.t, self.hardware[s], self.prototype[s], scales[s]
            )
            for s in names
        }


class Predictor:
    """Simulates one setup for many hardware ratings against one prototype."""

    def __init__(self, setup: Setup, prototype: Rating) -> None:
        if setup.loop not in LOOPS:
            raise HilmeshError(f"loop must be one of {', '.join(LOOPS)}, got {setup.loop!r}")
        if not (math.isfinite(setup.dt) and setup.dt > 0):
            raise HilmeshError(f"dt must be a positive number of seconds, got {setup.dt!r}")
        self.setup = setup
        self.prototype = prototype
        self.kind = prototype.component
        self.spec = registry.spec(self.kind)
        self.primary = primary(self.spec)
        self._open_loop: tuple[np.ndarray, dict[str, list[float]], dict[str, np.ndarray]] | None
        self._open_loop = None

    def law(self, hardware: Rating) -> ScalingLaw:
        return ScalingLaw(self.spec, self.prototype, hardware, time_scaling=self.setup.time_scaling)

    def scales(self) -> dict[str, float]:
        """Each output's characteristic value in the prototype: the denominator of its group
        (V_nom*n_cells, T_max, P_max/omega_Pmax, P_max_h, mdot_max)."""
        law = ScalingLaw(self.spec, self.prototype, self.prototype)
        out = {}
        for s in self.spec.outputs:
            r = 1.0
            for name, e in law.group(s).scale.items():
                r *= self.prototype.values[name] ** float(e)
            out[s] = 1.0 / r
        return out

    def _vehicle(self) -> VehicleSim:
        s = self.setup
        sized_part(s.params, self.prototype, s.initial)  # the check and its message
        return VehicleSim(s.params, s.cycle, s.dt, bound=(self.kind,))

    def _start(self) -> tuple[VehicleSim, object, object, dict[str, dict[str, float]]]:
        sim = self._vehicle()
        model = registry.model(self.prototype, self.spec)
        state = model.initial(**dict(self.setup.initial))
        zero = dict.fromkeys(self.spec.inputs, 0.0)
        return sim, model, state, {self.kind: dict(model.step(state, zero, 0.0)[1])}

    def _prototype_run(self) -> tuple[np.ndarray, dict[str, list[float]], dict[str, np.ndarray]]:
        """t, inputs and outputs of the vehicle with the prototype model in the loop (once)."""
        if self._open_loop is None:
            sim, model, state, fb = self._start()
            kind, ins, outs = self.kind, self.spec.inputs, self.spec.outputs
            n = self.setup.steps(sim)
            dt = self.setup.dt
            cols_in: dict[str, list[float]] = {s: [0.0] * n for s in ins}
            cols_out = {s: np.empty(n) for s in outs}
            step = model.step  # type: ignore[attr-defined]
            for k in range(n):
                demand = sim.demands(k, fb)[kind]
                state, out = step(state, demand, dt)
                fb = {kind: out}
                for s in ins:
                    cols_in[s][k] = demand[s]
                for s in outs:
                    cols_out[s][k] = out[s]
            self._open_loop = (np.arange(n) * dt, cols_in, cols_out)
        return self._open_loop

    def simulate(self, hardware: Rating, window: bool = True) -> Trace:
        """The run with `hardware` standing in for the prototype (`window=False`: without the
        hardware's window, whatever the setup says)."""
        s = self.setup
        law = self.law(hardware)
        g_in = tuple((n, float(law.input_gains[n])) for n in self.spec.inputs)
        g_out = tuple((n, float(law.output_gains[n])) for n in self.spec.outputs)
        dt_h = s.dt * (law.time_factor if s.time_scaling else 1.0)
        limits = windows(hardware, self.spec, s.limits) if (window and s.window) else {}
        win = Window(self.spec, limits)
        hw_model = registry.model(hardware, self.spec)
        hw_state = hw_model.initial(**law.scale_states(dict(s.initial)))
        hw_step = hw_model.step
        if s.loop == "prototype":
            t, cols_in, p_out = self._prototype_run()
            n = len(t)
            h_out = {name: np.empty(n) for name, _ in g_out}
            for k in range(n):
                cmd = {name: cols_in[name][k] * g for name, g in g_in}
                win.hold(cmd)
                hw_state, out = hw_step(hw_state, cmd, dt_h)
                win.check(k, k * s.dt, out)
                for name, g in g_out:
                    h_out[name][k] = out[name] * g
            inputs = {name: np.asarray(col) for name, col in cols_in.items()}
            return Trace(t, inputs, p_out, h_out, self.primary, win.clamped, win.trip)
        return self._hardware_loop(g_in, g_out, dt_h, win, hw_step, hw_state)

    def _hardware_loop(
        self,
        g_in: tuple[tuple[str, float], ...],
        g_out: tuple[tuple[str, float], ...],
        dt_h: float,
        win: Window,
        hw_step: object,
        hw_state: object,
    ) -> Trace:
        """The vehicle fed back by the rescaled hardware; the prototype runs beside it as the
        coordinator's shadow model, on the same inputs, corrected by what the hardware got."""
        sim, p_model, p_state, fb = self._start()
        kind, dt = self.kind, self.setup.dt
        n = self.setup.steps(sim)
        ins = [name for name, _ in g_in]
        cols_in = {name: np.empty(n) for name in ins}
        p_out = {name: np.empty(n) for name, _ in g_out}
        h_out = {name: np.empty(n) for name, _ in g_out}
        p_step = p_model.step  # type: ignore[attr-defined]
        for k in range(n):
            demand = sim.demands(k, fb)[kind]
            p_state, out_p = p_step(p_state, demand, dt)
            cmd = {name: demand[name] * g for name, g in g_in}
            win.hold(cmd)
            hw_state, out_h = hw_step(hw_state, cmd, dt_h)  # type: ignore[operator]
            win.check(k, k * dt, out_h)
            measured = {name: cmd[name] / g for name, g in g_in if g != 0.0}
            p_state = shadow.correct(p_model, p_state, demand, measured, dt)
            back = {}
            for name, g in g_out:
                back[name] = v = out_h[name] * g
                h_out[name][k] = v
                p_out[name][k] = out_p[name]
            for name in ins:
                cols_in[name][k] = demand[name]
            fb = {kind: back}
        return Trace(np.arange(n) * dt, cols_in, p_out, h_out, self.primary, win.clamped, win.trip)
