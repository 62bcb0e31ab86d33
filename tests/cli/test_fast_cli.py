"""The CLI acts fast because it imports little: `hilmesh --help` and `--version` import none of
the heavy dependencies, and a `ctl` verb only Zenoh and the codec (no units, no models). The
times themselves are measured by `python -m bench.cli`."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hilmesh.cli import SUMMARIES, build_parser
from tests.conftest import REPO
from tests.coordinator.rigs import battery_rig

HEAVY = ("zenoh", "numpy", "scipy", "pint", "matplotlib", "pybamm", "cryptography", "mcap")
PROBE = """\
import json, sys
from hilmesh.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "modules": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def _imports(*argv: str) -> tuple[int, set[str]]:
    res = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=str(REPO),
    )
    row = json.loads(res.stdout.strip().splitlines()[-1])
    return row["code"], set(row["modules"])


@pytest.mark.parametrize("argv", [("--help",), ("--version",), ("ctl", "--help"), ()])
def test_help_and_version_import_nothing_heavy(argv: tuple[str, ...]) -> None:
    code, modules = _imports(*argv)
    assert code in (0, 2)
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))


def test_a_ctl_verb_imports_zenoh_but_no_units_or_models(router: str, tmp_path: Path) -> None:
    rig = battery_rig(tmp_path, router, name="fast")
    code, modules = _imports("ctl", str(rig), "status", "--timeout", "0.5")
    assert code == 2  # no coordinator on this router
    assert "zenoh" in modules
    assert not modules & {"numpy", "scipy", "pint", "matplotlib", "pybamm", "cryptography"}


def test_the_summary_of_each_command_is_its_own_help() -> None:
    """`hilmesh --help` lists the commands without importing them: its lines must stay theirs."""
    parser = build_parser()
    [sub] = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert helps == {name.replace("_", "-"): text for name, text in SUMMARIES.items()}
