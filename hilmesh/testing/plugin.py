"""The pytest plugin (entry point `pytest11`): HIL fixtures for a lab's own test files.

    def test_switch(hil_rig):
        rig = hil_rig("deploy/scenarios/battery-slow.toml", duration="4 s")
        rig.wait_for("t >= 1")
        rig.ctl("switch battery model")
        run = rig.finish()
        run.assert_check("event transfer battery within 200 ms")

    def test_scenario(hil_scenario):
        result = hil_scenario("deploy/scenarios/battery-bumpless.toml")
        result.assert_passed()

`hil_rig(FILE, duration=None)` brings a rig up (a real `hilmesh up` child on a router of its own)
and tears it down after the test, pass or fail; `hil_scenario(FILE...)` runs `hilmesh test`.
Each run's recording and report (`hilmesh report`) are attached to the test's report: JUnit
properties `hilmesh_recording` / `hilmesh_report` and a "hilmesh" section. The fixtures are
named `hil_*` so they never shadow a `rig` fixture of the suite that loads the plugin.

Loaded on every pytest run where hilmesh is installed, so this module imports nothing of
hilmesh until a fixture is used.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest


def _attach(request: pytest.FixtureRequest, recording: Path | None) -> None:
    """The recording and its report as the test's properties and a report section."""
    if recording is None:
        return
    from hilmesh.errors import HilmeshError
    from hilmesh.report.page import report_path, write_report

    report = report_path(recording)
    if not report.exists():
        try:
            write_report(recording, report)
        except HilmeshError as exc:
            request.node.add_report_section("teardown", "hilmesh", f"no report: {exc}")
    request.node.user_properties.append(("hilmesh_recording", str(recording)))
    if report.exists():
        request.node.user_properties.append(("hilmesh_report", str(report)))
    request.node.add_report_section(
        "teardown", "hilmesh", f"recording {recording}\nreport {report}"
    )


@pytest.fixture
def hil_rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """A factory: `hil_rig(FILE, duration=None)` -> a started `hilmesh.testing.live.LiveRig`."""
    rigs: list[Any] = []

    def up(rig_file: str | Path, duration: str | float | None = None) -> Any:
        from hilmesh.testing.live import LiveRig

        os.environ.setdefault("HILMESH_RT_PRIORITY_MAX", "10")  # a shared machine's cap
        rig = LiveRig(rig_file, tmp_path / f"rig{len(rigs)}", duration)
        rigs.append(rig)
        return rig.start()

    yield up
    for rig in rigs:
        _attach(request, rig.stop())


@dataclass
class ScenarioResult:
    """What `hilmesh test` said: exit status, its output, verdict lines, the recording."""

    returncode: int
    stdout: str
    stderr: str
    recordings: list[Path] = field(default_factory=list)

    @property
    def verdicts(self) -> list[str]:
        return [ln.strip() for ln in self.stdout.splitlines() if re.match(r"\s+(PASS|FAIL)  ", ln)]

    def assert_passed(self) -> None:
        """AssertionError with the failing verdicts unless every scenario ended as expected."""
        if self.returncode != 0:
            bad = "\n".join(v for v in self.verdicts if v.startswith("FAIL")) or self.stderr[-2000:]
            raise AssertionError(f"hilmesh test exited {self.returncode}:\n{bad}")

    def verdict(self, check: str) -> str:
        """The verdict line of a check (its text as the scenario writes it)."""
        for v in self.verdicts:
            if v[6:].startswith(check) or f": {check}:" in v:
                return v
        raise AssertionError(f"no verdict of {check!r} (verdicts: {self.verdicts})")


@pytest.fixture
def hil_scenario(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """A factory: `hil_scenario(FILE..., timeout=600)` runs `hilmesh test` on them."""
    results: list[ScenarioResult] = []

    def run(*files: str | Path, timeout: float = 600.0) -> ScenarioResult:
        env = dict(os.environ)
        env.setdefault("HILMESH_RT_PRIORITY_MAX", "10")
        out = tmp_path / f"scenario{len(results)}"
        cmd = [sys.executable, "-m", "hilmesh", "test", *map(str, files), "--out", str(out)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        found = [Path(m) for m in re.findall(r"recording (\S+\.mcap)", p.stdout)]
        result = ScenarioResult(p.returncode, p.stdout, p.stderr, list(dict.fromkeys(found)))
        results.append(result)
        return result

    yield run
    for r in results:
        for rec in r.recordings:
            _attach(request, rec)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "hil: a hardware-in-the-loop test (a rig brought up by hilmesh)"
    )
