"""Several scenarios on one rig, and the shipped chapter-5 and station-loss scenarios: `hilmesh
test A B` where B says `fresh = false` runs both on one rig (one router, one recording), kills
the station for B's fall-back, judges each on its own part of the recording, keeps the verdicts
beside it, writes the report and links it from the JUnit XML; `--replay` judges them again."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "deploy" / "scenarios"
PAIR = [str(SCEN / "battery-chapter5.toml"), str(SCEN / "battery-station-loss.toml")]


def _test(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hilmesh", "test", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


@pytest.mark.alone  # real time at 10 ms: "every step on the hardware" before the kill
@pytest.mark.timeout(500)
def test_chapter5_then_station_loss_on_one_rig(tmp_path: Path) -> None:
    junit = tmp_path / "j.xml"
    r = _test(*PAIR, "--out", str(tmp_path), "--junit", str(junit))
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    out = r.stdout
    assert "battery-chapter5, battery-station-loss: bringing up rig battery" in r.stderr
    assert re.search(
        r"PASS  rms battery V <= \"1.063 V\": RMS, bias removed, [\d.]+ V over \d+ hardware steps",
        out,
    )
    assert re.search(r"PASS  bias battery V <= \"2.21 V\": \|bias\| [\d.]+ V", out)
    assert "battery-chapter5: PASSED, 0 of 6 checks failed" in out
    assert re.search(
        r"PASS  step 2: kill cycler: event fault battery within 2 s: fault after [\d.]+ ms", out
    )
    assert re.search(
        r"PASS  step 3: mark \(on the model\): every step on the model: "
        r"battery \d+ of \d+ steps off the hardware \(100.0%\)",
        out,
    )
    assert "battery-station-loss: PASSED, 0 of 8 checks failed" in out
    assert "station-cycler (station:cycler) ended with signal SIGKILL" in r.stderr
    recs = set(re.findall(r"recording (\S+\.mcap)", out))
    assert len(recs) == 1, recs  # one rig, one recording
    mcap = Path(recs.pop())
    kept = json.loads(mcap.with_name(mcap.stem + ".verdicts.json").read_text())
    assert [k["scenario"] for k in kept] == ["battery-chapter5", "battery-station-loss"]
    html = mcap.with_suffix(".html")
    assert f"battery-station-loss: report {html}" in out and html.exists()
    for case in ET.parse(junit).getroot().iter("testcase"):
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        assert props.get("report") == str(html), case.get("name")
        assert f"report: {html}" in (case.findtext("system-out") or "")

    # Each judged on its own part again, from the recording alone; the kept verdicts stay.
    again = _test("--replay", str(mcap), *PAIR)
    assert again.returncode == 0, again.stdout + again.stderr
    assert (
        "battery-chapter5: PASSED" in again.stdout
        and "battery-station-loss: PASSED" in again.stdout
    )
    assert json.loads(mcap.with_name(mcap.stem + ".verdicts.json").read_text()) == kept


def test_a_scenario_followed_on_its_rig_needs_a_duration(tmp_path: Path) -> None:
    first = tmp_path / "a.toml"
    first.write_text(f'rig = "{SCEN / "battery-slow.toml"}"\n', encoding="utf-8")
    second = tmp_path / "b.toml"
    second.write_text(f'rig = "{SCEN / "battery-slow.toml"}"\nfresh = false\n', encoding="utf-8")
    r = _test(str(first), str(second), "--out", str(tmp_path), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "needs a duration" in r.stderr and r.stderr.count("\n") == 1
    assert not list(tmp_path.glob("*.mcap"))
