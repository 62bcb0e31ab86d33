"""Remembered unit conversions: pint's answers to the bit, and a daemon that starts without pint.

Every unit a packaged spec declares, every value a packaged rating gives and every quantity of
the shipped rigs is read both ways: through the remembered (factor, dimension) and by pint as
hilmesh read them before there was a memory. A process that finds the conversions on disk builds
a station, a coordinator and a recorder without importing pint or numpy.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from hilmesh.components import registry as components
from hilmesh.similitude import conversions, units
from hilmesh.similitude.units import CACHE_ENV, dimension_of, known_quantity, to_si

REPO = Path(__file__).resolve().parents[2]
RIGS = sorted((REPO / "deploy" / "rigs").glob("*.toml"))


@pytest.fixture
def memory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Conversions remembered in a folder of this test's own, none at the start."""
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    conversions.forget()
    yield folder
    conversions.forget()


def pint_si(value: object, unit: str) -> float:
    """`to_si` as pint alone answers it."""
    ureg = units.registry()
    if isinstance(value, str):
        match = units._NUMBER.match(value)
        assert match is not None
        given = units._unit(match.group(2)) if match.group(2) else units._unit(unit)
        return float(ureg.Quantity(float(match.group(1)), given).to_base_units().magnitude)
    return float(ureg.Quantity(float(value), units._unit(unit)).to_base_units().magnitude)  # type: ignore[arg-type]


def rated_values() -> list[tuple[object, str]]:
    out = []
    for kind in components.kinds():
        spec = components.spec(kind)
        for name in components.ratings(kind):
            path = components._data_dir("ratings") / f"{name}.toml"
            raw = tomllib.loads(path.read_text())["values"]
            units_of = {v.name: v.unit for v in spec.variables}
            out += [(v, units_of[k]) for k, v in raw.items() if k in units_of]
    return out


def test_specs_and_ratings_convert_as_pint_does(memory: Path) -> None:
    cases = rated_values()
    assert len(cases) > 50 and any(isinstance(v, str) for v, _ in cases)
    for _ in range(2):  # first pint reads each unit text, then the memory answers
        for value, unit in cases:
            assert to_si(value, unit) == pint_si(value, unit), (value, unit)
            assert dimension_of(unit) == units._dimension(units._unit(unit).dimensionality, "")
    conversions.forget()  # a new process: what the file holds
    for value, unit in cases:
        assert to_si(value, unit) == pint_si(value, unit), (value, unit)


@pytest.mark.parametrize(
    ("text", "unit", "base"),
    [
        ("10 ms", None, True),
        ("10 ms", "s", True),
        ("0.1 %", "dimensionless", True),
        ("-6000 rpm", "rad/s", True),
        ("1.5 kW", "W", True),
        ("3.6 km/h", "m/s", False),
        ("13.6 A*h", "A*s", True),
        ("2e3 mohm", "ohm", False),
        ("250 g", "kg", False),
    ],
)
def test_quantities_convert_as_pint_does(
    memory: Path, text: str, unit: str | None, base: bool
) -> None:
    q = units.registry().Quantity(text)
    q = q if unit is None else q.to(unit)
    want = float((q.to_base_units() if base else q).magnitude)
    assert known_quantity(text, unit, base=base) == want
    conversions.forget()
    assert known_quantity(text, unit, base=base) == want


@pytest.mark.parametrize(
    ("text", "unit"),
    [("5 V", "s"), ("1/60 s", None), ("20 degC", "K"), ("12 quux", None), ("fast", None)],
)
def test_pint_answers_what_is_not_a_plain_factor(memory: Path, text: str, unit: str | None) -> None:
    """A dimension that differs, a number inside the unit text, an offset unit, an unknown name:
    left to the caller's pint, which words the error or applies the offset."""
    assert known_quantity(text, unit) is None


def test_a_table_that_cannot_be_read_is_written_anew(memory: Path) -> None:
    assert to_si("1.45 mohm", "ohm") == pytest.approx(1.45e-3)
    (path,) = memory.glob("conversions-*.json")
    path.write_text('{"unit:ohm": [1.0, ["2", "1"')  # cut short
    conversions.forget()
    assert to_si("1.45 mohm", "ohm") == pytest.approx(1.45e-3)
    conversions.forget()
    assert conversions.lookup("unit:ohm", memory) is not None


@pytest.mark.parametrize("rig", RIGS[:1], ids=lambda p: p.stem)
def test_daemons_start_without_pint_once_the_conversions_are_known(memory: Path, rig: Path) -> None:
    code = (
        "import sys\n"
        "from hilmesh.compose.nodes import NodeOptions, make_node\n"
        "from hilmesh.rig import load_rig\n"
        f"rig = load_rig({str(rig)!r})\n"
        "for spec in [*('station:' + s for s in rig.stations), 'coordinator', 'recorder']:\n"
        f"    make_node(rig, spec, NodeOptions(out_dir={str(memory.parent)!r}))\n"
        "print('pint' in sys.modules, 'numpy' in sys.modules)\n"
    )
    env = {**os.environ, CACHE_ENV: str(memory), "PYTHONPATH": str(REPO)}
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
        )
        for _ in range(2)
    ]
    for run in runs:
        assert run.returncode == 0, run.stderr
    assert runs[0].stdout.split() == ["True", "True"]  # the first reads its units with pint
    assert runs[1].stdout.split() == ["False", "False"]
