"""Figures of a comparison, as the thesis draws them (Figs. 5-11 to 5-16): the load applied, the
response of the hardware (rescaled) against the prototype model, and their difference.

The title names the rig, vehicle, cycle and hardware (read from the log's metadata); legends
and axes are in words with units, from the component's spec; the statistics carry units. Both
traces stay visible where they coincide (a wide light reference under a thin dark test trace),
and a difference at the level of float rounding is drawn as the zero it is. PNG at 150 dpi by
default; PDF and SVG by the target's extension.

An hour at 1 kHz is 3.6 million points, far more than a figure has pixels; traces are reduced to
the minimum and maximum of each of a few thousand time buckets, which keeps every peak visible.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.record.analysis import BindingResult, Trace, align_index

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MAX_POINTS = 4000
DPI = 150
FORMATS = ("png", "pdf", "svg")
ROUNDING = 1e-9
"""Differences below this fraction of the signal's scale are float rounding, drawn as zero."""
TEST_COLOR, REF_COLOR, DIFF_COLOR, LOAD_COLOR = "#1f4e9c", "#f0a030", "#b22222", "#2e7d32"


def envelope(
    x: np.ndarray, y: np.ndarray, buckets: int = MAX_POINTS // 2
) -> tuple[np.ndarray, np.ndarray]:
    """At most 2*buckets points: the min and max of y in each of `buckets` runs of x."""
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


# -- what the log says about the run ---------------------------------------------------------------
@dataclass(frozen=True)
class RunInfo:
    """Names for a figure, from a log's metadata ("" where the log does not say)."""

    rig: str = ""
    vehicle: str = ""
    cycle: str = ""
    component: str = ""
    prototype: str = ""
    hardware: str = ""


def run_info(file: Path | None, binding: str) -> RunInfo:
    """The rig, vehicle, cycle, prototype and hardware of one binding of a log."""
    if file is None:
        return RunInfo()
    from hilmesh.record.reader import open_log

    try:
        log = open_log(file)
        meta = log.metadata_dict()
    except HilmeshError:
        return RunInfo()
    rig = meta.get("hilmesh.rig", {})
    b = meta.get(f"hilmesh.binding.{binding}", {})
    st = meta.get(f"hilmesh.station.{b.get('station', '')}", {}) if b.get("station") else {}
    hardware = st.get("rating", "") or _url_rating(st.get("driver", ""))
    if not hardware and b.get("station"):
        hardware = _attached(file, binding)
    return RunInfo(
        rig=rig.get("name", ""),
        vehicle=_vehicle_words(rig.get("vehicle", "")),
        cycle=rig.get("cycle", "").upper(),
        component=b.get("component", ""),
        prototype=b.get("prototype", ""),
        hardware=hardware,
    )


def _url_rating(url: str) -> str:
    values = parse_qs(urlsplit(url).query).get("rating") if url else None
    return values[0] if values else ""


def _attached(file: Path, binding: str) -> str:
    """The hardware rating the coordinator's `attached` event names."""
    from hilmesh.record.columns import read_columns
    from hilmesh.record.reader import decode_payload, open_log

    topics = [c.topic for c in open_log(file).channels().values() if "/event/" in c.topic]
    for col in read_columns(file, topics, payloads=topics).values():
        for payload in col.payloads or []:
            ev = decode_payload(payload)
            if (
                isinstance(ev, dict)
                and ev.get("kind") == "attached"
                and ev.get("binding") == binding
                and isinstance(ev.get("hardware"), str)
            ):
                return str(ev["hardware"])
    return ""


def _vehicle_words(name: str) -> str:
    if not name:
        return ""
    try:
        from hilmesh.vehicle.presets import load_vehicle

        v = load_vehicle(name)
    except HilmeshError:
        return name
    head = v.description.split(",")[0].strip() or name
    arch = getattr(v, "architecture", "")
    return f"{head} ({arch})" if arch else head


def figure_title(info: RunInfo, binding: str) -> str:
    """`rig R: VEHICLE on CYCLE` / `BINDING: hardware H for prototype P`."""
    first = f"rig {info.rig}" if info.rig else "run"
    if info.vehicle or info.cycle:
        first += ": " + " on ".join(x for x in (info.vehicle, info.cycle) if x)
    second = binding
    if info.hardware and info.prototype:
        second += f": hardware {info.hardware} for the prototype {info.prototype}"
    elif info.hardware or info.prototype:
        second += f": {'hardware ' + info.hardware if info.hardware else 'prototype '}"
        second += info.prototype if not info.hardware else ""
    return f"{first}\n{second}"


def quantity(component: str, signal: str) -> tuple[str, str]:
    """(words, unit) of a signal from its component's spec: ("pack terminal voltage", "V")."""
    if component:
        from hilmesh.components import registry

        try:
            v = registry.spec(component).variable(signal)
        except (HilmeshError, KeyError):
            return signal, ""
        return (v.description.split(",")[0] or signal), ("" if v.unit == "1" else v.unit)
    return signal, ""


def axis_label(words: str, unit: str) -> str:
    return f"{words} ({unit})" if unit else words


def legend_words(trace: Trace, role: str, ref_info: RunInfo | None = None) -> str:
    """The trace in words: "hardware, rescaled", "prototype model", "reference run (...)"."""
    parts = trace.topic.split("/")
    kind = parts[4] if len(parts) == 5 and parts[2] == "sim" else ""
    if role == "reference" and ref_info is not None and trace.file is not None:
        what = f"hardware {ref_info.hardware}" if ref_info.hardware else trace.file.name
        return f"reference run, {what}, rescaled"
    if kind == "model" or (kind == "out" and trace.source == "model"):
        return "prototype model"
    if kind == "out" and trace.source == "hardware":
        return "hardware, rescaled"
    if kind == "out":
        return "fed back to the vehicle"
    return trace.label


def _fmt(x: float, unit: str, tiny: float) -> str:
    text = "0" if abs(x) < tiny else f"{x:.4g}"
    return f"{text} {unit}".rstrip()


# -- the figure ------------------------------------------------------------------------------------
def _load(result: BindingResult) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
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


def _pyplot() -> Any:
    """pyplot on the Agg backend, imported when a figure is made (it takes half a second)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def comparison_figure(results: Sequence[BindingResult], title: str | None = None) -> Figure:
    """The figure (not saved): per result the load, both responses, and their difference."""
    plt = _pyplot()
    if not results:
        raise HilmeshError("nothing to plot")
    panels: list[tuple[BindingResult, str, Any]] = []
    for r in results:
        load = _load(r)
        if load is not None:
            panels += [(r, "load", (load[0], name, y)) for name, y in load[1].items()]
        panels += [(r, "response", None), (r, "difference", None)]
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(8.0, 2.4 * len(panels) + 0.8), squeeze=False, sharex=True
    )
    infos = {r.binding: run_info(r.test.file, r.binding) for r in results}
    first = results[0]
    fig.suptitle(title or figure_title(infos[first.binding], first.binding), fontsize="medium")
    for ax, (r, what, extra) in zip(axes[:, 0], panels, strict=True):
        info = infos[r.binding]
        if what == "load":
            _load_panel(ax, r, info, *extra)
        elif what == "response":
            _response_panel(ax, r, info, len(results) > 1)
        else:
            _difference_panel(ax, r, info)
        # Absolute values on the axes (no "+3.7e2" offsets); a small difference in powers of ten.
        ax.ticklabel_format(
            axis="y", useOffset=False, style="sci" if what == "difference" else "plain"
        )
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def _aligned(r: BindingResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k, it, ir = align_index(
        r.test.k, np.isfinite(r.test.y), r.reference.k, np.isfinite(r.reference.y)
    )
    t = r.test.t[it]
    return np.where(np.isfinite(t), t, k.astype(np.float64)), r.test.y[it], r.reference.y[ir]


def _load_panel(
    ax: Any, r: BindingResult, info: RunInfo, t: np.ndarray, name: str, y: np.ndarray
) -> None:
    words, unit = quantity(info.component, name)
    ok = np.isfinite(y) & np.isfinite(t)
    ax.plot(
        *envelope(t[ok], y[ok]), color=LOAD_COLOR, linewidth=0.8, label="applied (prototype domain)"
    )
    ax.set_ylabel(axis_label(words, unit))
    ax.set_title(f"{r.binding}: {words} applied", fontsize="small")
    ax.legend(loc="best", fontsize="small")


def _response_panel(ax: Any, r: BindingResult, info: RunInfo, several: bool) -> None:
    t, yt, yr = _aligned(r)
    words, unit = quantity(info.component, r.signal)
    ref_file = r.reference.file if r.reference.file != r.test.file else None
    ref_info = run_info(ref_file, r.binding) if ref_file is not None else None
    # The reference wide and light underneath, the test thin and dark on top: where the two
    # coincide both are still seen.
    ax.plot(
        *envelope(t, yr),
        color=REF_COLOR,
        linewidth=2.4,
        alpha=0.85,
        zorder=2,
        label=legend_words(r.reference, "reference", ref_info),
    )
    ax.plot(
        *envelope(t, yt),
        color=TEST_COLOR,
        linewidth=0.9,
        zorder=3,
        label=legend_words(r.test, "test"),
    )
    ax.set_ylabel(axis_label(words, unit))
    where = f"{r.binding}: " if several else ""
    ax.set_title(f"{where}{words} response, rescaled to the prototype", fontsize="small")
    ax.legend(loc="best", fontsize="small")


def _difference_panel(ax: Any, r: BindingResult, info: RunInfo) -> None:
    t, yt, yr = _aligned(r)
    _words, unit = quantity(info.component, r.signal)
    scale = float(np.max(np.abs(yr))) if len(yr) else 1.0
    tiny = max(scale, 1.0) * ROUNDING
    diff = yt - yr
    shown = np.where(np.abs(diff) < tiny, 0.0, diff)
    c = r.comparison
    ref_file = r.reference.file if r.reference.file != r.test.file else None
    ref_info = run_info(ref_file, r.binding) if ref_file is not None else None
    label = f"{legend_words(r.test, 'test')} − {legend_words(r.reference, 'reference', ref_info)}"
    ax.plot(*envelope(t, shown), color=DIFF_COLOR, linewidth=0.8, label=label)
    bias = c.bias if abs(c.bias) >= tiny else 0.0
    ax.axhline(
        bias, color="k", linewidth=0.8, linestyle="--", label=f"bias {_fmt(bias, unit, tiny)}"
    )
    if not np.any(shown):
        half = max(scale, 1.0) * 1e-3
        ax.set_ylim(-half, half)  # no autoscaled zoom onto rounding noise
    ax.set_ylabel(axis_label("difference", unit))
    pct = "" if not np.isfinite(c.pct_of_initial) else f" ({c.pct_of_initial:.3g} % of "
    pct += f"the initial {_fmt(c.initial, unit, 0.0)})" if pct else ""
    if abs(c.rms_unbiased) < tiny:
        pct = ""
    stats = (
        f"bias {_fmt(c.bias, unit, tiny)};  RMS, bias removed {_fmt(c.rms_unbiased, unit, tiny)}"
        f"{pct}\nmax |difference| {_fmt(c.max_abs, unit, tiny)};  {c.n} steps"
    )
    ax.set_title(f"{r.binding}: difference\n{stats}", fontsize="small")
    ax.legend(loc="best", fontsize="small")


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
