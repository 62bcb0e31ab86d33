"""A Binding driven by random sequences of operator verbs, faults, measurements and inputs.

Hypothesis' stateful testing plays the sim host (steps, some hostile), the station (answers
that are good, garbage, NaN, out of the envelope, late or never) and the operator (on line,
off line, reset, end of run) against the real battery model and ScalingLaw. After every action:
state and source agree; no command leaves the station's limits; the vehicle is never fed a
non-finite value or one outside the prototype's physical envelope; and a binding left alone
past its timeout is in a stable state.
"""

from __future__ import annotations

import copy
import math

from hypothesis import Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from hilmesh.components import registry
from hilmesh.coordinator.binding import Binding, Hardware, Result, physical_windows
from hilmesh.coordinator.states import STABLE, State
from hilmesh.rig import BindingConfig
from hilmesh.similitude.envelope import rating_windows
from hilmesh.similitude.law import ScalingLaw

PROTO, HW = "deka-6tagm-pack30", "odyssey-pc680"
DT = 0.01
LIMITS = {"I": (-60.0, 120.0), "V": (7.2, 15.0)}
STALE_S = 0.05

SEEN: set[State] = set()  # states the machine reached, so a run that explores nothing fails

hostile_current = st.one_of(
    st.floats(-300.0, 500.0),
    st.sampled_from([1e308, -1e308, math.inf, -math.inf, math.nan, 1e6]),
)


class BindingMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        spec = registry.spec("battery")
        proto = registry.rating(PROTO)
        hw = registry.rating(HW)
        windows = rating_windows(proto.limits)
        self.outputs_window = physical_windows({"V": windows["V"]})
        cfg = BindingConfig("battery", "battery", PROTO, "cycler", {"SOC": 0.6}, T_b=0.2)
        self.b = Binding(
            cfg,
            spec,
            proto,
            registry.model(proto),
            DT,
            input_windows={"I": windows["I"]},
            output_windows=self.outputs_window,
        )
        self.b.attach(Hardware("cycler", hw, LIMITS), ScalingLaw(spec, proto, hw))
        self.hw_model = registry.model(hw)
        self.hw_state = self.hw_model.initial(SOC=0.6)
        self.k = 0
        self.now = 0.0
        self.fed: list[float] = []

    # -- what the binding produces must be safe -------------------------------------------------
    def _took(self, r: Result) -> None:
        if r.command is not None:
            for name, (lo, hi) in LIMITS.items():
                if name in r.command:
                    assert lo <= r.command[name] <= hi, r.command
        for out in r.outputs:
            for name, v in out.signals.items():
                assert math.isfinite(v), out
                lo, hi = self.outputs_window[name]
                assert lo <= v <= hi, out
                self.fed.append(v)

    # -- the sim host ----------------------------------------------------------------------------
    @rule(current=st.floats(-150.0, 300.0))
    def step(self, current: float) -> None:
        r = self.b.on_input(self.k, self.k * DT, {"I": current}, self.now)
        assert r.refused is None or "diverged" in r.refused, r.refused
        self._took(r)
        self.k += 1
        self.now += 0.001

    @rule(current=hostile_current, dk=st.sampled_from([-5, -1, 0, 1, 10**7, 2**63]))
    def hostile_step(self, current: float, dk: int) -> None:
        k = self.k + dk
        last = self.b.last_k
        in_sequence = (last < 0 and 0 <= k < 2**53) or (last < k <= last + self.b._max_jump)
        good = in_sequence and math.isfinite(current) and -200.0 <= current <= 400.0
        r = self.b.on_input(k, k * DT, {"I": current}, self.now)
        if not good:
            assert r.refused is not None
            assert r.command is None and not r.outputs
        elif r.refused is None:
            self.k = k + 1
        self._took(r)

    @rule(t=st.sampled_from([1e9, -1.0, 0.6 * DT, -0.7 * DT]))
    def hostile_time(self, t: float) -> None:
        r = self.b.on_input(self.k, self.k * DT + t, {"I": 1.0}, self.now)
        assert r.refused is not None and not r.outputs and r.command is None

    # -- the station -----------------------------------------------------------------------------
    @precondition(lambda self: bool(self.b.pending))
    @rule(how=st.sampled_from(["good", "good", "good", "garbage", "nan", "outside", "wrong k"]))
    def answer(self, how: str) -> None:
        k = min(self.b.pending)
        p = self.b.pending[k]
        gain = dict(self.b._in_gains)["I"]
        i_hw = 0.0 if p.rest else p.inputs["I"] * gain
        i_hw = min(LIMITS["I"][1], max(LIMITS["I"][0], i_hw))
        self.hw_state, meas = self.hw_model.step(self.hw_state, {"I": i_hw}, DT)
        meas = {"V": meas["V"], "I": i_hw}
        if how == "garbage":
            meas = {"X": 1.0}
        elif how == "nan":
            meas["V"] = math.nan
        elif how == "outside":
            meas["V"] = 40.0
        r = self.b.on_measurement(k + 10**6 if how == "wrong k" else k, meas, self.now)
        self._took(r)

    @precondition(lambda self: bool(self.b.pending))
    @rule()
    def answer_well(self) -> None:
        """Most answers are good ones: a station that works, so the run gets on the hardware."""
        self.answer("good")

    @rule(dt=st.one_of(st.floats(0.001, 0.03), st.just(0.2)))
    def time_passes(self, dt: float) -> None:
        self.now += dt
        self._watchdog()

    def _watchdog(self) -> None:
        if self.b.pending and self.b.expired(self.now, STALE_S):
            self._took(self.b.trip("stale", self.b.last_t))

    # -- the operator ----------------------------------------------------------------------------
    @rule()
    def online(self) -> None:
        if self.b.state is State.FAULT:
            try:
                self.b.begin_online()
            except ValueError:
                return
            raise AssertionError("on line with a latched fault")
        self.b.begin_online()

    @rule()
    def switch_now(self) -> None:
        """`ctl switch hardware --now`: joins without the rest step, never past a fault."""
        was = self.b.state
        try:
            self.b.switch("hardware", self.b.last_t)
        except ValueError:
            assert was is State.FAULT
            return
        assert self.b.state is State.ONLINE

    @rule()
    def offline(self) -> None:
        self._took(self.b.to_model(self.b.last_t))
        assert self.b.state in (State.STANDBY, State.FAULT)

    @rule()
    def reset(self) -> None:
        was = self.b.state
        changed = self.b.reset()
        assert changed == (was is State.FAULT)
        if not changed:
            assert self.b.state is was

    @rule()
    def station_fault(self) -> None:
        self._took(self.b.trip("station fault: test", self.b.last_t))
        assert self.b.state is State.FAULT

    @rule()
    def end_of_run(self) -> None:
        self._took(self.b.end_run(self.b.last_t))
        self.k = 0

    # -- invariants ------------------------------------------------------------------------------
    @invariant()
    def state_and_source_agree(self) -> None:
        SEEN.add(self.b.state)
        assert (self.b.source == "hardware") == (self.b.state is State.ONLINE)
        assert (self.b.fault is not None) == (self.b.state is State.FAULT)

    @invariant()
    def preconditioning_only_while_a_rest_is_pending(self) -> None:
        if self.b.state is State.PRECONDITIONING:
            assert any(p.rest for p in self.b.pending.values())

    @invariant()
    def left_alone_it_settles(self) -> None:
        """Past the staleness timeout with no answer, every state is a stable one."""
        if self.b.state in STABLE:
            return
        alone = copy.deepcopy(self.b)  # look ahead on a copy: the run itself goes on
        later = self.now + 10 * STALE_S
        if alone.pending and alone.expired(later, STALE_S):
            alone.trip("stale", alone.last_t)
        assert alone.state in STABLE, alone.state


# No explain phase: on Python < 3.12 it traces every line and a failing case would outlast the
# test's timeout instead of being reported.
BindingMachine.TestCase.settings = settings(
    max_examples=150,
    stateful_step_count=60,
    deadline=None,
    phases=[p for p in Phase if p is not Phase.explain],
)
TestBindingStates = BindingMachine.TestCase


def test_the_machine_reaches_every_state_of_a_bound_binding() -> None:
    SEEN.clear()
    TestBindingStates("runTest").runTest()
    want = {State.STANDBY, State.PRECONDITIONING, State.ONLINE, State.FAULT}
    assert want <= SEEN, SEEN
