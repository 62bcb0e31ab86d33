"""Delay compensation: answer each step at once from the shadow model, corrected by what the
delayed hardware measurements taught about the hardware's difference from it.

Across sites the hardware's answer to step k arrives d steps late, while the vehicle needs an
answer within the step. The shadow model runs on the same inputs with no delay, so the answer is
the shadow's output of step k plus a prediction of the residual e = hardware - shadow at step k.
Each measurement, when it arrives, is matched to the step it belongs to (by k, not by arrival):
e(j) = hw(j) - shadow(j) with the inputs u(j) of that same step. The shadow's state itself is
corrected by the delayed measurements as they arrive (`shadow.correct`, in the Binding), so this
module only has the residual to predict: a Smith predictor whose model error is learned.

Why a regression on the step's inputs and not the last offset held: the residual of a unit that
differs from its prototype (another battery's resistance, an instrument's lag) has a part that
follows the input at once (a resistance mismatch dR x I) and a part that drifts slowly (open-
circuit voltage, polarisation). Holding the offset of step k - d carries the first part d steps
stale, which at 50 ms one way and a current stepping by 100 A is most of the error. So per output
the residual is fitted as e = a + b . u over the matched steps, by exponentially weighted least
squares (forgetting with time constant `memory`: the slow part is tracked, the instant part is
learned), and the prediction is e(k) = a + b . u(k), with u(k) known now. A ridge on b pulls the
fit back to the held mean when the inputs have not moved enough to tell b (no wind-up at rest).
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

import numpy as np

WINDOW = 256
"""Steps a measurement may lag the newest step predicted and still be learned from."""
MEMORY_S = 1.0
"""Time constant (s) of the fit's forgetting: the residual's slow part drifts over seconds."""
RIDGE = 0.05
"""Ridge on the input slopes (inputs normalised to their scale): below this much excitation,
the fit holds the mean offset rather than guess a slope."""
FALLBACK_AFTER = 3
"""Measurements beyond the window in a row that mean the delay is, not one stray."""


@dataclass
class PredictorCounts:
    """What the predictor did, for the binding's status."""

    predicted: int = 0
    learned: int = 0
    too_old: int = 0  # measurements beyond the window, ignored
    unmatched: int = 0  # of a step never predicted, or again
    not_finite: int = 0  # measurements or predictions with a NaN or an infinity, not used
    fallbacks: int = 0


@dataclass
class _Fit:
    """Exponentially weighted least squares of one output's residual on [1, u]."""

    S: np.ndarray
    r: np.ndarray
    theta: np.ndarray
    last: float = 0.0  # the last residual observed (the fall-back's offset)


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
        self._fits: dict[str, _Fit] = {}
        self._history: dict[int, tuple[np.ndarray, dict[str, float]]] = {}
        self._newest = -1
        self._old_in_row = 0
        self._forget = math.exp(-self.dt / self.memory)
        self._scale = np.array([max(abs(self.scale.get(n, 1.0)), 1e-12) for n in self.inputs])

    # -- the step -------------------------------------------------------------------------------
    def predict(
        self, k: int, inputs: Mapping[str, float], shadow: Mapping[str, float]
    ) -> dict[str, float]:
        """Step k's answer: the shadow's output plus the residual predicted for its inputs.
        Remembers the step so that its measurement, when it comes, is matched to it."""
        phi = self._features(inputs)
        self._history[k] = (phi, dict(shadow))
        self._newest = max(self._newest, k)
        history = self._history
        while history and (oldest := next(iter(history))) < self._newest - self.window:
            del history[oldest]  # steps arrive in order: the oldest is the first kept
        self.counts.predicted += 1
        out = dict(shadow)
        for name, fit in self._fits.items():
            if name not in out:
                continue
            e = fit.last if self.fallback or phi is None else float(fit.theta @ phi)
            if not math.isfinite(e):
                self.counts.not_finite += 1
                e = fit.last if math.isfinite(fit.last) else 0.0
            out[name] = shadow[name] + e
        return out

    def measured(self, k: int, hw: Mapping[str, float]) -> str | None:
        """The hardware's answer to step k (prototype domain) arrived: learn from it. Returns
        a line for the operator when the predictor falls back or recovers, else None."""
        entry = self._history.pop(k, None)
        if entry is None:
            if k < self._newest - self.window:
                self.counts.too_old += 1
                self._old_in_row += 1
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
        phi, shadow = entry
        residual = {n: float(hw[n]) - v for n, v in shadow.items() if n in hw}
        if phi is None or not all(math.isfinite(e) for e in residual.values()):
            self.counts.not_finite += 1
            return None
        self.counts.learned += 1
        self._old_in_row = 0
        self.delay = self._newest - k
        for name, e in residual.items():
            self._learn(name, phi, e)
        if self.fallback:
            self.fallback = False
            return f"delay back within the predictor's window ({self.delay} steps in flight)"
        return None

    # -- the fit --------------------------------------------------------------------------------
    def _features(self, inputs: Mapping[str, float]) -> np.ndarray | None:
        u = [inputs.get(n, math.nan) for n in self.inputs]
        if not all(isinstance(v, float | int) and math.isfinite(v) for v in u):
            return None
        return np.concatenate(([1.0], np.asarray(u, dtype=float) / self._scale))

    def _learn(self, name: str, phi: np.ndarray, e: float) -> None:
        fit = self._fits.get(name)
        n = phi.size
        if fit is None:
            # The first residual is the offset held; slopes start at zero.
            theta = np.zeros(n)
            theta[0] = e
            fit = self._fits[name] = _Fit(np.zeros((n, n)), np.zeros(n), theta, e)
        fit.S = self._forget * fit.S + np.outer(phi, phi)
        fit.r = self._forget * fit.r + phi * e
        fit.last = e
        ridge = np.full(n, RIDGE)
        ridge[0] = 1e-9  # the mean offset itself is never shrunk
        try:
            theta = np.linalg.solve(fit.S + np.diag(ridge), fit.r)
        except np.linalg.LinAlgError:
            return
        if np.all(np.isfinite(theta)):
            fit.theta = theta

    def status(self) -> dict[str, object]:
        """Counts, the measured delay and the fit, for `hilmesh ctl status`."""
        return {
            **vars(self.counts),
            "delay_steps": self.delay,
            "fallback": self.fallback,
            "fit": {n: [float(x) for x in f.theta] for n, f in self._fits.items()},
        }
