"""A scenario judged on a recording: one verdict per check, plus what the run itself said
(a step that never ran, a condition that timed out), and JUnit XML for CI."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from hilmesh.scenario.checks import Check, Verdict, judge
from hilmesh.scenario.file import Scenario
from hilmesh.scenario.recording import Recording


@dataclass
class Outcome:
    scenario: Scenario
    verdicts: list[Verdict] = field(default_factory=list)
    recording: Path | None = None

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
    """Every check of the scenario on its window of the recording."""
    out = [judge(c, rec, rec.window(None, None), bindings) for c in checks.get("", [])]
    steps = list(scenario.steps)
    for i, s in enumerate(steps):
        start = rec.marker(s.label)
        if start is None:
            out.append(Verdict(s.label, False, "no marker of the step in the recording", "-"))
            continue
        after = next((m for t in steps[i + 1 :] if (m := rec.marker(t.label))), None)
        win = rec.window(start, after)
        out += [
            Verdict(f"{s.label}: {v.check}", v.passed, v.measured, v.bound)
            for v in (judge(c, rec, win, bindings) for c in checks.get(s.label, []))
        ]
    return out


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
            ET.SubElement(case, "system-out").text = f"{v.measured} (bound {v.bound})"
            if not v.passed and not o.scenario.expect_fail:
                ET.SubElement(case, "failure", message=f"{v.measured} (bound {v.bound})")
        if o.scenario.expect_fail and not o.failed:
            case = ET.SubElement(suite, "testcase", classname=o.scenario.name, name="expect fail")
            ET.SubElement(case, "failure", message="expected a failing verdict, every check passed")
            suite.set("failures", "1")
        if o.recording is not None:
            ET.SubElement(suite, "properties").append(
                ET.Element("property", name="recording", value=str(o.recording))
            )
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
