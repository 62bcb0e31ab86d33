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
the vehicle is never fed a diverged value.

The seam: this module is the step path, `switches` the source changes (faults, switches, the
on-line sequence's alignment). The step path runs for every binding at every step, so it makes
no object of its own in the common case: `take_input` and `take_measurement` check, scale and
limit in one pass over per-binding plans (tuples precomputed at attach, with the envelope's
windows folded in), reuse their Pending records, leave the command's values and the answer in
the binding and say with a small int (`Did`) what the node must send; a measurement the node
read by its station's layout is taken by places, no map made (`take_read`, in `reading`),
whatever it cannot prove good going to `take_measurement`. Faults, the on-line sequence and
delay compensation are rare or heavy anyway and answer with a `Result`, as do `on_input` and
`on_measurement`, the same path for tests and tools.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

from hilmesh.components.base import Model
from hilmesh.coordinator import shadow
from hilmesh.coordinator import transfer as xfer
from hilmesh.coordinator.checks import BIG, K_LIMIT, Checks
from hilmesh.coordinator.predict import Compensating, Predictor
from hilmesh.coordinator.reading import Reading
from hilmesh.coordinator.results import Counters, Hardware, Output, Pending, Result, Window
from hilmesh.coordinator.states import ATTACHED, Did, State
from hilmesh.coordinator.switches import Switching
from hilmesh.coordinator.transfer import Transfer
from hilmesh.mesh.vocab import Source as Src
from hilmesh.rig import BindingConfig
from hilmesh.similitude.envelope import output_envelope, physical_windows
from hilmesh.similitude.spec import Rating, Spec

__all__ = [
    "Binding",
    "Counters",
    "Did",
    "Hardware",
    "Output",
    "Pending",
    "Result",
    "output_envelope",
    "physical_windows",
]

# Members bound once: an enum member's lookup on its class costs about 0.2 us in Python 3.11.
_SRC_HARDWARE: Final = Src.HARDWARE
_SRC_MODEL: Final = Src.MODEL
MAX_JUMP_S = 60.0
"""A step may skip forward by at most this much prototype time (a mesh outage); further is
refused as far-future."""


_ONLINE, _STANDBY, _PRE = State.ONLINE, State.STANDBY, State.PRECONDITIONING
_REFUSED, _COMMAND, _MODEL, _HARDWARE, _SLOW = 1, 2, 3, 4, 5  # Did's, as module constants


class Binding(Checks, Reading, Switching, Compensating):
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
        self._unit_t, self._unit_state = 0.0, self.shadow  # the hardware's last known state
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
        self._join = False
        self.predictor: Predictor | None = None  # delay compensation, this on-line period
        self.last_t = 0.0
        self.last_k = -1
        # What the last step left for the node (see Did).
        self.did = Did.NOTHING  # what the last input did
        self.refused: str | None = None
        self.result: Result | None = None
        self.model_out: dict[str, float] = {}
        self.out: dict[str, float] = {}
        self.out_k = 0
        self.out_t = 0.0
        self.t_hw = 0.0
        self._spare: list[Pending] = []  # answered Pending records, to be reused
        self._measured: dict[str, float] = {}  # the measured inputs, for the shadow's correction
        self._max_jump = max(1, round(MAX_JUMP_S / step))
        self._half_dt = 0.5 * step
        self._inputs = tuple(spec.inputs)
        self._states = frozenset(spec.names("state"))
        self._in_windows = tuple(
            (n, lo, hi) for n, (lo, hi) in (input_windows or {}).items() if n in self._inputs
        )
        self._out_windows = dict(output_windows or {})
        self._in_gains: tuple[tuple[str, float], ...] = ()
        self._out_gains: tuple[tuple[str, float], ...] = ()
        self._from_model: tuple[str, ...] = ()
        self._time_factor = 1.0
        self._cmd_limits: tuple[tuple[str, float, float], ...] = ()
        self._meas_limits: tuple[tuple[str, float, float], ...] = ()
        self._plan()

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
        self._plan()
        if self.state is State.OFFLINE:
            self._set(State.STANDBY)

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
        self._unit_t = 0.0

    # -- the step path --------------------------------------------------------------------------
    def _overflow(self, inputs: Mapping[str, Any]) -> str | None:
        """Scale the inputs into the command; why not, if one overflows a float."""
        values = self.cmd_values
        for name, _, _, gain, i in self._in_plan:
            v = inputs[name] * gain
            if not -BIG <= v <= BIG:
                return f"{name} = {inputs[name]:.6g} scales to a command that is not finite"
            values[i] = v
        return None

    def take_input(self, k: Any, t: Any, inputs: Mapping[str, Any], now: float) -> int:
        """Step k's prototype inputs arrived: check, step the shadow, then command or answer
        (what the node must do, a `Did`)."""
        last = self.last_k
        ok = (
            type(k) is int
            and 0 <= k < K_LIMIT
            and (last < 0 or 0 < k - last <= self._max_jump)
            and type(t) is float
            and abs(t - k * self.dt) < self._half_dt
        )
        values = self.cmd_values
        try:  # every input present, inside its window (or finite), and scaled, in one pass
            for name, lo, hi, gain, i in self._in_plan:
                v = inputs[name]  # (a command that overflows a float never goes out)
                if not lo <= v <= hi or (v := v * gain) - v != 0.0:  # nan, or overflowed
                    ok = False
                    break
                values[i] = v
        except (KeyError, TypeError):
            ok = False
        if not ok:  # the exact check decides, and says why
            why = self.refuse_input(k, t, inputs) or self._overflow(inputs)
            if why is not None:
                self.counters.refused += 1
                self.refused = why
                self.did = _REFUSED
                return _REFUSED
        after, model_out = self.model.step(self.shadow, inputs, self.dt)
        try:
            plan = self._shadow_plan
            ok = len(model_out) == len(plan)
            for name, lo, hi in plan:
                if not lo <= model_out[name] <= hi:
                    ok = False
                    break
        except (KeyError, TypeError):
            ok = False
        if not ok and (diverged := shadow.plausible(model_out, self._out_windows)) is not None:
            # Never feed a diverged shadow to the vehicle: roll it back, latch, refuse the step.
            self.counters.refused += 1
            fault = self.trip(f"shadow model diverged at step {k}: {diverged}", t)
            fault.refused = f"shadow model diverged: {diverged}"
            self.result = fault
            self.did = _SLOW
            return _SLOW
        self.shadow = after
        c = self.counters
        c.steps += 1
        self.last_k = k
        self.last_t = t if type(t) is float else float(t)
        self.model_out = model_out
        state = self.state
        if state is _ONLINE and not self.config.compensate:
            for i, lo, hi in self._cmd_plan:  # held to the station's limits (counted)
                v = values[i]
                if v < lo or v > hi:
                    values[i] = lo if v < lo else hi
                    c.clamped += 1
            if self._spare:  # a Pending of the hardware path, answered (rest, answered: False)
                p = self._spare.pop()
                p.k, p.t, p.model_out, p.sent, p.inputs = k, t, model_out, now, inputs
            else:
                p = Pending(k, t, model_out, now, inputs)
            self.pending[k] = p
            c.commands += 1
            self.t_hw = t * self._time_factor
            self.did = _COMMAND
            return _COMMAND
        if state is _ONLINE or state is _PRE or (state is _STANDBY and self.want_online):
            self.result = self._sequence_or_compensated(k, t, inputs, model_out, now)
            self.did = _SLOW
            return _SLOW
        c.model_steps += 1
        self.out = self._publishable(t, model_out, model_out)
        self.out_k, self.out_t = k, t
        self.did = _MODEL
        return _MODEL

    def _clamp(self, values: list[float]) -> None:
        """Hold the command to the station's limits (counted)."""
        for i, lo, hi in self._cmd_plan:
            v = values[i]
            if v < lo or v > hi:
                values[i] = lo if v < lo else hi
                self.counters.clamped += 1

    def take_measurement(self, k: int, meas: Mapping[str, Any]) -> int:
        """The station's answer to step k: rescale, check, mix (what the node must do)."""
        p = self.pending.pop(k, None)
        if p is None:
            self.counters.unmatched_meas += 1
            return Did.NOTHING
        if p.rest:
            self.result = self._rest_measurement(p, meas)
            return _SLOW
        if self.state is not _ONLINE:
            self.counters.unmatched_meas += 1
            return Did.NOTHING
        self.counters.measurements += 1
        hw: dict[str, float] | None = {}
        try:  # every measured output present, inside the station's window, rescaled: one pass
            for name, gain, lo, hi in self._meas_plan:
                v = meas[name]
                if not lo <= v <= hi:
                    hw = None
                    break
                hw[name] = v * gain  # type: ignore[index]
        except (KeyError, TypeError):
            hw = None
        if hw is None:
            bad = self._bad_measurement(meas)
            if bad is not None:
                self.pending[k] = p
                self.result = self.trip(bad, p.t)
                return _SLOW
            hw = {name: meas[name] * gain for name, gain in self._out_gains}
        model_out = p.model_out
        for name in self._from_model:
            hw[name] = model_out[name]
        if self._in_meas:
            measured = self._measured
            measured.clear()
            for name, gain in self._in_meas:
                if name in meas:
                    measured[name] = meas[name] / gain
            if measured:
                self.shadow = shadow.correct(self.model, self.shadow, p.inputs, measured, self.dt)
        self._unit_t, self._unit_state = p.t + self.dt, self.shadow
        if self._join or p.answered:
            self.result = self._joined(p, hw)
            return _SLOW
        self.counters.hardware_steps += 1
        self.out = self._publishable(p.t, hw, model_out)
        self.out_k, self.out_t = p.k, p.t
        self._spare.append(p)
        return _HARDWARE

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
        for name, lo, hi in self._out_plan:
            # The last guard before the vehicle: a transfer offset can carry a value that
            # each source kept inside the prototype's envelope past its edge.
            v = new.get(name)
            if v is not None and not lo <= v <= hi:
                new = dict(new)
                new[name] = lo if v < lo else hi
                self.counters.clamped_out += 1
        self.last_out = new
        self.last_ref = ref if ref is not new else dict(ref)
        return new

    # -- the same path, answering with a Result (tests, tools) ----------------------------------
    def on_input(self, k: Any, t: Any, inputs: Mapping[str, Any], now: float) -> Result:
        """Step k's prototype inputs arrived: `take_input`, told as a Result."""
        did = self.take_input(k, t, inputs, now)
        if did == Did.COMMAND:
            command = dict(zip(self._inputs, self.cmd_values, strict=True))
            return Result(command=command, t_hw=self.t_hw, model_out=self.model_out)
        if did == Did.MODEL:
            out = Output(k, t, self.out, _SRC_MODEL)
            return Result(model_out=self.model_out, outputs=[out])
        if did == Did.REFUSED:
            return Result(refused=self.refused)
        assert self.result is not None
        return self.result

    def on_measurement(self, k: Any, meas: Mapping[str, Any], now: float = 0.0) -> Result:
        """The station's answer to step k: `take_measurement`, told as a Result."""
        if type(k) is not int:
            self.counters.unmatched_meas += 1
            return Result()
        did = self.take_measurement(k, meas)
        if did == Did.HARDWARE:
            return Result(outputs=[Output(self.out_k, self.out_t, self.out, _SRC_HARDWARE)])
        if did == Did.SLOW:
            assert self.result is not None
            return self.result
        return Result()

    def expired(self, now: float, timeout: float) -> list[Pending]:
        """Pending steps whose measurement is overdue (oldest first)."""
        return sorted(
            (p for p in self.pending.values() if now - p.sent > timeout), key=lambda p: p.k
        )

    def status(self) -> dict[str, Any]:
        """What `hilmesh ctl status` shows of this binding."""
        from hilmesh.coordinator.report import status

        return status(self)
