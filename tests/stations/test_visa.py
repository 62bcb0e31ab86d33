"""The SCPI driver through PyVISA (pyvisa-py backend): `scpi+visa://TCPIP::127.0.0.1::PORT::SOCKET`
against a real `hilmesh instrument-sim --tcp` child, with the same profiles, limits and failure
behaviour as over pyserial. Dialogues are compared from the simulator's `--trace`."""

from __future__ import annotations

import signal
import socket
import time

import pytest

from hilmesh.stations.drivers import DriverError
from hilmesh.stations.drivers.scpi import ScpiDriver
from tests.conftest import Spawner
from tests.stations.test_scpi import CONNECT_GENERIC, scpi, sim, wait_received

pytest.importorskip("pyvisa")
pytest.importorskip("pyvisa_py")
pytestmark = pytest.mark.timeout(30)


def visa(address: str, settings: str = "") -> ScpiDriver:
    host, port = address.rsplit(":", 1)
    return scpi(f"scpi+visa://TCPIP::{host}::{port}::SOCKET?backend=@py&spacing=0{settings}")


def test_same_dialogue_as_over_pyserial(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0", "--soc", "0.8")
    settings = "&ovp=15&ocp=100&sink_ocp=120&watchdog=2&vmax=14.4"
    with (driver := visa(address, settings)):
        assert wait_received(proc, "SIM:FAUL:CAT?") == CONNECT_GENERIC
        assert driver.identity == "hilmesh,generic-supply,SIM0001,1.0"
        assert driver.info()["driver"] == "scpi+visa"
        driver.exchange({"I": 12.5}, 0.0)
        wait_received(proc, "MEAS:VOLT?;:MEAS:CURR?")  # the first step's lines are all in
        mark = len(proc.lines("stderr"))
        got = driver.exchange({"I": 10.0}, 0.01)
        step = "SINK:CURR 10;:SINK:CURR?;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?"
        assert wait_received(proc, step, mark) == [step]
        assert got["I"] == 10.0 and 11.0 < got["V"] < 13.5
        assert driver.exchange({"I": -4.0}, 0.02)["I"] == -4.0
    assert wait_received(proc, "SYST:LOCK OFF")[-2:] == ["OUTP?", "SYST:LOCK OFF"]


def test_ea_profile_command_by_command(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0", "--profile", "ea")
    with (driver := visa(address, "&profile=ea")):
        mark = len(proc.lines("stderr"))
        assert driver.exchange({"I": 7.25}, 0.0)["I"] == 7.25
        assert wait_received(proc, "MEAS:CURR?", mark)[-7:] == [
            "SINK:CURR 7.250",
            "SINK:CURR?",
            "OUTP ON",
            "OUTP?",
            "SYST:ERR?",
            "MEAS:VOLT?",
            "MEAS:CURR?",
        ]


def test_refused_setpoint_names_the_instrument_error(spawn: Spawner) -> None:
    _proc, address = sim(spawn, "--tcp", "0")
    with (driver := visa(address)):
        driver.exchange({"I": 10.0}, 0.0)
        with pytest.raises(DriverError, match=r"set to 500, reads back 10 \(instrument: -222"):
            driver.exchange({"I": 500.0}, 0.1)
        assert driver.measure()["I"] == 10.0


def test_dead_instrument_and_open_again(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0")
    port = address.rsplit(":", 1)[1]
    driver = visa(address, "&timeout=0.3")
    driver.open()
    driver.exchange({"I": 2.0}, 0.0)
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match="unreachable"):
        driver.check()  # a raw socket through VISA: found at the first write after a timeout
    assert time.monotonic() - t0 < 2.0
    driver.close()
    with pytest.raises(DriverError, match="cannot open instrument"):
        driver.open()
    again, _ = sim(spawn, "--tcp", port)
    driver.open()
    assert driver.exchange({"I": 3.0}, 0.0)["I"] == 3.0
    driver.close()
    assert wait_received(again, "SYST:LOCK OFF")[0] == "*CLS"


def test_frozen_instrument_after_n_timeouts(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0")
    driver = visa(address, "&timeout=0.2&timeouts=3")
    driver.open()
    try:
        proc.signal(signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match="3 consecutive timeouts"):
            driver.measure()
        assert 0.6 <= time.monotonic() - t0 < 5.0
        proc.signal(signal.SIGCONT)
        got = driver.measure()  # the late replies are drained, never read as this answer
        assert got["I"] == 0.0 and 10.0 < got["V"] < 14.0
    finally:
        proc.signal(signal.SIGCONT)
        driver.close()


def test_unreachable_resources_are_one_line() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        dead = sock.getsockname()[1]
    for url, what in (
        (f"scpi+visa://TCPIP::127.0.0.1::{dead}::SOCKET?backend=@py", "cannot open instrument"),
        ("scpi+visa://GPIB0::12::INSTR?backend=@py", "cannot open instrument GPIB0::12::INSTR"),
        ("scpi+visa://NOT-A-RESOURCE?backend=@py", "cannot open instrument"),
        ("scpi+visa://GPIB0::12::INSTR?backend=@nosuch", "no VISA library"),
    ):
        with pytest.raises(DriverError, match=what) as info:
            scpi(url).open()
        assert "\n" not in str(info.value), url
