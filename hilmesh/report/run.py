"""What a report shows of a run, gathered from its recording (and the verdicts kept beside it).

Reads the MCAP once through the scenario's recording reader (signals by step, events, markers)
and once through `hilmesh analyze`; a part the recording lacks (no hardware steps to compare, an
unreadable metadata record) becomes a note on the page, never an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError


@dataclass
class RunData:
    path: Path
    rig: str
    dt: float
    meta: dict[str, dict[str, str]]
    attachments: list[str]
    events: list[dict[str, Any]]
    results: list[Any] = field(default_factory=list)  # hilmesh.record.analysis.BindingResult
    analysis_note: str = ""
    outcomes: list[dict[str, Any]] = field(default_factory=list)  # the kept verdicts
    bindings: list[str] = field(default_factory=list)
    spans: dict[str, list[Any]] = field(default_factory=dict)  # binding -> modes.Span

    @property
    def t0_wall(self) -> float:
        """The run's start (wall, s): its run_start event, else its first event."""
        for ev in self.events:
            if ev.get("kind") == "run_start" and isinstance(ev.get("wall"), int | float):
                return float(ev["wall"])
        walls = [float(e["wall"]) for e in self.events if isinstance(e.get("wall"), int | float)]
        return min(walls) if walls else 0.0

    def markers(self) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("kind") == "marker"]

    def sim_time(self, ev: dict[str, Any]) -> float | None:
        """The sim time of an event with a step (k * dt)."""
        k = ev.get("k")
        return float(k) * self.dt if isinstance(k, int) and self.dt else None


def load_run(path: str | Path) -> RunData:
    """Everything a report shows of the recording at `path`."""
    from hilmesh.record.modes import binding_spans
    from hilmesh.record.reader import open_log
    from hilmesh.scenario.recording import load_recording
    from hilmesh.scenario.verdicts import load_verdicts

    p = Path(path)
    if not p.is_file():
        raise HilmeshError(f"{p}: no such file")
    log = open_log(p)
    rec = load_recording(p)
    run = RunData(
        path=p,
        rig=rec.rig,
        dt=rec.dt,
        meta=log.metadata_dict(),
        attachments=[a.name for a in log.attachments()],
        events=rec.events,
        outcomes=load_verdicts(p),
    )
    run.bindings = sorted(
        {k.split("/")[1] for k in rec.cols if k.startswith("sim/") and k.endswith("/out")}
    )
    run.spans = {b: binding_spans(p, b) for b in run.bindings}
    _analysis(run)
    return run


def _analysis(run: RunData) -> None:
    from hilmesh.record.analysis import analyze

    try:
        run.results = analyze(run.path)
    except HilmeshError as exc:
        run.analysis_note = f"no comparison: {exc}"


def json_field(record: dict[str, str], key: str) -> Any:
    """A metadata field that holds JSON (None when absent or not JSON)."""
    try:
        return json.loads(record[key])
    except (KeyError, ValueError, TypeError):
        return None
