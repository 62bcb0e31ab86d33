"""The shipped station-return scenario: `hilmesh test battery-station-return.toml` kills the
cycler's station, starts it again (the `start` verb: the runner restarts the process it
launched, as `hilmesh up --only station:cycler` does), resets and puts the binding on line, and
every check passes on the recording: the fault, the binding back on the hardware, bumpless."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.scenario.runs import SCEN, hilmesh_test


def _test(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return hilmesh_test(*args, timeout=timeout)


@pytest.mark.slow
@pytest.mark.alone  # real time at 10 ms: "every step on the hardware" once back
@pytest.mark.timeout(400)
def test_kill_start_reset_online_brings_the_binding_back(tmp_path: Path) -> None:
    r = _test(str(SCEN / "battery-station-return.toml"), "--out", str(tmp_path), "--no-report")
    out = r.stdout
    assert r.returncode == 0, out + r.stderr[-3000:]
    assert "station-cycler (station:cycler) ended with signal SIGKILL" in r.stderr
    assert re.search(r"PASS  step 5: online battery: event online battery within 2 s", out)
    assert re.search(r"PASS  step 5: online battery: bumpless battery V <= 2x", out)
    assert re.search(
        r"PASS  step 6: mark \(on the hardware again\): every step on the hardware: "
        r"battery \d+ of \d+ steps \(100.0%\)",
        out,
    )
    assert "battery-station-return: PASSED, 0 of 13 checks failed" in out
    logs = {p.name for p in (tmp_path / "logs").iterdir()}
    assert "battery-station-cycler-again.log" in logs, logs  # the second process, its own log
