"""Assertions on a run's recording: the scenario's checks (`hilmesh.scenario.file` lists the
forms) over the whole run or after a marker, events by kind, and a signal's samples by step."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


class RunRecord:
    def __init__(self, path: str | Path) -> None:
        from hilmesh.scenario.recording import load_recording

        self.path = Path(path)
        self.rec = load_recording(self.path)

    def check(self, text: str, after: str | None = None) -> Any:
        """The verdict (`hilmesh.scenario.checks.Verdict`) of one check over the run, or from
        the marker `after` to the next marker."""
        from hilmesh.scenario.checks import parse_check

        start = self._marker(after) if after is not None else None
        end = None
        if start is not None:
            later = [e for e in self.markers() if (e.get("wall") or 0) > (start.get("wall") or 0)]
            end = later[0] if later else None
        win = self.rec.window(start, end)
        bound = sorted(
            {k.split("/")[1] for k in self.rec.cols if k.startswith("sim/") and "/out" in k}
        )
        from hilmesh.scenario.checks import judge

        return judge(parse_check(text), self.rec, win, bound)

    def assert_check(self, text: str, after: str | None = None) -> Any:
        """AssertionError with the verdict's line (what was measured, its bound) unless it
        passes."""
        v = self.check(text, after)
        if not v.passed:
            raise AssertionError(f"{v.line()}\n  recording: {self.path}")
        return v

    def _marker(self, text: str) -> dict[str, Any]:
        for m in self.markers():
            if m.get("text") == text:
                return m
        known = ", ".join(repr(m.get("text")) for m in self.markers()) or "none"
        raise AssertionError(f"no marker {text!r} in {self.path} (markers: {known})")

    def markers(self) -> list[dict[str, Any]]:
        return [e for e in self.rec.events if e.get("kind") == "marker"]

    def events(self, kind: str | None = None, binding: str | None = None) -> list[dict[str, Any]]:
        """The run's events (of a kind, of a binding), in order."""
        return [
            e
            for e in self.rec.events
            if (kind is None or e.get("kind") == kind)
            and (binding is None or e.get("binding") == binding)
        ]

    def signal(self, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """(steps, values) of `KEY.NAME` (`sim/battery/out.V`, `sim/battery/error.V`)."""
        key, _, name = signal.rpartition(".")
        return self.rec.series(key, name)
