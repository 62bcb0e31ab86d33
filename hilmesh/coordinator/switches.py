"""A Binding's source changes: faults, the operator's switches, the on-line sequence (its
steps at rest and the alignment), the join to the hardware, and the bumpless transfer each of
them starts; with delay compensation on line, its steps too.

Apart from the step path (`binding`) because they run at a switch, not at every step: they may
build what they like, while the step path reuses what the binding preallocated. Every change of
state goes through `states.check`, and every pending step is answered once, by the model when
the hardware cannot.

A fault is of one of two kinds, and its events say which: a *communication* fault (no answer, or
answers too late, from a station that has not said it failed: staleness, overruns, its token
gone) clears once the station answers again (`hilmesh.coordinator.recovery`), while a *latched*
one (the station's own: limits, driver, instrument; or the binding's checks) stays until reset.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Final

from hilmesh.coordinator import shadow
from hilmesh.coordinator import transfer as xfer
from hilmesh.coordinator.results import Counters, Hardware, Output, Pending, Result
from hilmesh.coordinator.states import State, check, source_of
from hilmesh.coordinator.transfer import Source, Transfer
from hilmesh.mesh.vocab import FaultKind
from hilmesh.mesh.vocab import Source as Src

if TYPE_CHECKING:
    from hilmesh.components.base import Model
    from hilmesh.coordinator.predict import Predictor
    from hilmesh.rig import BindingConfig
    from hilmesh.similitude.spec import Spec


# Members bound once: an enum member's lookup on its class costs about 0.2 us in Python 3.11.
_SRC_HARDWARE: Final = Src.HARDWARE
_SRC_MODEL: Final = Src.MODEL
_SRC_PREDICTED: Final = Src.PREDICTED


class Switching:
    """The source changes of a Binding (its state, pending steps and transfer)."""

    fault_kind: FaultKind | None = None  # while in FAULT

    if TYPE_CHECKING:  # given by Binding
        name: str
        config: BindingConfig
        spec: Spec
        model: Model
        dt: float
        shadow: Any
        state: State
        fault: str | None
        want_online: bool
        hardware: Hardware | None
        counters: Counters
        pending: dict[int, Pending]
        transfer: Transfer | None
        last_out: dict[str, float]
        last_ref: dict[str, float]
        last_t: float
        predictor: Predictor | None
        _join: bool
        _unit_t: float
        _unit_state: Any
        _out_gains: tuple[tuple[str, float], ...]
        _in_gains: tuple[tuple[str, float], ...]
        _inputs: tuple[str, ...]
        _states: frozenset[str]
        _time_factor: float
        cmd_values: list[float]

        def _publishable(
            self, t: float, new: dict[str, float], ref: dict[str, float]
        ) -> dict[str, float]: ...

        def new_run(self) -> None: ...

        def _clamp(self, values: list[float]) -> None: ...

        def _bad_measurement(self, meas: Mapping[str, Any]) -> str | None: ...

        def _answer(
            self, result: Result, p: Pending, out: dict[str, float], source: str
        ) -> None: ...

        def _predict(
            self, k: int, inputs: Mapping[str, float], model_out: dict[str, float]
        ) -> dict[str, float]: ...

        def _learned(self, p: Pending, hw: dict[str, float]) -> Result: ...

    def _set(self, new: State) -> None:
        check(self.state, new)
        self.state = new

    @property
    def source(self) -> Source:
        return source_of(self.state)

    def _sequence_or_compensated(
        self, k: int, t: float, inputs: Mapping[str, float], model_out: dict[str, float], now: float
    ) -> Result:
        """Step k on the way on line, or on line with delay compensation."""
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
                self._answer(result, pending, model_out, _SRC_MODEL)
            return result
        if self.state is State.ONLINE:
            self._clamp(self.cmd_values)
            pending = self.pending[k] = Pending(k, t, model_out, now, inputs)
            self.counters.commands += 1
            command = dict(zip(self._inputs, self.cmd_values, strict=True))
            result = Result(command=command, t_hw=t * self._time_factor, model_out=model_out)
            # Answer now from the shadow and the residual the measurements taught.
            self._answer(result, pending, self._predict(k, inputs, model_out), _SRC_PREDICTED)
            return result
        self.counters.model_steps += 1  # STANDBY, wanting on line without a station
        out = self._publishable(t, model_out, model_out)
        return Result(model_out=model_out, outputs=[Output(k, t, out, _SRC_MODEL)])

    def _rest_measurement(self, p: Pending, meas: Mapping[str, Any]) -> Result:
        bad = self._bad_measurement(meas)
        if bad is not None:
            self.pending[p.k] = p  # answered by the flush below
            return self.trip(f"rest measurement {bad}", p.t)
        result = Result()
        if not p.answered:
            self._answer(result, p, p.model_out, _SRC_MODEL)
        if self.state is State.PRECONDITIONING:
            result.aligned = self.align(meas, p)
            self._go_hardware()
            result.online = True
        return result

    def _joined(self, p: Pending, hw: dict[str, float]) -> Result:
        """A measurement that joins the hardware, or teaches the predictor."""
        if self._join:
            # Model -> hardware at the first hardware measurement: the offset is taken at this
            # step, against the model carried on from the vehicle's last output, so the step's
            # own response (a current step) reaches the vehicle and a re-alignment does not.
            self._join = False
            old = xfer.continuation(self.last_out, self.last_ref, p.model_out)
            self.transfer = xfer.start(
                _SRC_HARDWARE, p.t, old, hw, self.config.transfer_method, self.config.T_b
            )
        if p.answered:
            return self._learned(p, hw)  # the step was answered by its prediction
        self.counters.hardware_steps += 1
        out = self._publishable(p.t, hw, p.model_out)
        return Result(outputs=[Output(p.k, p.t, out, _SRC_HARDWARE)])

    def align(self, rest_hw: Mapping[str, float], p: Pending) -> dict[str, Any] | None:
        """Re-initialise the shadow from the hardware's rest measurement (on-line sequence,
        unless the binding says `align = "none"`); what changed, for the operator, or None.

        The vehicle never sees the move: the last output's reference and the steps still in
        flight are moved into the new basis, and a transfer carries the vehicle's output on."""
        if self.config.align == "none":
            return None
        rest = {n: rest_hw[n] * g for n, g in self._out_gains if n in rest_hw}
        rested = p.t + self.dt - self._unit_t
        r = shadow.realign(
            self.model, self.shadow, rest, p.inputs, self.dt, self._unit_state, rested
        )
        self.shadow = r.state
        if any(r.shift.values()):
            for ref in (self.last_ref, *(q.model_out for q in self.pending.values())):
                for n, d in r.shift.items():
                    if n in ref:
                        ref[n] += d
            cfg = self.config
            self.transfer = Transfer(
                _SRC_MODEL, p.t + self.dt, cfg.transfer_method, cfg.T_b, self._carry()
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

    def trip(self, reason: str, t: float, kind: FaultKind = FaultKind.LATCHED) -> Result:
        """Fault (of `kind`) and fall back to the model bumplessly; every pending step is
        answered from the model. A binding already faulted (or without a station) only flushes."""
        result = Result()
        if self.state not in (State.FAULT, State.MODEL_ONLY):
            was_hardware = self.state is State.ONLINE
            self._set(State.FAULT)
            self.fault = reason
            self.fault_kind = kind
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
            answer = self._publishable(p.t, p.model_out, p.model_out)
            out.append(Output(p.k, p.t, answer, _SRC_MODEL))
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
        if to == _SRC_HARDWARE:
            if self.hardware is None or self.state is State.FAULT:
                raise ValueError("hardware is not available (no station or a latched fault)")
            self._go_hardware()
        else:
            self.to_model(t)

    def reset(self) -> bool:
        """Clear a latched fault (to STANDBY, on the model); False if there was none."""
        if self.state is not State.FAULT:
            return False
        self.fault = self.fault_kind = None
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
            _SRC_MODEL, t0, self.config.transfer_method, self.config.T_b, self._carry()
        )
        self.counters.transfers += 1

    def _carry(self) -> dict[str, float]:
        """The vehicle's last output less the shadow's output of the same step."""
        return {n: v - self.last_ref[n] for n, v in self.last_out.items() if n in self.last_ref}
