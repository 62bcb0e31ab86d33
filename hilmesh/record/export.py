"""Exports of a log for other tools: CSV per channel or one wide table per run, MATLAB files,
and (in `hilmesh.record.foxglove`) JSON-encoded MCAP for Foxglove.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.record.columns import Column, read_columns
from hilmesh.record.reader import Log, decode_payload

_EVENT_FIELDS = ("kind", "source", "k", "wall")


def csv_name(topic: str) -> str:
    """`hil/demo/sim/battery/out` -> `demo.sim.battery.out.csv`."""
    parts = topic.split("/")
    if parts and parts[0] == "hil":
        parts = parts[1:]
    safe = ".".join(p.replace("*", "_") for p in parts if p) or "channel"
    return f"{safe}.csv"


def export_csv(path: str | Path, out_dir: str | Path) -> list[Path]:
    """One CSV per channel: `k, t, <signals>, src, log_time_ns` (events: kind, source, detail)."""
    log = Log(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    topics = [c.topic for c in log.channels().values()]
    events = [t for t in topics if _is_event(t)]
    columns = read_columns(path, topics, payloads=events)
    written = []
    for topic in sorted(columns):
        target = out / csv_name(topic)
        if topic in events:
            _event_csv(columns[topic], target)
        else:
            _step_csv(columns[topic], target)
        written.append(target)
    return written


def _is_event(topic: str) -> bool:
    parts = topic.split("/")
    return len(parts) == 4 and parts[0] == "hil" and parts[2] == "event"


def _step_csv(col: Column, target: Path) -> None:
    names = sorted(col.signals)
    src = np.array([*col.sources, ""], dtype=object)[col.src]  # -1 picks ""
    with open(target, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["k", "t", *names, "src", "log_time_ns"])
        k = col.k.tolist()
        t = col.t.tolist()
        values = [col.signals[n].tolist() for n in names]
        lt = col.log_time.tolist()
        s = src.tolist()
        for i in range(len(col)):
            row = [
                "" if k[i] < 0 else k[i],
                _num(t[i]),
                *(_num(v[i]) for v in values),
                s[i],
                lt[i],
            ]
            w.writerow(row)


def _event_csv(col: Column, target: Path) -> None:
    with open(target, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["log_time_ns", *_EVENT_FIELDS, "detail"])
        for lt, payload in zip(col.log_time.tolist(), col.payloads or [], strict=True):
            body = decode_payload(payload)
            if not isinstance(body, dict):
                w.writerow([lt, "(unreadable)", "", "", "", payload.hex()])
                continue
            detail = {k: v for k, v in body.items() if k not in _EVENT_FIELDS}
            fields = ("" if body.get(n) is None else body.get(n) for n in _EVENT_FIELDS)
            w.writerow([lt, *fields, json.dumps(_jsonable(detail), sort_keys=True)])


def _num(x: float) -> str:
    return "" if math.isnan(x) else repr(x)


def _jsonable(value: Any) -> Any:
    from hilmesh.record.foxglove import _jsonable as jsonable

    return jsonable(value)


def export_foxglove(path: str | Path, output: str | Path, timeline: str = "sim") -> Any:
    """See `hilmesh.record.foxglove.export_foxglove` (JSON + jsonschema, events as Log)."""
    from hilmesh.record.foxglove import export_foxglove as export

    return export(path, output, timeline)  # type: ignore[arg-type]


# -- one table per run -----------------------------------------------------------------------------
EXTRA_UNITS = {"T_stack": "degC"}
"""Units of what a driver measures beside its spec's signals (hilmesh.stations.drivers.fuelcell)."""


def _units(
    metadata: dict[str, str], signals: Iterable[str] = (), component: str = ""
) -> dict[str, str]:
    """The unit of each signal of a channel: its metadata's, else its component spec's (a
    station also measures its inputs, which the metadata of `meas` does not list)."""
    component = metadata.get("component") or component
    names = [s for s in metadata.get("signals", "").split(",") if s]
    units = metadata.get("units", "").split(",")
    out = {n: units[i] for i, n in enumerate(names) if i < len(units) and units[i]}
    missing = [n for n in signals if n not in out]
    if missing and component:
        try:
            from hilmesh.components import registry

            spec = registry.spec(component)
        except HilmeshError:
            spec = None
        for n in missing:
            if spec is not None and n in {v.name for v in spec.variables}:
                out[n] = spec.variable(n).unit
    for n in missing:
        if n not in out and n in EXTRA_UNITS:
            out[n] = EXTRA_UNITS[n]
        elif n not in out and n.endswith("_clamped"):
            out[n] = "1"  # a model's flag: its state held at a bound (0 or 1)
    return out


def _short(topic: str) -> str:
    """`hil/demo/sim/battery/out` -> `sim.battery.out` (the rig is in the file name)."""
    parts = topic.split("/")
    return ".".join(parts[2:] if len(parts) > 2 and parts[0] == "hil" else parts)


@dataclass
class Table:
    """Every stepped channel of a log on one row per step k: `columns` name -> values, and one
    time `t` per row (k x step; without a step, the first time a channel gives the step)."""

    k: np.ndarray
    t: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str]
    sources: dict[str, np.ndarray]  # channel -> src per row ("" where none)
    step: float | None

    def header(self, name: str) -> str:
        """`name (unit)`; a dimensionless signal says `(1)`; an unknown unit `(unit unknown)`."""
        return f"{name} ({self.units.get(name) or 'unit unknown'})"


def step_table(path: str | Path) -> Table:
    """The stepped channels of a log lined up by k (first message of a step per channel)."""
    log = Log(path)
    infos = {c.topic: c for c in log.channels().values() if not _is_event(c.topic)}
    cols = read_columns(path, list(infos))
    records = log.metadata_dict()
    meta = records.get("hilmesh.rig", {})
    try:
        step = float(meta["step_s"]) if meta.get("step_s") else None
    except ValueError:
        step = None
    stepped = {t: c for t, c in cols.items() if len(c) and (c.k >= 0).any()}
    if not stepped:
        empty = np.zeros(0)
        return Table(empty.astype(np.int64), empty, {}, {}, {}, step)
    ks = np.unique(np.concatenate([c.k[c.k >= 0] for c in stepped.values()]))
    t_all = ks * step if step else np.full(len(ks), np.nan)
    columns: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    sources: dict[str, np.ndarray] = {}
    # The sim host's channels first: without a step, their times are the run's.
    for topic in sorted(stepped, key=lambda t: (_short(t).split(".")[0] != "sim", t)):
        c = stepped[topic]
        valid = np.flatnonzero(c.k >= 0)
        uk, first = np.unique(c.k[valid], return_index=True)
        rows = np.searchsorted(ks, uk)
        at = valid[first]
        short = _short(topic)
        if not step:
            unset = np.isnan(t_all[rows])
            t_all[rows[unset]] = c.t[at][unset]
        # A channel of a binding without a component of its own (the shadow's state): the
        # binding's.
        binding = records.get(f"hilmesh.binding.{infos[topic].metadata.get('name', '')}", {})
        unit_of = _units(infos[topic].metadata, c.signals, binding.get("component", ""))
        for name in sorted(c.signals):
            y = np.full(len(ks), np.nan)
            y[rows] = c.signals[name][at]
            columns[f"{short}.{name}"] = y
            units[f"{short}.{name}"] = unit_of.get(name, "")
        names = np.array([*c.sources, ""], dtype=object)
        src = np.full(len(ks), "", dtype=object)
        src[rows] = names[c.src[at]]
        sources[short] = src
    columns = dict(sorted(columns.items()))
    return Table(ks, t_all, columns, units, dict(sorted(sources.items())), step)


def export_wide_csv(path: str | Path, target: str | Path) -> int:
    """One row per step k: `k, t (s), <channel>.<signal> (unit), ..., <channel>.src`."""
    table = step_table(path)
    names = list(table.columns)
    with open(target, "w", newline="") as f:
        w = csv.writer(f)
        head = ["k", "t (s)", *(table.header(n) for n in names)]
        w.writerow(head + [f"{s}.src" for s in table.sources])
        values = [table.columns[n].tolist() for n in names]
        srcs = [v.tolist() for v in table.sources.values()]
        times = table.t.tolist()
        for i, k in enumerate(table.k.tolist()):
            row: list[Any] = [k, _num(times[i]), *(_num(v[i]) for v in values)]
            row += [s[i] for s in srcs]
            w.writerow(row)
    return len(table.k)


def _mat_name(text: str) -> str:
    """A MATLAB identifier: letters, digits and _, starting with a letter, at most 63 chars."""
    name = "".join(ch if ch.isalnum() else "_" for ch in text)
    if not name or not name[0].isalpha():
        name = "x_" + name
    return name[:63]


def export_mat(path: str | Path, target: str | Path) -> int:
    """A MATLAB file (scipy.io.savemat): one struct per stepped channel (k, t and each signal
    as column vectors, src as a cell array), `units` per channel, `rig` metadata, `events`."""
    from scipy.io import savemat

    log = Log(path)
    infos = {c.topic: c for c in log.channels().values()}
    topics = list(infos)
    events = [t for t in topics if _is_event(t)]
    cols = read_columns(path, topics, payloads=events)
    out: dict[str, Any] = {}
    units: dict[str, Any] = {}
    for topic, c in sorted(cols.items()):
        if topic in events:
            continue
        name = _mat_name(_short(topic))
        src = np.array([*c.sources, ""], dtype=object)[c.src]
        body: dict[str, Any] = {
            "k": c.k.astype(np.float64).reshape(-1, 1),
            "t": c.t.reshape(-1, 1),
            "src": src.reshape(-1, 1),
            "log_time_ns": c.log_time.astype(np.float64).reshape(-1, 1),
        }
        unit_of = _units(infos[topic].metadata, c.signals)
        for sig, y in c.signals.items():
            body[_mat_name(sig)] = y.reshape(-1, 1)
        out[name] = body
        units[name] = {_mat_name(s): unit_of.get(s, "") for s in c.signals} | {"t": "s"}
    lines = []
    for topic in events:
        for payload in cols[topic].payloads or []:
            body = decode_payload(payload)
            if isinstance(body, dict):
                lines.append(json.dumps(_jsonable(body), sort_keys=True))
    out["units"] = units
    out["events"] = np.array(lines, dtype=object).reshape(-1, 1)
    out["rig"] = {_mat_name(k): v for k, v in log.metadata_dict().get("hilmesh.rig", {}).items()}
    savemat(str(target), out, long_field_names=True, do_compression=True, oned_as="column")
    return len(out) - 3
