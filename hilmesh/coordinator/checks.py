"""A Binding's checks of what comes from the wire, and the plans its step path runs over.

The step path (`binding`) checks each step's inputs and measurement in one pass over flat
tuples made here whenever a window, gain or limit changes: per input its window (or "finite",
as [-max, max]: every finite float and nothing else), its gain and its place in the command;
per measured output its gain and the station's window. That pass only proves a step good; when
it cannot, the exact checks here decide and say why, so the reasons and what is refused are
those of one function each (`refuse_input`, `_bad_measurement`).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hilmesh.coordinator.results import Window
from hilmesh.similitude.envelope import violation, worded

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Spec

K_LIMIT = 2**53
"""Step indices at or beyond this are not exact in a float time base: refused."""
BIG = sys.float_info.max  # [-BIG, BIG] holds every finite float: "no window" is "finite"


class Checks:
    """The plans and the exact checks of a Binding."""

    if TYPE_CHECKING:  # given by Binding
        spec: Spec
        dt: float
        last_k: int
        cmd_values: list[float]
        _max_jump: int
        _inputs: tuple[str, ...]
        _in_windows: tuple[tuple[str, float, float], ...]
        _out_windows: dict[str, Window]
        _in_gains: tuple[tuple[str, float], ...]
        _out_gains: tuple[tuple[str, float], ...]
        _cmd_limits: tuple[tuple[str, float, float], ...]
        _meas_limits: tuple[tuple[str, float, float], ...]

        def _plan_read(self) -> None: ...

    def _plan(self) -> None:
        """The step path's flat tuples, from the windows, gains and limits (at every change)."""
        windows = {n: (lo, hi) for n, lo, hi in self._in_windows}
        gains = dict(self._in_gains)
        # per input: its window (or "finite"), its gain, its slot in the command
        self._in_plan = tuple(
            (n, *windows.get(n, (-BIG, BIG)), gains.get(n, 0.0), i)
            for i, n in enumerate(self._inputs)
        )
        self.cmd_values = [0.0] * len(self._inputs)
        at = {n: i for i, n in enumerate(self._inputs)}
        self._cmd_plan = tuple((at[n], lo, hi) for n, lo, hi in self._cmd_limits if n in at)
        limits = {n: (lo, hi) for n, lo, hi in self._meas_limits}
        # per measured output: its gain and the station's window (or "finite")
        self._meas_plan = tuple((n, g, *limits.get(n, (-BIG, BIG))) for n, g in self._out_gains)
        self._in_meas = tuple((n, g) for n, g in self._in_gains if g != 0.0)
        self._out_plan = tuple((n, lo, hi) for n, (lo, hi) in self._out_windows.items())
        self._shadow_plan = tuple(
            (n, *self._out_windows.get(n, (-BIG, BIG))) for n in self.spec.outputs
        )
        self._plan_read()

    @property
    def _input_windows(self) -> tuple[tuple[str, float, float], ...]:
        return self._in_windows

    @_input_windows.setter
    def _input_windows(self, windows: tuple[tuple[str, float, float], ...]) -> None:
        self._in_windows = tuple(windows)  # a tunable window: the plans follow
        self._plan()

    @property
    def _output_windows(self) -> dict[str, Window]:
        return self._out_windows

    @_output_windows.setter
    def _output_windows(self, windows: Mapping[str, Window]) -> None:
        self._out_windows = dict(windows)
        self._plan()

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
            if inputs.get(name) is None:
                return f"no input {name}"
        windows = {n: (lo, hi) for n, lo, hi in self._in_windows}
        return worded(
            violation(inputs, windows, self._inputs),
            "input {name} = {v!r} is not finite",
            "input {name} = {v:.6g} outside the prototype's [{lo:.6g}, {hi:.6g}]",
        )

    def _bad_measurement(self, meas: Mapping[str, Any]) -> str | None:
        for name, _ in self._out_gains:
            if not isinstance(meas.get(name), float | int):
                return f"measurement without a finite {name}"
        limits = {n: (lo, hi) for n, lo, hi in self._meas_limits}
        return worded(
            violation(meas, limits, [*(n for n, _ in self._out_gains), *limits]),
            "measurement without a finite {name}",
            "{name} = {v:.6g} outside the envelope [{lo:.6g}, {hi:.6g}]",
        )
