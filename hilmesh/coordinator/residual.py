"""The residual models of delay compensation: what the hardware - shadow residual of a step is,
from what is known at that step (its inputs and their history), learned from delayed answers.

Two models per output, each an exponentially weighted ridge regression, and their combination:

- the local model, e = a + b . u + c . t over the last `MEMORY_S` (a short memory): an offset
  that tracks the drift, a slope for the part that follows the input at once, a trend that
  carries the drift over the steps in flight. It learns within a few tenths of a second, but
  a short memory passes the instrument's noise on, and the trend extrapolates it;
- the dynamic model, e = a + b . u + sum_i c_i . lp_i(u) over `BANK_MEMORY_S` (a long memory),
  lp_i being the inputs low-passed at fixed time constants `TAUS` (a filter bank, the fixed-pole
  form of an orthonormal-basis model). A unit that differs from its model by a polarisation
  (another R_c, another tau) or by a charge (another capacity, another V_OC slope) has a
  residual that is a linear filter of the current, which this bank spans: the prediction is then
  a function of the inputs up to the step, nothing to extrapolate, and the long memory averages
  the noise out. Its five parameters take seconds of excited data to settle, and until then an
  ill-conditioned fit can be far off;
- the combination weighs each model by the inverse of its own realised error, the error of the
  predictions it made for steps whose measurement has since come (scored out of sample, at the
  link's own delay): the local model answers while the dynamic one has not proven itself, the
  dynamic one takes over where it predicts better, and either yields where the unit leaves it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
else:
    np = None  # numpy, imported with the first model (predict.Predictor imports it)

MEMORY_S = 0.3
"""Time constant (s) of the local model's forgetting: short, so the fit stays local (the
residual is not linear in the input over a whole cycle), long against the noise."""
BANK_MEMORY_S = 3.0
"""Time constant (s) of the dynamic model's forgetting: its features carry the history, so it
may remember long (seconds of 10 ms steps average the noise) yet follow a SOC that moves."""
TAUS = (1.0, 10.0, 100.0)
"""The filter bank's time constants (s): a polarisation of about a second, one of tens of
seconds, and a charge (a low-pass much slower than the memory is an integral there)."""
COMBINE_S = 1.0
"""Time constant (s) of the realised errors the combination weighs by."""
RIDGE = 0.2
"""Local model: ridge on the input slopes (inputs normalised to their scale): below this much
excitation the fit holds the mean offset rather than guess a slope."""
RIDGE_TREND = 0.1
"""Local model: ridge on the trend (time in units of the memory): light, the trend is what
carries the slow part over the steps in flight."""
LEVERAGE_WEIGHT = 1.0
"""How much a prediction's leverage counts against its model in the combination."""
RIDGE_BANK = 0.01
"""Dynamic model: ridge on the slope and the low-passed inputs (normalised)."""


def _numpy() -> None:
    global np
    import numpy as np


class Regression:
    """Exponentially weighted ridge least squares of a residual on a feature vector."""

    def __init__(self, n: int, forget: float, ridge: np.ndarray, e0: float) -> None:
        _numpy()
        self.S: np.ndarray = np.zeros((n, n))
        self.r: np.ndarray = np.zeros(n)
        self.theta: np.ndarray = np.zeros(n)
        self.theta[0] = e0  # begun at the offset held, slopes zero
        self.forget = forget
        self.ridge = np.diag(ridge)
        self.P: np.ndarray = np.diag(1.0 / ridge)  # (S + ridge)^-1: nothing learned yet

    def value(self, phi: np.ndarray) -> float:
        return float(self.theta @ phi)

    def learn(self, phi: np.ndarray, e: float) -> None:
        self.S = self.forget * self.S + np.outer(phi, phi)
        self.r = self.forget * self.r + phi * e
        try:
            P = np.linalg.inv(self.S + self.ridge)
        except np.linalg.LinAlgError:
            return
        theta = P @ self.r
        if np.all(np.isfinite(theta)) and np.all(np.isfinite(P)):
            self.theta, self.P = theta, P

    def leverage(self, phi: np.ndarray) -> float:
        """phi' (S + ridge)^-1 phi: how far a prediction at phi leans on parameters the data
        have not pinned down (the variance it adds, in units of the residual's noise)."""
        return float(phi @ self.P @ phi)

    def transform(self, T: np.ndarray) -> None:
        """The features become T @ phi (the fit itself does not change)."""
        self.S = T @ self.S @ T.T
        self.r = T @ self.r


def local(n_inputs: int, dt: float, memory: float, e0: float) -> Regression:
    """The local model over [1, u, t, q], q the inputs' integral."""
    _numpy()
    ridge = np.full(2 + 2 * n_inputs, RIDGE)
    ridge[0] = 1e-9  # the mean offset itself is never shrunk
    ridge[1 + n_inputs :] = RIDGE_TREND
    return Regression(ridge.size, math.exp(-dt / memory), ridge, e0)


def dynamic(n_inputs: int, dt: float, e0: float) -> Regression:
    """The dynamic model over [1, u, lp_1(u), ..., lp_n(u)]."""
    _numpy()
    n = 1 + n_inputs * (1 + len(TAUS))
    ridge = np.full(n, RIDGE_BANK)
    ridge[0] = 1e-9
    return Regression(n, math.exp(-dt / BANK_MEMORY_S), ridge, e0)


class FilterBank:
    """The inputs low-passed at the time constants `TAUS`, from rest (zero: the on-line
    sequence starts the hardware at rest, its polarisation relaxed)."""

    def __init__(self, n_inputs: int, dt: float) -> None:
        _numpy()
        self.a = np.array([[math.exp(-dt / tau)] for tau in TAUS])
        self.x = np.zeros((len(TAUS), n_inputs))

    def step(self, u: np.ndarray) -> np.ndarray:
        """The bank after step input u (a non-finite u is never passed: the state holds)."""
        self.x = self.a * self.x + (1.0 - self.a) * u
        return self.x.ravel()


class Combination:
    """Weights of the models by the inverse of their realised squared errors."""

    def __init__(self, n: int, dt: float) -> None:
        _numpy()
        self.forget = math.exp(-dt / COMBINE_S)
        self.mse = np.zeros(n)
        self.scored = 0

    def score(self, predicted: np.ndarray, e: float) -> None:
        """The models' predictions for a step, against its residual as measured."""
        err = (predicted - e) ** 2
        if not np.all(np.isfinite(err)):
            return
        self.mse = self.forget * self.mse + (1.0 - self.forget) * err
        self.scored += 1

    def weights(self, leverage: np.ndarray) -> np.ndarray:
        """The model whose realised error, times the variance its fit adds at this step
        (1 + leverage), is the least; the first model alone until they have been scored."""
        w = np.zeros(self.mse.size)
        if self.scored == 0:
            w[0] = 1.0
            return w
        w[int(np.argmin(self.mse * (1.0 + LEVERAGE_WEIGHT * leverage)))] = 1.0
        return w
