"""A Binding's take of its station's measurement by places, as the station's layout read it.

Once the node has learnt a station's layout (`codec.Layout`, from its first good measurement),
it reads each measurement into (k, t, *values) by struct and hands the tuple over as it is:
`take_read` takes the values by their places in it, so the common answer makes no map but the
output itself. Its plan, made here whenever the layout or a window, gain or limit changes,
holds per measured output its place, its gain, the station's window and the prototype's (the
last guard before the vehicle, `_publishable`'s, folded into the same pass).

What the plan cannot prove good (a value outside a window, a step of the on-line sequence or
already answered by a prediction, a transfer running, a measured output the layout lacks) goes
to `take_measurement` as the map the layout names, whose checks decide and say why: the fast
path only ever proves a measurement good, it never refuses one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from hilmesh.coordinator import shadow
from hilmesh.coordinator.checks import BIG
from hilmesh.coordinator.states import Did, State

if TYPE_CHECKING:
    from hilmesh.coordinator.results import Counters, Pending, Window
    from hilmesh.coordinator.transfer import Transfer

_ONLINE, _HARDWARE = State.ONLINE, Did.HARDWARE


class Reading:
    """The plan and the take of a measurement read by places (a mixin of Binding)."""

    if TYPE_CHECKING:  # given by Binding and Checks
        counters: Counters
        pending: dict[int, Pending]
        state: State
        transfer: Transfer | None
        model: Any
        shadow: Any
        dt: float
        out: dict[str, float]
        out_k: int
        out_t: float
        last_out: dict[str, float]
        last_ref: dict[str, float]
        _join: bool
        _unit_t: float
        _unit_state: Any
        _spare: list[Pending]
        _measured: dict[str, float]
        _from_model: tuple[str, ...]
        _out_windows: dict[str, Window]
        _meas_plan: tuple[tuple[str, float, float, float], ...]
        _in_meas: tuple[tuple[str, float], ...]

        def _plan(self) -> None: ...

        def take_measurement(self, k: int, meas: Any) -> int: ...

    _read_names: tuple[str, ...] | None = None

    def read_as(self, names: Sequence[str]) -> None:
        """The station's measurements come read by a layout of these names (`take_read`)."""
        self._read_names = tuple(names)
        self._plan()

    def _plan_read(self) -> None:
        """The read plan of the layout told (at every change of the plans, `Checks._plan`)."""
        names = self._read_names
        at = {n: i + 2 for i, n in enumerate(names or ())}  # (k, t, *values)
        out = self._out_windows
        plan = tuple(
            (n, at[n], gain, lo, hi, *out.get(n, (-BIG, BIG)))
            for n, gain, lo, hi in self._meas_plan
            if n in at
        )
        whole = names is not None and len(plan) == len(self._meas_plan)
        self._read_plan = plan if whole else None  # a measured output it lacks: by map
        self._read_model = tuple((n, *out.get(n, (-BIG, BIG))) for n in self._from_model)
        self._read_in = tuple((n, at[n], gain) for n, gain in self._in_meas if n in at)

    def _read_map(self, got: Sequence[Any]) -> dict[str, Any]:
        return dict(zip(self._read_names or (), got[2:], strict=False))

    def take_read(self, got: Sequence[Any]) -> int:
        """The station's answer, (k, t, *values) as its layout read it: `take_measurement`'s
        common case, by places (what the node must do, a `Did`)."""
        k = got[0]
        p = self.pending.pop(k, None)
        plan = self._read_plan
        if p is None:
            return self.take_measurement(k, self._read_map(got))
        if (
            plan is None
            or p.rest
            or p.answered
            or self._join
            or self.transfer is not None
            or self.state is not _ONLINE
        ):
            self.pending[k] = p
            return self.take_measurement(k, self._read_map(got))
        hw: dict[str, float] = {}
        for name, i, gain, lo, hi, out_lo, out_hi in plan:
            v = got[i]  # inside the station's window, then the prototype's once rescaled
            if not lo <= v <= hi or not out_lo <= (v := v * gain) <= out_hi:
                self.pending[k] = p
                return self.take_measurement(k, self._read_map(got))
            hw[name] = v
        model_out = p.model_out
        for name, lo, hi in self._read_model:
            v = model_out[name]
            if not lo <= v <= hi:
                self.pending[k] = p
                return self.take_measurement(k, self._read_map(got))
            hw[name] = v
        c = self.counters
        c.measurements += 1
        if self._read_in:
            measured = self._measured
            measured.clear()
            for name, i, gain in self._read_in:
                measured[name] = got[i] / gain
            self.shadow = shadow.correct(self.model, self.shadow, p.inputs, measured, self.dt)
        self._unit_t, self._unit_state = p.t + self.dt, self.shadow
        c.hardware_steps += 1
        self.out = self.last_out = hw
        self.last_ref = model_out
        self.out_k, self.out_t = p.k, p.t
        self._spare.append(p)
        return _HARDWARE
