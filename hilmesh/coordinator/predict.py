"""Delay compensation: answer each step at once from the shadow model, corrected by what the
delayed hardware measurements taught about the hardware's difference from it.

Across sites the hardware's answer to step k arrives d steps late, while the vehicle needs an
answer within the step. The shadow model runs on the same inputs with no delay, so the answer is
the shadow's output of step k plus a prediction of the residual e = hardware - shadow at step k.
Each measurement, when it arrives, is matched to the step it belongs to (by k, not by arrival):
e(j) = hw(j) - shadow(j) with the inputs u(j) of that same step. The shadow's state itself is
corrected by the delayed measurements as they arrive (`shadow.correct`, in the Binding), so this
module only has the residual to predict: a Smith predictor whose model error is learned.

How the residual is predicted is `hilmesh.coordinator.residual`: per output a local model
(offset + slope x the inputs + a trend in time and in the inputs' charge, over 0.3 s) and a
dynamic one (offset + slope + the inputs through a fixed filter bank of 1, 10 and 100 s, over
3 s), the answer being the one whose realised error (its own predictions for the steps since
measured), weighed by its leverage at this step, is the least. Why both: the demo's EV draws
a current that jumps once a second (the cycle's speed points) with the hardware - shadow
residual changing at a rate that follows the current (the two units' charge and polarisation
part); a short memory lags that at every jump and passes the instrument's noise on, a trend
extrapolates the noise over the steps in flight, while the bank spans a residual that is a
linear filter of the current and averages the noise over seconds. The bank needs seconds of
excited data; until then, or where the unit leaves what the bank spans, the local model
answers. Replayed in process (`python -m bench.compensation_replay`, a run's own current, the
Odyssey with its noise, 50 ms each way), the answers are within 0.017 V (PAR) and 0.02-0.03 V
(EV) of the hardware's true answer, against 0.083 and 0.096 V from the local model alone
without the charge (the method before), and 0.061 V of instrument noise that a zero-delay loop
passes on.
A learned correction over repeated cycles was rejected: it needs the cycle to repeat exactly,
which a driver-in-the-loop or a changed SOC breaks, while this learns within a few seconds.

The delay is measured from the k of the answers (the newest step predicted less the step a
measurement belongs to: steps in flight), not from clocks. Bad input never reaches the output:
a non-finite measurement or input is not learned from, a prediction that is not finite is not
used; a measurement older than `window` steps is counted and ignored, and when several in a row
are, the delay is beyond the window: the predictor falls back to the last offset held (the
simple method) and says so once, until measurements come back within the window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from hilmesh.coordinator import residual
from hilmesh.coordinator.results import Counters, Output, Pending, Result
from hilmesh.mesh.vocab import Source

if TYPE_CHECKING:
    import numpy as np
else:
    np = None  # numpy, imported by the first Predictor: a coordinator without one starts without it

WINDOW = 256
"""Steps a measurement may lag the newest step predicted and still be learned from."""
MEMORY_S = residual.MEMORY_S
BOUND = 3.0
"""A predicted residual may be at most this many times the largest one observed (decaying with
the local model's memory) beyond the last: a fit extrapolating on inputs it never saw stays
bounded."""
FALLBACK_AFTER = 3
"""Measurements beyond the window in a row that mean the delay is, not one stray."""
LOST_AFTER = 8
"""A predicted step whose measurement has not come when one this many steps newer has is taken
as lost by the link (an ordered link is late in order; this much reordering is allowed)."""


@dataclass
class PredictorCounts:
    """What the predictor did, for the binding's status."""

    predicted: int = 0
    learned: int = 0
    too_old: int = 0  # measurements beyond the window, ignored
    unmatched: int = 0  # of a step never predicted, or again
    not_finite: int = 0  # measurements or predictions with a NaN or an infinity, not used
    fallbacks: int = 0
    bounded: int = 0  # predictions beyond BOUND x the residuals seen, replaced by the last


@dataclass
class _Fit:
    """One output's residual models (`hilmesh.coordinator.residual`) and what it observed."""

    local: residual.Regression
    dynamic: residual.Regression
    combination: residual.Combination
    last: float = 0.0  # the last residual observed (the fall-back's offset)
    span: float = 0.0  # the largest residual observed, in magnitude (bounds a prediction)


@dataclass
class _Step:
    """What a predicted step's measurement is matched with: the features and the shadow's
    output of that step, and each model's prediction for it (to score the models by)."""

    phi: np.ndarray | None  # [1, u] (normalised), None for an input that was not finite
    bank: np.ndarray | None  # the low-passed inputs
    charge: np.ndarray  # the inputs' integral up to the step (the local model's feature)
    shadow: dict[str, float]
    predicted: dict[str, np.ndarray]


@dataclass
class Predictor:
    """One binding's residual predictor: `predict` at each step, `measured` at each answer.

    `inputs` are the binding's input names, `scale` their typical magnitude (prototype domain,
    for conditioning; 1 where unknown), `dt` the step (s)."""

    inputs: tuple[str, ...]
    dt: float
    scale: Mapping[str, float] = field(default_factory=dict)
    window: int = WINDOW
    memory: float = MEMORY_S
    counts: PredictorCounts = field(default_factory=PredictorCounts)
    delay: int | None = None  # steps in flight at the last measurement learned from
    fallback: bool = False

    def __post_init__(self) -> None:
        global np
        import numpy as np

        self._fits: dict[str, _Fit] = {}
        self._history: dict[int, _Step] = {}
        self._newest = -1
        self._old_in_row = 0
        self._ref = 0  # the step the local model's time regressor is centred on
        self._charge = np.zeros(len(self.inputs))  # sum of u dt, in units of scale x memory
        self._ref_charge = self._charge  # ... at that step
        self._forget = math.exp(-self.dt / self.memory)
        self._scale = np.array([max(abs(self.scale.get(n, 1.0)), 1e-12) for n in self.inputs])
        self._bank = residual.FilterBank(len(self.inputs), self.dt)

    # -- the step -------------------------------------------------------------------------------
    def predict(
        self, k: int, inputs: Mapping[str, float], shadow: Mapping[str, float]
    ) -> dict[str, float]:
        """Step k's answer: the shadow's output plus the residual predicted for its inputs.
        Remembers the step so that its measurement, when it comes, is matched to it."""
        phi = self._features(inputs)
        bank = None
        if phi is not None:
            bank = self._bank.step(phi[1:])
            self._charge = self._charge + phi[1:] * (self.dt / self.memory)
        step = self._history[k] = _Step(phi, bank, self._charge, dict(shadow), {})
        self._newest = max(self._newest, k)
        history = self._history
        while history and (oldest := next(iter(history))) < self._newest - self.window:
            del history[oldest]  # steps arrive in order: the oldest is the first kept
        self.counts.predicted += 1
        out = dict(shadow)
        for name, fit in self._fits.items():
            if name not in out:
                continue
            if self.fallback or phi is None or bank is None:
                e = fit.last
            else:
                x_local, x_dyn = self._at(phi, k, step.charge), _dyn(phi, bank)
                each = step.predicted[name] = np.array(
                    [fit.local.value(x_local), fit.dynamic.value(x_dyn)]
                )
                lev = np.array([fit.local.leverage(x_local), fit.dynamic.leverage(x_dyn)])
                e = float(fit.combination.weights(lev) @ each)
            if not math.isfinite(e):
                self.counts.not_finite += 1
                e = fit.last if math.isfinite(fit.last) else 0.0
            elif abs(e) > BOUND * fit.span + abs(fit.last):
                # an extrapolation far beyond any residual seen: the last one observed instead
                self.counts.bounded += 1
                e = fit.last
            out[name] = shadow[name] + e
        return out

    def measured(
        self, k: int, hw: Mapping[str, float], shadow: Mapping[str, float] | None = None
    ) -> str | None:
        """The hardware's answer to step k (prototype domain) arrived: learn from it. `shadow`
        is the shadow's output of step k if the caller still has it (the offset held in the
        fall-back). Returns a line for the operator when the predictor falls back or
        recovers, else None."""
        step = self._history.pop(k, None)
        if step is None:
            if k < self._newest - self.window:
                self.counts.too_old += 1
                self._old_in_row += 1
                if shadow is not None:
                    self._hold(hw, shadow)
                if self._old_in_row >= FALLBACK_AFTER and not self.fallback:
                    self.fallback = True
                    self.counts.fallbacks += 1
                    return (
                        f"delay of {self._newest - k} steps is beyond the predictor's window "
                        f"of {self.window}: holding the last offset"
                    )
            else:
                self.counts.unmatched += 1
            return None
        residuals = {n: float(hw[n]) - v for n, v in step.shadow.items() if n in hw}
        phi, bank = step.phi, step.bank
        if phi is None or bank is None or not all(math.isfinite(e) for e in residuals.values()):
            self.counts.not_finite += 1
            return None
        self.counts.learned += 1
        self._old_in_row = 0
        self.delay = self._newest - k
        if not self._fits:
            self._ref, self._ref_charge = k, step.charge
        elif k > self._ref:
            self._recentre(k, step.charge)
        for name, e in residuals.items():
            fit = self._fit(name, e)
            if name in step.predicted:
                fit.combination.score(step.predicted[name], e)
            fit.local.learn(self._at(phi, k, step.charge), e)
            fit.dynamic.learn(_dyn(phi, bank), e)
            fit.last = e
            fit.span = max(fit.span * self._forget, abs(e))
        if self.fallback:
            self.fallback = False
            return f"delay back within the predictor's window ({self.delay} steps in flight)"
        return None

    # -- the fit --------------------------------------------------------------------------------
    def _hold(self, hw: Mapping[str, float], shadow: Mapping[str, float]) -> None:
        """The simple method's offset, hw - shadow of one step, for the fall-back."""
        for name, v in shadow.items():
            e = float(hw.get(name, math.nan)) - float(v)
            if math.isfinite(e):
                self._fit(name, e).last = e

    def _fit(self, name: str, e: float) -> _Fit:
        """Output `name`'s models, begun at residual `e` (the offset held; slopes zero)."""
        fit = self._fits.get(name)
        if fit is None:
            n = len(self.inputs)
            fit = self._fits[name] = _Fit(
                residual.local(n, self.dt, self.memory, e),
                residual.dynamic(n, self.dt, e),
                residual.Combination(2, self.dt),
                e,
            )
        return fit

    def _features(self, inputs: Mapping[str, float]) -> np.ndarray | None:
        u = [inputs.get(n, math.nan) for n in self.inputs]
        if not all(isinstance(v, float | int) and math.isfinite(v) for v in u):
            return None
        return np.concatenate(([1.0], np.asarray(u, dtype=float) / self._scale))

    def _at(self, phi: np.ndarray, k: int, charge: np.ndarray) -> np.ndarray:
        """The local model's features of step k: its inputs', its time and the inputs'
        integral since the newest measured step (in units of the memory), so the slow part
        of the residual is extrapolated over the steps in flight rather than lagging by the
        memory, at the rate the inputs give it (a drift by charge follows the current)."""
        t = (k - self._ref) * self.dt / self.memory
        return np.concatenate((phi, [t], charge - self._ref_charge))

    def _recentre(self, k: int, charge: np.ndarray) -> None:
        """Move the time and charge regressors' origin to step k (the fit does not change)."""
        m = len(self.inputs)
        T = np.eye(2 + 2 * m)
        T[1 + m, 0] = -(k - self._ref) * self.dt / self.memory  # tau' = tau - shift x 1
        T[2 + m :, 0] = -(charge - self._ref_charge)
        self._ref, self._ref_charge = k, charge
        for fit in self._fits.values():
            fit.local.transform(T)

    def status(self) -> dict[str, object]:
        """Counts, the measured delay and the fits, for `hilmesh ctl status`."""
        return {
            **vars(self.counts),
            "delay_steps": self.delay,
            "fallback": self.fallback,
            "fit": {n: [float(x) for x in f.local.theta] for n, f in self._fits.items()},
            "dynamic": {n: [float(x) for x in f.dynamic.theta] for n, f in self._fits.items()},
            "weights": {
                n: [float(x) for x in f.combination.weights(np.zeros(2))]
                for n, f in self._fits.items()
            },
        }


def _dyn(phi: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """The dynamic model's features: [1, u] and the low-passed inputs."""
    return np.concatenate((phi, bank))


class Compensating:
    """The Binding's side of delay compensation: answering a pending step at once, and what a
    predicted step's measurement does when it comes (teach the predictor, forget lost ones)."""

    predictor: Predictor | None
    pending: dict[int, Pending]
    counters: Counters
    dt: float
    _inputs: tuple[str, ...]
    _input_windows: tuple[tuple[str, float, float], ...]

    def _publishable(self, t: float, new: dict[str, float], ref: dict[str, float]) -> Any: ...

    def _predict(
        self, k: int, inputs: Mapping[str, float], model_out: dict[str, float]
    ) -> dict[str, float]:
        """Step k's prediction; the predictor starts with the on-line period's first step."""
        if self.predictor is None:
            scale = {n: max(abs(lo), abs(hi)) for n, lo, hi in self._input_windows}
            self.predictor = Predictor(self._inputs, self.dt, scale)
        return self.predictor.predict(k, inputs, model_out)

    def _answer(self, result: Result, p: Pending, out: dict[str, float], source: Source) -> None:
        """Answer pending step `p` now (its measurement is still to come)."""
        p.answered = True
        if source == Source.MODEL:
            self.counters.model_steps += 1
        else:
            self.counters.hardware_steps += 1
        result.outputs.append(Output(p.k, p.t, self._publishable(p.t, out, p.model_out), source))

    def _learned(self, p: Pending, hw: dict[str, float]) -> Result:
        """A predicted step's measurement: teach the predictor; answered steps LOST_AFTER
        before it whose measurement never came are forgotten (a lossy link), counted."""
        result = Result()
        if self.predictor is not None:
            line = self.predictor.measured(p.k, hw, p.model_out)
            if line is not None:
                result.events.append(("compensation", {"k": p.k, "what": line}))
        lost = [j for j, q in self.pending.items() if q.answered and j < p.k - LOST_AFTER]
        for j in lost:
            del self.pending[j]
        self.counters.lost_meas += len(lost)
        return result
