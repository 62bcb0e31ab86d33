"""`hilmesh similarity RIG [BINDING]` and `hilmesh scale RIG [BINDING]`: the rig's run, not the
kind's defaults (step, vehicle, cycle, start, duration, prototype, hardware, limits, state)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
BATTERY = str(REPO / "deploy" / "rigs" / "battery.toml")
FUELCELL = str(REPO / "deploy" / "rigs" / "fuelcell.toml")

MOTOR = """\
[rig]
name = "motor-seg"
step = "20 ms"
cycle = "us06"
vehicle = "prius"
start = "30 s"
duration = "4 s"

[stations.dyno]
component = "motor"
driver = "sim://motor?rating=induction-35kw"
rating = "induction-35kw"

[bindings.motor]
component = "motor"
prototype = "prius-pm-30kw"
station = "dyno"
"""


def _hilmesh(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hilmesh", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )


def _json(*args: str) -> dict[str, Any]:
    res = _hilmesh(*args, "--json")
    assert res.returncode == 0, res.stderr
    out: dict[str, Any] = json.loads(res.stdout)
    return out


def test_similarity_of_a_rig_predicts_the_rig_run() -> None:
    rig = _json("similarity", BATTERY, "--no-sensitivity")
    assert (rig["vehicle"], rig["cycle"]) == ("insight", "us06")
    assert rig["dt"] == pytest.approx(0.01) and rig["duration"] == pytest.approx(20.0)
    assert (rig["prototype"], rig["hardware"]) == ("deka-6tagm-pack30", "odyssey-pc680")
    assert rig["rig"]["binding"] == "battery" and rig["rig"]["station"] == "cycler"
    assert rig["rig"]["limits"] == {"I": [-100.0, 150.0], "V": [7.2, 14.7]}
    assert rig["rig"]["initial"]["SOC"] == 0.43
    by_hand = _json(
        "similarity",
        "deka-6tagm-pack30",
        "odyssey-pc680",
        "--vehicle=insight",
        "--cycle=us06",
        "--dt=0.01",
        "--duration=20",
        "--initial=SOC=0.43",
        "--limit=I=-100 A,150 A",
        "--limit=V=7.2 V,14.7 V",
        "--no-sensitivity",
    )
    for key in ("bias", "rms", "max", "drift", "clamped"):
        assert rig[key] == pytest.approx(by_hand[key], rel=1e-12, abs=1e-15), key
    defaults = _json("similarity", "deka-6tagm-pack30", "odyssey-pc680", "--no-sensitivity")
    assert defaults["dt"] == 0.05 and defaults["duration"] == 600.0  # the whole US06, not 20 s
    # The binding named, and an option over the rig's value.
    named = _json("similarity", BATTERY, "battery", "--dt=0.02", "--no-sensitivity")
    assert named["dt"] == 0.02 and named["rig"]["step_s"] == 0.02


def _column(path: Path, name: str) -> list[float]:
    with open(path, newline="") as f:
        return [float(row[name]) for row in csv.DictReader(f)]


def test_similarity_starts_where_the_rig_starts(tmp_path: Path) -> None:
    rig = tmp_path / "motor-seg.toml"
    rig.write_text(MOTOR)
    seg = _json("similarity", str(rig), "--no-sensitivity", "--csv", str(tmp_path / "seg.csv"))
    assert seg["dt"] == pytest.approx(0.02) and seg["duration"] == pytest.approx(4.0)
    assert seg["rig"]["start_s"] == pytest.approx(30.0)
    whole = _json(
        "similarity",
        "prius-pm-30kw",
        "induction-35kw",
        "--vehicle=prius",
        "--dt=0.02",
        "--duration=34",
        "--no-sensitivity",
        "--csv",
        str(tmp_path / "whole.csv"),
    )
    assert whole["duration"] == pytest.approx(34.0)
    a, b = _column(tmp_path / "seg.csv", "Omega_P"), _column(tmp_path / "whole.csv", "Omega_P")
    assert len(a) == 200 and max(a) > 10.0  # the car moves 30 s into US06
    assert a == pytest.approx(b[1500:1700], rel=1e-9, abs=1e-9)  # the shaft speed from 30 s on


def test_scale_of_a_rig_binding() -> None:
    fc = _json("scale", FUELCELL, "fuelcell")
    assert fc["rig"] == {
        "path": FUELCELL,
        "name": "fuelcell",
        "binding": "fuelcell",
        "station": "fcbench",
        "time_scaling": True,
    }
    del fc["rig"]
    assert fc == _json("scale", "fuelcell", "--prototype=anl-pem-50kw", "--hardware=bench-pem-5kw")
    battery = _json("scale", BATTERY)  # its only binding; the rig keeps real time
    del battery["rig"]
    assert battery == _json(
        "scale",
        "battery",
        "--prototype=deka-6tagm-pack30",
        "--hardware=odyssey-pc680",
        "--real-time",
    )
    text = _hilmesh("scale", FUELCELL)
    assert text.returncode == 0 and text.stdout.startswith("from rig fuelcell")
    assert "fuelcell: prototype anl-pem-50kw (P), hardware bench-pem-5kw (H)" in text.stdout


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("scale", FUELCELL, "fuelcel"), "did you mean 'fuelcell'"),
        (("scale", "battery"), "--prototype: required"),
        (("scale", "battery", "battery", "--prototype=x", "--hardware=y"), "follows a rig file"),
        (("similarity", "deka-6tagm-pack30"), "RIG [BINDING]"),
        (("similarity", FUELCELL, "nope"), "no binding 'nope'"),
    ],
)
def test_rig_forms_fail_in_one_line(args: tuple[str, ...], words: str) -> None:
    res = _hilmesh(*args)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and words in lines[0], res.stderr
