"""`hilmesh rig check`: every static problem of a rig file at once, one line each, no network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hilmesh.cli.rig import check_file

REPO = Path(__file__).resolve().parents[2]

BAD = """\
[rig]
name = "bad rig"
step = "10 kg"
cycle = "us07"
vehicle = "insite"
colour = "red"

[mesh]
connect = ["tcp/127.0.0.1:notaport"]

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680"
limits = { I = ["-100 A", "150 V"], X = ["0 V", "1 V"] }

[stations.dyno]
component = "motr"
driver = "sim://motor"

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack31"
station = "cycler"
initial = { soc = 0.5 }
"""


@pytest.mark.parametrize("rig", sorted((REPO / "deploy" / "rigs").glob("*.toml")), ids=str)
def test_shipped_rigs_are_clean(rig: Path) -> None:
    assert check_file(rig) == []


def test_every_problem_is_reported_once(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BAD)
    problems = check_file(path)
    assert len(problems) == len(set(problems))
    assert all(p.startswith(f"{path}: ") for p in problems), problems
    text = "\n".join(problems)
    for entry in (
        "rig.colour",
        "rig.name",
        "rig.step",
        "rig.vehicle",
        "rig.cycle",
        "mesh:",
        "unknown signal 'X'",
        "stations.cycler.limits.I: '150 V'",
        "stations.dyno.component",
        "bindings.battery.prototype",
        "unknown state 'soc'",
    ):
        assert entry in text, f"{entry} missing from:\n{text}"


def test_a_driver_that_cannot_be_built_is_a_problem(tmp_path: Path) -> None:
    path = tmp_path / "drv.toml"
    path.write_text(
        '[rig]\nname = "d"\n[stations.cycler]\ncomponent = "battery"\n'
        'driver = "nosuch://x"\nrating = "odyssey-pc680"\n'
    )
    (problem,) = check_file(path)
    assert problem.startswith(f"{path}: stations.cycler") and "nosuch" in problem


def test_cli_exit_codes(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD)
    good = REPO / "deploy" / "rigs" / "battery.toml"
    run = [sys.executable, "-m", "hilmesh", "rig", "check"]
    ok = subprocess.run([*run, str(good)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and ok.stdout.strip().endswith(": ok")
    res = subprocess.run([*run, str(bad), str(good)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == len(check_file(bad)) and "Traceback" not in res.stderr
    missing = subprocess.run([*run, str(tmp_path / "none.toml")], capture_output=True, text=True)
    assert missing.returncode == 2 and "cannot read rig file" in missing.stderr


def test_a_placeholder_needs_its_simulator(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text(
        '[rig]\nname = "p"\n[stations.dyno]\ncomponent = "engine"\n'
        'driver = "ak+tcp://127.0.0.1:{port}?component=engine&spacing=0"\n'
        'rating = "ford-4p0l-120kw"\n'
    )
    (problem,) = check_file(path)
    assert "stations.dyno.driver" in problem and "{port} needs a simulator" in problem
    text = path.read_text().replace(
        'rating = "ford-4p0l-120kw"\n',
        'rating = "ford-4p0l-120kw"\nsimulator = ["--model", "engine", "--tcp", "0"]\n',
    )
    path.write_text(text)
    assert check_file(path) == []
