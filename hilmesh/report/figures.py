"""The report's figures: per binding the comparison `hilmesh analyze --plot` draws (its load, the
hardware against the model, their difference; spans on the model and in fault shaded), with the
run's markers as dashed lines, embedded as base64 PNG."""

from __future__ import annotations

import base64
import io
from typing import Any

from hilmesh.report.html import esc, note, section
from hilmesh.report.run import RunData

DPI = 90
"""Enough to read on a screen; keeps the page small."""


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _markers(run: RunData, axes: Any) -> None:
    for m in run.markers():
        t = run.sim_time(m)
        if t is None:
            continue
        for ax in axes:
            ax.axvline(t, color="#555555", linewidth=0.7, linestyle=":", zorder=1)
        text = str(m.get("text", ""))
        axes[0].annotate(
            text[:40],
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            fontsize=6,
            va="top",
            ha="right",
            color="#333333",
        )


def binding_figure(run: RunData, binding: str) -> str | None:
    """The binding's figure as base64 PNG (None: nothing of it to compare)."""
    from hilmesh.record.plots import _pyplot, comparison_figure

    mine = [r for r in run.results if r.binding == binding]
    if not mine:
        return None
    plt = _pyplot()
    fig = comparison_figure(mine)
    try:
        _markers(run, fig.axes)
        return _png(fig)
    finally:
        plt.close(fig)


def figures(run: RunData) -> str:
    parts = []
    for b in run.bindings:
        png = binding_figure(run, b)
        if png is None:
            parts.append(note(f"{b}: nothing to draw ({run.analysis_note or 'no comparison'})"))
            continue
        shaded = ", ".join(f"{s.mode} {s.t0:.2f}..{s.t1:.2f} s" for s in run.spans.get(b, []))
        parts.append(
            f'<figure><img class="plot" data-check="plot:{esc(b)}" alt="{esc(b)}: hardware '
            f'against the model" src="data:image/png;base64,{png}"><figcaption>{esc(b)}: '
            f"shaded, off the hardware: {esc(shaded or 'none')}; dotted: the run's markers"
            "</figcaption></figure>"
        )
    return section("plots", "Plots", "".join(parts) or note("No binding to draw."))
