"""Figures of a comparison, as the thesis draws them (Figs. 5-11 to 5-16): the load applied, the
response of the hardware (rescaled) against the prototype model, and their difference.

The title names the rig, vehicle, cycle and hardware (read from the log's metadata); each
binding's inputs are drawn once, each output gets its own response and difference panels, every
panel's title names its signal with its unit; the statistics carry units and say what a
percentage is of. Both traces stay visible where they coincide (a wide light reference under a
thin dark test trace), and a difference at the level of float rounding is drawn as the zero it
is. Where the binding was on the model or in fault the panels are shaded and the hardware trace
is broken (hilmesh.record.modes); an output the hardware does not measure (`from_model`) is
labelled as the shadow model's. PNG at 150 dpi by default; PDF and SVG by the target's extension.

An hour at 1 kHz is 3.6 million points, far more than a figure has pixels; traces are reduced to
the minimum and maximum of each of a few thousand time buckets, which keeps every peak visible
(a bucket that holds a gap is a gap).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source
from hilmesh.record.analysis import BindingResult, Trace
from hilmesh.record.modes import Span, binding_spans
from hilmesh.record.runinfo import (
    RunInfo,
    axis_label,
    describe,
    figure_title,
    quantity,
    run_info,
)
from hilmesh.record.scales import percent_words

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DPI",
    "FORMATS",
    "RunInfo",
    "comparison_figure",
    "envelope",
    "figure_title",
    "legend_words",
    "plot_comparisons",
    "quantity",
    "run_info",
]

MAX_POINTS = 4000
DPI = 150
FORMATS = ("png", "pdf", "svg")
ROUNDING = 1e-9
"""Differences below this fraction of the signal's scale are float rounding, drawn as zero."""
TEST_COLOR, REF_COLOR, DIFF_COLOR, LOAD_COLOR = "#1f4e9c", "#f0a030", "#b22222", "#2e7d32"
SPAN_STYLE = {
    "model": ("#9e9e9e", 0.22, "on the model"),
    "fault": ("#e53935", 0.18, "fault (on the model)"),
}


def envelope(
    x: np.ndarray, y: np.ndarray, buckets: int = MAX_POINTS // 2
) -> tuple[np.ndarray, np.ndarray]:
    """At most 2*buckets points: the min and max of y in each of `buckets` runs of x (NaN in a
    bucket, a gap in the trace, stays NaN)."""
    n = len(x)
    if n <= 2 * buckets:
        return x, y
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    starts = edges[:-1]
    lo = np.minimum.reduceat(y, starts)
    hi = np.maximum.reduceat(y, starts)
    xs = np.repeat(x[starts], 2)
    ys = np.column_stack([lo, hi]).ravel()
    return xs, ys


def legend_words(
    trace: Trace, role: str, ref_info: RunInfo | None = None, from_model: bool = False
) -> str:
    """The trace in words: "hardware, rescaled", "prototype model", "reference run (...)"."""
    parts = trace.topic.split("/")
    kind = parts[4] if len(parts) == 5 and parts[2] == "sim" else ""
    if role == "reference" and ref_info is not None and trace.file is not None:
        what = f"hardware {ref_info.hardware}" if ref_info.hardware else trace.file.name
        return f"reference run, {what}, rescaled"
    if kind == "model" or (kind == "out" and trace.source == Source.MODEL):
        return "prototype model"
    if kind == "out" and from_model:
        return "published: shadow model (not measured)"
    if kind == "out" and trace.source == Source.HARDWARE:
        return "hardware, rescaled"
    if kind == "out":
        return "fed back to the vehicle"
    return trace.label


def _fmt(x: float, unit: str, tiny: float) -> str:
    text = "0" if abs(x) < tiny else f"{x:.4g}"
    return f"{text} {unit}".rstrip()


def _signal_title(binding: str, role: str, signal: str, component: str) -> str:
    """`battery output V: pack terminal voltage (V)`: the signal, its words and its unit."""
    _words, unit, full = describe(component, signal)
    return f"{binding} {role} {signal}: {full} ({unit or 'dimensionless'})"


# -- what is drawn ---------------------------------------------------------------------------------
def _inputs(result: BindingResult) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """(t, inputs) of the binding's prototype-domain inputs from the test log, if recorded."""
    file = result.test.file
    if file is None:
        return None
    from hilmesh.record.columns import read_columns

    rig = result.test.topic.split("/")[1] if result.test.topic.startswith("hil/") else ""
    topic = f"hil/{rig}/sim/{result.binding}/in"
    try:
        cols = read_columns(file, [topic])
    except HilmeshError:
        return None
    col = cols.get(topic)
    if col is None or not len(col) or not col.signals:
        return None
    return col.t, dict(col.signals)


def _panels(results: Sequence[BindingResult]) -> list[tuple[BindingResult, str, Any]]:
    """Per binding, in order: each input once, then each output's response and difference."""
    panels: list[tuple[BindingResult, str, Any]] = []
    bindings = list(dict.fromkeys(r.binding for r in results))
    for binding in bindings:
        mine = [r for r in results if r.binding == binding]
        load = _inputs(mine[0])
        if load is not None:
            panels += [(mine[0], "load", (load[0], name, y)) for name, y in load[1].items()]
        for r in mine:
            panels += [(r, "response", None), (r, "difference", None)]
    return panels


def _on_steps(ks: np.ndarray, k: np.ndarray, y: np.ndarray) -> np.ndarray:
    """y at each step of `ks` (its first finite value there), NaN where it has none."""
    valid = np.flatnonzero((k >= 0) & np.isfinite(y))
    out = np.full(len(ks), np.nan)
    if len(valid):
        uk, first = np.unique(k[valid], return_index=True)
        out[np.searchsorted(ks, uk)] = y[valid[first]]
    return out


def _steps(r: BindingResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, test, reference) on every step either trace has: NaN where one has no value, so a
    line drawn through them breaks there instead of joining across."""
    kt, kr = r.test.k, r.reference.k
    ks = np.union1d(kt[kt >= 0], kr[kr >= 0])
    t = _on_steps(ks, kt, r.test.t)
    t = np.where(np.isfinite(t), t, _on_steps(ks, kr, r.reference.t))
    t = np.where(np.isfinite(t), t, ks.astype(np.float64))
    return t, _on_steps(ks, kt, r.test.y), _on_steps(ks, kr, r.reference.y)


def _pyplot() -> Any:
    """pyplot on the Agg backend, imported when a figure is made (it takes half a second)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(results: Sequence[BindingResult], infos: dict[str, RunInfo]) -> str:
    bindings = list(dict.fromkeys(r.binding for r in results))
    lines = figure_title(infos[bindings[0]], bindings[0]).split("\n")
    lines += [figure_title(infos[b], b).split("\n")[1] for b in bindings[1:]]
    return "\n".join(lines)


def comparison_figure(results: Sequence[BindingResult], title: str | None = None) -> Figure:
    """The figure (not saved): per binding its inputs, per output both responses and their
    difference; spans on the model or in fault shaded in every panel."""
    plt = _pyplot()
    if not results:
        raise HilmeshError("nothing to plot")
    panels = _panels(results)
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(8.0, 2.4 * len(panels) + 0.8),
        squeeze=False,
        sharex=True,
        layout="constrained",  # the title, panel titles and labels never overlap
    )
    infos = {r.binding: run_info(r.test.file, r.binding) for r in results}
    spans = {
        r.binding: binding_spans(r.test.file, r.binding) if r.test.file is not None else []
        for r in results
    }
    fig.suptitle(title or _title(results, infos), fontsize="medium")
    for ax, (r, what, extra) in zip(axes[:, 0], panels, strict=True):
        info = infos[r.binding]
        if what == "load":
            _load_panel(ax, r, info, *extra)
        elif what == "response":
            _response_panel(ax, r, info)
        else:
            _difference_panel(ax, r, info)
        _shade(ax, spans[r.binding], legend=what == "response")
        # Absolute values on the axes (no "+3.7e2" offsets); a small difference in powers of ten.
        ax.ticklabel_format(
            axis="y", useOffset=False, style="sci" if what == "difference" else "plain"
        )
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    return fig


def _shade(ax: Any, spans: Sequence[Span], legend: bool) -> None:
    """The spans on the model (grey) and in fault (red), under the traces; named once each in
    the legend of a response panel."""
    named: set[str] = set()
    for s in spans:
        color, alpha, words = SPAN_STYLE[s.mode]
        label = words if legend and s.mode not in named else "_nolegend_"
        named.add(s.mode)
        ax.axvspan(
            s.t0, s.t1, color=color, alpha=alpha, lw=0, zorder=0, label=label, gid=f"span:{s.mode}"
        )


def _load_panel(
    ax: Any, r: BindingResult, info: RunInfo, t: np.ndarray, name: str, y: np.ndarray
) -> None:
    words, unit = quantity(info.component, name)
    ok = np.isfinite(y) & np.isfinite(t)
    ax.plot(
        *envelope(t[ok], y[ok]), color=LOAD_COLOR, linewidth=0.8, label="applied (prototype domain)"
    )
    ax.set_ylabel(axis_label(words, unit))
    ax.set_title(
        _signal_title(r.binding, "input", name, info.component) + ", applied", fontsize="small"
    )


def _ref_info(r: BindingResult) -> RunInfo | None:
    ref_file = r.reference.file if r.reference.file != r.test.file else None
    return run_info(ref_file, r.binding) if ref_file is not None else None


def _response_panel(ax: Any, r: BindingResult, info: RunInfo) -> None:
    t, yt, yr = _steps(r)
    words, unit = quantity(info.component, r.signal)
    # The reference wide and light underneath, the test thin and dark on top: where the two
    # coincide both are still seen.
    ax.plot(
        *envelope(t, yr),
        color=REF_COLOR,
        linewidth=2.4,
        alpha=0.85,
        zorder=2,
        label=legend_words(r.reference, "reference", _ref_info(r)),
        gid="reference",
    )
    ax.plot(
        *envelope(t, yt),
        color=TEST_COLOR,
        linewidth=0.9,
        zorder=3,
        label=legend_words(r.test, "test", None, r.from_model),
        gid="test",
    )
    ax.set_ylabel(axis_label(words, unit))
    how = (
        "from the shadow model: the hardware does not measure it"
        if r.from_model
        else "rescaled to the prototype"
    )
    ax.set_title(
        f"{_signal_title(r.binding, 'output', r.signal, info.component)}, {how}", fontsize="small"
    )


def _difference_panel(ax: Any, r: BindingResult, info: RunInfo) -> None:
    t, yt, yr = _steps(r)
    _words, unit = quantity(info.component, r.signal)
    finite = yr[np.isfinite(yr)]
    scale = float(np.max(np.abs(finite))) if len(finite) else 1.0
    tiny = max(scale, 1.0) * ROUNDING
    diff = yt - yr
    shown = np.where(np.abs(diff) < tiny, 0.0, diff)  # NaN (no hardware step) stays a gap
    c = r.comparison
    label = (
        f"{legend_words(r.test, 'test', None, r.from_model)} − "
        f"{legend_words(r.reference, 'reference', _ref_info(r))}"
    )
    ax.plot(*envelope(t, shown), color=DIFF_COLOR, linewidth=0.8, label=label, gid="difference")
    bias = c.bias if abs(c.bias) >= tiny else 0.0
    ax.axhline(
        bias, color="k", linewidth=0.8, linestyle="--", label=f"bias {_fmt(bias, unit, tiny)}"
    )
    drawn = shown[np.isfinite(shown)]
    if not np.any(drawn):
        half = max(scale, 1.0) * 1e-3
        ax.set_ylim(-half, half)  # no autoscaled zoom onto rounding noise
    ax.set_ylabel(axis_label("difference", unit))
    pct = percent_words(c.pct_of_initial, c.initial, c.pct_of_scale, c.scale_of, unit)
    pct = f"\n(that RMS is {pct})" if pct and abs(c.rms_unbiased) >= tiny else ""
    stats = (
        f"bias {_fmt(c.bias, unit, tiny)};  RMS, bias removed {_fmt(c.rms_unbiased, unit, tiny)}"
        f"{pct}\nmax |difference| {_fmt(c.max_abs, unit, tiny)};  {c.n} steps"
    )
    head = _signal_title(r.binding, "output", r.signal, info.component)
    ax.set_title(f"{head}: difference\n{stats}", fontsize="small")


def plot_comparisons(
    results: Sequence[BindingResult],
    target: str | Path,
    dpi: int = DPI,
    title: str | None = None,
) -> Path:
    """Write the comparison figure to `target` (PNG, PDF or SVG by its extension)."""
    out = Path(target)
    fmt = out.suffix.lower().lstrip(".") or "png"
    if fmt not in FORMATS:
        raise HilmeshError(
            f"cannot write a figure as {out.suffix or 'no extension'!r}: use .png, .pdf or .svg"
        )
    plt = _pyplot()
    fig = comparison_figure(results, title)
    try:
        fig.savefig(out if out.suffix else out.with_suffix(".png"), dpi=dpi, format=fmt)
    except OSError as exc:
        raise HilmeshError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return out if out.suffix else out.with_suffix(".png")
