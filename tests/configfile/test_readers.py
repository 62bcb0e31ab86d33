"""The bad input each reader refused before the shared checks, still refused in one line that
names the file and the entry; and the inputs no reader caught before (text that is not UTF-8)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hilmesh.errors import ConfigError, HilmeshError

REPO = Path(__file__).resolve().parents[2]
RIG = """\
[rig]
name = "r"
step = "10 ms"
[stations.cycler]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680"
[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
"""
PROFILE = (REPO / "hilmesh/stations/links/profiles/generic.toml").read_text()
PRESET = (REPO / "hilmesh/vehicle/presets/ev1.toml").read_text()


def _refused(tmp_path: Path, load: Callable[[Path], Any], text: str | bytes) -> str:
    path = tmp_path / "f.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(HilmeshError) as err:
        load(path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message, message
    return message


def _rig(path: Path) -> Any:
    from hilmesh.rig import load_rig

    return load_rig(path)


@pytest.mark.parametrize(
    ("old", "new", "said"),
    [
        ('step = "10 ms"', 'step = "10 ms"\nsync = "fast"', "rig.sync: must be 'lockstep' or"),
        ("[stations.cycler]", '[mesh]\nmode = "router"\n[stations.cycler]', "mesh.mode: must be"),
        (
            "[stations.cycler]",
            "[mesh]\nconnect = [1]\n[stations.cycler]",
            "mesh.connect: must be a list of endpoint strings",
        ),
        (
            "[stations.cycler]",
            '[mesh]\nlisten = ""\n[stations.cycler]',
            "mesh.listen: must be a list of endpoint",
        ),
        (
            'driver = "sim',
            'miss_limit = 0\ndriver = "sim',
            "stations.cycler.miss_limit: must be a whole number >= 1, got 0",
        ),
        (
            'driver = "sim',
            'tunable = "limits.I"\ndriver = "sim',
            "stations.cycler.tunable: must be a list of tunable names",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\nalign = "x"',
            "bindings.battery.align: must be 'rest' or 'none', got 'x'",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\ntransfer = 1',
            "bindings.battery.transfer: must be a table",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\ninitial = 1',
            "bindings.battery.initial: must be a table",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\ntransfer = { method = "jump" }',
            "transfer.method: must be 'offset' or 'crossfade'",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\nfrom_model = "V"',
            "from_model: must be a list of output names",
        ),
        (
            'station = "cycler"',
            'station = "cycler"\n[sites.a]\nnodes = [1]',
            "sites.a: must be a list of strings",
        ),
        ('station = "cycler"', 'station = "cyclr"', "unknown station 'cyclr' (stations: cycler)"),
        ("[rig]", "[rig]\n[rig]", "rig: declared twice (duplicate key, line 2"),
    ],
)
def test_rig_entries(tmp_path: Path, old: str, new: str, said: str) -> None:
    assert old in RIG
    assert said in _refused(tmp_path, _rig, RIG.replace(old, new, 1))


def test_a_rig_that_is_not_utf8_is_one_line(tmp_path: Path) -> None:
    """It was a UnicodeDecodeError traceback from `load_rig`."""
    assert "not valid TOML (not UTF-8 text)" in _refused(tmp_path, _rig, RIG.encode() + b"#\xff\n")


def test_rig_check_peek_and_probe_agree_on_a_broken_file(tmp_path: Path) -> None:
    from hilmesh.cli.common import peek_rig
    from hilmesh.cli.rig import check_file
    from hilmesh.cli.rigargs import is_rig_file

    bad = tmp_path / "bad.toml"
    bad.write_text("[rig\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: line 1, column 5: not valid TOML"):
        peek_rig(str(bad))
    assert not is_rig_file(str(bad))
    assert [line for line in check_file(str(bad)) if "line 1, column 5: not valid TOML" in line]
    (tmp_path / "conn.toml").write_text('[rig]\nname = "r"\n[mesh]\nconnect = [1]\n')
    with pytest.raises(ConfigError, match=r"mesh\.connect: must be a list of endpoint strings"):
        peek_rig(str(tmp_path / "conn.toml"))


@pytest.mark.parametrize(
    ("section", "key", "value", "said"),
    [
        ("profile", "terminator", "\t", "profile.terminator: must be '\\n', '\\r\\n' or '\\r'"),
        ("profile", "compound", 1, "profile.compound: must be true or false, got 1"),
        ("profile", "measured_current", "up", "profile.measured_current: must be 'source_"),
        ("profile", "description", 3, "profile.description: must be a string, got 3"),
        ("replies", "rel_tolerance", True, "replies.rel_tolerance: must be a number, got True"),
        ("replies", "abs_tolerance", -1, "replies.abs_tolerance: must be >= 0, got -1"),
        ("instrument", "max_power", 1e13, "instrument.max_power: must be > 0 and <= 1e+12"),
        ("instrument", "require_lock", "yes", "instrument.require_lock: must be true or false"),
        (
            "commands",
            "colour",
            "X",
            "commands.colour: unknown entry (allowed: clear, contactor_close, ",
        ),
    ],
)
def test_scpi_profile_entries(section: str, key: str, value: Any, said: str) -> None:
    import tomllib

    from hilmesh.stations.links.scpi_profile import profile_from_dict

    data = tomllib.loads(PROFILE)
    data.setdefault(section, {})[key] = value
    with pytest.raises(ConfigError) as err:
        profile_from_dict(data, "f.toml")
    assert str(err.value).startswith(f"f.toml: {said}"), err.value


def _vehicle(path: Path) -> Any:
    from hilmesh.vehicle.presets import load_vehicle

    return load_vehicle(path)


@pytest.mark.parametrize(
    ("old", "new", "said"),
    [
        ("[vehicle]", "[vehicle]\ncolour = 1", "vehicle.colour: unknown entry"),
        ('architecture = "ev"', "architecture = 3", "vehicle.architecture: must be 'ev'"),
        ("[vehicle]", "[vehicle]\n[vehicle]", "vehicle: declared twice (duplicate key, line"),
        ('name = "', 'nam = "', "vehicle.nam: unknown entry"),
    ],
)
def test_vehicle_presets(tmp_path: Path, old: str, new: str, said: str) -> None:
    assert old in PRESET, old
    assert said in _refused(tmp_path, _vehicle, PRESET.replace(old, new, 1))


def test_packaged_readers_list_their_names_when_neither_matches() -> None:
    from hilmesh.components import registry
    from hilmesh.stations.drivers.can.mapping import load_map
    from hilmesh.stations.links.scpi_profile import load_profile
    from hilmesh.vehicle.cycles import load_cycle
    from hilmesh.vehicle.presets import load_vehicle

    for load, name, listed in (
        (registry.rating, "odyssey", "odyssey-pc680"),
        (registry.spec, "battery.toml", "battery"),
        (load_vehicle, "insite", "insight"),
        (load_cycle, "nedc", "us06"),
        (load_profile, "agilent", "generic"),
        (load_map, "bms", "bms-battery"),
    ):
        with pytest.raises(ConfigError) as err:
            load(name)
        message = str(err.value)
        assert "packaged: " in message and listed in message and "\n" not in message, message


def test_a_scenario_refuses_what_it_refused(tmp_path: Path) -> None:
    from hilmesh.scenario.file import ScenarioError, load_scenario

    for body, said in (
        ('expect = "maybe"', "expect: must be 'pass' or 'fail', got 'maybe'"),
        ("rig = 3", "rig (a path relative to the scenario file): missing or not a string"),
        ('[[step]]\nat = "1 s"\ndo = 3', "step 1.do: must be a string, got 3"),
        ("check = [1]", "check: must be a list of strings"),
        ("step = 1", "step must be an array of tables"),
        ('duration = "0 s"', "duration must be > 0 s"),
        ("x =", "line 1: not valid TOML"),
    ):
        path = tmp_path / "s.toml"
        path.write_text(body)
        with pytest.raises(ScenarioError) as err:
            load_scenario(path)
        assert said in str(err.value) and str(path) in str(err.value), err.value


def test_a_stand_in_and_a_characterisation_read_through_the_shelf() -> None:
    from hilmesh.characterize.floor import characterisation
    from hilmesh.components import registry
    from hilmesh.plants.standin import shipped

    assert shipped("deka-6tagm-fitted") == shipped("deka-6tagm") is not None
    assert shipped("no-such-battery") is None
    found = characterisation(registry.rating("deka-6tagm-fitted"))
    assert found is not None and 0 < found.r2 <= 1
