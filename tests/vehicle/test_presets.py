"""Vehicle presets: every packaged one loads, cites its figures, and bad files give one line."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.vehicle.params import KINDS
from hilmesh.vehicle.presets import UNITS, load_vehicle, parse_vehicle, vehicle_names

PRESETS = ("ev1", "fcev", "insight", "insight-uc", "prius", "series")


def _text(name: str) -> str:
    ref = resources.files("hilmesh.vehicle").joinpath("presets", f"{name}.toml")
    return ref.read_text(encoding="utf-8")


def test_names() -> None:
    assert vehicle_names() == PRESETS


@pytest.mark.parametrize("name", PRESETS)
def test_every_figure_of_a_packaged_preset_names_its_source(name: str) -> None:
    data = tomllib.loads(_text(name))
    p = load_vehicle(name)
    figures = [f"vehicle.{k}" for k in data["vehicle"] if k == "accessory_power"]
    figures += [f"{t}.{k}" for t in UNITS if t in data for k in data[t]]
    assert figures
    for f in figures:
        assert len(p.sources.get(f, "")) > 5, f"{name}: {f} has no source"
    assert p.name == name


def test_every_component_kind_is_in_some_preset() -> None:
    present = {k for n in PRESETS for k in load_vehicle(n).components}
    assert present == set(KINDS)


def test_insight_figures_in_si() -> None:
    p = load_vehicle("insight")
    assert p.architecture == "parallel" and p.strategy == "charge_sustaining"
    assert p.body.mass == pytest.approx(1856 * 0.45359237 + 80)
    assert p.body.drag_coefficient == 0.25
    assert p.engine is not None and p.motor is not None and p.battery is not None
    assert p.engine.power_max == 50e3
    assert p.engine.speed_at_power_max == pytest.approx(5700 * 2 * 3.141592653589793 / 60)
    assert p.motor.power_max == 10e3
    assert p.battery.voltage == 144.0
    assert p.battery.capacity == pytest.approx(6.5 * 3600)
    assert p.components == ("battery", "motor", "engine")
    assert load_vehicle("ev1").components == ("battery", "motor")
    uc = load_vehicle("insight-uc")
    assert uc.storage_kind == "ultracap" and uc.storage.capacity == pytest.approx(25 * 324)


def test_with_storage_replaces_pack_figures() -> None:
    p = load_vehicle("ev1").with_storage(voltage=372.5, capacity=120 * 3600.0)
    assert p.storage.voltage == 372.5 and p.storage.capacity == 432000.0
    assert load_vehicle("ev1").storage.voltage == 312.0


_GOOD = _text("ev1")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (
            lambda s: s.replace('"1.8 m^2"', '"1.8 m"'),
            "body.frontal_area: cannot read '1.8 m' as a quantity in m^2",
        ),
        (
            lambda s: s.replace('"2970 lb"', "1347"),
            'body.curb_mass: 1347 needs a unit (e.g. "1347 kg")',
        ),
        (
            lambda s: s.replace('"102 kW"', '"lots"'),
            "motor.power_max: cannot read 'lots' as a quantity in W",
        ),
        (
            lambda s: s.replace('architecture = "ev"', 'architecture = "hover"'),
            "vehicle.architecture: must be 'ev', ",
        ),
        (lambda s: s.replace("[motor]", "[motr]"), "motr: unknown entry (allowed: "),
        (lambda s: s.replace("drag_coefficient", "drag"), "body.drag: unknown entry (allowed: "),
        (
            lambda s: s.replace("efficiency = { value = 0.9,", "efficiency = { value = 1.9,"),
            "motor.efficiency: must be in [0, 1]",
        ),
        (
            lambda s: s.replace("soc_initial = { value = 0.9", "soc_initial = { value = 0.1"),
            "soc_min <= soc_target",
        ),
        (
            lambda s: s.replace('strategy = "charge_depleting"', 'strategy = "charge_sustaining"'),
            "can only be charge_depleting",
        ),
        (lambda s: s + '\n[engine]\npower_max = "1 kW"\n', "architecture ev has no engine"),
        (
            lambda s: s.replace('value = "53 A*h", source', 'value = "53 A*h", sauce'),
            ".capacity.sauce: unknown entry (allowed: source, value)",
        ),
        (lambda s: s.replace("[vehicle]", "[vehicle"), ": line 4, column 9: not valid TOML"),
        (lambda s: s.replace('"0.291 m"', '"-0.291 m"'), "body.wheel_radius: must be > 0"),
    ],
)
def test_bad_preset_is_one_clear_config_error(
    tmp_path: Path, edit: Callable[[str], str], needle: str
) -> None:
    text = edit(_GOOD)
    assert text != _GOOD
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_vehicle(path)
    msg = str(err.value)
    assert needle in msg, msg
    assert str(path) in msg and "\n" not in msg


def test_missing_storage_and_missing_table() -> None:
    start, end = _GOOD.index("[battery]"), _GOOD.index("[motor]")
    with pytest.raises(ConfigError, match=r"exactly one of \[battery\] or \[ultracap\]"):
        parse_vehicle(_GOOD[:start] + _GOOD[end:], "x")
    start = _GOOD.index("[motor]")
    end = _GOOD.index("[control]")
    with pytest.raises(ConfigError, match=r"architecture ev needs a \[motor\] table"):
        parse_vehicle(_GOOD[:start] + _GOOD[end:], "x")


def test_plain_figures_without_source_are_accepted_in_user_files() -> None:
    start = _GOOD.index("curb_mass = ")
    end = _GOOD.index("\n", start)
    text = _GOOD[:start] + 'curb_mass = "1347 kg"' + _GOOD[end:]
    p = parse_vehicle(text, "mine")
    assert p.body.mass == pytest.approx(1427.0)
    assert "body.curb_mass" not in p.sources


def test_unknown_name() -> None:
    with pytest.raises(ConfigError, match="no packaged vehicle of that name"):
        load_vehicle("tesla")
