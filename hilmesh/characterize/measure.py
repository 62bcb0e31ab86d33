"""Running a power profile on one unit and keeping it inside its voltage window.

The unit is anything with `apply(k, t, current) -> (I_measured, V_measured)`: a station over the
mesh (`stationrun`), or a component Model stepped the way the sim:// driver steps it (`ModelUnit`,
for synthetic measurements). Each sample k commands I_k = P_k / V_{k-1} (constant power, with the
voltage measured one sample earlier), held until the next sample.

The thesis scaled the profile by hand (1/30, then 1/60 for the Odyssey, Sec. 5.1.1). Here the first
cycle is watched against the window shrunk by a margin: each command's voltage is predicted from the
instantaneous resistance (given, or the largest seen across a current step) and not sent if it
would leave that band, and each measurement is checked against it. Either stops the attempt; the
unit rests, and the profile is halved (as often as needed for the excursion seen or predicted,
extrapolated linearly in the amplitude, to fit) before starting again. Later cycles only abort.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hilmesh.characterize.measurement import Measurement
from hilmesh.characterize.profile import Profile
from hilmesh.errors import HilmeshError

MAX_HALVINGS = 6


class Unit(Protocol):
    def apply(self, k: int, t: float, current: float) -> tuple[float, float]:
        """Command `current` from time t on; the (current, voltage) measured at t."""
        ...


class WindowError(HilmeshError):
    """The unit left (or would leave) its voltage window and the run was stopped."""


@dataclass
class ModelUnit:
    """A Model stepped as the sim:// driver steps it: the last command held from the previous
    sample to t, then the output at t with the new command (Model contract, start of step)."""

    model: Any
    state: Any
    noise_V: float = 0.0
    seed: int = 0
    _t: float | None = None
    _i: float = 0.0
    _rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        self._rng.seed(self.seed)

    def apply(self, k: int, t: float, current: float) -> tuple[float, float]:
        if self._t is not None and t > self._t:
            self.state, _ = self.model.step(self.state, {"I": self._i}, t - self._t)
        self._t, self._i = t, current
        v = self.model.step(self.state, {"I": current}, 0.0)[1]["V"]
        if self.noise_V:
            v += self._rng.gauss(0.0, self.noise_V)
        return current, v


@dataclass(frozen=True)
class Attempt:
    scale: float
    completed: bool
    v_min: float
    v_max: float
    v_rest: float
    reason: str = ""


@dataclass(frozen=True)
class ProfileRun:
    """The record of the last (complete) attempt and what the earlier ones showed."""

    measurement: Measurement
    scale: float  # fraction of the pack-level profile finally used
    attempts: tuple[Attempt, ...]
    window: tuple[float, float] | None
    commanded: np.ndarray  # the current commands of the recorded samples


def halvings_to_fit(v_rest: float, v_min: float, v_max: float, band: tuple[float, float]) -> int:
    """How many halvings bring an excursion [v_min, v_max] around v_rest inside `band`.

    The voltage's excursion from rest is taken as proportional to the profile's amplitude (R*I
    dominates over one cycle), so a factor f on the amplitude moves v to v_rest + f*(v - v_rest).
    """
    lo, hi = band
    if not lo < v_rest < hi:
        raise WindowError(
            f"the rest voltage {v_rest:.4g} V is already outside the band [{lo:.4g}, {hi:.4g}] V"
        )
    f = 1.0
    if v_max > hi:
        f = min(f, (hi - v_rest) / (v_max - v_rest))
    if v_min < lo:
        f = min(f, (v_rest - lo) / (v_rest - v_min))
    return 0 if f >= 1.0 else max(1, math.ceil(-math.log2(f)))


@dataclass
class _Guard:
    """Predicts the voltage a command will bring, from the largest instantaneous resistance seen
    (dV/dI across a current step) or given, so that a step that would jump past the band is never
    sent: a one-sample jump would be past the station's window before the band could notice."""

    band: tuple[float, float] | None
    current_window: tuple[float, float] | None
    r: float = 0.0
    SAFETY: float = 1.25

    def predict(self, v_last: float, i_last: float, amps: float) -> float:
        if self.current_window is not None:
            amps = min(max(amps, self.current_window[0]), self.current_window[1])
        return v_last - self.SAFETY * self.r * (amps - i_last)

    def learn(self, v_last: float, i_last: float, v: float, i: float) -> None:
        d_i = i - i_last
        if abs(d_i) > 0.1 * max(abs(i), abs(i_last)) and d_i != 0.0:
            r = -(v - v_last) / d_i
            if r > self.r:
                self.r = r

    def outside(self, v: float) -> bool:
        return self.band is not None and not self.band[0] <= v <= self.band[1]

    def text(self) -> str:
        return "" if self.band is None else f"[{self.band[0]:.4g}, {self.band[1]:.4g}] V"


def run_profile(
    unit: Unit,
    profile: Profile,
    dt: float,
    cycles: int,
    rest: float = 5.0,
    window: tuple[float, float] | None = None,
    margin: float = 0.05,
    auto_scale: bool = True,
    t0: float = 0.0,
    on_sample: Callable[[int, int], None] | None = None,
    r_hint: float = 0.0,
    current_window: tuple[float, float] | None = None,
) -> ProfileRun:
    """Run `cycles` cycles of `profile` after `rest` s at zero current, sampled every dt.

    `window` (V) with `margin` (a fraction of its span) defines the band the unit must stay in.
    A command whose predicted voltage (instantaneous resistance: `r_hint`, ohm, or the largest
    seen) leaves the band is not sent; a measurement outside the band stops the attempt too. In
    the first cycle that halves the profile and starts again (at most MAX_HALVINGS times) when
    `auto_scale`, else raises WindowError; in a later cycle it raises WindowError.
    `current_window` is where the unit clamps its command (for the prediction). The unit is left
    at zero current.
    """
    band = None
    if window is not None:
        lo, hi = window
        pad = margin * (hi - lo)
        band = (lo + pad, hi - pad)
    guard = _Guard(band, current_window, max(0.0, r_hint))
    k = 0
    t_now = t0
    attempts: list[Attempt] = []
    current = profile
    halvings = 0
    while True:
        times, power = current.schedule(dt, cycles, rest)
        first_end = round(rest / dt) + round(current.period / dt)
        run = _Pass.run(unit, guard, times, power, k, t_now, on_sample)
        k, rec, i, stopped = run.k, run.rec, run.taken, run.stopped
        seen = rec[2, :i]
        if not math.isnan(run.extreme):
            seen = np.append(seen, run.extreme)
        v_rest = float(rec[2, 0])
        v_lo, v_hi = float(seen.min()), float(seen.max())
        attempts.append(Attempt(current.scale, not stopped, v_lo, v_hi, v_rest, stopped))
        t_now = float(rec[0, i - 1]) + dt
        if not stopped:
            unit.apply(k, t_now, 0.0)
            m = Measurement(rec[0] - rec[0, 0], rec[1], rec[2], "profile run")
            return ProfileRun(m, current.scale, tuple(attempts), window, rec[3].copy())
        # Stop: zero current now, then rest before anything else.
        n_rest = max(1, round(rest / dt))
        for j in range(n_rest):
            unit.apply(k, t_now + j * dt, 0.0)
            k += 1
        t_now += n_rest * dt
        if i > first_end or not auto_scale:
            raise WindowError(
                f"{stopped} (profile at {current.scale:.4g} of pack level"
                + (", after the first cycle" if i > first_end else "")
                + "); use a smaller --scale"
            )
        assert band is not None
        more = halvings_to_fit(v_rest, v_lo, v_hi, band)
        halvings += more
        if halvings > MAX_HALVINGS:
            raise WindowError(
                f"{stopped} even at 1/{2**MAX_HALVINGS} of the requested profile; "
                "check the unit and its window"
            )
        current = current.scaled(0.5**more)


@dataclass(frozen=True)
class _Pass:
    """One attempt's samples: what was recorded (t, I, V, commanded I), how many samples were
    taken, why it stopped ("" when it ran to the end), the predicted voltage that stopped it
    (nan if none) and the next sample number k."""

    rec: np.ndarray
    taken: int
    stopped: str
    extreme: float
    k: int

    @classmethod
    def run(
        cls,
        unit: Unit,
        guard: _Guard,
        times: np.ndarray,
        power: np.ndarray,
        k: int,
        t_now: float,
        on_sample: Callable[[int, int], None] | None,
    ) -> _Pass:
        """Command each sample's power at the last voltage until the schedule ends or the guard
        stops it: a command predicted to leave the band is not sent, a measurement outside it is
        the last one taken."""
        n = len(times)
        rec = np.empty((4, n))  # t, I, V, commanded I
        v_last, i_last = math.nan, 0.0
        for i in range(n):
            amps = 0.0
            if i > 0 and power[i] != 0.0:
                if not v_last > 0:
                    raise WindowError(f"cannot run a power profile at {v_last:.4g} V")
                amps = float(power[i]) / v_last
                v_pred = guard.predict(v_last, i_last, amps)
                if guard.outside(v_pred):
                    stopped = (
                        f"{amps:.4g} A at t = {times[i]:.1f} s would take V to about "
                        f"{v_pred:.4g} V, outside the band {guard.text()}"
                    )
                    return cls(rec, i, stopped, v_pred, k)
            t = t_now + float(times[i])
            i_meas, v_meas = unit.apply(k, t, amps)
            k += 1
            rec[:, i] = (t, i_meas, v_meas, amps)
            if i > 0:
                guard.learn(v_last, i_last, v_meas, i_meas)
            v_last, i_last = v_meas, i_meas
            if on_sample is not None:
                on_sample(i, n)
            if guard.outside(v_meas):
                stopped = f"V = {v_meas:.4g} V at t = {times[i]:.1f} s left the band {guard.text()}"
                return cls(rec, i + 1, stopped, math.nan, k)
        return cls(rec, n, "", math.nan, k)
