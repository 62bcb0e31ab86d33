"""When a binding was not on its hardware: the spans of a run answered by the model, and those
after a fault, read from a log.

Each output a binding publishes says where it came from (`src` of `sim/<binding>/out`): a run of
steps with src "model" is a span on the model; one that holds the step of a coordinator's
`fault` event for the binding is, from that step on, a fault span (the model answers there too,
until the hardware is back). A figure shades them and breaks the hardware trace across them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source

Mode = Literal["model", "fault"]


@dataclass(frozen=True)
class Span:
    """Steps k0..k1 (inclusive), times t0..t1 (t1: the start of the step after), on `mode`."""

    mode: Mode
    k0: int
    k1: int
    t0: float
    t1: float


def runs(on: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in a boolean array."""
    if not len(on):
        return []
    edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def spans(k: np.ndarray, t: np.ndarray, on_model: np.ndarray, faults: list[int]) -> list[Span]:
    """Spans on the model and in fault of steps `k` (ascending, unique) at times `t`, given
    which steps the model answered and the steps of the binding's faults."""
    if not len(k):
        return []
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0

    def end_t(i: int) -> float:
        return float(t[i + 1]) if i + 1 < len(t) else float(t[i]) + dt

    out: list[Span] = []
    for i0, i1 in runs(on_model):
        inside = [f for f in faults if k[i0] <= f <= k[i1]]
        # A fault declared on a step the hardware answered (a bad measurement) starts the run
        # on the model that follows it.
        if i0 > 0:
            inside += [f for f in faults if k[i0 - 1] <= f < k[i0]]
        if not inside:
            out.append(Span("model", int(k[i0]), int(k[i1]), float(t[i0]), end_t(i1)))
            continue
        j = int(np.searchsorted(k, min(inside)))
        j = min(max(j, i0), i1)
        if j > i0:
            out.append(Span("model", int(k[i0]), int(k[j - 1]), float(t[i0]), float(t[j])))
        out.append(Span("fault", int(k[j]), int(k[i1]), float(t[j]), end_t(i1)))
    return out


def binding_spans(file: str | Path, binding: str) -> list[Span]:
    """The spans of a binding's run on the model and in fault, from its log (none without a
    `sim/<binding>/out` channel)."""
    from hilmesh.record.columns import read_columns
    from hilmesh.record.reader import decode_payload, open_log

    try:
        topics = [c.topic for c in open_log(file).channels().values()]
    except HilmeshError:
        return []
    out_topics = [t for t in topics if t.split("/")[2:] == ["sim", binding, "out"]]
    if not out_topics:
        return []
    events = [t for t in topics if t.split("/")[2:3] == ["event"]]
    cols = read_columns(file, out_topics[:1] + events, payloads=events)
    col = cols[out_topics[0]]
    valid = np.flatnonzero(col.k >= 0)
    k, first = np.unique(col.k[valid], return_index=True)
    at = valid[first]
    t = np.where(np.isfinite(col.t[at]), col.t[at], k.astype(np.float64))
    names = np.array([*col.sources, ""], dtype=object)
    on_model = names[col.src[at]] == Source.MODEL
    faults = []
    for topic in events:
        for payload in cols[topic].payloads or []:
            ev = decode_payload(payload)
            if (
                isinstance(ev, dict)
                and ev.get("kind") == "fault"
                and ev.get("binding") == binding
                and type(ev.get("k")) is int
            ):
                faults.append(int(ev["k"]))
    return spans(k, t, on_model, sorted(faults))
