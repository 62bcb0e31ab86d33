"""An electrochemical lead-acid battery: PyBaMM's Sulzer2019 set scaled to a rating, as a Model.

PyBaMM's lead-acid models (`LOQS`, the leading-order quasi-static model, and `Full`, with the
electrolyte's diffusion across the cell) with the parameter set of Sulzer et al. 2019 (a 17 Ah,
6-cell 12 V battery of 8 plate pairs) stand for a real battery on the cycler: their resistance
depends on current (Butler-Volmer kinetics: a 5x larger pulse gives less than a 5x larger drop), on
the electrolyte's concentration (SOC) and on the history; their capacity falls with rate; their
open-circuit voltage is Sulzer's, not the rating's table.

How a rating becomes a parameter set (nothing else of the rating is used; its R_int, R_c, tau and
V_OC are what a characterisation of this plant finds, as for a battery on a bench):
- capacity: Sulzer's electrolyte holds Q_S = 23.07 Ah from full (SOC 1, c_e = c_e,init) to empty
  (c_e = 0, PyBaMM's SOC scale) with 8 plate pairs. The rating's Q (per cell, erratum 15) sets the
  plate pairs in parallel to 8 * Q / Q_S, so the plant holds Q between SOC 1 and 0, every current
  density (so every overpotential) is Sulzer's at the same C-rate, and resistances scale as 1/Q;
- cells: the pack voltage is n_cells times the cell's, every cell carrying the pack current;
- window: the cut-offs are the rating's `[limits] V` per cell (else Sulzer's 1.75 / 2.42 V), and
  the cell is empty when its electrolyte falls to 2 % of the initial concentration (an event
  PyBaMM lacks). A step that reaches a limit raises PlantTrip carrying the state just before it
  (so the unit can rest or be recharged after a trip); a step the solver cannot take, or cannot
  start (already outside the window under the new current), raises it with no state.

SOC is PyBaMM's: the mean electrolyte concentration over its initial value (the plates' change of
volume makes it a little steeper than linear in the charge drawn).

A state at SOC s (or rest voltage V_rest) is reached the way a bench does: from full, discharged at
C/20 (one solve, kept as a table of states over SOC; LOQS's state depends on the charge drawn only),
for `Full` then rested for four hours so the electrolyte is uniform; a start below the table's
lowest SOC (about 0.12: the C/20 discharge stops after 90 % of Q) is refused. Outputs follow
the Model convention: a step's V is the terminal voltage at its start with its current applied;
the state advances to its end.
"""

from __future__ import annotations

import math
import os
import re
from bisect import bisect_left
from dataclasses import dataclass, field
from typing import Any

# A bench tool does not report its use: PyBaMM's telemetry stays off (and no upload thread).
os.environ.setdefault("PYBAMM_DISABLE_TELEMETRY", "true")

import casadi
import numpy as np
import pybamm

from hilmesh.components.common import ModelBase, condition, no_conditions, storage_current
from hilmesh.components.tables import value
from hilmesh.errors import ConfigError
from hilmesh.plants import PlantTrip
from hilmesh.plants.standin import OPTIONS, StandIn
from hilmesh.similitude.spec import Rating, Spec

SET = "Sulzer2019"
CURRENT = "Current function [A]"
PLATES = "Number of electrodes connected in parallel to make a cell"
REST_FULL = 4 * 3600.0  # s of rest that make the Full model's electrolyte uniform
REST_SURFACE = 1800.0  # s of rest that discharge a fitted stand-in's double layers (tau < 60 s)
TABLE_POINTS = 400
LOWEST_SOC = 0.1  # the table's C/20 discharge draws (1 - this) x Q: down to SOC about 0.12
EXHAUSTED = 0.02  # of the initial electrolyte concentration: below it the cell is empty
MAX_C_RATE = 1000.0  # |I| beyond 1000 C is held there (the solver refuses long before)
END_OF_DISCHARGE = 1.75  # V per cell: where lead-acid capacity ratings end (Sulzer's cut-off)
TINY = 1e-6  # s: the step that gives the Full model's consistent voltage under a new current

pybamm.set_logging_level("ERROR")


@dataclass(frozen=True, slots=True)
class LeadAcidState:
    """One instant of the cell: PyBaMM's solution ending here (its last column is the state)."""

    solution: Any
    t: float
    y: np.ndarray
    SOC: float
    _v: dict[float, float] = field(default_factory=dict, compare=False, repr=False)


class LeadAcid(ModelBase):
    """A battery Model whose equations are PyBaMM's lead-acid LOQS or Full model."""

    kind = "battery"
    linear_port = False  # V(I) at one instant is not a line: the instrument solves its CV point

    def __init__(
        self,
        rating: Rating,
        form: str = "loqs",
        spec: Spec | None = None,
        standin: StandIn | None = None,
    ) -> None:
        super().__init__(rating, spec)
        models = {"loqs": pybamm.lead_acid.LOQS, "full": pybamm.lead_acid.Full}
        if form not in models:
            raise ConfigError("plant", f"unknown model {form!r} (known: loqs, full)")
        self.form = form
        self.standin = standin
        self.n_cells = value(rating, "n_cells")
        self.Q = value(rating, "Q")  # A*s per cell
        params = pybamm.ParameterValues(SET)
        sulzer = float(params.evaluate(pybamm.LeadAcidParameters().capacity))  # A*s, 8 plates
        self.plates = float(params[PLATES]) * self.Q / sulzer
        lo, hi = self._window(rating, params)
        params.update(
            {
                CURRENT: "[input]",
                "Nominal cell capacity [A.h]": self.Q / 3600.0,
                PLATES: self.plates,
                "Number of cells connected in series to make a battery": self.n_cells,
                "Lower voltage cut-off [V]": lo,
                "Upper voltage cut-off [V]": hi,
            }
        )
        self.window = (lo * self.n_cells, hi * self.n_cells)
        options: dict[str, str] = {}
        if standin is not None:
            params.update(standin.updates(params))
            options = dict(OPTIONS)
        model = models[form](options)
        if standin is not None:
            _series_resistance(model)
        c_e = model.variables["Electrolyte concentration [mol.m-3]"]
        c_init = pybamm.Parameter("Initial concentration in electrolyte [mol.m-3]")
        model.events.append(  # PyBaMM has none: past it the solver runs into c_e < 0
            pybamm.Event("electrolyte exhausted", pybamm.min(c_e) - EXHAUSTED * c_init)
        )
        sim = pybamm.Simulation(model, parameter_values=params)
        sim.build()
        self._model = sim.built_model
        self._solver = sim.solver
        self._voltage = self._function("Voltage [V]")
        self._soc = self._function("State of Charge")
        self._c_e = self._function("X-averaged electrolyte concentration [mol.m-3]")
        self._guard = MAX_C_RATE * self.Q / 3600.0
        self._table: tuple[list[float], np.ndarray, np.ndarray] | None = None
        self._rest = REST_FULL if form == "full" else REST_SURFACE if standin else 0.0

    @staticmethod
    def _window(rating: Rating, params: pybamm.ParameterValues) -> tuple[float, float]:
        n = value(rating, "n_cells")
        lo = rating.limits.get("V.lo", float(params["Lower voltage cut-off [V]"]) * n) / n
        hi = rating.limits.get("V.hi", float(params["Upper voltage cut-off [V]"]) * n) / n
        if not 0.0 < lo < hi:
            raise ConfigError(rating.origin, f"voltage window [{lo}, {hi}] V per cell", "limits.V")
        return lo, hi

    def _function(self, name: str) -> casadi.Function:
        """A variable of the built model as a casadi function of (t, y, I): microseconds a call."""
        t, i = casadi.MX.sym("t"), casadi.MX.sym("I")
        y = casadi.MX.sym("y", self._model.len_rhs_and_alg)
        expr = self._model.get_processed_variable(name).to_casadi(t, y, inputs={CURRENT: i})
        return casadi.Function("variable", [t, y, i], [expr])

    # -- Model -----------------------------------------------------------------------------------
    def initial(self, **conditions: float) -> LeadAcidState:
        no_conditions(self.kind, conditions, ("SOC", "V_rest"))
        if "SOC" in conditions and "V_rest" in conditions:
            raise ConfigError(f"{self.kind} plant", "give SOC or V_rest, not both", "V_rest")
        socs, _, rests = self._states()
        if "V_rest" in conditions:
            lo, hi = float(rests[0]), float(rests[-1])
            v = condition(self.kind, "V_rest", conditions["V_rest"], lo, hi)
            soc = float(np.interp(v, rests, socs))
            if self._rest > 0.0:  # rested, the voltage differs a little from the table's: refine
                soc = self._soc_for_rest(v, soc)
        else:
            soc = condition(self.kind, "SOC", conditions.get("SOC", 0.5), socs[0], 1.0)
        return self._state_at(soc)

    def step(
        self, state: LeadAcidState, inputs: Any, dt: float
    ) -> tuple[LeadAcidState, dict[str, float]]:
        current = storage_current(self.kind, inputs, dt, self._guard)
        if dt == 0.0:
            return state, {"V": self.terminal(state, current)}
        solution = self._solve(state, current, dt)
        start = solution.all_ys[0][:, 0]  # consistent with the new current (algebraic part)
        v0 = self.n_cells * float(self._voltage(state.t, start, current))
        return self._from(solution), {"V": v0}

    def observe(self, state: LeadAcidState) -> dict[str, float]:
        return {"SOC": state.SOC, "c_e": float(self._c_e(state.t, state.y, 0.0))}

    # -- the plant's own quantities ----------------------------------------------------------------
    def terminal(self, state: LeadAcidState, current: float) -> float:
        """Pack terminal voltage now under `current` (A, + discharge); the state does not move."""
        cached = state._v.get(current)
        if cached is not None:
            return cached
        if self.form == "loqs":  # no algebraic states: V is explicit in (y, I)
            v = float(self._voltage(state.t, state.y, current))
        else:
            y0 = self._solve(state, current, TINY).all_ys[0][:, 0]
            v = float(self._voltage(state.t, y0, current))
        v *= self.n_cells
        if not math.isfinite(v):
            raise PlantTrip(f"{self.rating.name}: no terminal voltage at {current:.6g} A")
        if len(state._v) < 64:
            state._v[current] = v
        return v

    def rest_voltage(self, soc: float) -> float:
        """Pack open-circuit (rested) voltage at SOC."""
        return self.terminal(self._state_at(soc), 0.0)

    def capacity(self, current: float, soc: float = 1.0, dt: float = 60.0) -> float:
        """A*s delivered at constant `current` from SOC (rested) until the terminal voltage
        under it falls to END_OF_DISCHARGE per cell (or the plant trips first)."""
        end = END_OF_DISCHARGE * self.n_cells
        state, drawn = self._state_at(soc), 0.0
        for piece in (dt, dt / 10, dt / 100, dt / 1000):  # close in on the end
            while True:
                try:
                    after = self._from(self._solve(state, current, piece))
                except PlantTrip:
                    break
                if self.terminal(after, current) < end:
                    break
                state, drawn = after, drawn + current * piece
        return drawn

    # -- internals -------------------------------------------------------------------------------
    def _solve(self, state: LeadAcidState, current: float, dt: float) -> Any:
        try:
            solution = self._solver.step(
                state.solution, self._model, dt, inputs={CURRENT: current}, save=False
            )
        except Exception as exc:  # SolverError, casadi or IDA failures: the step is not taken
            text = str(exc).strip()
            first = text.splitlines()[0] if text else type(exc).__name__
            events = re.search(r"Events \[(.*?)\] are non-positive at initial", text)
            if events:  # already past a limit under this current, before the step begins
                names = [n.strip(" '\"") for n in events.group(1).split(",")]
                first = "; ".join(self._event(n) for n in names)
            raise PlantTrip(
                f"{self.rating.name}: the cell cannot take {current:.6g} A: {first}"
            ) from None
        if solution.termination != "final time":
            why = self._event(str(solution.termination).removeprefix("event: "))
            into = float(solution.t[-1]) - state.t
            message = f"{self.rating.name}: {why} at {current:.6g} A, {into:.3g} s into the step"
            raise PlantTrip(message, self._before_event(solution, state))
        return solution

    def _event(self, name: str) -> str:
        """PyBaMM's event name as a cycler's protection would report it."""
        lo, hi = self.window
        if name.startswith("Minimum voltage"):
            return f"terminal voltage below the window ({lo:.4g} V)"
        if name.startswith("Maximum voltage"):
            return f"terminal voltage above the window ({hi:.4g} V)"
        if "porosity" in name:
            return f"plates exhausted ({name})"
        return name

    def _before_event(self, solution: Any, start: LeadAcidState) -> LeadAcidState:
        """The last solver point before the limit (the limit itself would stop every later step,
        rest included, at once), or the step's start when the limit came first."""
        ts = np.asarray(solution.all_ts[-1], dtype=float)
        ys = np.asarray(solution.all_ys[-1], dtype=float)
        before = np.flatnonzero(ts < ts[-1])
        if (
            len(before) == 0
            or ts[before[-1]] <= start.t
            or not np.all(np.isfinite(ys[:, before[-1]]))
        ):
            return start
        j = before[-1]
        return self._at(float(ts[j]), ys[:, j])

    def _at(self, t: float, y: np.ndarray) -> LeadAcidState:
        solution = pybamm.Solution(
            [np.array([t])], [y.reshape(-1, 1)], [self._model], [{CURRENT: 0.0}]
        )
        return LeadAcidState(solution, t, y, float(self._soc(t, y, 0.0)) / 100.0)

    def _from(self, solution: Any) -> LeadAcidState:
        t = float(solution.t[-1])
        y = np.asarray(solution.all_ys[-1][:, -1], dtype=float)
        if not np.all(np.isfinite(y)):
            raise PlantTrip(f"{self.rating.name}: the solver returned a non-finite state")
        soc = float(self._soc(t, y, 0.0)) / 100.0
        return LeadAcidState(solution.last_state, t, y, soc)

    def _states(self) -> tuple[list[float], np.ndarray, np.ndarray]:
        """States from full to the C/20 cut-off, by SOC (ascending): SOC, y, rest voltage."""
        if self._table is None:
            current = self.Q / (20 * 3600.0)
            t_end = (1.0 - LOWEST_SOC) * 20 * 3600.0
            try:
                solution = self._solver.step(
                    None,
                    self._model,
                    t_end,
                    t_eval=np.linspace(0.0, t_end, TABLE_POINTS),
                    inputs={CURRENT: current},
                    save=False,
                )
            except Exception as exc:  # e.g. a window that excludes the full cell's rest voltage
                first = (str(exc).strip() or type(exc).__name__).splitlines()[0]
                raise ConfigError(
                    self.rating.origin, f"the {self.form} plant cannot start: {first}", "limits.V"
                ) from None
            ts = np.concatenate([np.asarray(t, dtype=float) for t in solution.all_ts])
            ys = np.concatenate([np.asarray(y, dtype=float) for y in solution.all_ys], axis=1)
            socs = np.array([float(self._soc(t, ys[:, j], 0.0)) / 100 for j, t in enumerate(ts)])
            finite = np.isfinite(socs) & np.all(np.isfinite(ys), axis=0)
            socs, ys = socs[finite], ys[:, finite]
            order = np.argsort(socs, kind="stable")
            socs, ys = socs[order], ys[:, order]
            keep = np.concatenate([[True], np.diff(socs) > 1e-9])
            socs, ys = socs[keep], ys[:, keep]
            rests = np.array(
                [self.n_cells * float(self._voltage(0.0, ys[:, j], 0.0)) for j in range(len(socs))]
            )
            # Near empty (c_e -> 0) the rest voltage turns back up: keep the monotone part.
            start = len(rests) - 1
            while start > 0 and np.isfinite(rests[start - 1]) and rests[start - 1] < rests[start]:
                start -= 1
            self._table = (socs[start:].tolist(), ys[:, start:], rests[start:])
        return self._table

    def _state_at(self, soc: float) -> LeadAcidState:
        """The state at SOC: from the table; the Full model rested, aimed again once if the rest
        moved its SOC (the electrolyte evening out)."""
        state = self._tabled(soc)
        if self._rest > 0.0:
            state = self._from(self._solve(state, 0.0, self._rest))
            if abs(state.SOC - soc) > 1e-6:
                state = self._from(self._solve(self._tabled(2 * soc - state.SOC), 0.0, self._rest))
        return state

    def _tabled(self, soc: float) -> LeadAcidState:
        socs, ys, _ = self._states()
        soc = min(max(soc, socs[0]), socs[-1])
        j = min(max(bisect_left(socs, soc), 1), len(socs) - 1)
        a, b = socs[j - 1], socs[j]
        w = (soc - a) / (b - a)
        return self._at(0.0, ys[:, j - 1] * (1.0 - w) + ys[:, j] * w)

    def _soc_for_rest(self, v: float, soc: float) -> float:
        """Secant on the Full model's rested voltage, from the table's guess."""
        a, b = soc, min(1.0, soc + 0.005)
        fa, fb = self.rest_voltage(a) - v, self.rest_voltage(b) - v
        for _ in range(8):
            if abs(fb) < 1e-5 or fb == fa:
                break
            a, fa, b = b, fb, min(1.0, max(0.0, b - fb * (b - a) / (fb - fa)))
            fb = self.rest_voltage(b) - v
        return b


def _series_resistance(model: pybamm.BaseModel) -> None:
    """Subtract I*R_contact from the cell's voltage and its cut-off events. PyBaMM's lead-acid
    LOQS accepts the option "contact resistance" but leaves the drop out of its voltage (26.x),
    so the stand-in adds it here, with PyBaMM's own parameter name."""
    drop = model.variables["Current [A]"] * pybamm.Parameter("Contact resistance [Ohm]")
    cells = pybamm.Parameter("Number of cells connected in series to make a battery")
    for name in ("Voltage [V]", "Terminal voltage [V]", "Voltage expression [V]"):
        if name in model.variables:
            model.variables[name] = model.variables[name] - drop
    model.variables["Battery voltage [V]"] = model.variables["Battery voltage [V]"] - drop * cells
    sign = {"Minimum voltage": -1.0, "Maximum voltage": 1.0}
    events = []
    for event in model.events:
        k = next((v for n, v in sign.items() if event.name.startswith(n)), 0.0)
        if "switch" in event.name:
            k = -1.0
        if k:
            event = pybamm.Event(event.name, event.expression + k * drop, event.event_type)
        events.append(event)
    model.events = events
