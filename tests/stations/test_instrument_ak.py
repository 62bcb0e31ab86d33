"""The AK dyno: the simulated controller in-process (modes, refusals, watchdog), then the AK
driver against the real `instrument-sim --model engine|motor` child over a pty and TCP.
"""

from __future__ import annotations

import os
import time
import tty

import pytest

from hilmesh.components import registry
from hilmesh.emulators.instrument.ak import AkDyno, parse
from hilmesh.mesh.codec import Message, decode, encode
from hilmesh.mesh.events import EventStream
from hilmesh.stations.daemon.core import FAULT, STANDBY, StationCore
from hilmesh.stations.daemon.limits import Envelope
from hilmesh.stations.drivers import DriverError, driver_for_url
from hilmesh.stations.drivers.ak import RPM, AkDriver
from hilmesh.stations.drivers.ak_wire import AkCode, AkMode
from tests.conftest import Proc, Spawner

ENGINE = "toyota-1p8l-90kw"
MOTOR = "prius-pm-30kw"


class Clock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def dyno(rating: str = ENGINE, watchdog: float = 0.0) -> tuple[AkDyno, Clock]:
    now = Clock()
    return AkDyno(registry.model(registry.rating(rating)), watchdog=watchdog, now=now), now


def test_frames_parse_strictly() -> None:
    assert parse(" EDRZ K0 3000") == ("EDRZ", "K0", "3000")
    assert parse(" ASTZ K0") == ("ASTZ", "K0", "")
    assert parse(" ASTZ") == ("ASTZ", "", "")
    for bad in ("", " AST", " astz K0", " ASTZK0", " A1TZ K0"):
        assert parse(bad) is None, bad


def test_the_modes_are_one_closed_set_both_ends_share() -> None:
    """The emulator keeps its mode as an AkMode, the wire word of which the driver compares."""
    assert [m.value for m in AkMode] == ["SREM", "STBY", "SMAN"]
    assert f" {AkCode.STATUS} K0" == " ASTZ K0" and AkCode("EWDG") is AkCode.WATCHDOG
    d, _ = dyno()
    assert d.mode is AkMode.MANUAL
    for code, mode in (("SREM", AkMode.REMOTE), ("STBY", AkMode.STANDBY), ("SMAN", AkMode.MANUAL)):
        assert d.handle(f" {code} K0") == f" {code} 0"
        assert d.mode is mode
        assert d.handle(" ASTZ K0") == f" ASTZ 0 {mode.value} OK"


def test_modes_refusals_and_ranges() -> None:
    d, _ = dyno()
    assert d.handle(" ASTZ K0") == " ASTZ 0 SMAN OK"
    assert d.handle(" EGAS K0 40") == " EGAS 1"  # manual: the front panel is in charge
    assert d.handle(" STBY K0") == " STBY 1"
    assert d.handle(" SREM K0") == " SREM 0"
    assert d.handle(" EDRZ K0 3000") == " EDRZ 0"
    assert d.handle(" EGAS K0 40") == " EGAS 0"
    model = registry.model(registry.rating(ENGINE))
    _, out = model.step(None, {"omega": 3000 * RPM, "theta_cmd": 0.4}, 0.0)
    assert d.handle(" ADRM K0") == f" ADRM 0 {out['T']:.6g}"
    assert d.handle(" EDRZ K0 90000") == " EDRZ 3"  # beyond the rating's speed limit
    assert d.handle(" EGAS K0 140") == " EGAS 3"
    assert d.handle(" EGAS K0 nan") == " EGAS 5"
    assert d.handle(" ADRZ K0") == " ADRZ 0 3000"  # unchanged
    assert d.handle(" XXXX K0") == " XXXX 4"
    assert d.handle(" ASTF K0") == " ASTF 0 1 1 3 3 5 4"
    assert d.handle(" ASTF K0") == " ASTF 0 0"
    assert d.handle(" STBY K0") == " STBY 0"  # drive disabled: torque command to zero
    assert d.handle(" AGAS K0") == " AGAS 0 0"
    assert d.handle(" EGAS K0 10") == " EGAS 2"
    assert d.handle(" EGAS K0 0") == " EGAS 0"


def test_watchdog_latches_a_fault_until_reset() -> None:
    d, now = dyno(watchdog=1.0)
    d.handle(" SREM K0")
    d.handle(" EGAS K0 30")
    now.t += 0.6
    assert d.poll() == pytest.approx(0.4)
    now.t += 0.5
    assert d.poll() is None
    assert d.handle(" ASTZ K0") == " ASTZ 0 STBY FAULT"
    assert d.handle(" AGAS K0") == " AGAS 0 0"
    assert d.handle(" SREM K0") == " SREM 9"  # latched
    assert d.handle(" SRES K0") == " SRES 0"
    assert d.handle(" SREM K0") == " SREM 0"


def start(spawn: Spawner, rating: str, *extra: str) -> tuple[Proc, str]:
    model = "engine" if rating == ENGINE else "motor"
    proc = spawn.python(
        "-m", "hilmesh.cli.instrument_sim", "--model", model, "--rating", rating, "--trace", *extra
    )
    return proc, proc.wait_line(r"^hilmesh instrument-sim: (pty|tcp) ", timeout=20).split()[-1]


def ak(url: str) -> AkDriver:
    driver = driver_for_url(url)
    assert isinstance(driver, AkDriver)
    return driver


def frames(proc: Proc, last: str) -> list[str]:
    proc.wait_line("^> " + last + "$", stream="stderr", timeout=10)
    return [line[2:] for line in proc.lines("stderr") if line.startswith("> ")]


@pytest.mark.timeout(30)
def test_raw_bytes_on_the_wire(spawn: Spawner) -> None:
    _proc, path = start(spawn, ENGINE, "--pty")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        os.write(fd, b"noise\x02 ASTZ K0\x03")
        reply = b""
        while not reply.endswith(b"\x03"):
            reply += os.read(fd, 64)
        assert reply == b"\x02 ASTZ 0 SMAN OK\x03"
    finally:
        os.close(fd)


@pytest.mark.timeout(30)
def test_handover_dialogue_and_engine_torque(spawn: Spawner) -> None:
    proc, path = start(spawn, ENGINE, "--pty")
    model = registry.model(registry.rating(ENGINE))
    with (driver := ak(f"ak+serial://{path}?spacing=0&watchdog=2")):
        assert driver.info()["mode"] == "STBY"
        driver.apply({"omega": 3000 * RPM, "theta_cmd": 0.5}, 0.0)
        got = driver.measure()
        _, out = model.step(None, {"omega": 3000 * RPM, "theta_cmd": 0.5}, 0.0)
        assert got["T"] == pytest.approx(out["T"], rel=1e-5)
        assert got["omega"] == pytest.approx(3000 * RPM, rel=1e-6)
        with pytest.raises(DriverError, match=r"status 3 \(out of range\); error list '3'"):
            driver.apply({"omega": 20000 * RPM}, 0.1)
        assert driver.measure()["omega"] == pytest.approx(3000 * RPM, rel=1e-6)
    assert frames(proc, " SMAN K0") == [
        " ASTZ K0",
        " SREM K0",
        " EWDG K0 2",
        " STBY K0",
        " ASTZ K0",  # connect: park in standby
        " SREM K0",
        " EDRZ K0 3000",
        " ADRZ K0",
        " EGAS K0 50",
        " AGAS K0",  # drive on, set
        " ADRM K0",
        " ADRZ K0",  # measure
        " EDRZ K0 20000",
        " ASTF K0",  # refused, error list read
        " ADRM K0",
        " ADRZ K0",
        " EGAS K0 0",
        " STBY K0",
        " SMAN K0",  # safe: torque to zero, drive off; hand back
    ]


@pytest.mark.timeout(30)
def test_motor_over_tcp_and_a_latched_fault(spawn: Spawner) -> None:
    proc, address = start(spawn, MOTOR, "--tcp", "0")
    driver = ak(f"ak+tcp://{address}?component=motor&spacing=0&watchdog=0.3")
    driver.open()
    driver.apply({"V": 200.0, "Omega": 100.0, "theta": 0.25}, 0.0)
    got = driver.measure()
    assert got["I"] > 0 and got["T"] > 0 and got["Omega"] == pytest.approx(100.0, rel=1e-5)
    proc.wait_line(r"^! watchdog", stream="stderr", timeout=10)  # we went quiet: it trips
    with pytest.raises(DriverError, match="fault latched"):
        driver.apply({"theta": 0.1}, 1.0)
    driver.close()
    again = ak(f"ak+tcp://{address}?component=motor&spacing=0")
    with pytest.raises(DriverError, match="latched fault"):
        again.open()  # opening does not clear it
    again.reset_fault()  # an operator's reset, on the closed driver
    again.open()
    assert again.info()["mode"] == "STBY"
    again.close()
    assert " SRES K0" in frames(proc, " SMAN K0")


@pytest.mark.timeout(30)
def test_a_station_reset_clears_the_controllers_latched_fault(spawn: Spawner) -> None:
    """The controller's watchdog latches while the station is quiet; the station faults on its
    next command; the operator's reset clears the controller too, and the run goes on."""
    proc, path = start(spawn, ENGINE, "--pty")
    driver = ak(f"ak+serial://{path}?spacing=0&watchdog=0.3")
    driver.open()
    meas: list[Message] = []
    core = StationCore(
        name="dyno",
        component="engine",
        rating=registry.rating(ENGINE),
        inputs=("omega", "theta_cmd"),
        outputs=("T",),
        driver=driver,
        envelope=Envelope({"omega": (0.0, 600.0), "theta_cmd": (0.0, 1.0), "T": (-50.0, 200.0)}),
        cmd_timeout=30.0,
        put_meas=lambda b: meas.append(decode(b)),
        events=EventStream("dyno"),  # never started: the test reads no events
        step=0.01,
    )

    def cmd(k: int) -> None:
        core.on_cmd(encode(Message(k, k * 0.01, {"omega": 2000 * RPM, "theta_cmd": 0.3})))

    try:
        core.arm()
        cmd(0)
        assert [m.k for m in meas] == [0]
        proc.wait_line(r"^! watchdog", stream="stderr", timeout=10)
        cmd(1)
        assert core.state == FAULT and "fault latched" in str(core.fault)
        assert core.reset() == {"ok": True, "state": STANDBY, "fault": None}
        core.arm()
        cmd(0)
        assert [m.k for m in meas] == [0, 0] and meas[-1].signals["T"] > 0
    finally:
        driver.close()


@pytest.mark.timeout(30)
def test_unplugged_dyno_raises_at_once(spawn: Spawner) -> None:
    proc, path = start(spawn, ENGINE, "--pty")
    driver = ak(f"ak+serial://{path}?spacing=0&timeout=2")
    driver.open()
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match="unreachable"):
        driver.measure()
    assert time.monotonic() - t0 < 1.0
    driver.close()  # safe() records, never raises
    assert driver.info()["safe_errors"]


def test_bad_settings() -> None:
    from hilmesh.errors import ConfigError

    for url, what in (
        ("ak+serial:///dev/null?component=boiler", "component"),
        ("ak+serial:///dev/null?measure=P", "cannot measure"),
        ("ak+serial:///dev/null?speed=3", "unknown setting"),
        ("ak+tcp://127.0.0.1", "host:port"),
    ):
        with pytest.raises(ConfigError, match=what):
            driver_for_url(url)
    driver = ak("ak+serial:///dev/null")
    with pytest.raises(DriverError, match="no setpoint 'T'"):
        driver.apply({"T": 5.0}, 0.0)
    with pytest.raises(DriverError, match="not finite"):
        driver.apply({"omega": float("inf")}, 0.0)


@pytest.mark.timeout(30)
def test_step_budget_idle_check_and_open_again(spawn: Spawner) -> None:
    # A step writes and reads back each setpoint and reads each measured signal: 6 frames for
    # an engine (2 setpoints, T and omega), each after `spacing`.
    assert ak("ak+serial:///dev/null?spacing=0.01").min_step() == pytest.approx(0.06)
    assert ak("ak+serial:///dev/null?component=motor&spacing=0.01").min_step() == pytest.approx(
        0.09
    )
    assert ak("ak+serial:///dev/null?spacing=0").min_step() == 0.0  # a pty ignores the baud
    assert ak("ak+serial:///dev/null?spacing=0&baud=9600").min_step() > 0.1  # a real UART
    proc, address = start(spawn, ENGINE, "--tcp", "0")
    driver = ak(f"ak+tcp://{address}?spacing=0&timeout=0.3")
    for _ in range(2):  # open after close: the station's reset
        driver.open()
        driver.check()
        got = driver.exchange({"omega": 2000 * RPM, "theta_cmd": 0.3}, 0.0)
        assert got["omega"] == pytest.approx(2000 * RPM, rel=1e-6) and got["T"] > 0
        driver.close()
    driver.open()
    proc.kill()
    proc.wait()
    with pytest.raises(DriverError, match=r"unreachable|timeouts"):
        for _ in range(3):
            driver.check()
    driver.close()
