"""What the chapter-5 demo sets beside its measured errors: the prediction and the thesis's view.

- the `similarity` prediction: the run simulated from the two ratings the rig scales with (the
  prototype pack and the station's rating: Table 5-2's, or the one `hilmesh characterize` found
  on the electrochemical plant) plus, for the electrochemical plant, the model form at the
  run's own currents (the plant driven by the run's scaled current against that rating), the
  two traces summed, bias-removed RMS as the demo reports it; run against run, the difference
  of the two hardware's predicted traces;
- run against run, as the thesis compared its batteries (Sec. 5.2): the Odyssey run's rescaled
  voltage against the Deka run's, step by step (`hilmesh analyze ODY.mcap --reference DEKA.mcap`);
- the error statistics of one difference trace: bias (its mean), total RMS (bias included),
  bias-removed RMS and both kinds of RMS by thirds of the run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.characterize.predict import predict
from hilmesh.characterize.runs import Request, prepare
from hilmesh.errors import HilmeshError
from hilmesh.record.analysis import align, analyze

STATION_V = "7.2 V, 15 V"  # the demo bench's window (hilmesh.demo.chapter5.rig_text)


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


@dataclass(frozen=True)
class Predicted:
    """What the two ratings (and, for an electrochemical plant, the form) predict for a run."""

    rms_v: float  # bias-removed RMS of the predicted error
    lower_bound: bool  # the form could not be characterised over the whole run
    form_v: float | None  # the form's own part (None: no form part)
    trace: np.ndarray  # the predicted error, step by step (prototype volts)
    reached_v: float  # rms_v over the steps the form's characterisation reached
    reached_s: float  # how far it reached (s)


def predicted(
    prototype: str, rating: str, vehicle: str, cycle: str, step: float, form: bool = True
) -> Predicted:
    """The run (the demo's start, window) predicted from the two ratings: the pi-mismatch trace
    and (`form`: the hardware is a battery, not the rating's own model) the model form at the
    run's currents, summed."""
    prep = prepare(
        Request(prototype, rating, vehicle=vehicle, cycle=cycle, dt=step, limits={"V": STATION_V})
    )
    pred = predict(
        prep.setup, prep.prototype, prep.hardware, sensitivity=False, form="run" if form else "none"
    )
    trace = pred.trace.error.copy()
    if pred.form_run is not None:
        trace += pred.form_run.trace
    part = pred.form.rms if pred.form is not None else None
    done = pred.form_run.done if pred.form_run is not None else len(trace)
    return Predicted(
        round(pred.total_rms, 4),
        pred.lower_bound,
        part,
        trace,
        round(pred.reached_rms, 4),
        done * prep.setup.dt,
    )


def run_against_run(
    runs: Sequence[dict[str, Any]], unmatched: str, matched: str
) -> list[dict[str, Any]]:
    """Per vehicle, the `unmatched` hardware's run against the `matched` one's (thesis style)."""
    out = []
    for vehicle in dict.fromkeys(r["vehicle"] for r in runs):
        these = {r["hardware"]: r for r in runs if r["vehicle"] == vehicle}
        if unmatched not in these or matched not in these:
            continue
        a, b = these[unmatched], these[matched]
        try:
            stats = difference(a["log"], Path(b["log"]))
        except HilmeshError as exc:
            stats = {"error": str(exc)}
        guess: dict[str, Any] = {}
        pa, pb = a.get("prediction"), b.get("prediction")
        if (
            isinstance(pa, Predicted)
            and isinstance(pb, Predicted)
            and pa.trace.shape == pb.trace.shape
        ):
            guess["predicted_rms_v"] = round(float(np.std(pa.trace - pb.trace)), 4)
            guess["predicted_lower_bound"] = pa.lower_bound or pb.lower_bound
        out.append({"vehicle": vehicle, "test": unmatched, "reference": matched, **stats, **guess})
    return out


def format_run_against_run(
    rows: Sequence[dict[str, Any]], thesis: dict[str, dict[str, float]]
) -> str:
    lines = [
        "run against run (thesis style: the Odyssey run minus the Deka run, pack volts)",
        "vehicle  bias (V)  RMS (V)  RMS, bias removed (V)  bias-removed RMS by thirds (V) "
        "predicted (V) | thesis: bias    RMS",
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
            f"{r['rms_v']:>21.3f}  {by3:<30} {guess_text(r):>13} | {ref}"
        )
    return "\n".join(lines)


def guess_text(r: dict[str, Any]) -> str:
    """A predicted RMS as the tables show it: '>=x (y to T s)' for a lower bound (y: over the
    part its characterisation reached), '-' for none."""
    v = r.get("predicted_rms_v")
    if v is None:
        return "-"
    if not r.get("predicted_lower_bound"):
        return f"{v:.3f}"
    if r.get("predicted_reached_v") is None:
        return f">={v:.3f}"
    return f">={v:.3f} ({r['predicted_reached_v']:.3f} to {r['predicted_reached_s']:g} s)"
