"""A newcomer's first hour, from the wheel: build it, install it away from the source tree, run
what the README shows.

The tests elsewhere import `hilmesh` from the source tree, where every data file sits next to
its module whether or not the wheel carries it. Here the wheel is built offline from a copy of
the sources (`pip wheel --no-build-isolation`, with the build backend the dev extra installs),
installed with `pip install --no-deps --target` into a folder of its own, and every child runs
with that folder as its only `PYTHONPATH` and a working directory outside the source tree, so
that only the installed package can answer. The dependencies are the environment's own.

- the wheel carries every non-Python file under hilmesh/ (ratings, presets, cycles, profiles,
  CAN maps and DBC files);
- `hilmesh rig check` passes on every shipped rig (deploy/ copied beside the install);
- `hilmesh instrument-sim --can socketcand` gets to its ready line and serves frames;
- `hilmesh up` runs every shipped rig with its simulator for a few steps (slow).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from tests.conftest import Spawner

pytestmark = pytest.mark.xdist_group("wheel")  # one worker builds the wheel, once
REPO = Path(__file__).resolve().parent.parent
RIGS = sorted(p.stem for p in (REPO / "deploy" / "rigs").glob("*.toml"))
UP_STEPS = 50


@dataclass
class Installed:
    root: Path  # the working directory of every child: the install and deploy/, no sources
    site: Path  # where the wheel went
    wheel: Path

    @property
    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        return {**env, "PYTHONPATH": str(self.site), "PYTHONUNBUFFERED": "1"}

    def run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, *args],
            cwd=self.root,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
        )


def _pip(*args: str, cwd: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pip", *args, "--no-index", "--disable-pip-version-check", "-q"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"pip {' '.join(args)}:\n{done.stdout}\n{done.stderr}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    top = tmp_path_factory.mktemp("newcomer")
    src = top / "src"  # a copy: the build leaves build/ and *.egg-info behind where it runs
    junk = shutil.ignore_patterns("__pycache__", "*.pyc", "build", "*.egg-info")
    shutil.copytree(REPO / "hilmesh", src / "hilmesh", ignore=junk)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    _pip("wheel", "--no-deps", "--no-build-isolation", ".", "-w", str(top / "dist"), cwd=src)
    (wheel,) = (top / "dist").glob("hilmesh-*.whl")
    root = top / "home"
    _pip("install", "--no-deps", "--target", str(root / "site"), str(wheel), cwd=top)
    shutil.copytree(REPO / "deploy", root / "deploy")
    here = Installed(root, root / "site", wheel)
    found = here.run("-c", "import hilmesh; print(hilmesh.__file__)", timeout=60)
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()).is_relative_to(here.site), found.stdout
    return here


def test_the_wheel_carries_every_data_file_of_the_package(installed: Installed) -> None:
    package = REPO / "hilmesh"
    data = {
        p.relative_to(REPO).as_posix()
        for p in package.rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    }
    assert any(name.endswith(".dbc") for name in data)  # the audit sees the CAN databases
    with zipfile.ZipFile(installed.wheel) as whl:
        carried = set(whl.namelist())
    assert sorted(data - carried) == []


def test_every_shipped_rig_checks_from_the_install(installed: Installed) -> None:
    rigs = [f"deploy/rigs/{name}.toml" for name in RIGS]
    done = installed.run("-m", "hilmesh", "rig", "check", *rigs)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count(": ok") == len(RIGS), done.stdout


@pytest.mark.timeout(120)
def test_the_can_inverter_simulator_serves_from_the_install(
    installed: Installed, spawn: Spawner
) -> None:
    sim = spawn(
        [sys.executable, "-m", "hilmesh", "instrument-sim", "--model", "motor", "--rating",
         "induction-35kw", "--can", "socketcand"],
        cwd=installed.root, env=installed.env,
    )  # fmt: skip
    line = sim.wait_line(r"^hilmesh instrument-sim: tcp 127\.0\.0\.1:\d+ ", timeout=60)
    port = int(line.split()[3].rsplit(":", 1)[1])
    bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)
    try:
        frame = bus.recv(timeout=10)  # the inverter's status frames, at their cycle
    finally:
        bus.shutdown()
    assert frame is not None and not frame.is_error_frame
    sim.terminate()
    assert sim.wait(30) == 0, sim.stderr_text()


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("name", RIGS)
def test_every_shipped_rig_comes_up_from_the_install(
    installed: Installed, spawn: Spawner, name: str
) -> None:
    """`hilmesh up deploy/rigs/NAME.toml` as shipped: its simulators, its drivers, a few steps."""
    proc = spawn(
        [sys.executable, "-m", "hilmesh", "up", f"deploy/rigs/{name}.toml", "--router",
         "tcp/127.0.0.1:0", "--steps", str(UP_STEPS), "--out", str(installed.root / "out" / name)],
        cwd=installed.root, env=installed.env,
    )  # fmt: skip
    assert proc.wait(timeout=200) == 0, proc.stderr_text()
