"""The fuel-cell bench driver end to end: a real instrument-sim child (SCPI load, fuel-cell model
behind it) and the Modbus bench simulator on real TCP sockets.

What the driver did is checked on the simulators themselves: the H2 valve coil read by a separate
pymodbus client, the load's output and setpoint queried over a second SCPI connection.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from hilmesh.emulators.modbus import FOLLOW, RATIO_FEED, ModbusSim, Thermal
from hilmesh.mesh.codec import Message, decode, encode
from hilmesh.mesh.keys import Keys
from hilmesh.stations.drivers import DriverError, driver_for_url
from hilmesh.stations.drivers.fuelcell import FuelCellDriver
from tests.conftest import READY_TIMEOUT, Inbox, Proc, Spawner, client_session, matching, wait_until

READY = r"^hilmesh instrument-sim: tcp "
pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def load(spawn: Spawner) -> tuple[Proc, int]:
    proc = spawn.python(
        "-m",
        "hilmesh.cli.instrument_sim",
        "--model",
        "fuelcell",
        "--rating",
        "anl-pem-50kw",
        "--tcp",
        "0",
    )
    port = int(proc.wait_line(READY, timeout=20).rsplit(":", 1)[1])
    return proc, port


@pytest.fixture
def bench(load: tuple[Proc, int]) -> Iterator[ModbusSim]:
    with ModbusSim(thermal=Thermal(T_hot=95.0), load=f"127.0.0.1:{load[1]}") as sim:
        yield sim


def url(load_port: int, mb_port: int, **extra: str) -> str:
    query = "&".join(f"{k}={v}" for k, v in extra.items())
    return (
        f"fc+tcp://127.0.0.1:{load_port}?modbus=127.0.0.1:{mb_port}&unit=1&profile=generic"
        f"&temp_max=90&measure=V,I,P{'&' + query if query else ''}"
    )


def scpi(port: int, line: str) -> str:
    """One query on a fresh connection to the instrument-sim (a second client)."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
        sock.sendall(line.encode() + b"\n")
        reply = b""
        while not reply.endswith(b"\n"):
            chunk = sock.recv(256)
            assert chunk, f"instrument closed the connection after {line!r}"
            reply += chunk
    return reply.decode().strip()


def valve(mb_port: int) -> bool:
    client = ModbusTcpClient("127.0.0.1", port=mb_port, timeout=2, retries=0)
    try:
        assert client.connect()
        reply = client.read_coils(0, count=1, device_id=1)
        assert not reply.isError()
        return bool(reply.bits[0])
    finally:
        client.close()


def test_open_opens_valve_and_apply_measure_round_trip(
    load: tuple[Proc, int], bench: ModbusSim
) -> None:
    port = load[1]
    driver = driver_for_url(url(port, bench.port))
    assert isinstance(driver, FuelCellDriver)
    assert not valve(bench.port)
    with driver:
        assert valve(bench.port), "open() did not open the H2 valve on the device"
        assert driver.info()["valve_open"] is True
        driver.apply({"P_ref": 2000.0}, 0.0)
        assert float(scpi(port, "SINK:POW?")) == pytest.approx(2000.0)
        assert scpi(port, "OUTP?") in ("1", "ON")

        # The fuel-cell model behind the load follows P_ref with tau = 1 s.
        def drawing() -> dict[str, float] | None:
            m = driver.measure()
            return m if m["P"] > 1000.0 else None

        measured = wait_until(drawing, timeout=10, interval=0.05)
        assert measured is not None
        assert measured["V"] == pytest.approx(48.0)
        assert measured["I"] == pytest.approx(measured["P"] / 48.0, rel=0.05)
        assert 20.0 <= measured["T_stack"] <= 95.0
        # The bench warms while the valve is open and the load draws power.
        t0 = driver.measure()["T_stack"]
        wait_until(lambda: driver.measure()["T_stack"] > t0 + 0.15, timeout=10, interval=0.05)
    assert not valve(bench.port)


def test_safe_turns_load_off_and_closes_valve(load: tuple[Proc, int], bench: ModbusSim) -> None:
    port = load[1]
    driver = driver_for_url(url(port, bench.port))
    driver.open()
    try:
        driver.apply({"P_ref": 1500.0}, 0.0)
        assert valve(bench.port)
        assert scpi(port, "OUTP?") in ("1", "ON")
        driver.safe()
        assert not valve(bench.port), "safe() left the H2 valve open"
        assert scpi(port, "OUTP?") in ("0", "OFF")
        assert float(scpi(port, "SINK:POW?")) == 0.0
        assert driver.info()["errors"] == []
        # Power is refused with the valve closed.
        with pytest.raises(DriverError, match="valve is not open"):
            driver.apply({"P_ref": 1000.0}, 1.0)
        assert scpi(port, "OUTP?") in ("0", "OFF")
    finally:
        driver.close()


def test_over_temperature_refuses_power(load: tuple[Proc, int], bench: ModbusSim) -> None:
    port = load[1]
    driver = driver_for_url(url(port, bench.port))
    with driver:
        driver.apply({"P_ref": 500.0}, 0.0)
        # The bench's temperature follows the ratio feed: ratio 1 is T_hot = 95 degC > 90.
        feeder = ModbusTcpClient("127.0.0.1", port=bench.port, timeout=2, retries=0)
        assert feeder.connect()
        try:
            assert not feeder.write_register(RATIO_FEED, 10000, device_id=1).isError()
            assert not feeder.write_coil(FOLLOW, True, device_id=1).isError()
        finally:
            feeder.close()
        wait_until(lambda: driver.measure()["T_stack"] > 90.0, timeout=5, interval=0.02)
        with pytest.raises(DriverError, match="above temp_max"):
            driver.apply({"P_ref": 2500.0}, 0.1)
        assert float(scpi(port, "SINK:POW?")) == pytest.approx(500.0), "refused setpoint reached"


def test_modbus_server_killed_is_a_driver_error_at_once(
    load: tuple[Proc, int], spawn: Spawner
) -> None:
    port = load[1]
    mb = spawn.python("-m", "hilmesh.emulators.modbus", "--port", "0")
    mb_port = int(mb.wait_line(r"^hilmesh modbus-sim: tcp ", timeout=20).rsplit(":", 1)[1])
    driver = driver_for_url(url(port, mb_port))
    driver.open()
    try:
        driver.apply({"P_ref": 800.0}, 0.0)
        assert "T_stack" in driver.measure()
        mb.kill()
        mb.wait()
        start = time.monotonic()
        with pytest.raises(DriverError, match="Modbus"):
            driver.measure()
        elapsed = time.monotonic() - start
        print(f"DriverError {elapsed * 1e3:.1f} ms after the Modbus server died")
        assert elapsed < 1.0, "a dead sub-device must fail within one modbus_timeout"
        with pytest.raises(DriverError, match="Modbus"):
            driver.apply({"P_ref": 900.0}, 0.1)
        driver.safe()  # never raises; the load still goes off
        assert scpi(port, "OUTP?") in ("0", "OFF")
        assert any("valve" in e for e in driver.info()["errors"])
    finally:
        driver.close()


def test_configure_check_and_one_line_steps(load: tuple[Proc, int], bench: ModbusSim) -> None:
    from hilmesh.components import registry

    driver = driver_for_url(url(load[1], bench.port))
    assert isinstance(driver, FuelCellDriver)
    driver.configure({"P_ref": (0.0, 5000.0)}, registry.rating("anl-pem-50kw"))
    assert driver.min_step() == pytest.approx(2 * 0.005)  # the load's: generic spacing
    with driver:
        driver.check()  # the load's identity and a Modbus read
        first = driver.exchange({"P_ref": 1500.0}, 0.0)
        later = driver.exchange({"P_ref": 1600.0}, 0.05)
        assert set(first) == set(later) == {"V", "I", "P", "T_stack"}
        assert float(scpi(load[1], "SINK:POW?")) == pytest.approx(1600.0)


def test_open_fails_cleanly_without_modbus(load: tuple[Proc, int]) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        dead = sock.getsockname()[1]
    driver = driver_for_url(url(load[1], dead))
    with pytest.raises(DriverError, match="Modbus"):
        driver.open()
    assert scpi(load[1], "OUTP?") in ("0", "OFF")


def test_bad_urls_are_config_errors() -> None:
    from hilmesh.errors import ConfigError

    with pytest.raises(ConfigError, match="modbus"):
        driver_for_url("fc+tcp://127.0.0.1:5025?unit=1")
    with pytest.raises(ConfigError, match="temp_max"):
        driver_for_url("fc+tcp://127.0.0.1:5025?modbus=127.0.0.1:502&temp_max=hot")
    with pytest.raises(ConfigError, match="unknown setting"):
        driver_for_url("fc+tcp://127.0.0.1:5025?modbus=127.0.0.1:502&colour=red")


def test_station_daemon_drives_the_bench(
    load: tuple[Proc, int], bench: ModbusSim, router: str, spawn: Spawner, tmp_path: Path
) -> None:
    port = load[1]
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f"""
[rig]
name = "demo"
step = "50 ms"
[mesh]
connect = ["{router}"]
[stations.fcbench]
component = "fuelcell"
rating = "anl-pem-50kw"
driver = "{url(port, bench.port)}"
limits = {{ P_ref = ["0 W", "5 kW"] }}
cmd_timeout = "10 s"
""",
        encoding="utf-8",
    )
    station = spawn.hilmesh("station", "fcbench", "--rig", str(rig), "--arm")
    station.wait_line(r"^hilmesh station fcbench: ready \(driver fc\+tcp://", timeout=READY_TIMEOUT)
    assert valve(bench.port)
    keys = Keys("demo")
    with client_session(router) as session:
        meas = Inbox()
        sub = session.declare_subscriber(keys.meas("fcbench"), meas)
        pub = session.declare_publisher(keys.cmd("fcbench"))
        wait_until(lambda: matching(pub), 10.0, message="the station's subscriber")
        for k in range(5):
            pub.put(encode(Message(k, k * 0.05, {"P_ref": 9000.0 if k == 4 else 1200.0})))
        samples = meas.wait_count(5, 10.0)
        msgs = [decode(p) for _, p, _ in samples]
        assert [m.k for m in msgs] == list(range(5))
        assert {"P", "T_stack"} <= set(msgs[-1].signals)
        # The station's limit clamps 9 kW to 5 kW before it reaches the load.
        assert float(scpi(port, "SINK:POW?")) == pytest.approx(5000.0)
        sub.undeclare()
    station.terminate()
    assert station.wait(10.0) == 0, station.stderr_text()
    assert not valve(bench.port), "the station's exit left the H2 valve open"
    assert scpi(port, "OUTP?") in ("0", "OFF")
