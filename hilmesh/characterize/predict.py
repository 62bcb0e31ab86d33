"""How close must the pi-groups be? The HIL error predicted from the two ratings, and its causes.

Thesis Sec. 5.1.1 asks whether the Odyssey's groups are close enough to the Deka's and Sec. 6.3
leaves a condition open. Here the answer is computed rather than measured: the run is simulated
from the two ratings (`simulate`), for any component kind, and the error of each output signal is
the rescaled hardware output minus the prototype's (bias, bias-removed RMS, max, drift).

Which cause is to blame, each on its own line:
- the window: commands the hardware's window held at a limit. Its part is the run with the window
  minus the same run without it, so clipping is never spread over groups that match;
- each group: `similar.blend` builds the hardware-sized unit with every group from the prototype
  (error zero to rounding) and then with one group (or one pair) from the hardware, without the
  window. The error each causes alone, its share, and the pairs' interaction (the pair's error
  trace minus the two single ones) say which groups must match for a given cycle.
- the model's form (batteries): what the hardware does that its 1-RC rating cannot. Where the
  hardware's plant is at hand (`form="run"`), the hardware driven by the run's own scaled current
  against its rating on the same current (`formrun`): a trace that shares the current with the
  groups' error, so the total is the RMS of their sum. Otherwise the characterisation's residual
  carried through the run's current in proportion (`floor`, the r^2 reading), taken as
  independent: total = sqrt(pi-mismatch^2 + form^2).
Shares are of the sum of squared errors in pi-group units (each signal's error over its
characteristic value), so a motor's torque and current add up; for a storage unit (one signal)
that is the share of the sum of squares in volts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Any, Literal

import numpy as np

from hilmesh.characterize.floor import Floor, form_floor
from hilmesh.characterize.formrun import FormRun, combined, form_at_run, hardware_plant, reached
from hilmesh.characterize.report import prediction_dict
from hilmesh.characterize.signals import SignalError, centred_rms, signal_error
from hilmesh.characterize.similar import GroupRef, Side, blend, groups
from hilmesh.characterize.simulate import (
    LOOPS,
    STORAGE,
    Loop,
    Predictor,
    Setup,
    Trace,
    repeated,
    sized_part,
    sized_storage,
)
from hilmesh.characterize.window import Trip, windows
from hilmesh.record.analysis import Comparison
from hilmesh.similitude.law import ScalingLaw
from hilmesh.similitude.spec import Rating, Spec

__all__ = [
    "LOOPS",
    "WINDOW",
    "Effect",
    "Loop",
    "Prediction",
    "Predictor",
    "Setup",
    "Trace",
    "predict",
    "repeated",
    "sized_part",
    "sized_storage",
]

WINDOW = "window"  # the name of the clipping line, beside the groups
FORM = "form"  # the name of the model-form line
MATCHED = 1e-6  # |ln(H/P)| below this: a group the hardware matches
FormMethod = Literal["run", "r2", "none"]
FORMS: tuple[FormMethod, ...] = ("run", "r2", "none")


@dataclass(frozen=True)
class Effect:
    """What one cause produces: a group (or pair) from the hardware with the others at the
    prototype's, or the window's clipping. rms, bias, drift: the leading signal's."""

    groups: tuple[str, ...]
    rms: float  # bias-removed RMS error (prototype units)
    bias: float
    drift: float  # least-squares linear trend of the error, end minus start of the run
    share: float = math.nan  # of the summed squared errors of every cause (pi-group units)
    interaction: float = math.nan  # RMS of (pair error - the two single errors), bias removed
    half: float = math.nan  # bias-removed RMS with the group half-way (geometrically) to H
    signals: Mapping[str, SignalError] = field(default_factory=dict)

    @property
    def weight(self) -> float:
        """Summed squared error over the signals in pi-group units (what shares divide)."""
        return sum(e.normalised() ** 2 for e in self.signals.values())


@dataclass(frozen=True)
class Prediction:
    prototype: str
    hardware: str
    setup: Setup
    error: Comparison  # of the leading signal
    similar: Comparison  # hardware-sized unit with every group from the prototype (~0)
    groups: tuple[GroupRef, ...]
    effects: tuple[Effect, ...]
    pairs: tuple[Effect, ...]
    clamped: int
    trace: Trace = field(repr=False)
    target_pct: float = 0.1
    component: str = "battery"
    signals: Mapping[str, SignalError] = field(default_factory=dict)
    similar_signals: Mapping[str, SignalError] = field(default_factory=dict)
    window: Effect | None = None  # the clipping's part (None: nothing was held)
    trip: Trip | None = None
    form: Effect | None = None  # the model form's part (None: no characterisation known)
    floor: Floor | None = None  # the r^2 reading of the form (at the profile's current)
    form_run: FormRun | None = None  # the form at the run's own currents (the form's part if set)

    @property
    def total_rms(self) -> float:
        """The expected bias-removed RMS of the leading signal: the pi-mismatch trace plus the
        form's at the run's currents, or (r^2 reading) the two in quadrature."""
        if self.form_run is not None:
            return combined(self.trace.error, self.form_run)
        f = self.form.rms if self.form is not None else 0.0
        return math.hypot(self.error.rms_unbiased, f)

    @property
    def quadrature_rms(self) -> float:
        """The pi-mismatch and the form's part added as if independent (for comparison)."""
        f = self.form.rms if self.form is not None else 0.0
        return math.hypot(self.error.rms_unbiased, f)

    @property
    def reached_rms(self) -> float:
        """total_rms over the steps the form's characterisation reached (all, if not stopped)."""
        if self.form_run is None:
            return self.total_rms
        return reached(self.trace.error, self.form_run)

    @property
    def lower_bound(self) -> bool:
        """The form could not be characterised over the whole run: the total is a lower bound."""
        return self.form_run is not None and self.form_run.lower_bound

    @property
    def primary(self) -> str:
        return self.trace.primary

    @property
    def storage(self) -> bool:
        return self.component in STORAGE

    @property
    def reference(self) -> float:
        """What target_pct is a percentage of: a storage unit's initial voltage, else the
        leading signal's characteristic value (T_max, P_max_h, ...)."""
        if self.storage:
            return abs(self.error.initial)
        e = self.signals.get(self.primary)
        return abs(e.scale) if e is not None else math.nan

    @property
    def all_matched(self) -> bool:
        """Every group the hardware could differ in matches (or the scaling forces them all)."""
        return all(g.mismatch < MATCHED for g in self.groups)

    def allowed(self, effect: Effect) -> tuple[float, float] | None:
        """The H/P window of one group that keeps its error alone within target_pct % of the
        reference, from its error's growth with |ln(H/P)| (None: no mismatch, no error).

        An interpolation between the runs made (or an extrapolation beyond them), symmetric in
        ln(H/P): a guide to how close the group must be, not a bound."""
        ref = next(g for g in self.groups if g.name == effect.groups[0])
        span = ref.mismatch
        target = self.target_pct / 100.0 * self.reference
        floor = 1e-9 * self.reference  # below this the error is rounding
        if not (span > 0 and effect.rms > floor and math.isfinite(span)):
            return None
        # The error's growth with |ln(H/P)| as a power law through the half-way run and the full
        # one: rms ~ |ln r|**b, b = log2(rms(1)/rms(1/2)); 1 for an error in proportion.
        b = 1.0
        if effect.half > floor:
            b = min(3.0, max(0.5, math.log2(effect.rms / effect.half)))
        width = span * (target / effect.rms) ** (1.0 / b)
        if width > 50.0:  # no practical bound
            return None
        return math.exp(-width), math.exp(width)

    def dominant(self) -> str | None:
        """The cause (group, or the window) whose error is largest (None without a sensitivity
        run, or when the errors are all rounding). The model form is not a cause scaling can
        change: it is reported beside (`form`), not here."""
        causes = [*self.effects, *([self.window] if self.window is not None else [])]
        if not causes or not any(math.isfinite(e.share) for e in causes):
            return None
        return max(causes, key=lambda e: e.weight).groups[0]

    def to_dict(self) -> dict[str, Any]:
        return prediction_dict(self)


def predict(
    setup: Setup,
    prototype: Rating,
    hardware: Rating,
    sensitivity: bool = True,
    pairs: bool = True,
    only: Sequence[str] | None = None,
    target_pct: float = 0.1,
    form: FormMethod = "run",
    plant: tuple[Any, str] | None = None,
) -> Prediction:
    """The predicted error of `hardware` standing in for `prototype`, and each cause's part.

    With `sensitivity`, each group is also run half-way to the hardware's value, which shows how
    the error grows with the mismatch; if in proportion to |ln(H/P)|, the group may differ by
    exp(+-|ln(H/P)| * target/error_alone) for its error alone to stay within `target_pct` % of
    the reference (Prediction.allowed).

    `form`: "run", the model form at the run's currents on the hardware's plant (`plant`, a
    Model and what it is; default the stand-in that ships for the rating), the r^2 reading
    where there is none; "r2", that reading only; "none", no form part.
    """
    pred = Predictor(setup, prototype)
    spec, scales = pred.spec, pred.scales()
    law = pred.law(hardware)
    refs = groups(law)
    names = [g.name for g in refs if only is None or g.name in only]
    full = pred.simulate(hardware)
    all_p: dict[str, Side] = dict.fromkeys((g.name for g in refs), "P")
    base = pred.simulate(blend(law, all_p), window=False)
    window = _window(pred, hardware, full, scales) if full.clamped else None
    form_part, floor, form_run = _form(full, law, scales, setup, form, plant)
    effects: list[Effect] = []
    pair_effects: list[Effect] = []
    if sensitivity:
        runs = _Groups(pred, law, all_p, base, scales)
        effects = [runs.alone(name) for name in names]
        causes = [*effects, *(e for e in (window, form_part) if e is not None)]
        total = sum(e.weight for e in causes)
        tiny = 1e-18  # in pi-group units: below this the shares say nothing (rounding)

        def share(e: Effect) -> Effect:
            return replace(e, share=e.weight / total if total > tiny else math.nan)

        effects = [share(e) for e in effects]
        window = share(window) if window is not None else None
        form_part = share(form_part) if form_part is not None else None
        if pairs:
            pair_effects = [runs.pair(a, b) for a, b in combinations(names, 2)]
    return Prediction(
        prototype=prototype.name,
        hardware=hardware.name,
        setup=setup,
        error=full.stats(),
        similar=base.stats(),
        groups=refs,
        effects=tuple(effects),
        pairs=tuple(pair_effects),
        clamped=full.clamped,
        trace=full,
        target_pct=target_pct,
        component=prototype.component,
        signals=full.signal_errors(spec, scales),
        similar_signals=base.signal_errors(spec, scales),
        window=window,
        trip=full.trip,
        form=form_part,
        floor=floor,
        form_run=form_run,
    )


def _effect(
    tr: Trace,
    name: tuple[str, ...],
    spec: Spec,
    scales: Mapping[str, float],
    half: float = math.nan,
) -> Effect:
    """A run's error, signal by signal, as the Effect of the groups it takes from the hardware."""
    sig = tr.signal_errors(spec, scales)
    lead = sig[tr.primary]
    return Effect(name, lead.rms, lead.bias, lead.drift, half=half, signals=sig)


def _window(pred: Predictor, hardware: Rating, full: Trace, scales: Mapping[str, float]) -> Effect:
    """The window's part: the run as it was (clamped) against the same run without the window."""
    spec = pred.spec
    free = pred.simulate(hardware, window=False)
    sig = {}
    for s in full.signal_errors(spec, scales):
        unit = spec.variable(s).unit
        sig[s] = signal_error(s, unit, full.t, full.hardware[s], free.hardware[s], scales[s])
    lead = sig[full.primary]
    return Effect((WINDOW,), lead.rms, lead.bias, lead.drift, signals=sig)


class _Groups:
    """The sensitivity runs: every group from the prototype but one (or two) from the hardware,
    without the window; a single run's error traces are kept for the pairs' interaction."""

    def __init__(
        self,
        pred: Predictor,
        law: ScalingLaw,
        all_p: dict[str, Side],
        base: Trace,
        scales: Mapping[str, float],
    ) -> None:
        self.pred, self.law, self.all_p, self.base, self.scales = pred, law, all_p, base, scales
        self.single: dict[str, dict[str, np.ndarray]] = {}

    def alone(self, name: str) -> Effect:
        pred, law, base = self.pred, self.law, self.base
        tr = pred.simulate(blend(law, {**self.all_p, name: "H"}), window=False)
        self.single[name] = {s: tr.errors(s) - base.errors(s) for s in pred.spec.outputs}
        half = pred.simulate(blend(law, {**self.all_p, name: 0.5}), window=False)
        return _effect(tr, (name,), pred.spec, self.scales, half.stats().rms_unbiased)

    def pair(self, a: str, b: str) -> Effect:
        tr = self.pred.simulate(blend(self.law, {**self.all_p, a: "H", b: "H"}), window=False)
        single = self.single
        inter = tr.error - self.base.error - single[a][tr.primary] - single[b][tr.primary]
        e = _effect(tr, (a, b), self.pred.spec, self.scales)
        return replace(e, interaction=centred_rms(inter))


def _form(
    full: Trace,
    law: ScalingLaw,
    scales: Mapping[str, float],
    setup: Setup,
    method: FormMethod,
    plant: tuple[Any, str] | None,
) -> tuple[Effect | None, Floor | None, FormRun | None]:
    """The model form's Effect for a battery: at the run's currents on its plant (`method`
    "run", where a plant is at hand), else the r^2 floor where its characterisation is known."""
    if method not in FORMS:
        raise ValueError(f"form must be one of {', '.join(FORMS)}, got {method!r}")
    if method == "none" or "I" not in full.inputs or "I" not in law.input_gains:
        return None, None, None
    if "V" not in law.output_gains:
        return None, None, None
    g_v = abs(float(law.output_gains["V"]))
    limits = windows(law.hardware, law.spec, setup.limits) if setup.window else {}
    current = full.inputs["I"] * float(law.input_gains["I"])
    if "I" in limits:  # what the hardware gets: the command held in its window
        current = np.clip(current, *limits["I"])
    floor = form_floor(law.hardware, current, g_v)
    run = None
    if method == "run":
        plant = plant if plant is not None else hardware_plant(law.hardware)
    if method == "run" and plant is not None:
        from hilmesh.components import registry

        model = registry.model(law.hardware, law.spec)
        start = model.initial(**law.scale_states(dict(setup.initial)))
        i_lim = windows(law.hardware, law.spec).get("I")
        run = form_at_run(plant[0], model, start, current, setup.dt, g_v, plant[1], i_lim)
    v = full.prototype["V"]
    if run is not None:
        sig = signal_error("V", "V", full.t, v + run.trace, v, scales["V"])
        return Effect((FORM,), sig.rms, sig.bias, sig.drift, signals={"V": sig}), floor, run
    if floor is None:
        return None, floor, None
    sig = SignalError("V", "V", 0.0, floor.rms, floor.rms, math.nan, 0.0, scales["V"], v[0], len(v))
    return Effect((FORM,), floor.rms, 0.0, 0.0, signals={"V": sig}), floor, None
