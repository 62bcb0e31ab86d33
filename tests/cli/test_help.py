"""Every command of the operator's tools shows an example in its --help, and the valid values."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from hilmesh.cli import build_parser

MINE = (
    "view",
    "topic",
    "rig",
    "ctl",
    "station-info",
    "log",
    "analyze",
    "characterize",
    "scale",
    "components",
    "groups",
)


def _parsers(
    parser: argparse.ArgumentParser, path: str = ""
) -> list[tuple[str, argparse.ArgumentParser]]:
    out = [(path, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _parsers(sub, f"{path} {name}".strip())
    return out


@pytest.mark.parametrize("command", MINE)
def test_every_help_has_an_example(command: str) -> None:
    parser = build_parser(command.replace("-", "_"))
    for path, p in _parsers(parser):
        if path == "":
            continue
        text = p.format_help()
        assert "example" in text, f"`hilmesh {path} --help` shows no example"


def test_valid_values_are_listed() -> None:
    scale = dict(_parsers(build_parser("scale")))["scale"].format_help()
    for words in ("battery: ", "odyssey-pc680", "deka-6tagm-pack30", "motor: ", "prius-pm-30kw"):
        assert words in scale
    groups = dict(_parsers(build_parser("groups")))["groups"].format_help()
    assert "battery, ultracap, motor, engine, fuelcell" in groups
    char = dict(_parsers(build_parser("characterize")))["characterize"].format_help()
    assert "I (mA)" in char and "freedomcar-50wh" in char


def test_version() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "hilmesh", "--version"], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0 and res.stdout.startswith("hilmesh ")
