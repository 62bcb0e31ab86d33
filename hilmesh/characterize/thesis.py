"""The thesis's simulation cases (chapters 2-4), rerun with the packaged ratings and vehicles.

Each case is the thesis's pair of components on its vehicle and cycle, with the figures it
printed. It is run twice: as the thesis ran it, in simulation without any hardware window, and
with the hardware rating's window, as a mesh run would hold the commands. The thesis's RMS figures
are plain RMS (Sec. 3.2 separates a bias from it), so they are set beside our plain RMS, and a
bias-removed figure beside ours. The thesis used PSAT's component maps; ours come from the sources
named in each rating, and each case says why the numbers differ where they do.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from hilmesh.characterize.predict import Prediction, predict
from hilmesh.characterize.report import display
from hilmesh.characterize.runs import Request, prepare
from hilmesh.characterize.similar import GroupRef
from hilmesh.components import registry
from hilmesh.similitude.law import ScalingLaw

Stat = Literal["rms_biased", "rms", "bias"]
STAT_LABEL = {"rms_biased": "RMS", "rms": "RMS, bias removed", "bias": "bias"}


@dataclass(frozen=True)
class Figure:
    """One number the thesis printed for a case: which signal and statistic, and its value."""

    signal: str
    stat: Stat
    thesis: float | None  # None: the thesis printed no number for it


@dataclass(frozen=True)
class Case:
    key: str
    section: str
    title: str
    request: Request
    figures: tuple[Figure, ...]
    why: Callable[[Outcome], str]
    table: str = ""  # the thesis's table of the scaling equivalence (the gains)


@dataclass(frozen=True)
class Outcome:
    """A case's two runs: as the thesis ran it (no window) and with the hardware's window."""

    case: Case
    plain: Prediction
    windowed: Prediction
    gains: Mapping[str, Mapping[str, float]]  # "inputs" (P->H), "outputs" (H->P), "time"

    def value(self, fig: Figure, windowed: bool = False) -> float | None:
        p = self.windowed if windowed else self.plain
        if windowed and p.trip is not None:
            return None  # the mesh run stops before the end
        return float(getattr(p.signals[fig.signal], fig.stat))

    def to_dict(self) -> dict[str, Any]:
        c, p, w = self.case, self.plain, self.windowed
        return {
            "case": c.key,
            "section": c.section,
            "title": c.title,
            "prototype": p.prototype,
            "hardware": p.hardware,
            "vehicle": p.setup.params.name,
            "cycle": p.setup.cycle.name,
            "duration": _duration(p),
            "dt": p.setup.dt,
            "time_scaling": p.setup.time_scaling,
            "initial": dict(p.setup.initial),
            "figures": [
                {
                    "signal": f.signal,
                    "stat": f.stat,
                    "unit": registry.spec(p.component).variable(f.signal).unit,
                    "thesis": f.thesis,
                    "ours": self.value(f),
                    "ours_with_window": self.value(f, True),
                }
                for f in c.figures
            ],
            "table": c.table,
            "gains": {k: dict(v) for k, v in self.gains.items()},
            "groups": [_group(g, p) for g in p.groups],
            "window": {
                "held": w.clamped,
                "clamps": dict(w.trace.clamps),
                "rms": None if w.window is None else w.window.rms,
                "trip": None if w.trip is None else vars(w.trip),
            },
            "why": c.why(self),
        }


def _group(g: GroupRef, p: Prediction) -> dict[str, Any]:
    e = next((e for e in p.effects if e.groups[0] == g.name), None)
    return {
        "group": g.name,
        "formula": g.formula,
        "prototype": g.prototype,
        "hardware": g.hardware,
        "ratio": g.ratio,
        "ratio_range": list(g.spread),
        "share": None if e is None or not math.isfinite(e.share) else e.share,
    }


def _duration(p: Prediction) -> float:
    return float(p.trace.t[-1] + p.setup.dt) if len(p.trace.t) else 0.0


def run_case(case: Case, dt: float | None = None) -> Outcome:
    """Both runs of one case (`dt`: another step than the case's)."""
    runs = []
    law = None
    for window in (False, True):
        r = case.request
        prep = prepare(
            Request(
                r.prototype,
                r.hardware,
                vehicle=r.vehicle,
                cycle=r.cycle,
                dt=dt if dt is not None else r.dt,
                duration=r.duration,
                initial=r.initial,
                time_scaling=r.time_scaling,
                window=window,
            )
        )
        law = ScalingLaw(registry.spec(prep.prototype.component), prep.prototype, prep.hardware)
        runs.append(predict(prep.setup, prep.prototype, prep.hardware, pairs=False))
    assert law is not None
    gains = {"inputs": dict(law.input_gains), "outputs": dict(law.output_gains), "time": {}}
    if law.time_variable is not None and case.request.time_scaling:
        gains["time"] = {law.time_variable: law.time_factor}
    return Outcome(case, runs[0], runs[1], gains)


# -- why the numbers differ ------------------------------------------------------------------------
def _q(x: float, unit: str) -> str:
    shown, f = display(unit)
    return f"{x * f:.4g} {shown}"


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


def clipping(o: Outcome) -> str:
    """What the hardware rating's window does to the case, in one sentence."""
    w = o.windowed
    spec = registry.spec(w.component)
    if w.trip is not None:
        t = w.trip
        u = spec.variable(t.signal).unit
        return _sentence(
            f"with the hardware rating's window a mesh run stops at t = {t.t:.1f} s, where the "
            f"hardware's {t.signal} ({_q(t.value, u)}) leaves [{_q(t.lo, u)}, {_q(t.hi, u)}]"
            + (f", {t.held} commands having been held at a limit before" if t.held else "")
            + "."
        )
    if not w.clamped:
        return "The hardware rating's window holds no command."
    n = len(w.trace.t)
    held = []
    for sig, count in w.trace.clamps.items():
        if count:
            held.append(f"{count} of {n} {sig} commands")
    lead = w.signals[w.primary]
    rms = w.window.rms if w.window is not None else math.nan
    return _sentence(
        f"with the hardware rating's window {' and '.join(held)} are held at a limit, and that "
        f"clipping alone is {_q(rms, lead.unit)} RMS of {w.primary}."
    )


def causes(p: Prediction, top: int = 2) -> str:
    """The largest causes and their shares, e.g. "pi6 71 %, pi1 28 %"."""
    ranked = sorted(
        (e for e in p.effects if math.isfinite(e.share)), key=lambda e: e.share, reverse=True
    )
    if not ranked:
        return "no group differs"
    return ", ".join(f"{e.groups[0]} {100 * e.share:.0f} %" for e in ranked[:top])


def _why_motor(o: Outcome) -> str:
    return (
        "Eqs. 2.1-2.2's three parameters all repeat, so only the machines' shapes differ: the PM "
        "motor's field weakening and losses against the induction motor's breakdown-limited "
        f"constant-power range and losses ({causes(o.plain)}); the thesis's 17.4 N*m came from "
        "PSAT's maps of two such machines (Fig. 2-4), ours from the ratings' physical models. "
        + clipping(o)
    )


def _why_nimh(o: Outcome) -> str:
    return (
        "Our 12.5 Ah pack is built from the 6 Ah pack's ADVISOR data with ADVISOR's resistance "
        "scaling, so every group matches along its curves and only rounding remains; the "
        "thesis scaled R_c and tau of another PSAT pack, whose other curves need not match, "
        "and gives no account of its residual. " + clipping(o)
    )


def _why_li(o: Outcome) -> str:
    p = o.plain
    pi6 = next((g for g in p.groups if g.name == "pi6"), None)
    along = "" if pi6 is None else f", V_OC/V_nom H/P {pi6.spread[0]:.3f}-{pi6.spread[1]:.3f}"
    return (
        "Both packs come from ADVISOR's NiMH and Saft Li-ion data, not PSAT's cells, so the "
        f"mismatch is another one: {causes(p)} of the bias-removed error (pi1 H/P "
        f"{_ratio(p, 'pi1'):.3f}{along} over SOC). " + clipping(o)
    )


def _why_engine(o: Outcome) -> str:
    return (
        "Each engine's full-load curve peaks where its own does (P1, P2 from its published peak "
        f"torque: {causes(o.plain)}); the thesis's 2.51 N*m came from PSAT's engine maps, which "
        "differ from each other in the same way (Fig. 4-5). " + clipping(o)
    )


def _why_fuelcell(o: Outcome) -> str:
    return (
        "The thesis ran no fuel-cell simulation (it gives the groups, Table 4-8, and the "
        "equivalence, Table 4-9, here the gains); the 5 kW bench stack keeps the 50 kW system's "
        "dimensionless flow maps and P_max_c/P_max_h, so only its time constants differ: "
        f"{causes(o.plain, 3)}"
        + (
            " (time scaling holds pi1, t/tau, by construction)."
            if o.plain.setup.time_scaling
            else " (in real time pi1, t/tau, must match too: erratum 18)."
        )
        + " "
        + clipping(o)
    )


def _ratio(p: Prediction, group: str) -> float:
    return next((g.ratio for g in p.groups if g.name == group), math.nan)


INSIGHT_SOC: Mapping[str, float] = {"SOC": 0.6}  # the Insight preset's start (the thesis: none)

CASES: tuple[Case, ...] = (
    Case(
        "motor",
        "Sec. 2.3",
        "30 kW PM Prius motor by a 35 kW induction motor, Prius on US06",
        Request("prius-pm-30kw", "induction-35kw", vehicle="prius", cycle="us06"),
        (Figure("T", "rms_biased", 17.4), Figure("I", "rms_biased", 8.459)),
        _why_motor,
        "Table 2-3",
    ),
    Case(
        "nimh",
        "Sec. 3.2",
        "6 Ah 120-cell NiMH pack by a 12.5 Ah one (I, V, R_c, tau scaled), Insight on US06",
        Request("nimh-6ah-120", "nimh-12p5ah-120", vehicle="insight", initial=INSIGHT_SOC),
        (Figure("V", "rms_biased", 1.821),),
        _why_nimh,
        "Table 3-3",
    ),
    Case(
        "nimh-30s",
        "Sec. 3.2",
        "the same pair, first 30 s",
        Request(
            "nimh-6ah-120",
            "nimh-12p5ah-120",
            vehicle="insight",
            duration=30.0,
            initial=INSIGHT_SOC,
        ),
        (Figure("V", "rms_biased", 0.369),),
        _why_nimh,
        "Table 3-3",
    ),
    Case(
        "li-ion",
        "Sec. 3.2",
        "6 Ah NiMH pack by a 14 Ah 96-cell Li-ion pack (only I, V scaled), first 30 s",
        Request(
            "nimh-6ah-120",
            "saft-li-14ah-96",
            vehicle="insight",
            duration=30.0,
            initial=INSIGHT_SOC,
        ),
        (Figure("V", "rms_biased", 4.876), Figure("V", "bias", 3.12), Figure("V", "rms", 2.551)),
        _why_li,
        "Table 3-3",
    ),
    Case(
        "engine",
        "Sec. 4.3",
        "90 kW Toyota engine by a 120 kW Ford, series hybrid on UDDS, first 60 s",
        Request("toyota-1p8l-90kw", "ford-4p0l-120kw", vehicle="series", duration=60.0),
        (Figure("T", "rms_biased", 2.51),),
        _why_engine,
        "Table 4-6",
    ),
    Case(
        "fuelcell",
        "Sec. 4.4",
        "50 kW PEM system by a 5 kW bench stack, fuel-cell car on UDDS, real time",
        Request("anl-pem-50kw", "bench-pem-5kw", vehicle="fcev"),
        (Figure("P", "rms_biased", None), Figure("mdot_h", "rms_biased", None)),
        _why_fuelcell,
        "Table 4-9",
    ),
    Case(
        "fuelcell-ts",
        "Sec. 4.4",
        "the same pair, time scaled by tau_H/tau_P (Table 4-9's t_H)",
        Request("anl-pem-50kw", "bench-pem-5kw", vehicle="fcev", time_scaling=True),
        (Figure("P", "rms_biased", None), Figure("mdot_h", "rms_biased", None)),
        _why_fuelcell,
        "Table 4-9",
    ),
)


def case_keys() -> tuple[str, ...]:
    return tuple(c.key for c in CASES)


def cases(only: list[str] | None = None) -> tuple[Case, ...]:
    """The cases named (all by default), in the thesis's order."""
    if not only:
        return CASES
    return tuple(c for c in CASES if c.key in only)
