"""What the chapter-5 demo sets beside its measured errors: the prediction and the thesis's view.

- the `similarity` prediction: the run simulated from the two ratings the rig scales with (the
  prototype pack and the station's rating: Table 5-2's, or the one `hilmesh characterize` found
  on the electrochemical plant) with the model-form floor of the station's rating added,
  bias-removed RMS as the demo reports it;
- run against run, as the thesis compared its batteries (Sec. 5.2): the Odyssey run's rescaled
  voltage against the Deka run's, step by step (`hilmesh analyze ODY.mcap --reference DEKA.mcap`);
- the error statistics of one difference trace: bias (its mean), total RMS (bias included),
  bias-removed RMS and both kinds of RMS by thirds of the run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.characterize.predict import predict
from hilmesh.characterize.runs import Request, prepare
from hilmesh.errors import HilmeshError
from hilmesh.record.analysis import align, analyze

STATION_V = "7.2 V, 15 V"  # the demo bench's window (hilmesh.demo.rig_text)


def thirds(diff: np.ndarray) -> dict[str, list[float]]:
    """RMS of the difference over each third of the steps, bias included and removed."""
    parts = np.array_split(np.asarray(diff, dtype=float), 3)
    return {
        "rms_thirds_v": [round(float(np.sqrt(np.mean(p * p))), 3) for p in parts],
        "rms_thirds_unbiased_v": [round(float(np.std(p)), 3) for p in parts],
    }


def difference(log: str | Path, reference: Path | None = None) -> dict[str, Any]:
    """The binding's rescaled voltage against the shadow model, or another run's log."""
    (result,) = analyze(log, ["battery"], "model" if reference is None else reference, ["V"])
    c = result.comparison
    _k, yt, yr = align(result.test.k, result.test.y, result.reference.k, result.reference.y)
    return {
        "bias_v": round(c.bias, 4),
        "rms_total_v": round(c.rms, 4),
        "rms_v": round(c.rms_unbiased, 4),
        "max_v": round(c.max_abs, 4),
        "steps": c.n,
        **thirds(yt - yr),
    }


def predicted(
    prototype: str, rating: str, vehicle: str, cycle: str, step: float, form: bool = True
) -> float:
    """Bias-removed RMS (V) the two ratings predict for the run (the demo's start, window): the
    pi-mismatch run and (`form`: the hardware is a battery, not the rating's own model) the
    model-form floor of the station's rating, in quadrature."""
    prep = prepare(
        Request(prototype, rating, vehicle=vehicle, cycle=cycle, dt=step, limits={"V": STATION_V})
    )
    pred = predict(prep.setup, prep.prototype, prep.hardware, sensitivity=False)
    return round(pred.total_rms if form else pred.error.rms_unbiased, 4)


def run_against_run(
    runs: Sequence[dict[str, Any]], unmatched: str, matched: str
) -> list[dict[str, Any]]:
    """Per vehicle, the `unmatched` hardware's run against the `matched` one's (thesis style)."""
    out = []
    for vehicle in dict.fromkeys(r["vehicle"] for r in runs):
        logs = {r["hardware"]: r["log"] for r in runs if r["vehicle"] == vehicle}
        if unmatched not in logs or matched not in logs:
            continue
        try:
            stats = difference(logs[unmatched], Path(logs[matched]))
        except HilmeshError as exc:
            stats = {"error": str(exc)}
        out.append({"vehicle": vehicle, "test": unmatched, "reference": matched, **stats})
    return out


def format_run_against_run(
    rows: Sequence[dict[str, Any]], thesis: dict[str, dict[str, float]]
) -> str:
    lines = [
        "run against run (thesis style: the Odyssey run minus the Deka run, pack volts)",
        "vehicle  bias (V)  RMS (V)  RMS, bias removed (V)  bias-removed RMS by thirds (V) "
        "| thesis: bias    RMS",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['vehicle']:<8} {r['error']}")
            continue
        th = thesis.get(r["vehicle"])
        ref = f"{th['bias_v']:>6.2f}  {th['rms_v']:>6.3f}" if th else ""
        by3 = " / ".join(f"{x:.2f}" for x in r["rms_thirds_unbiased_v"])
        lines.append(
            f"{r['vehicle']:<8} {r['bias_v']:>8.3f} {r['rms_total_v']:>8.3f}  "
            f"{r['rms_v']:>21.3f}  {by3:<30} | {ref}"
        )
    return "\n".join(lines)
