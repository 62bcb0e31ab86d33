"""A scenario's checks: parsed from their one-line form, judged on a recording's window.

Each check gives a verdict with what was measured and the bound it was held to, so a failure
says by how much. A check on something the recording lacks fails ("no samples"), never passes.
The forms are listed in `hilmesh.scenario.file`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from hilmesh.configfile.check import quantity
from hilmesh.mesh.vocab import Source
from hilmesh.scenario.expr import COMPARE, ExprError, Node, is_condition, parse, quantity_si
from hilmesh.scenario.recording import Missing, Recording, Window

_Q = r"[\"']([^\"']+)[\"']|([\d.]+\s*[A-Za-z]+)"  # a quantity, quoted or not
_EVENT = re.compile(rf"^event\s+(\w+)(?:\s+([\w-]+))?\s+within\s+(?:{_Q})$")
_NO = re.compile(r"^no\s+(?:event\s+)?(\w+)(?:\s+([\w-]+))?$")
_EVERY = re.compile(r"^every step on the (hardware|model)(?:\s+([\w-]+))?$")
_SHARE = re.compile(r"^hardware\s+([\w-]+)\s*>=\s*([\d.]+)\s*%$")
_LATE = re.compile(r"^late\s*<=\s*([\d.]+)\s*%$")
_BUMP = re.compile(r"^bumpless\s+([\w-]+)(?:\s+(\w+))?\s*<=\s*([\d.]+)\s*x$")
_ERR = re.compile(rf"^(rms|bias)\s+([\w-]+)(?:\s+(\w+))?\s*<=\s*(?:{_Q})$")
_FOR = re.compile(rf"^(.*?)\s+for\s+(?:{_Q})(?:\s+after)?$")
STEADY_S = 1.0
"""How far either side of a transfer its steady step-to-step change is taken from (s)."""


class CheckError(ExprError):
    """A check that is not one of the forms."""


class Form(StrEnum):
    """The forms a check takes (its judge), beside a plain condition (`expr`)."""

    EXPR = "expr"  # a condition over the recorded signals
    EVENT = "event"  # an event of a kind was put
    NONE = "none"  # no event of a kind was put
    SHARE = "share"  # the share of steps on the hardware (or every step on one side)
    LATE = "late"  # the share of late steps
    BUMPLESS = "bumpless"  # a transfer's step against the steady change around it
    RMS = "rms"  # the error's RMS, bias removed
    BIAS = "bias"  # the error's mean


@dataclass(frozen=True)
class Check:
    text: str
    kind: Form
    expr: Node | None = None
    span: float | None = None  # s: the window's first `span` only
    name: str = ""  # event kind
    binding: str = ""
    signal: str = ""
    bound: float = 0.0
    unit: str = ""  # the unit `bound` was given in (rms, bias), for the verdict's words
    per: float = 1.0  # SI per that unit


@dataclass(frozen=True)
class Verdict:
    check: str
    passed: bool
    measured: str
    bound: str

    def line(self) -> str:
        head = "PASS" if self.passed else "FAIL"
        return f"{head}  {self.check}: {self.measured} (bound {self.bound})"


def _dur(m: re.Match[str], i: int, text: str) -> float:
    return quantity(m.group(i) or m.group(i + 1), "s", "check", text)


def parse_check(text: str) -> Check:
    """One check from its text; CheckError (one line) when it is not one of the forms."""
    t = text.strip()
    if m := _EVENT.match(t):
        return Check(t, Form.EVENT, name=m[1], binding=m[2] or "", span=_dur(m, 3, t))
    if m := _EVERY.match(t):
        return Check(t, Form.SHARE, binding=m[2] or "", bound=1.0, signal=Source(m[1]))
    if m := _SHARE.match(t):
        return Check(t, Form.SHARE, binding=m[1], bound=float(m[2]) / 100)
    if m := _LATE.match(t):
        return Check(t, Form.LATE, bound=float(m[1]) / 100)
    if m := _BUMP.match(t):
        return Check(t, Form.BUMPLESS, binding=m[1], signal=m[2] or "", bound=float(m[3]))
    if m := _ERR.match(t):
        bound, unit, per = _bound(m.group(4) or m.group(5))
        return Check(
            t, Form(m[1]), binding=m[2], signal=m[3] or "", bound=bound, unit=unit, per=per
        )
    if m := _NO.match(t):
        return Check(t, Form.NONE, name=m[1], binding=m[2] or "")
    span = None
    if m := _FOR.match(t):
        t, span = m[1], _dur(m, 2, text)
    try:
        node = parse(t)
    except ExprError as exc:
        raise CheckError(f"check {text!r}: {exc}") from None
    if not is_condition(node):
        raise CheckError(f"check {text!r}: not a condition nor one of the check forms")
    return Check(text.strip(), Form.EXPR, expr=node, span=span)


def judge(check: Check, rec: Recording, win: Window, bindings: list[str]) -> Verdict:
    """The verdict of one check over a window of a recording."""
    try:
        return _JUDGES[check.kind](check, rec, win, bindings)
    except Missing as exc:
        return Verdict(check.text, False, f"no samples: {exc}", "-")


def _expr(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    assert c.expr is not None
    k1 = win.k1 if c.span is None or not rec.dt else min(win.k1, win.k0 + round(c.span / rec.dt))
    data = {ref: rec.series(*ref) for ref in c.expr.refs()}
    grid = max((k for k, _ in data.values()), key=len)
    grid = grid[(grid >= win.k0) & (grid <= k1)]
    if not len(grid):
        return Verdict(c.text, False, f"no samples in steps {win.k0}..{k1}", c.text)

    def env(key: str, name: str) -> np.ndarray:
        k, v = data[(key, name)]
        i = np.searchsorted(k, grid, side="right") - 1
        return np.where(i >= 0, v[np.clip(i, 0, None)], np.nan)

    held = np.asarray(c.expr.eval(env), bool)
    valid = np.all([np.isfinite(env(*r)) for r in data], axis=0)
    if not valid.any():
        return Verdict(c.text, False, "no samples with every signal", c.text)
    bad = int(np.count_nonzero(~held[valid]))
    n = int(np.count_nonzero(valid))
    measured = f"false at {bad} of {n} steps" if bad else f"true at all {n} steps"
    if c.expr.op in COMPARE:
        lhs = np.asarray(c.expr.args[0].eval(env), float)[valid]
        worst = lhs.max() if c.expr.op in ("<", "<=") else lhs.min()
        which = "max" if c.expr.op in ("<", "<=") else "min"
        measured += f", {which} {worst:.4g}"
    return Verdict(c.text, bad == 0, measured, f"{c.expr.op} {c.expr.args[-1].text or '-'}")


def _matches(ev: dict[str, Any], c: Check) -> bool:
    return ev.get("kind") == c.name and (not c.binding or ev.get("binding") == c.binding)


def _event(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    bound = f"within {c.span * 1e3:g} ms" if c.span is not None else "-"
    for ev in rec.events:
        wall = ev.get("wall") or 0.0
        if win.w0 <= wall <= win.w1 and _matches(ev, c):
            delay = wall - win.w0 if np.isfinite(win.w0) else 0.0
            ok = c.span is None or delay <= c.span
            return Verdict(c.text, ok, f"{c.name} after {delay * 1e3:.1f} ms", bound)
    return Verdict(c.text, False, f"no {c.name} event in the window", bound)


def _none(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    n = sum(
        1 for ev in rec.events if win.w0 <= (ev.get("wall") or 0.0) <= win.w1 and _matches(ev, c)
    )
    return Verdict(c.text, n == 0, f"{n} {c.name} event(s)", "0")


def _share(c: Check, rec: Recording, win: Window, bindings: list[str]) -> Verdict:
    worst: tuple[float, str] | None = None
    for b in [c.binding] if c.binding else bindings:
        k, hw = rec.sources(b)
        on_model = c.signal == Source.MODEL  # every step on the model: none on the hardware
        hw = ~hw if on_model else hw
        where = " off the hardware" if on_model else ""
        inside = (k >= win.k0) & (k <= win.k1)
        if not inside.any():
            return Verdict(c.text, False, f"no steps of {b} in the window", f">= {c.bound:.1%}")
        share = float(hw[inside].mean())
        if worst is None or share < worst[0]:
            worst = (
                share,
                f"{b} {int(hw[inside].sum())} of {int(inside.sum())} steps{where} ({share:.1%})",
            )
    if worst is None:
        return Verdict(c.text, False, "no binding with a station", f">= {c.bound:.1%}")
    return Verdict(c.text, worst[0] >= c.bound, worst[1], f">= {c.bound:.1%}")


def _late(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    done = [e for e in rec.events if e.get("kind") == "done" and e.get("source") == "simhost"]
    if not done or not isinstance(done[-1].get("late_share"), int | float):
        return Verdict(c.text, False, "no end-of-run count in the recording", f"<= {c.bound:.2%}")
    share = float(done[-1]["late_share"])
    return Verdict(c.text, share <= c.bound, f"{share:.2%} late", f"<= {c.bound:.2%}")


def _bumpless(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    cols = rec.cols.get(f"sim/{c.binding}/out")
    signal = c.signal or (sorted(cols.signals)[0] if cols and cols.signals else "")
    k, v = rec.series(f"sim/{c.binding}/out", signal)
    moves = [
        int(ev["k"])
        for ev in rec.events
        if ev.get("binding") == c.binding
        and ev.get("kind") in ("transfer", "online")
        and isinstance(ev.get("k"), int)
        and win.w0 <= (ev.get("wall") or 0.0) <= win.w1
    ]
    if not moves:
        return Verdict(
            c.text, False, f"no transfer of {c.binding} in the window", f"<= {c.bound:g}x"
        )
    n_back = max(3, round(STEADY_S / rec.dt)) if rec.dt else 50
    worst = 0.0
    for km in moves:
        i = int(np.searchsorted(k, km))
        jump = np.abs(np.diff(v[i : i + 4])).max(initial=0.0)
        steady = max(
            _p95(np.diff(v[max(0, i - n_back) : i + 1])), _p95(np.diff(v[i + 4 : i + 4 + n_back]))
        )
        ratio = jump / steady if steady > 0 else (0.0 if jump == 0 else np.inf)
        worst = max(worst, ratio)
    return Verdict(
        c.text,
        worst <= c.bound,
        f"jump {worst:.2f}x the steady step ({len(moves)} transfer(s))",
        f"<= {c.bound:g}x",
    )


def _bound(text: str) -> tuple[float, str, float]:
    """(SI value, the unit as written, SI per that unit) of a quantity string."""
    from hilmesh.configfile.check import registry as _registry

    si, _unit = quantity_si(text)
    q = _registry().Quantity(text)
    per = si / float(q.magnitude) if float(q.magnitude) else 1.0
    return si, "" if q.dimensionless else f"{q.units:~}", per


def _error(c: Check, rec: Recording, win: Window, _: list[str]) -> Verdict:
    """RMS (bias removed) or |bias| of out - model over the window's hardware steps."""
    cols = rec.cols.get(f"sim/{c.binding}/out")
    signal = c.signal or (sorted(cols.signals)[0] if cols and cols.signals else "")
    k, d = rec.series(f"sim/{c.binding}/error", signal)
    ks, hw = rec.sources(c.binding)
    on_hw = np.isin(k, ks[hw]) & (k >= win.k0) & (k <= win.k1)
    u = f" {c.unit}" if c.unit else ""
    bound = f"<= {c.bound / c.per:.4g}{u}"
    if not on_hw.any():
        return Verdict(c.text, False, f"no hardware steps of {c.binding} in the window", bound)
    e = d[on_hw]
    value = float(np.std(e)) if c.kind is Form.RMS else abs(float(np.mean(e)))
    what = "RMS, bias removed," if c.kind is Form.RMS else "|bias|"
    measured = f"{what} {value / c.per:.4g}{u} over {len(e)} hardware steps"
    return Verdict(c.text, value <= c.bound, measured, bound)


def _p95(d: np.ndarray) -> float:
    return float(np.percentile(np.abs(d), 95)) if len(d) else 0.0


_JUDGES = {
    Form.EXPR: _expr,
    Form.EVENT: _event,
    Form.NONE: _none,
    Form.SHARE: _share,
    Form.LATE: _late,
    Form.BUMPLESS: _bumpless,
    Form.RMS: _error,
    Form.BIAS: _error,
}
