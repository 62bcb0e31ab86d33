"""Binding: one component of the vehicle bound to a station, or to its model.

The binding is where the two domains meet. It scales each step's prototype inputs into a
hardware command, rescales the station's measurement back, runs the shadow model beside the
hardware on the same inputs, and decides which source feeds the vehicle. It is pure state and
arithmetic; the node around it does the I/O, so every decision here is unit-testable and
deterministic in lockstep.

Nothing from the wire is trusted: a step's k must advance (by at most `max_jump`), its t must be
k x dt, its inputs finite and inside the prototype's envelope; a refused step never reaches the
shadow model or the station. The shadow's own outputs are checked after every step, and a
shadow that leaves the prototype's physical envelope is a fault of its own, rolled back so that
the vehicle is never fed a diverged value. Both entry points answer with one `Result`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hilmesh.components.base import Model
from hilmesh.coordinator import shadow
from hilmesh.coordinator import transfer as xfer
from hilmesh.coordinator.predict import Compensating, Predictor
from hilmesh.coordinator.results import Counters, Hardware, Output, Pending, Result, Window
from hilmesh.coordinator.states import ATTACHED, State, check, source_of
from hilmesh.coordinator.transfer import Source, Transfer
from hilmesh.rig import BindingConfig
from hilmesh.similitude.envelope import output_envelope, physical_windows
from hilmesh.similitude.spec import Rating, Spec

__all__ = [
    "Binding",
    "Counters",
    "Hardware",
    "Output",
    "Pending",
    "Result",
    "output_envelope",
    "physical_windows",
]

MAX_JUMP_S = 60.0
"""A step may skip forward by at most this much prototype time (a mesh outage); further is
refused as far-future."""
K_LIMIT = 2**53
"""Step indices at or beyond this are not exact in a float time base: refused."""


class Binding(Compensating):
    """One component: shadow model always, hardware when on line and healthy."""

    def __init__(
        self,
        config: BindingConfig,
        spec: Spec,
        prototype: Rating,
        model: Model,
        step: float,
        time_scaling: bool = False,
        input_windows: Mapping[str, Window] | None = None,
        output_windows: Mapping[str, Window] | None = None,
    ) -> None:
        self.config = config
        self.name = config.name
        self.spec = spec
        self.prototype = prototype
        self.model = model
        self.dt = step
        self.time_scaling = time_scaling
        self.shadow: Any = model.initial(**dict(config.initial))
        self._unit: tuple[float, Any] = (0.0, self.shadow)  # the hardware's last known state
        self.state = State.MODEL_ONLY if config.station is None else State.OFFLINE
        self.fault: str | None = None
        self.want_online = False  # go on line at the next step (station armed)
        self.hardware: Hardware | None = None
        self.law: Any = None
        self.counters = Counters()
        self.pending: dict[int, Pending] = {}
        self.transfer: Transfer | None = None
        self.last_out: dict[str, float] = {}  # the vehicle's last output
        self.last_ref: dict[str, float] = {}  # the shadow's output of that step (its basis)
        self.last_hw: dict[str, float] = {}
        self._join = False
        self.predictor: Predictor | None = None  # delay compensation, this on-line period
        self.last_t = 0.0
        self.last_k = -1
        self._max_jump = max(1, round(MAX_JUMP_S / step))
        self._inputs = tuple(spec.inputs)
        self._states = frozenset(spec.names("state"))
        self._input_windows = tuple(
            (n, lo, hi) for n, (lo, hi) in (input_windows or {}).items() if n in self._inputs
        )
        self._output_windows = dict(output_windows or {})
        self._in_gains: tuple[tuple[str, float], ...] = ()
        self._out_gains: tuple[tuple[str, float], ...] = ()
        self._from_model: tuple[str, ...] = ()
        self._time_factor = 1.0
        self._cmd_limits: tuple[tuple[str, float, float], ...] = ()
        self._meas_limits: tuple[tuple[str, float, float], ...] = ()

    # -- configuration --------------------------------------------------------------------------
    def attach(self, hardware: Hardware, law: Any) -> None:
        """Bind to a station's unit with the ScalingLaw built from its rating."""
        self.hardware = hardware
        self.law = law
        self._in_gains = tuple((n, float(law.input_gains[n])) for n in self.spec.inputs)
        # Outputs the rig says the hardware does not measure come from the shadow model.
        self._from_model = tuple(n for n in self.config.from_model if n in self.spec.outputs)
        self._out_gains = tuple(
            (n, float(law.output_gains[n])) for n in self.spec.outputs if n not in self._from_model
        )
        self._time_factor = float(law.time_factor) if self.time_scaling else 1.0
        inputs, outputs = set(self.spec.inputs), set(self.spec.outputs)
        self._cmd_limits = tuple(
            (n, lo, hi) for n, (lo, hi) in hardware.limits.items() if n in inputs
        )
        self._meas_limits = tuple(
            (n, lo, hi) for n, (lo, hi) in hardware.limits.items() if n in outputs
        )
        if self.state is State.OFFLINE:
            self._set(State.STANDBY)

    def _set(self, new: State) -> None:
        check(self.state, new)
        self.state = new

    @property
    def source(self) -> Source:
        return source_of(self.state)

    @property
    def on_hardware(self) -> bool:
        return self.state is State.ONLINE

    @property
    def in_use(self) -> bool:
        """The station is commanded, or ready to be (its faults concern this binding)."""
        return self.state in ATTACHED

    def new_run(self) -> None:
        """A new run of the sim host starts: its k may begin anywhere again (and its time: the
        hardware's last known state is dated at its start)."""
        self.last_k = -1
        self._unit = (0.0, self._unit[1])

    # -- the step path --------------------------------------------------------------------------
    def refuse_input(self, k: Any, t: Any, inputs: Mapping[str, Any]) -> str | None:
        """Why step k's inputs must not be taken, or None."""
        if type(k) is not int or not 0 <= k < K_LIMIT:
            return f"step index {k!r} is not an integer in [0, 2^53)"
        last = self.last_k
        if last >= 0:
            if k <= last:
                return f"step {k} is not after step {last}"
            if k - last > self._max_jump:
                return f"step {k} jumps {k - last} steps ahead of step {last}"
        if not isinstance(t, float | int) or not abs(t - k * self.dt) < 0.5 * self.dt:
            return f"time {t!r} is not step {k} x {self.dt:g} s"
        for name in self._inputs:
            v = inputs.get(name)
            if v is None:
                return f"no input {name}"
            if not -math.inf < v < math.inf:
                return f"input {name} = {v!r} is not finite"
        for name, lo, hi in self._input_windows:
            v = inputs[name]
            if not lo <= v <= hi:
                return f"input {name} = {v:.6g} outside the prototype's [{lo:.6g}, {hi:.6g}]"
        return None

    def on_input(self, k: int, t: float, inputs: Mapping[str, float], now: float) -> Result:
        """Step k's prototype inputs arrived: check, step the shadow, then command or answer."""
        why = self.refuse_input(k, t, inputs)
        if why is not None:
            self.counters.refused += 1
            return Result(refused=why)
        before = self.shadow
        after, model_out = self.model.step(before, inputs, self.dt)
        diverged = shadow.plausible(model_out, self._output_windows)
        if diverged is not None:
            # Never feed a diverged shadow to the vehicle: roll it back, latch, refuse the step.
            self.counters.refused += 1
            fault = self.trip(f"shadow model diverged at step {k}: {diverged}", t)
            fault.refused = f"shadow model diverged: {diverged}"
            return fault
        self.shadow = after
        self.counters.steps += 1
        self.last_k, self.last_t = k, float(t)
        if self.state is State.STANDBY and self.want_online and self.hardware is not None:
            self.want_online = False
            self._set(State.PRECONDITIONING)
        if self.state is State.PRECONDITIONING:
            # On-line sequence: hold the hardware at rest for one step, read its rest output,
            # align the shadow to it; the step is answered from the model once the rest
            # measurement is in (or at once on a fault), so lockstep runs exactly one such step.
            rest = {name: 0.0 for name, _ in self._in_gains}
            pending = self.pending[k] = Pending(k, t, model_out, now, inputs, rest=True)
            self.counters.commands += 1
            result = Result(command=rest, t_hw=t * self._time_factor, model_out=model_out)
            if self.config.compensate:
                # Real time across sites: the model answers the rest steps now, not a round
                # trip later (every step of the sequence would miss its deadline).
                self._answer(result, pending, model_out, "model")
            return result
        if self.state is State.ONLINE:
            command: dict[str, float] = {}
            for name, gain in self._in_gains:
                command[name] = inputs[name] * gain
            for name, lo, hi in self._cmd_limits:
                v = command[name]
                if v < lo or v > hi:
                    command[name] = lo if v < lo else hi
                    self.counters.clamped += 1
            pending = self.pending[k] = Pending(k, t, model_out, now, inputs)
            self.counters.commands += 1
            result = Result(command=command, t_hw=t * self._time_factor, model_out=model_out)
            if self.config.compensate:
                # Answer now from the shadow and the residual the measurements taught.
                self._answer(result, pending, self._predict(k, inputs, model_out), "predicted")
            return result
        self.counters.model_steps += 1
        out = self._publishable(t, model_out, model_out)
        return Result(model_out=model_out, outputs=[Output(k, t, out, "model")])

    def on_measurement(self, k: Any, meas: Mapping[str, float], now: float = 0.0) -> Result:
        """The station's answer to step k: rescale, check, mix."""
        p = self.pending.pop(k, None) if type(k) is int else None
        if p is None:
            self.counters.unmatched_meas += 1
            return Result()
        if p.rest:
            bad = self._bad_measurement(meas)
            if bad is not None:
                self.pending[k] = p  # answered by the flush below
                return self.trip(f"rest measurement {bad}", p.t)
            result = Result()
            if not p.answered:
                self._answer(result, p, p.model_out, "model")
            if self.state is State.PRECONDITIONING:
                result.aligned = self.align(meas, p)
                self._go_hardware()
                result.online = True
            return result
        if self.state is not State.ONLINE:
            self.counters.unmatched_meas += 1
            return Result()
        self.counters.measurements += 1
        bad = self._bad_measurement(meas)
        if bad is not None:
            self.pending[k] = p
            return self.trip(bad, p.t)
        hw = {name: meas[name] * gain for name, gain in self._out_gains}
        for name in self._from_model:
            hw[name] = p.model_out[name]
        self.last_hw = hw
        measured = {n: meas[n] / g for n, g in self._in_gains if n in meas and g != 0.0}
        if measured:
            self.shadow = shadow.correct(self.model, self.shadow, p.inputs, measured, self.dt)
        self._unit = (p.t + self.dt, self.shadow)
        if self._join:
            # Model -> hardware at the first hardware measurement: the offset is taken at this
            # step, against the model carried on from the vehicle's last output, so the step's
            # own response (a current step) reaches the vehicle and a re-alignment does not.
            self._join = False
            old = xfer.continuation(self.last_out, self.last_ref, p.model_out)
            self.transfer = xfer.start(
                "hardware", p.t, old, hw, self.config.transfer_method, self.config.T_b
            )
        if p.answered:
            return self._learned(p, hw)  # the step was answered by its prediction
        self.counters.hardware_steps += 1
        out = self._publishable(p.t, hw, p.model_out)
        return Result(outputs=[Output(k, p.t, out, "hardware")])

    def _bad_measurement(self, meas: Mapping[str, Any]) -> str | None:
        for name, _ in self._out_gains:
            v = meas.get(name)
            if not isinstance(v, float | int) or not math.isfinite(v):
                return f"measurement without a finite {name}"
        for name, lo, hi in self._meas_limits:
            v = meas[name]
            if v < lo or v > hi:
                return f"{name} = {v:.6g} outside the envelope [{lo:.6g}, {hi:.6g}]"
        return None

    def align(self, rest_hw: Mapping[str, float], p: Pending) -> dict[str, Any] | None:
        """Re-initialise the shadow from the hardware's rest measurement (on-line sequence,
        unless the binding says `align = "none"`); what changed, for the operator, or None.

        The vehicle never sees the move: the last output's reference and the steps still in
        flight are moved into the new basis, and a transfer carries the vehicle's output on."""
        if self.config.align == "none":
            return None
        rest = {n: rest_hw[n] * g for n, g in self._out_gains if n in rest_hw}
        t_unit, unit = self._unit
        rested = p.t + self.dt - t_unit
        r = shadow.realign(self.model, self.shadow, rest, p.inputs, self.dt, unit, rested)
        self.shadow = r.state
        if any(r.shift.values()):
            for ref in (self.last_ref, *(q.model_out for q in self.pending.values())):
                for n, d in r.shift.items():
                    if n in ref:
                        ref[n] += d
            self.transfer = Transfer(
                "model", p.t + self.dt, self.config.transfer_method, self.config.T_b, self._carry()
            )
        return {
            "old": r.before,
            "new": r.after,
            "rest": rest,
            "shift": r.shift,
            "units": {n: self.spec.variable(n).unit for n in r.after if n in self._states},
            "why": "on-line sequence: the shadow's state from the hardware's rest measurement "
            '(align = "rest"; "none" keeps it)',
        }

    def expired(self, now: float, timeout: float) -> list[Pending]:
        """Pending steps whose measurement is overdue (oldest first)."""
        return sorted(
            (p for p in self.pending.values() if now - p.sent > timeout), key=lambda p: p.k
        )

    # -- source changes -------------------------------------------------------------------------
    def trip(self, reason: str, t: float) -> Result:
        """Latch a fault and fall back to the model bumplessly; every pending step is answered
        from the model. A binding already faulted (or without a station) only flushes."""
        result = Result()
        if self.state not in (State.FAULT, State.MODEL_ONLY):
            was_hardware = self.state is State.ONLINE
            self._set(State.FAULT)
            self.fault = reason
            self.want_online = False
            self.counters.faults += 1
            if was_hardware:
                self._begin_model(t)
            result.fault = reason
        result.outputs = self.flush()
        return result

    def flush(self) -> list[Output]:
        """Answer every pending step from the model (after a fault or an off-line switch)."""
        out = []
        for p in sorted(self.pending.values(), key=lambda p: p.k):
            if p.answered:
                continue  # a prediction answered it already
            self.counters.model_steps += 1
            out.append(Output(p.k, p.t, self._publishable(p.t, p.model_out, p.model_out), "model"))
        self.pending.clear()
        return out

    def to_model(self, t: float) -> Result:
        """Operator's switch to the model (or off line): STANDBY, pending answered by the model."""
        self.want_online = False
        if self.state in (State.ONLINE, State.PRECONDITIONING):
            was_hardware = self.state is State.ONLINE
            self._set(State.STANDBY)
            if was_hardware:
                self._begin_model(t)
        return Result(outputs=self.flush())

    def begin_online(self) -> None:
        """Go on line at the next step (the station is armed): pre-condition at rest, align
        the shadow to the rest measurement, then switch to hardware bumplessly."""
        if self.hardware is None:
            raise ValueError(f"binding {self.name!r} has no station")
        if self.state is State.FAULT:
            raise ValueError(
                f"binding {self.name!r} has a latched fault ({self.fault}); reset first"
            )
        if self.state is State.STANDBY:
            self.want_online = True

    def _go_hardware(self) -> None:
        """STANDBY or PRECONDITIONING -> ONLINE; the transfer starts at the first measurement."""
        self._set(State.ONLINE)
        self._join = True  # a transfer running goes on until the join replaces it
        self.predictor = None  # a prediction learns anew in each on-line period
        self.counters.transfers += 1

    def switch(self, to: Source, t: float) -> None:
        """Switch at once (no on-line sequence): for tests and in-process tools."""
        if to == self.source:
            return
        if to == "hardware":
            if self.hardware is None or self.state is State.FAULT:
                raise ValueError("hardware is not available (no station or a latched fault)")
            self._go_hardware()
        else:
            self.to_model(t)

    def reset(self) -> bool:
        """Clear a latched fault (to STANDBY, on the model); False if there was none."""
        if self.state is not State.FAULT:
            return False
        self.fault = None
        self._set(State.STANDBY)
        return True

    def end_run(self, t: float) -> Result:
        """The sim host finished: back to the model, the station may go safe."""
        result = self.to_model(t)
        self.new_run()
        return result

    def _begin_model(self, t: float) -> None:
        # The offset is the vehicle's last output less the model's output of that same step,
        # applied in full to the first step the model answers (the oldest pending one not yet
        # answered, else the next), so that step's own response passes: a fall-back on a
        # current step carries the step, it does not hold the last value through it.
        self._join = False
        open_ = [p for p in self.pending.values() if not p.answered]
        t0 = min(p.t for p in open_) if open_ else max(t, self.last_t) + self.dt
        self.transfer = Transfer(
            "model", t0, self.config.transfer_method, self.config.T_b, self._carry()
        )
        self.counters.transfers += 1

    def _carry(self) -> dict[str, float]:
        """The vehicle's last output less the shadow's output of the same step."""
        return {n: v - self.last_ref[n] for n, v in self.last_out.items() if n in self.last_ref}

    def _publishable(
        self, t: float, new: dict[str, float], ref: dict[str, float]
    ) -> dict[str, float]:
        """`new` mixed by the transfer running and held to the envelope; `ref` is the shadow's
        output of the same step, remembered with it for the next switch's offset."""
        tr = self.transfer
        if tr is not None:
            if tr.done(t):
                self.transfer = None
            else:
                new = xfer.mix(tr, t, new)
        for name, (lo, hi) in self._output_windows.items():
            # The last guard before the vehicle: a transfer offset can carry a value that
            # each source kept inside the prototype's envelope past its edge.
            v = new.get(name)
            if v is not None and not lo <= v <= hi:
                new = dict(new)
                new[name] = lo if v < lo else hi
                self.counters.clamped_out += 1
        self.last_out = new
        self.last_ref = dict(ref)
        return new

    # -- reporting ------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """What `hilmesh ctl status` shows of this binding."""
        from hilmesh.coordinator.report import status

        return status(self)
