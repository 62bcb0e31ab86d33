"""The pytest plugin as a lab uses it: the shipped example file run by pytest in a subprocess
(real rigs brought up and down), one test passing and one failing, each with its recording and
report attached; and the plugin costing nothing where it is not used."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "deploy" / "examples" / "test_battery_hil.py"


@pytest.mark.alone  # real-time rigs: "bumpless", "no fault" on a 20 ms wall-clock step
@pytest.mark.timeout(400)
def test_example_file_one_passes_one_fails_with_recordings_attached(tmp_path: Path) -> None:
    junit = tmp_path / "j.xml"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            str(EXAMPLE),
            "-p",
            "hilmesh.testing.plugin",
            "-o",
            "addopts=",
            "-p",
            "no:cacheprovider",
            "-q",
            f"--junitxml={junit}",
            f"--basetemp={tmp_path / 'base'}",
        ],
        capture_output=True,
        text=True,
        timeout=380,
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert "1 failed, 1 passed" in r.stdout, r.stdout[-4000:] + r.stderr[-2000:]
    assert r.returncode == 1
    assert 'FAIL  sim/battery/out.V < "300 V": false at' in r.stdout  # the verdict, said
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    ok = cases["test_switch_to_the_model_is_bumpless"]
    bad = cases["test_pack_voltage_below_300_V_fails_on_purpose"]
    assert ok.find("failure") is None and bad.find("failure") is not None
    for case in (ok, bad):
        props = {p.get("name"): p.get("value") or "" for p in case.iter("property")}
        rec, html = Path(props["hilmesh_recording"]), Path(props["hilmesh_report"])
        assert rec.suffix == ".mcap" and rec.exists() and html.exists()
        assert "<h2>Verdicts</h2>" in html.read_text(encoding="utf-8")
        # Brought down in order after a failing test too: the recorder finished its file.
        up_log = (rec.parent / "logs" / "up-battery-scenario.log").read_text()
        assert "hilmesh record: stopped cleanly" in up_log, up_log[-2000:]


def test_the_plugin_imports_nothing_of_hilmesh_until_used() -> None:
    code = (
        "import sys, hilmesh.testing.plugin as p\n"
        "mods = sorted(m for m in sys.modules if m.startswith('hilmesh'))\n"
        "print(mods)\n"
        "assert mods == ['hilmesh', 'hilmesh.testing', 'hilmesh.testing.plugin'], mods\n"
        "assert 'zenoh' not in sys.modules and 'matplotlib' not in sys.modules\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_plugin_is_a_pytest11_entry_point() -> None:
    import tomllib

    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    assert eps["pytest11"] == {"hilmesh.testing.plugin": "hilmesh.testing.plugin"}
