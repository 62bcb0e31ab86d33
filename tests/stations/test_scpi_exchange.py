"""The SCPI driver's step as one line, and the calls a station makes around it: configure from
the station's limits, the shortest step it can keep, the idle check, and opening again.

The dialogues are the simulator's `--trace`, byte for byte, on real ptys and TCP sockets.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from hilmesh.components import registry
from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import DriverError
from hilmesh.stations.links.scpi_profile import load_profile
from tests.conftest import Spawner, wait_until
from tests.stations.test_scpi import RATING, fake, received, scpi, sim, wait_received

STEP = "SINK:CURR 10;:SINK:CURR?;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?"


@pytest.mark.timeout(30)
def test_a_step_is_one_line_and_a_reversal_two(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty", "--soc", "0.8")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&vmax=14.4")):
        first = driver.exchange({"I": 12.5}, 0.0)  # output still off: command by command
        assert first["I"] == 12.5
        assert wait_received(proc, "MEAS:VOLT?;:MEAS:CURR?")[-2:] == [
            "SYST:ERR?",
            "MEAS:VOLT?;:MEAS:CURR?",
        ]
        mark = len(proc.lines("stderr"))
        got = driver.exchange({"I": 10.0}, 0.01)
        assert wait_received(proc, STEP, mark) == [STEP]
        assert got["I"] == 10.0 and 11.0 < got["V"] < 13.5
        mark = len(proc.lines("stderr"))
        driver.exchange({"I": 10.0}, 0.02)  # nothing to write: the error queue and the readings
        assert wait_received(proc, "SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?", mark)[-1:] == [
            "SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?"
        ]
        mark = len(proc.lines("stderr"))
        got = driver.exchange({"I": -4.0}, 0.03)  # the old direction off and verified first
        last = (
            "SOUR:VOLT 14.4;:SOUR:CURR 4;:SOUR:VOLT?;:SOUR:CURR?;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?"
        )
        assert wait_received(proc, last, mark) == ["SINK:CURR 0;:SINK:CURR?;:SYST:ERR?", last]
        assert got["I"] == -4.0
        replies = [line for line in proc.lines("stderr")[mark:] if line.startswith("< ")]
        assert replies[0] == '< +0.00000000E+00;0,"No error"'


@pytest.mark.timeout(30)
def test_lockstep_exchange_matches_the_model(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty", "--clock", "command", "--soc", "0.6")
    model = registry.model(registry.rating(RATING))
    state = model.initial(SOC=0.6)
    currents = [0.0, 5.0, 12.5, 40.0, -7.25, -20.0, 3.0, 0.0] * 4
    dt = 0.01
    url = f"scpi+serial://{path}?spacing=0&clock=command&vmax=14.7&measure=V"
    with (driver := scpi(url)):
        for k, current in enumerate(currents):
            got = driver.exchange({"I": current}, k * dt)
            state, out = model.step(state, {"I": current}, dt)
            assert got["V"] == pytest.approx(out["V"], rel=1e-8), k
    lines = wait_received(proc, "SYST:LOCK OFF")
    assert sum(line.count("SIM:STEP 0.01") for line in lines) == len(currents) - 1
    measuring = [line for line in lines if "MEAS:VOLT?" in line]
    assert len(measuring) == len(currents)  # one measuring line per step
    assert sum(";:MEAS:VOLT?" in line for line in measuring) == len(currents) - 1  # in the step


@pytest.mark.timeout(30)
def test_refused_setpoint_in_a_compound_line(spawn: Spawner) -> None:
    _proc, path = sim(spawn, "--pty")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0")):
        driver.exchange({"I": 10.0}, 0.0)
        assert driver.exchange({"I": 10.0}, 0.1)["I"] == 10.0
        with pytest.raises(
            DriverError,
            match=r"sink_current set to 500, reads back 10 "
            r"\(instrument: -222 Data out of range\)",
        ):
            driver.exchange({"I": 500.0}, 0.2)  # the simulated unit's range is 200 A
        assert driver.measure()["I"] == 10.0  # the output never saw it
        assert driver.exchange({"I": 11.0}, 0.3)["I"] == 11.0  # re-written and read back


@pytest.mark.timeout(30)
def test_protection_trip_reported_by_the_step_line(spawn: Spawner) -> None:
    _proc, path = sim(spawn, "--pty")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&sink_ocp=30")):
        driver.exchange({"I": 20.0}, 0.0)
        with pytest.raises(DriverError, match=r"after setpoint: 204 Sink overcurrent"):
            driver.exchange({"I": 29.0}, 0.1)  # accepted ...
            driver.exchange({"I": 35.0}, 0.2)  # ... refused by the instrument's protection


@pytest.mark.timeout(30)
def test_short_reply_to_a_compound_line_is_an_error(spawn: Spawner) -> None:
    # A unit that answers one field where three were asked for (no compound support).
    proc, path = fake(spawn, {"MEAS:VOLT?;:MEAS:CURR?": ["12.5"]})
    with (
        scpi(f"scpi+serial://{path}?spacing=0&timeout=0.3") as driver,
        pytest.raises(DriverError, match=r"1 replies to 2 queries"),
    ):
        driver.measure()
    wait_received(proc, "MEAS:VOLT?;:MEAS:CURR?")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&timeout=0.3&compound=false")):
        mark = len(received(proc))
        driver.read_number("measure_voltage")
        assert "MEAS:VOLT?;:MEAS:CURR?" not in received(proc, mark)


@pytest.mark.timeout(30)
def test_frozen_during_a_step_repeats_only_the_queries(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty")
    driver = scpi(f"scpi+serial://{path}?spacing=0&timeout=0.2&timeouts=3")
    driver.open()
    try:
        driver.exchange({"I": 5.0}, 0.0)
        proc.signal(signal.SIGSTOP)
        with pytest.raises(DriverError, match="3 consecutive timeouts"):
            driver.exchange({"I": 6.0}, 0.1)
        mark = len(proc.lines("stderr"))
        proc.signal(signal.SIGCONT)
        queries = "SINK:CURR?;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?"
        wait_until(
            lambda: received(proc, mark).count(queries) >= 2,
            timeout=10,
            message="the repeated queries reaching the thawed simulator",
        )
        assert received(proc, mark)[0] == "SINK:CURR 6;:" + queries  # the setpoint sent once
        got = driver.exchange({"I": 6.0}, 0.2)  # late replies never answer this step
        assert got["I"] == 6.0 and 10.0 < got["V"] < 14.0
    finally:
        proc.signal(signal.SIGCONT)
        driver.close()


@pytest.mark.timeout(30)
def test_check_and_open_again_on_the_same_url(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0")
    port = address.rsplit(":", 1)[1]
    driver = scpi(f"scpi+tcp://{address}?spacing=0&timeout=0.3")
    driver.open()
    driver.check()
    driver.exchange({"I": 2.0}, 0.0)
    proc.kill()
    proc.wait()
    with pytest.raises(DriverError, match=r"unreachable|timeouts"):
        for _ in range(3):  # the first write may still go out before the reset arrives
            driver.check()
    driver.close()  # records what it could not do, never raises
    assert driver.info()["safe_errors"]
    again, _ = sim(spawn, "--tcp", port)  # an instrument back on the same URL
    driver.open()
    assert driver.exchange({"I": 3.0}, 0.0)["I"] == 3.0
    driver.check()
    driver.close()
    assert "SYST:LOCK OFF" in received(again)


@pytest.mark.timeout(30)
def test_check_notices_another_instrument(spawn: Spawner) -> None:
    _proc, path = fake(spawn, {"*IDN?": ["fake,instrument,0,0", "other,unit,1,1"]})
    with (
        scpi(f"scpi+serial://{path}?spacing=0&timeout=0.3") as driver,
        pytest.raises(DriverError, match="another instrument answers"),
    ):
        driver.check()


# -- configure and min_step: no instrument -------------------------------------------------------
def test_configure_takes_the_voltage_limits_from_the_station() -> None:
    battery = registry.rating(RATING)
    driver = scpi("scpi+serial:///dev/null?spacing=0")
    driver.configure({"V": (7.2, 14.7), "I": (-100.0, 150.0)}, battery)
    assert (driver.vmin, driver.vmax) == (7.2, 14.7)
    driver = scpi("scpi+serial:///dev/null?spacing=0&vmin=6&vmax=15")  # the URL's own win
    driver.configure({"V": (7.2, 14.7)}, battery)
    assert (driver.vmin, driver.vmax) == (6.0, 15.0)
    driver = scpi("scpi+serial:///dev/null?spacing=0")
    driver.configure({"I": (0.0, 150.0)}, battery)  # never charges: no charge limit needed
    assert (driver.vmin, driver.vmax) == (0.0, None)
    with pytest.raises(ConfigError, match=r"vmax: charging \(I < 0\) needs a charge voltage"):
        scpi("scpi+serial:///dev/null").configure({"I": (-10.0, 10.0)}, battery)
    with pytest.raises(ConfigError, match="vmin 9 V is not below vmax 8 V"):
        scpi("scpi+serial:///dev/null?vmin=9&vmax=8").configure({}, battery)


def test_configure_refuses_a_profile_that_cannot_drive_the_component(tmp_path: Path) -> None:
    text = load_profile("generic").origin
    lines = Path(text).read_text(encoding="utf-8").splitlines()
    for name in ("sink_power", "source_current"):
        profile = tmp_path / f"no-{name}.toml"
        profile.write_text(
            "\n".join(line for line in lines if not line.startswith(name + " ")), encoding="utf-8"
        )
        driver = scpi(f"scpi+serial:///dev/null?profile={profile}&vmax=14")
        rating, what = (
            (registry.rating("anl-pem-50kw"), "cannot set sink_power")
            if name == "sink_power"
            else (registry.rating(RATING), "cannot source current")
        )
        with pytest.raises(ConfigError, match=what):
            driver.configure({"I": (-10.0, 10.0)}, rating)


def test_min_step_counts_spacing_lines_and_the_wire() -> None:
    compound = scpi("scpi+serial:///dev/null?spacing=0.005")
    assert compound.min_step() == pytest.approx(2 * 0.005)  # a reversal: two lines
    separate = scpi("scpi+serial:///dev/null?spacing=0.005&compound=false")
    assert separate.min_step() == pytest.approx((3 + 3 + 1 + 2) * 0.005)
    slow = scpi("scpi+serial:///dev/null?spacing=0&baud=9600")  # a real UART at 9600 baud
    assert 0.1 < slow.min_step() < 0.3
    assert scpi("scpi+tcp://127.0.0.1:5025?spacing=0&baud=9600").min_step() == 0.0
    assert scpi("scpi+serial:///dev/null?spacing=0").min_step() == 0.0  # a pty or USB CDC


def test_timing_of_the_two_paths_on_a_pty(spawn: Spawner) -> None:
    """An order, not a speed: one line per step writes fewer lines than command by command."""
    _proc, path = sim(spawn, "--pty")
    counts = {}
    for compound in ("true", "false"):
        with (driver := scpi(f"scpi+serial://{path}?spacing=0&compound={compound}")):
            for k in range(20):
                driver.exchange({"I": 1.0 + k}, k * 0.01)
            counts[compound] = driver.info()["counters"]["sent"]
    assert counts["true"] < counts["false"] / 2
