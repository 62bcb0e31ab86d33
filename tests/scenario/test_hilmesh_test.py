"""`hilmesh test` as a user runs it: the shipped scenarios on a real rig (real processes, a real
router on a free port, the MCAP read back), `--replay` on that recording, and bad files."""

from __future__ import annotations

import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.scenario.runs import SCEN, hilmesh_test


def _test(*args: str, timeout: float = 150) -> subprocess.CompletedProcess[str]:
    return hilmesh_test(*args, timeout=timeout)


@pytest.mark.alone  # real-time scenarios: "late <= 5 %", "every step on the hardware"
@pytest.mark.timeout(400)
def test_shipped_scenarios_pass_fail_and_replay(tmp_path: Path) -> None:
    junit = tmp_path / "j.xml"
    ok = _test(str(SCEN / "battery-bumpless.toml"), "--out", str(tmp_path), "--junit", str(junit))
    assert ok.returncode == 0, ok.stdout + ok.stderr[-3000:]
    assert "battery-bumpless: PASSED, 0 of 12 checks failed" in ok.stdout
    assert re.search(
        r"PASS  step 2: switch battery model: event transfer battery within", ok.stdout
    )
    assert re.search(r"PASS  .*bumpless battery V <= 1.5x: jump [\d.]+x", ok.stdout)
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "12" and suite.get("failures") == "0"
    mcap = re.search(r"recording (\S+\.mcap)", ok.stdout)
    assert mcap is not None

    again = _test("--replay", mcap[1], str(SCEN / "battery-bumpless.toml"))
    assert again.returncode == 0, again.stdout + again.stderr
    assert "PASSED, 0 of 12 checks failed" in again.stdout

    # The same recording judged by the failing scenario's checks: its markers are not in it.
    other = _test("--replay", mcap[1], str(SCEN / "battery-fails.toml"))
    assert "FAIL  step 1: switch battery model: no marker of the step" in other.stdout

    bad = _test(str(SCEN / "battery-fails.toml"), "--out", str(tmp_path / "f"))
    assert bad.returncode == 0, bad.stdout + bad.stderr[-3000:]  # it fails, as it expects
    assert re.search(
        r"FAIL  step 1: .*out.V < \"300 V\" for \"2 s\": false at \d+ of \d+ steps, max 3\d\d",
        bad.stdout,
    )
    # (a step or so after the marker may still be the hardware's: the switch comes after it)
    assert re.search(
        r"FAIL  step 1: .*every step on the hardware: battery \d of \d+ steps", bad.stdout
    )
    assert "(expected: this scenario must fail)" in bad.stdout


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'rig = "{SCEN / "battery-slow.toml"}"\n{body}', encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("body", "said"),
    [
        (
            '[[step]]\nat = "1 s"\ndo = "switch nobody model"\n',
            "unknown binding 'nobody' (bindings: battery)",
        ),
        ('[[step]]\nat = "1 s"\ndo = "explode battery"\n', "unknown verb 'explode' (verbs: switch"),
        (
            '[[step]]\nwhen = "sim/battery/state.Q < 1"\n',
            "unknown signal 'Q' of sim/battery/state (signals: SOC, V_c)",
        ),
        ('[[step]]\nwhen = "sim/nobody/out.V < 1"\n', "unknown key 'sim/nobody/out' (keys:"),
        ("check = ['sim/battery/state.SOC < \"2 V\"']\n", "different units"),
        ('[[step]]\nat = "1 kg"\n', "step 1"),
        ('[[step]]\nat = "1 s"\nwhen = "sim/battery/state.SOC < 1"\n', "exactly one of at"),
        ('colour = "red"\n', "colour: unknown entry (allowed:"),
        ('check = ["the moon is blue"]\n', "the moon is blue"),
        (
            '[[step]]\nat = "1 s"\ndo = "kill nobody"\n',
            "kill needs one station of the rig (stations: cycler)",
        ),
        (
            '[[step]]\nat = "1 s"\ndo = "start nobody"\n',
            "start needs one station of the rig (stations: cycler)",
        ),
        ('fresh = "no"\n', "fresh: must be true or false"),
        ('duration = "0 s"\n', "duration must be > 0 s"),
        ("check = ['rms nobody V <= \"1 V\"']\n", "unknown binding 'nobody'"),
    ],
)
def test_bad_scenario_is_one_line_before_anything_starts(
    tmp_path: Path, body: str, said: str
) -> None:
    r = _test(str(_write(tmp_path, body)), "--out", str(tmp_path), timeout=30)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and said in lines[0], r.stderr
    assert not list(tmp_path.glob("*.mcap"))


@pytest.mark.timeout(200)
def test_condition_that_never_comes_true_fails_and_keeps_the_recording(tmp_path: Path) -> None:
    p = _write(tmp_path, '[[step]]\nwhen = "sim/battery/state.SOC < 0.01"\ntimeout = "3 s"\n')
    r = _test(str(p), "--out", str(tmp_path))
    assert r.returncode == 1, r.stdout + r.stderr[-3000:]
    assert "never ran: condition 'sim/battery/state.SOC < 0.01' not true within 3 s" in r.stdout
    assert list(tmp_path.glob("*.mcap"))
    assert "stopped cleanly" in r.stderr
