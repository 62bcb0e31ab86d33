"""A Prediction as one JSON-ready dict, and that dict as the text `hilmesh similarity` prints.

The dict keeps the storage keys the command has always printed (`rms_v`, `bias_v`, ...) beside
the per-signal form (`signals`), so scripts written for batteries keep working.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hilmesh.characterize.predict import Effect, Prediction

# SI units shown in a handier unit in the text report (the JSON stays SI).
DISPLAY = {"W": ("kW", 1e-3), "kg/s": ("g/s", 1e3), "rad/s": ("rpm", 30.0 / math.pi)}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _effect(e: Effect, storage: bool) -> dict[str, Any]:
    out: dict[str, Any] = {
        "rms": e.rms,
        "bias": e.bias,
        "drift": e.drift,
        "share": _finite(e.share),
        "signals": {s: v.to_dict() for s, v in e.signals.items()},
    }
    if storage:
        out.update(rms_v=e.rms, bias_v=e.bias, drift_v=e.drift)
    return out


def _pair(e: Effect, storage: bool) -> dict[str, Any]:
    out: dict[str, Any] = {
        "groups": list(e.groups),
        "rms": e.rms,
        "drift": e.drift,
        "interaction": e.interaction,
    }
    if storage:
        out.update(rms_v=e.rms, drift_v=e.drift, interaction_v=e.interaction)
    return out


def prediction_dict(p: Prediction) -> dict[str, Any]:
    s = p.setup
    storage = p.storage
    lead = p.signals[p.primary]
    group_rows, sensitivity = _group_rows(p, storage)
    window, form = _window_and_form(p, storage)
    out: dict[str, Any] = {
        "component": p.component,
        "prototype": p.prototype,
        "hardware": p.hardware,
        "vehicle": s.params.name,
        "cycle": s.cycle.name,
        "dt": s.dt,
        "duration": float(p.trace.t[-1] + s.dt) if len(p.trace.t) else 0.0,
        "loop": s.loop,
        "time_scaling": s.time_scaling,
        "window_applied": s.window,
        "initial": dict(s.initial),
        "signal": p.primary,
        "signals": {name: e.to_dict() for name, e in p.signals.items()},
        "bias": lead.bias,
        "rms": lead.rms,
        "max": lead.max_abs,
        "drift": lead.drift,
        "clamped": p.clamped,
        "clamps": dict(p.trace.clamps),
        "window": window,
        "form": form,
        "total_rms": p.total_rms,
        "quadrature_rms": p.quadrature_rms,
        "lower_bound": p.lower_bound,
        "reached_rms": p.reached_rms,
        "trip": None if p.trip is None else vars(p.trip),
        "similar": {name: e.to_dict() for name, e in p.similar_signals.items()},
        "groups": group_rows,
        "all_matched": p.all_matched,
        "sensitivity": sensitivity,
        "target_pct": p.target_pct,
        "pairs": [_pair(e, storage) for e in p.pairs],
        "dominant": p.dominant(),
    }
    if storage:
        c = p.error
        out.update(
            bias_v=c.bias,
            rms_v=c.rms_unbiased,
            rms_biased_v=c.rms,
            max_v=c.max_abs,
            rms_pct=_finite(c.pct_of_initial),
            steps=c.n,
            similar_rms_v=p.similar.rms_unbiased,
            total_rms_v=p.total_rms,
            quadrature_rms_v=p.quadrature_rms,
            drift_v=p.trace.drift(),
        )
    return out


def _group_rows(p: Prediction, storage: bool) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """A row per group (its values, and its error alone where it was run), and the sensitivity
    list: the same errors with the group's name only."""
    by_group = {e.groups[0]: e for e in p.effects}
    group_rows = []
    sensitivity = []
    for g in p.groups:
        row: dict[str, Any] = {
            "group": g.name,
            "formula": g.formula,
            "prototype": g.prototype,
            "hardware": g.hardware,
            "ratio": g.ratio,
            "time": g.time,
            "ratio_range": list(g.spread),
            "matched": g.mismatch < 1e-6,
        }
        e = by_group.get(g.name)
        if e is not None:
            growth = _finite(math.log2(e.rms / e.half)) if e.half > 0 and e.rms > 0 else None
            extra = {
                **_effect(e, storage),
                "half_rms": e.half,
                "growth": growth,
                "allowed_ratio": p.allowed(e),
            }
            if storage:
                extra["half_rms_v"] = e.half
            row.update(extra)
            sensitivity.append({"group": g.name, **extra})
        group_rows.append(row)
    return group_rows, sensitivity


def _window_and_form(
    p: Prediction, storage: bool
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The window's line and the model form's (a run on the plant, else the r^2 reading)."""
    window = None
    if p.window is not None:
        window = {"held": p.clamped, "clamps": dict(p.trace.clamps), **_effect(p.window, storage)}
    form = None
    linear = None if p.floor is None else {"method": "r2", **p.floor.to_dict()}
    if p.form is not None and p.form_run is not None:
        form = {**_effect(p.form, storage), **p.form_run.to_dict(), "linear": linear}
    elif p.form is not None and linear is not None:
        form = {**_effect(p.form, storage), **linear}
    return window, form


def display(unit: str) -> tuple[str, float]:
    """The unit a value of SI `unit` is shown in, and the factor to it."""
    return DISPLAY.get(unit, (unit, 1.0))


def _q(x: float, unit: str, digits: int = 4, floor: float = 0.0) -> str:
    """x with its display unit; below `floor` (rounding) it shows as 0."""
    shown, f = display(unit)
    if abs(x) < floor:
        return f"0 {shown}"
    return f"{x * f:.{digits}g} {shown}"


def _signal_line(name: str, e: dict[str, Any], v0: float | None) -> str:
    u = e["unit"]
    fl = 1e-9 * abs(e["scale"])  # rounding, in the signal's units
    pct = ""
    if v0:
        pct = f" = {100 * e['rms'] / abs(v0):.3f} % of {_q(abs(v0), u)}"
    elif e["rms_pct_of_scale"] is not None:
        pct = f" = {e['rms_pct_of_scale']:.3f} % of its scale {_q(e['scale'], u)}"
    return (
        f"  {name}: bias {_q(e['bias'], u, floor=fl)}, RMS bias removed "
        f"{_q(e['rms'], u, floor=fl)}{pct}, RMS {_q(e['rms_biased'], u, floor=fl)}, "
        f"max {_q(e['max'], u, floor=fl)}, drift {_q(e['drift'], u, floor=fl)}"
    )


def text_report(d: dict[str, Any], v0: float | None = None) -> str:
    """The report of `prediction_dict`; `v0`: a storage unit's initial voltage for the %."""
    timing = "time scaled by the hardware's time scale" if d["time_scaling"] else "real time"
    start = ", ".join(f"{k} {v:.4g}" for k, v in d["initial"].items())
    if "initial_ocv_v" in d:
        start += f" (pack OCV {d['initial_ocv_v']:g} V)"
        v0 = d["initial_ocv_v"]
    window_note = "" if d["window_applied"] else ", hardware window ignored"
    lines = [
        f"{d['component']}: prototype {d['prototype']}, hardware {d['hardware']}: {d['vehicle']} "
        f"on {d['cycle']}, {d['duration']:g} s at dt {d['dt']:g} s, {timing}, loop on the "
        f"{d['loop']}{window_note}",
        f"start: {start or 'model defaults'}",
        "predicted error (rescaled hardware - prototype), per output:",
    ]
    for name, e in d["signals"].items():
        lines.append(_signal_line(name, e, v0 if name == d["signal"] else None))
    w = d["window"]
    if w is not None:
        held = ", ".join(f"{s} {n}" for s, n in w["clamps"].items() if n)
        share = "" if w["share"] is None else f", share {100 * w['share']:.1f} %"
        u = d["signals"][d["signal"]]["unit"]
        lines.append(
            f"window: {w['held']} hardware commands held at the hardware's limits ({held}); the "
            f"clipping alone: RMS {_q(w['rms'], u)} of {d['signal']}{share}"
        )
    lines += _form_lines(d)
    t = d["trip"]
    if t is not None:
        lines.append(
            f"warning: the hardware's {t['signal']} = {t['value']:.5g} leaves its window "
            f"[{t['lo']:.5g}, {t['hi']:.5g}] at t = {t['t']:.2f} s: a mesh run falls back to "
            "the model there"
        )
    lines += _groups(d)
    lines.append(_verdict(d))
    return "\n".join(lines)


def _form_lines(d: dict[str, Any]) -> list[str]:
    """The model form's part and the total it makes with the pi-mismatch error."""
    f = d.get("form")
    u = d["signals"][d["signal"]]["unit"]
    if f is None:
        if d["component"] != "battery":
            return []
        return [f"model form: no characterisation of {d['hardware']} is known (no floor added)"]
    if f["method"] == "r2":
        return [
            "model form: " + _linear_line(d["hardware"] + " is ", f, u),
            f"predicted, pi-mismatch and model form together (in quadrature): RMS bias removed "
            f"{_q(d['total_rms'], u)}",
        ]
    lines = [
        f"model form at this run's currents: the hardware ({f['source']}) driven by "
        f"the run's hardware current ({_q(f['current_rms_a'], 'A')} RMS, peak "
        f"{_q(f['current_peak_a'], 'A')}) at {f['dt']:g} s steps from its rating's rest "
        f"voltage, against its rating on the same current, rescaled x{f['gain_v']:.4g}: RMS "
        f"bias removed {_q(f['rms'], u)}, bias {_q(f['bias'], u)}",
    ]
    if f["linear"] is not None:
        lines.append("  the linear reading instead: " + _linear_line("", f["linear"], u))
    if f["stopped"] is not None:
        lines.append(
            f"the characterisation cannot be made at the cycle's currents: {f['stopped']}; the "
            f"form after it is unknown ({f['steps_done']} of {f['steps']} steps characterised; "
            f"up to there the prediction is {_q(d['reached_rms'], u)})"
        )
    bound = "at least " if d["lower_bound"] else ""
    lines.append(
        f"predicted, pi-mismatch and model form together (the two traces summed: they share the "
        f"current): RMS bias removed {bound}{_q(d['total_rms'], u)}"
        f"{' (a lower bound)' if d['lower_bound'] else ''}; in quadrature it would be "
        f"{_q(d['quadrature_rms'], u)}"
    )
    return lines


def _linear_line(who: str, f: dict[str, Any], u: str) -> str:
    return (
        f"{who}a 1-RC reading with r^2 {f['r2']:.4g} ({f['source']}): "
        f"residual {_q(f['residual_v'], u)} at {_q(f['current_char_a'], 'A')} RMS on its "
        f"characterisation, carried through this run's {_q(f['current_run_a'], 'A')} RMS and "
        f"rescaled x{f['gain_v']:.4g}: floor RMS {_q(f['rms_v'], u)}"
    )


def _groups(d: dict[str, Any]) -> list[str]:
    u = d["signals"][d["signal"]]["unit"]
    shown, _f = display(u)
    fl = 1e-9 * abs(d["signals"][d["signal"]]["scale"])  # rounding, in the signal's units
    if not d["groups"]:
        return ["no characteristic group: the scaling forces every group of this kind"]
    curves = any(_spread(g) for g in d["groups"])
    lines = [
        "",
        f"each cause alone (a group from the hardware, the others from the prototype, no window; "
        f"the window: the run with it minus without it); RMS bias removed, share of the squared "
        f"RMS; growth: error ~ |ln H/P|^growth; allowed H/P keeps a group's error within "
        f"{d['target_pct']:g} % of the reference",
        f"{'group':<7} {'formula':<34} {'prototype':>10} {'hardware':>10} {'H/P':>7}  "
        + (f"{'H/P along':>15}  " if curves else "")
        + f"{'RMS (' + shown + ')':>10} {'share':>7} {'bias':>10} {'drift':>10} {'growth':>7}  "
        "allowed H/P",
    ]
    for g in d["groups"]:
        row = (
            f"{g['group']:<7} {g['formula']:<34} {g['prototype']:>10.5g} {g['hardware']:>10.5g} "
            f"{g['ratio']:>7.4f}  "
        )
        if curves:
            lo, hi = g["ratio_range"]
            along = f"{lo:.4f}-{hi:.4f}" if _spread(g) else ""
            row += f"{along:>15}  "
        if "rms" in g:
            share = "-" if g["share"] is None else f"{100 * g['share']:.1f} %"
            tiny = g["rms"] <= fl
            lin = "-" if g["growth"] is None or tiny else f"{g['growth']:.2f}"
            allowed = g["allowed_ratio"]
            window = "any" if allowed is None else f"[{allowed[0]:.4f}, {allowed[1]:.4f}]"
            row += (
                f"{_num(g['rms'], u, floor=fl):>10} {share:>7} "
                f"{_num(g['bias'], u, sign=True, floor=fl):>10} "
                f"{_num(g['drift'], u, sign=True, floor=fl):>10} {lin:>7}  {window}"
            )
        lines.append(row)
    w = d["window"]
    if w is not None:
        share = "-" if w["share"] is None else f"{100 * w['share']:.1f} %"
        lines.append(
            f"{'window':<7} {'commands held at a limit':<34} {'':>10} {'':>10} {'':>7}  "
            + (f"{'':>15}  " if curves else "")
            + f"{_num(w['rms'], u):>10} {share:>7} {_num(w['bias'], u, sign=True):>10} "
            f"{_num(w['drift'], u, sign=True):>10}"
        )
    f = d.get("form")
    if f is not None:
        share = "-" if f["share"] is None else f"{100 * f['share']:.1f} %"
        what, r2 = "model form (1-RC reading, r^2)", f"{f['r2']:.4g}" if "r2" in f else ""
        if f["method"] == "run":
            what = "model form at the run's currents"
        lines.append(
            f"{'form':<7} {what:<34} {'':>10} {r2:>10} {'':>7}  "
            + (f"{'':>15}  " if curves else "")
            + f"{_num(f['rms'], u):>10} {share:>7} {_num(f['bias'], u, sign=True):>10} "
            f"{_num(f['drift'], u, sign=True):>10}"
        )
    if d["pairs"]:
        pairs = ", ".join(
            f"{'+'.join(p['groups'])} {_num(p['rms'], u, floor=fl)} "
            f"(interaction {_num(p['interaction'], u, floor=fl)})"
            for p in d["pairs"]
        )
        lines.append(f"pairs ({shown}): {pairs}")
    return lines


def _spread(g: dict[str, Any]) -> bool:
    """Whether a group's H/P varies along its tables (beyond rounding)."""
    lo, hi = g["ratio_range"]
    return hi - lo > 1e-6 * max(abs(hi), 1.0)


def _num(x: float, unit: str, sign: bool = False, floor: float = 0.0) -> str:
    """x in the display unit; below `floor` (rounding) it shows as 0."""
    _shown, f = display(unit)
    if abs(x) < floor:
        return "0"
    return f"{x * f:+.4g}" if sign else f"{x * f:.4g}"


def _verdict(d: dict[str, Any]) -> str:
    lead = d["signal"]
    u = d["signals"][lead]["unit"]
    similar = d["similar"][lead]["rms"]
    dominant = d["dominant"]
    if dominant == "window":
        dominant = "none, the window's clipping dominates"
    line = (
        f"similar unit (every group from the prototype, no window): RMS {_q(similar, u, 2)}; "
        f"dominant group: {dominant or 'none'}"
    )
    f = d.get("form")
    if f is not None and f["share"] is not None and f["share"] > 0.5:
        line += (
            f"\nthe model form ({100 * f['share']:.0f} % of the squared error) outweighs every "
            "group: no scaling removes it, only a hardware closer to a 1-RC battery or a "
            "prototype model of its form"
        )
    if d["all_matched"]:
        w = d["window"]
        parts = (
            []
            if w is None
            else [f"the window's clipping (RMS {_q(w['rms'], u)}, {w['held']} commands held)"]
        )
        parts.append(f"discretisation or rounding (RMS {_q(similar, u, 2)})")
        what = "every group matches" if d["groups"] else "no group is left to differ"
        line += f"\n{what}: the remaining error is {' and '.join(parts)}, not a pi-group"
    return line
