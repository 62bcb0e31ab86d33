"""The Driver base and how backends are found: defaults every backend inherits, lazy imports by
URL scheme, the `hilmesh.drivers` entry-point group (a real distribution on sys.path), and the
one-line error for an unknown scheme."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

from hilmesh.components import registry
from hilmesh.errors import HilmeshError
from hilmesh.stations.drivers import Driver, driver_for_url, scheme_of, schemes
from hilmesh.stations.drivers import registry as drivers


class Minimal(Driver):
    """Only the abstract methods: everything else is the base's default."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def open(self) -> None:
        self.calls.append("open")

    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        self.calls.append(f"apply {dict(setpoints)} {t}")

    def measure(self) -> dict[str, float]:
        self.calls.append("measure")
        return {"V": 12.0}

    def safe(self) -> None:
        self.calls.append("safe")


def test_defaults_keep_a_minimal_backend_working() -> None:
    d = Minimal()
    d.configure({"V": (7.0, 15.0)}, registry.rating("odyssey-pc680"))
    assert d.min_step() is None
    with d:
        assert d.exchange({"I": 1.0}, 0.5) == {"V": 12.0}
        d.check()
    with d:  # open after close
        pass
    assert d.calls == ["open", "apply {'I': 1.0} 0.5", "measure", "safe", "open", "safe"]


def test_unknown_scheme_names_the_known_ones() -> None:
    with pytest.raises(HilmeshError) as info:
        driver_for_url("modbus+tcp://10.0.0.5:502")
    text = str(info.value)
    assert "unknown scheme 'modbus+tcp'" in text
    for known in ("sim", "scpi+serial|tcp|visa", "ak+serial|tcp", "can+<python-can interface>"):
        assert known in text, known
    assert "\n" not in text
    assert "sim" in schemes()


def test_schemes_with_underscores_and_query() -> None:
    assert scheme_of("can+udp_multicast://239.74.163.2?dbc=x.dbc") == "can+udp_multicast"
    assert scheme_of("scpi+visa://TCPIP::127.0.0.1::5025::SOCKET?profile=ea") == "scpi+visa"
    assert drivers.query_of("can+udp_multicast://239.74.163.2?dbc=x.dbc&map=m.toml") == {
        "dbc": "x.dbc",
        "map": "m.toml",
    }


def test_backends_are_imported_only_when_named() -> None:
    code = textwrap.dedent(
        """
        import sys
        from hilmesh.stations.drivers import driver_for_url
        driver_for_url("sim://battery?rating=odyssey-pc680")
        names = ("pymodbus", "can", "cantools", "pyvisa", "hilmesh.stations.drivers.scpi",
                 "hilmesh.stations.drivers.fuelcell", "hilmesh.stations.drivers.can")
        heavy = [m for m in names if m in sys.modules]
        print("loaded:", heavy)
        driver_for_url("scpi+tcp://127.0.0.1:5025")
        print("scpi:", "hilmesh.stations.drivers.scpi" in sys.modules, "pyvisa" in sys.modules)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    assert "loaded: []" in out
    assert "scpi: True False" in out  # VISA only for scpi+visa


@pytest.fixture
def plugin(tmp_path: Path) -> Iterator[Path]:
    """An installed distribution (a dist-info directory on sys.path) with two backends."""
    (tmp_path / "labdrivers.py").write_text(
        textwrap.dedent(
            """
            from hilmesh.stations.drivers.sim import SimDriver

            def make(url, query):
                rating = query.get("rating", "odyssey-pc680")
                driver = SimDriver("sim://battery", {"rating": rating})
                driver.url = url
                return driver

            def broken(url, query):
                raise RuntimeError("never called")
            """
        ),
        encoding="utf-8",
    )
    info = tmp_path / "labdrivers-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: labdrivers\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[hilmesh.drivers]\nlab+* = labdrivers:make\nbad = labdrivers_missing:make\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        yield tmp_path
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("labdrivers", None)
        for name in ("lab+*", "bad"):
            drivers._LOADED.pop(name, None)


def test_entry_point_backends_load_by_scheme(plugin: Path) -> None:
    assert "labdrivers" not in sys.modules
    d = driver_for_url("lab+anything://bench1?rating=odyssey-pc680")
    assert "labdrivers" in sys.modules
    assert d.url == "lab+anything://bench1?rating=odyssey-pc680"
    with d:
        assert set(d.exchange({"I": 1.0}, 0.0)) >= {"V", "I"}
    assert "lab+*" in schemes() and "bad" in schemes()
    with pytest.raises(HilmeshError, match=r"backend 'bad' from 'labdrivers_missing:make'"):
        driver_for_url("bad://x")


def test_registered_backend_wins() -> None:
    drivers.register("sim", lambda url, query: Minimal())
    try:
        assert isinstance(driver_for_url("sim://anything"), Minimal)
    finally:
        drivers._REGISTERED.pop("sim")
    assert not isinstance(driver_for_url("sim://battery?rating=odyssey-pc680"), Minimal)


def test_a_backend_that_makes_no_driver_is_refused_at_once() -> None:
    """The station relies on the Driver contract alone, so the registry checks it."""
    drivers.register("duck", lambda url, query: object())  # type: ignore[arg-type,return-value]
    try:
        with pytest.raises(HilmeshError, match=r"'duck' backend made a object, not a Driver"):
            driver_for_url("duck://x")
    finally:
        drivers._REGISTERED.pop("duck")


def test_the_contract_declares_what_the_station_reads() -> None:
    """component and rating are the base's, with defaults: nothing is probed."""
    d = Minimal()
    assert d.component is None and d.rating is None and d.url == ""
    sim = driver_for_url("sim://battery?rating=odyssey-pc680")
    assert sim.component == "battery" and sim.rating is not None
    assert sim.rating.name == "odyssey-pc680"
