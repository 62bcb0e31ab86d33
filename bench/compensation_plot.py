"""The plot of `bench.compensation`: the fed-back error against one-way delay, off and on, per
vehicle, scored against the measurement and against the hardware's true answer, and the
coordinator's answers alone (what the vehicle is fed when it misses no deadline of its own)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hilmesh.demo.chapter5 import VEHICLES

HARDWARE = "odyssey-pc680"
SCORES = (
    ("rms_v", "against the measurement"),
    ("true_rms_v", "against the hardware's true answer"),
    ("answer_true_rms_v", "the coordinator's answers alone, against the true answer"),
)


def plot(results: list[dict[str, Any]], path: Path) -> None:
    """One column per vehicle, one row per score; the zero-delay loop and twice it dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted({r["case"] for r in results}, reverse=True)
    fig, axes = plt.subplots(
        len(SCORES), len(cases), figsize=(5.5 * len(cases), 3.8 * len(SCORES)), squeeze=False
    )
    for row, (key, what) in zip(axes, SCORES, strict=True):
        for ax, case in zip(row, cases, strict=True):
            mine = [r for r in results if r["case"] == case and key in r]
            _panel(ax, mine, key)
            ax.set_title(f"{case} ({VEHICLES[case]}), US06, {what}", fontsize=9)
    # An uncompensated run whose round trip is longer than its step misses every deadline by
    # construction; the machine's own misses are those of the runs that can answer in time.
    timely = [r for r in results if r["compensate"] or r["delay_ms"] == 0]
    late = sum(r["late"] for r in timely) / max(1, sum(r["steps"] for r in timely))
    fig.suptitle(
        f"Fed-back pack voltage error (bias removed) against one-way delay, an {HARDWARE} "
        f"for the pack\n(the compensated and zero-delay runs missed the deadline in {late:.1%} "
        "of their steps: the machine's load, scored in the top rows, not in the answers alone)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _panel(ax: Any, mine: list[dict[str, Any]], key: str) -> None:
    base = [r[key] for r in mine if r["delay_ms"] == 0 and not r["compensate"]]
    for comp, label in ((False, "uncompensated"), (True, "compensated")):
        pts = sorted((r["delay_ms"], r[key]) for r in mine if r["compensate"] is comp)
        if pts:
            ax.plot(*zip(*pts, strict=True), "o-", label=label)
    if base:
        ax.axhline(base[0], color="k", ls="--", lw=1, label="zero-delay loop")
        ax.axhline(2 * base[0], color="k", ls=":", lw=1, label="2 x zero-delay")
    noise = max((r.get("noise_v", 0.0) for r in mine), default=0.0)
    if noise:
        ax.axhline(noise, color="tab:green", ls="-.", lw=1, label="the instrument's noise")
    ax.set_xlabel("one-way delay (ms)")
    ax.set_ylabel("RMS (V)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
