"""Registry: built-in kinds, specs and ratings by name or path; ratings reproduce the thesis."""

from __future__ import annotations

import itertools
import math
import os
import shutil
from pathlib import Path

import pytest

from hilmesh.components import registry
from hilmesh.components.battery import BatteryModel
from hilmesh.components.engine import EngineModel
from hilmesh.components.fuelcell import FuelCellModel
from hilmesh.components.motor import MotorModel
from hilmesh.components.ultracap import UltracapModel
from hilmesh.errors import ConfigError
from hilmesh.similitude.load import envelope

RATINGS = Path(registry.__file__).parent / "ratings"


def test_kinds_and_their_specs():
    assert registry.kinds() == ("battery", "ultracap", "motor", "engine", "fuelcell")
    for kind in registry.kinds():
        assert registry.spec(kind).name == kind
    assert registry.spec("battery") is registry.spec("battery")  # cached
    with pytest.raises(ConfigError, match="unknown component kind"):
        registry.spec("flywheel")


def test_every_builtin_rating_loads_cites_a_source_and_builds_its_model():
    classes = {
        "battery": BatteryModel,
        "ultracap": UltracapModel,
        "motor": MotorModel,
        "engine": EngineModel,
        "fuelcell": FuelCellModel,
    }
    names = registry.ratings()
    assert len(names) >= 11
    for name in names:
        r = registry.rating(name)
        assert r.name == name and len(r.source) > 20
        m = registry.model(r)
        assert isinstance(m, classes[r.component]) and m.spec is registry.spec(r.component)
        assert sorted(sum((registry.ratings(k) for k in registry.kinds()), ())) == sorted(names)


def test_ratings_by_kind():
    assert set(registry.ratings("battery")) >= {
        "deka-6tagm",
        "odyssey-pc680",
        "deka-6tagm-pack30",
        "nimh-6ah-120",
        "nimh-12p5ah-120",
    }
    assert registry.ratings("engine") == ("ford-4p0l-120kw", "toyota-1p8l-90kw")
    with pytest.raises(ConfigError, match="unknown component kind"):
        registry.ratings("flywheel")


def test_rating_kind_mismatch_and_unknown_name_are_config_errors():
    assert registry.rating("odyssey-pc680", kind="battery").component == "battery"
    with pytest.raises(ConfigError, match="expected a 'motor'"):
        registry.rating("odyssey-pc680", kind="motor")
    with pytest.raises(ConfigError, match=r"no packaged rating of that name.*odyssey-pc680"):
        registry.rating("odyssey-pc68", kind="battery")


def test_rating_from_a_path_and_reload_on_change(tmp_path):
    path = tmp_path / "mine.toml"
    shutil.copy(RATINGS / "odyssey-pc680.toml", path)
    r = registry.rating(str(path))
    assert r.values["R_int"] == pytest.approx(0.00404)
    assert registry.rating(path) is r
    text = path.read_text().replace('R_int = "0.00404 ohm"', 'R_int = "0.005 ohm"')
    path.write_text(text)
    os.utime(path, ns=(1, 2))  # a different mtime, whatever the clock resolution
    assert registry.rating(path).values["R_int"] == pytest.approx(0.005)
    with pytest.raises(ConfigError, match="cannot read"):
        registry.rating(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('[rating]\nname = "x"\n')
    with pytest.raises(ConfigError, match="component"):
        registry.rating(bad)


def test_lead_acid_ratings_reproduce_table_5_4():
    """pi1, pi2 of Table 5-4 (printed Q = per-cell Q / 6, erratum 15; erratum 16 for Deka pi2)."""
    for name, pi1, pi2 in (("odyssey-pc680", 1.1224, 1.7525), ("deka-6tagm", 2.9140, 1.3241)):
        v = registry.rating(name).values
        printed_q = v["Q"] / 6
        assert printed_q * v["R_int"] / (v["tau"] * v["V_nom"]) == pytest.approx(pi1, abs=5e-5)
        assert v["R_c"] / v["R_int"] == pytest.approx(pi2, abs=5e-5)
    assert registry.rating("odyssey-pc680").values["Q"] == 48960.0
    assert registry.rating("deka-6tagm").values["Q"] == 432000.0


@pytest.mark.parametrize(
    "name", ["odyssey-pc680", "deka-6tagm", "deka-6tagm-pack30", "nimh-6ah-120"]
)
def test_open_circuit_table_passes_through_its_own_v_oc_at_half_charge(name):
    """Each rating's V_OC(SOC) passes through its characterised V_OC (Table 5-2 for the lead-acid
    batteries) at SOC 0.5, the characterisation point; V_nom is Table 5-4's 2.083 V for both
    lead-acid batteries (Eq. 3.2's V_OC(0.5) only for units characterised at V_nom)."""
    r = registry.rating(name)
    m = registry.model(r)
    assert m.V_OC(0.5) == pytest.approx(r.values["V_OC"], abs=1e-9)
    if name != "nimh-6ah-120":
        assert m.V_nom == 2.083
    ys = m.V_OC.y
    assert all(b > a for a, b in itertools.pairwise(ys))  # rises with charge


def test_the_two_lead_acid_batteries_rest_apart_as_in_the_thesis():
    """Same shape, own Table 5-2 points: the Odyssey rests 0.009 V per cell above the Deka at
    every SOC, 1.62 V on the 180-cell pack (the thesis's runs had a 2.21 / 1.72 V pack bias)."""
    ody = registry.model(registry.rating("odyssey-pc680"))
    deka = registry.model(registry.rating("deka-6tagm"))
    for soc in (0.0, 0.3, 0.5, 0.8, 1.0):
        assert ody.V_OC(soc) - deka.V_OC(soc) == pytest.approx(2.090 - 2.081, abs=1e-9)
    assert 180 * (ody.V_OC(0.4) - deka.V_OC(0.4)) == pytest.approx(1.62, abs=1e-6)


def test_voltage_windows_from_the_thesis():
    assert envelope(registry.rating("odyssey-pc680"))["V"] == (7.2, 14.7)
    assert envelope(registry.rating("deka-6tagm"))["V"] == (9.6, 14.75)
    lo, hi = envelope(registry.rating("deka-6tagm-pack30"))["V"]
    assert (lo, hi) == (pytest.approx(30 * 9.6), pytest.approx(30 * 14.75))
    for name in registry.ratings("battery"):
        r = registry.rating(name)
        m = registry.model(r)
        lo, hi = envelope(r)["V"]
        assert lo < m.n_cells * m.V_OC(0.5) < hi, name


def test_engine_speed_at_max_power_in_rad_per_s():
    assert registry.rating("toyota-1p8l-90kw").values["omega_Pmax"] == pytest.approx(
        5600 * 2 * math.pi / 60
    )
