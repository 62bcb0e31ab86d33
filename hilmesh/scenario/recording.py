"""A run's recording as a scenario's checks read it: signals by step, events, step markers.

Signals are lined up by step k, never by time; a signal slower than the step (a model's state)
holds its last value until its next message. `sim/B/error` is derived: `out - model` of the
binding, at the steps both have.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.mesh.vocab import Source
from hilmesh.record.columns import Column, read_columns
from hilmesh.record.reader import decode_payload, open_log


class Missing(Exception):
    """A signal the recording lacks (a check on it fails, never passes)."""


@dataclass(frozen=True)
class Window:
    """Steps k0..k1 and wall times w0..w1 (s since the epoch) a check looks at."""

    k0: int
    k1: int
    w0: float
    w1: float


@dataclass
class Recording:
    path: Path
    rig: str
    cols: dict[str, Column]
    events: list[dict[str, Any]]
    dt: float
    last_k: int

    def series(self, key: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Steps (ascending, unique: the last message of a step wins) and values of a signal."""
        parts = key.split("/")
        if len(parts) == 3 and parts[0] == "sim" and parts[2] == "error":
            ko, vo = self.series(f"sim/{parts[1]}/out", name)
            km, vm = self.series(f"sim/{parts[1]}/model", name)
            k, io, im = np.intersect1d(ko, km, assume_unique=True, return_indices=True)
            return k, vo[io] - vm[im]
        col = self.cols.get(key)
        if col is None or name not in col.signals:
            raise Missing(f"the recording has no {key}.{name}")
        ok = (col.k >= 0) & np.isfinite(col.signals[name])
        k, v = col.k[ok], col.signals[name][ok]
        rev_k, first = np.unique(k[::-1], return_index=True)
        return rev_k, v[::-1][first]

    def sources(self, binding: str) -> tuple[np.ndarray, np.ndarray]:
        """Steps of `sim/B/out` and whether the hardware answered each."""
        col = self.cols.get(f"sim/{binding}/out")
        if col is None:
            raise Missing(f"the recording has no sim/{binding}/out")
        ok = col.k >= 0
        names = np.array([*col.sources, ""], dtype=object)
        hw = names[col.src[ok]] == Source.HARDWARE
        k, first = np.unique(col.k[ok][::-1], return_index=True)
        return k, hw[::-1][first]

    def marker(self, label: str) -> dict[str, Any] | None:
        for ev in self.events:
            if ev.get("kind") == "marker" and ev.get("text") == label:
                return ev
        return None

    def window(self, start: dict[str, Any] | None, end: dict[str, Any] | None) -> Window:
        """From a marker (None: the run's start) to the next (None: the run's end)."""
        k0 = int(start["k"]) + 1 if start and isinstance(start.get("k"), int) else 0
        w0 = float(start["wall"]) if start else -np.inf
        k1 = int(end["k"]) if end and isinstance(end.get("k"), int) else self.last_k
        w1 = float(end["wall"]) if end else np.inf
        return Window(k0, max(k0, k1), w0, w1)


def _step_dt(cols: dict[str, Column]) -> float:
    for key, col in sorted(cols.items()):
        if key.startswith("sim/") and key.endswith("/in") and len(col) > 1:
            ok = (col.k >= 0) & np.isfinite(col.t)
            dk, dt = np.diff(col.k[ok]), np.diff(col.t[ok])
            good = dk > 0
            if good.any():
                return float(np.median(dt[good] / dk[good]))
    return 0.0


def load_recording(path: str | Path) -> Recording:
    """Every channel of a recording, keyed below `hil/RIG/`, and its events by wall time."""
    p = Path(path)
    topics = [c.topic for c in open_log(p).channels().values()]
    rigs = {t.split("/")[1] for t in topics if t.startswith("hil/") and t.count("/") >= 2}
    rig = sorted(rigs)[0] if rigs else ""
    events = [t for t in topics if t.split("/")[2:3] == ["event"]]
    cols = read_columns(p, payloads=events)
    out = {t.split("/", 2)[2]: c for t, c in cols.items() if t.startswith(f"hil/{rig}/")}
    evs: list[dict[str, Any]] = []
    for t in events:
        for payload in cols[t].payloads or []:
            ev = decode_payload(payload)
            if isinstance(ev, dict):
                evs.append(ev)
    evs.sort(key=lambda e: e.get("wall") or 0.0)
    last = max((int(c.k.max()) for c in out.values() if len(c) and c.k.max() >= 0), default=0)
    return Recording(p, rig, out, evs, _step_dt(out), last)
