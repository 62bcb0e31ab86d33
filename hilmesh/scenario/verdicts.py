"""A scenario judged on a recording: one verdict per check, plus what the run itself said
(a step that never ran, a condition that timed out), and JUnit XML for CI.

The verdicts are kept beside the recording (`RUN.verdicts.json`: one entry per scenario run on
it), so `hilmesh report RUN.mcap` shows them later without judging again."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.scenario.checks import Check, Verdict, judge
from hilmesh.scenario.file import Scenario
from hilmesh.scenario.recording import Recording


@dataclass
class Outcome:
    scenario: Scenario
    verdicts: list[Verdict] = field(default_factory=list)
    recording: Path | None = None
    report: Path | None = None

    @property
    def failed(self) -> bool:
        return any(not v.passed for v in self.verdicts)

    @property
    def as_expected(self) -> bool:
        """Passed, or failed where the scenario says it must (`expect = "fail"`)."""
        return self.failed == self.scenario.expect_fail


def judge_all(
    scenario: Scenario,
    checks: dict[str, list[Check]],
    rec: Recording,
    bindings: list[str],
) -> list[Verdict]:
    """Every check of the scenario on its window of the recording: the whole run, or, when the
    recording holds it among others on one rig (its `scenario NAME` marker), its own part."""
    from hilmesh.scenario.runner import start_marker

    own = rec.marker(start_marker(scenario))
    prefix = f"{scenario.name}: " if own is not None else ""
    end = _next_scenario(rec, own) if own is not None else None
    out = [judge(c, rec, rec.window(own, end), bindings) for c in checks.get("", [])]
    steps = list(scenario.steps)
    for i, s in enumerate(steps):
        start = rec.marker(prefix + s.label)
        if start is None:
            out.append(Verdict(s.label, False, "no marker of the step in the recording", "-"))
            continue
        after = next((m for t in steps[i + 1 :] if (m := rec.marker(prefix + t.label))), end)
        win = rec.window(start, after)
        out += [
            Verdict(f"{s.label}: {v.check}", v.passed, v.measured, v.bound)
            for v in (judge(c, rec, win, bindings) for c in checks.get(s.label, []))
        ]
    return out


def _next_scenario(rec: Recording, own: dict[str, Any]) -> dict[str, Any] | None:
    """The start marker of the scenario after `own` on the same rig (None: it ran to the end)."""
    wall = own.get("wall") or 0.0
    for ev in rec.events:
        text = ev.get("text")
        later = (ev.get("wall") or 0.0) > wall
        if ev.get("kind") == "marker" and later and str(text).startswith("scenario "):
            return ev
    return None


def verdicts_path(recording: Path) -> Path:
    """Where the verdicts of the scenarios run on a recording are kept: beside it."""
    return recording.with_name(recording.stem + ".verdicts.json")


def save_verdicts(outcomes: list[Outcome]) -> list[Path]:
    """Write each recording's outcomes beside it; the files written."""
    by_file: dict[Path, list[Outcome]] = {}
    for o in outcomes:
        if o.recording is not None and o.recording.exists():
            by_file.setdefault(o.recording, []).append(o)
    for rec, group in by_file.items():
        data = [
            {
                "scenario": o.scenario.name,
                "file": str(o.scenario.path),
                "expect": "fail" if o.scenario.expect_fail else "pass",
                "failed": o.failed,
                "as_expected": o.as_expected,
                "verdicts": [
                    {**asdict(v), "passed": bool(v.passed)} for v in o.verdicts
                ],  # (a numpy bool from a comparison is no JSON)
            }
            for o in group
        ]
        verdicts_path(rec).write_text(json.dumps(data, indent=1), encoding="utf-8")
    return [verdicts_path(r) for r in by_file]


def load_verdicts(recording: Path) -> list[dict[str, Any]]:
    """The outcomes kept beside a recording ([] when none were kept, or unreadable)."""
    try:
        data = json.loads(verdicts_path(recording).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return [d for d in data if isinstance(d, dict)] if isinstance(data, list) else []


def junit(outcomes: list[Outcome], path: Path) -> None:
    """One testsuite per scenario, one testcase per verdict; an expected failure is no failure."""
    root = ET.Element("testsuites", name="hilmesh test")
    for o in outcomes:
        failures = sum(1 for v in o.verdicts if not v.passed and not o.scenario.expect_fail)
        suite = ET.SubElement(
            root,
            "testsuite",
            name=o.scenario.name,
            tests=str(len(o.verdicts)),
            failures=str(failures),
            file=str(o.scenario.path),
        )
        for v in o.verdicts:
            case = ET.SubElement(suite, "testcase", classname=o.scenario.name, name=v.check)
            if o.report is not None:
                props = ET.SubElement(case, "properties")
                ET.SubElement(props, "property", name="report", value=str(o.report))
            out = f"{v.measured} (bound {v.bound})"
            if o.report is not None:
                out += f"\nreport: {o.report}"
            ET.SubElement(case, "system-out").text = out
            if not v.passed and not o.scenario.expect_fail:
                ET.SubElement(case, "failure", message=f"{v.measured} (bound {v.bound})")
        if o.scenario.expect_fail and not o.failed:
            case = ET.SubElement(suite, "testcase", classname=o.scenario.name, name="expect fail")
            ET.SubElement(case, "failure", message="expected a failing verdict, every check passed")
            suite.set("failures", "1")
        if o.recording is not None:
            props = ET.Element("properties")
            props.append(ET.Element("property", name="recording", value=str(o.recording)))
            if o.report is not None:
                props.append(ET.Element("property", name="report", value=str(o.report)))
            suite.insert(0, props)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
