"""The shipped sensor-fault scenario as a user runs it (`hilmesh test`: a real rig, the SCPI
instrument simulator on a pty, the MCAP read back), and scenario steps that name a station or
a tunable the rig does not have, refused in one line before anything starts."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.scenario.runs import ROOT, SCEN, hilmesh_test


def _test(*args: str, timeout: float = 200) -> subprocess.CompletedProcess[str]:
    return hilmesh_test(*args, timeout=timeout)


@pytest.mark.alone  # a real-time rig: the fall-back is bounded in ms
@pytest.mark.timeout(300)
def test_sensor_fault_is_caught_by_the_limits_and_the_binding_falls_back(tmp_path: Path) -> None:
    r = _test(str(SCEN / "battery-sensor-fault.toml"), "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "battery-sensor-fault: PASSED, 0 of 12 checks failed" in r.stdout
    assert re.search(r"PASS  step 2: inject cycler offset .*event fault battery within", r.stdout)
    assert re.search(r"PASS  step 2: .*bumpless battery V <= 1.5x: jump [\d.]+x", r.stdout)
    assert re.search(r"PASS  step 3: clear cycler offset .*event fault_cleared", r.stdout)


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'rig = "{ROOT / "deploy" / "rigs" / "battery.toml"}"\n{body}', encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("do", "said"),
    [
        ("inject nobody offset", "unknown station 'nobody' (stations: cycler)"),
        ("inject cycler", "inject needs a station and a fault"),
        ("inject cycler offset value", "a fault parameter is PARAM=VALUE, got 'value'"),
        ("inject cycler offset 'value=2 V' for=2kg", "cannot read '2kg' as a quantity in s"),
        ("clear cycler offset drift", "clear takes a station and, optionally, a fault"),
        ("set battery.T_b '1 s'", "'battery.T_b' is not tunable (tunables: none)"),
        ("inject cycler offset 'value=2 V", "do: No closing quotation"),
    ],
)
def test_a_bad_station_or_tunable_step_is_one_line(tmp_path: Path, do: str, said: str) -> None:
    body = f'[[step]]\nat = "1 s"\ndo = "{do}"\n'
    r = _test(str(_write(tmp_path, body)), "--out", str(tmp_path), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and said in lines[0], r.stderr
