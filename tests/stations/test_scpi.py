"""The SCPI driver end to end: real pyserial on real ptys and TCP sockets, simulator children.

Dialogues are compared byte for byte from the simulator's `--trace`. Failures are made for real:
the child is killed (unplugged), stopped with SIGSTOP (frozen), or replaced by a tiny fake
instrument that answers junk or ignores setpoints.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from hilmesh.components import registry
from hilmesh.stations.drivers import DriverError, driver_for_url
from hilmesh.stations.drivers.scpi import ScpiDriver
from tests.conftest import Proc, Spawner, wait_until

RATING = "odyssey-pc680"
READY = r"^hilmesh instrument-sim: (pty|tcp) "

# A fake instrument on its own pty: answers queries from a table of reply lists (consumed in
# order, the last one repeats; null = stay silent). SIGUSR1 closes the master: the port vanishes
# while the process lives, like a USB adapter pulled out.
FAKE = r"""
import json, os, signal, sys, tty
table = {k.encode(): [None if r is None else r.encode("latin-1") for r in v]
         for k, v in json.loads(sys.argv[1]).items()}
master, slave = os.openpty()
tty.setraw(slave)
signal.signal(signal.SIGUSR1, lambda *_: os.close(master))
print("fake pty", os.ttyname(slave), flush=True)
buf = b""
while True:
    try:
        data = os.read(master, 4096)
    except OSError:
        signal.pause()
        continue
    buf += data
    while b"\n" in buf:
        line, buf = buf.split(b"\n", 1)
        line = line.strip()
        sys.stderr.write("> " + line.decode("latin-1") + "\n")
        if not line.endswith(b"?"):
            continue
        replies = table.get(line, [b"0"])
        reply = replies.pop(0) if len(replies) > 1 else replies[0]
        if reply is not None:
            os.write(master, reply + b"\n")
"""
BASE = {"*IDN?": ["fake,instrument,0,0"], "SYST:ERR?": ['0,"No error"'], "OUTP?": ["0"]}


def sim(spawn: Spawner, *extra: str) -> tuple[Proc, str]:
    """The instrument-sim command as a child; its module entry skips the other commands' imports
    (test_instrument runs it as `python -m hilmesh instrument-sim`)."""
    proc = spawn.python(
        "-m",
        "hilmesh.cli.instrument_sim",
        "--model",
        "battery",
        "--rating",
        RATING,
        "--trace",
        *extra,
    )
    return proc, proc.wait_line(READY, timeout=20).split()[-1]


def fake(spawn: Spawner, replies: dict[str, list[str | None]]) -> tuple[Proc, str]:
    proc = spawn.python("-c", FAKE, json.dumps({**BASE, **replies}))
    return proc, proc.wait_line(r"^fake pty ", timeout=20).split()[-1]


def received(proc: Proc, start: int = 0) -> list[str]:
    """Lines the instrument received, from the trace on its stderr."""
    return [line[2:] for line in proc.lines("stderr")[start:] if line.startswith("> ")]


def wait_received(proc: Proc, last: str, start: int = 0) -> list[str]:
    proc.wait_line("^> " + last.replace("?", r"\?") + "$", stream="stderr", timeout=10, start=start)
    return received(proc, start)


def scpi(url: str) -> ScpiDriver:
    driver = driver_for_url(url)
    assert isinstance(driver, ScpiDriver)
    return driver


CONNECT_GENERIC = [
    "*CLS",
    "*IDN?",
    "SYST:LOCK ON",
    "OUTP OFF",
    "OUTP?",
    "SOUR:CURR 0",
    "SOUR:CURR?",
    "SINK:CURR 0",
    "SINK:CURR?",
    "SINK:POW 0",
    "SINK:POW?",
    "VOLT:PROT 15",
    "VOLT:PROT?",
    "CURR:PROT 100",
    "CURR:PROT?",
    "POW:PROT?",
    "SINK:CURR:PROT 120",
    "SINK:CURR:PROT?",
    "SYST:COMM:WDOG 2",
    "SYST:COMM:WDOG?",
    "SYST:ERR?",
    "SIM:FAUL:CAT?",  # the instrument is its profile's emulator: which physical faults it takes
]


@pytest.mark.timeout(30)
def test_dialogue_over_a_pty_is_byte_exact(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty", "--soc", "0.8")
    url = f"scpi+serial://{path}?spacing=0&ovp=15&ocp=100&sink_ocp=120&watchdog=2&vmax=14.4"
    with (driver := scpi(url)):
        assert wait_received(proc, "SIM:FAUL:CAT?") == CONNECT_GENERIC
        assert driver.info()["protections"] == {
            "ovp": 15.0,
            "ocp": 100.0,
            "opp": 6000.0,
            "sink_ocp": 120.0,
        }
        assert driver.identity == "hilmesh,generic-supply,SIM0001,1.0"
        mark = len(proc.lines("stderr"))
        driver.apply({"I": 12.5}, 0.0)  # discharge: the instrument sinks
        assert wait_received(proc, "SYST:ERR?", mark) == [
            "SOUR:VOLT 0",
            "SOUR:VOLT?",
            "SINK:CURR 12.5",
            "SINK:CURR?",
            "OUTP ON",
            "OUTP?",
            "SYST:ERR?",
        ]
        mark = len(proc.lines("stderr"))
        driver.apply({"I": -4.0}, 0.01)  # charge: opposite direction zeroed first
        assert wait_received(proc, "SYST:ERR?", mark) == [
            "SINK:CURR 0",
            "SINK:CURR?",
            "SOUR:VOLT 14.4",
            "SOUR:VOLT?",
            "SOUR:CURR 4",
            "SOUR:CURR?",
            "SYST:ERR?",
        ]
        got = driver.measure()  # one compound line, one reply line
        assert got["I"] == -4.0 and 11.0 < got["V"] < 14.4  # battery convention: charging < 0
        assert wait_received(proc, "MEAS:VOLT?;:MEAS:CURR?", mark)[-1] == "MEAS:VOLT?;:MEAS:CURR?"
        mark = len(proc.lines("stderr"))
    assert wait_received(proc, "SYST:LOCK OFF", mark) == [
        "SOUR:CURR 0",
        "SINK:CURR 0",
        "SINK:POW 0",
        "OUTP OFF",
        "OUTP?",
        "SYST:LOCK OFF",
    ]


@pytest.mark.timeout(30)
def test_dialogue_over_tcp_with_the_ea_profile(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0", "--profile", "ea")
    url = f"scpi+tcp://{address}?profile=ea&spacing=0&ovp=15&ocp=50&watchdog=1.5"
    with (driver := scpi(url)):
        assert wait_received(proc, "SIM:FAUL:CAT?") == [
            "*CLS",
            "*IDN?",
            "SYST:LOCK ON",
            "OUTP OFF",
            "OUTP?",
            "SOUR:CURR 0.000",
            "SOUR:CURR?",
            "SINK:CURR 0.000",
            "SINK:CURR?",
            "SINK:POW 0.000",
            "SINK:POW?",
            "SOUR:VOLT:PROT 15.000",
            "SOUR:VOLT:PROT?",
            "SOUR:CURR:PROT 50.000",
            "SOUR:CURR:PROT?",
            "SOUR:POW:PROT?",
            "SINK:CURR:PROT?",
            "SYST:COMM:WATC 1.500",
            "SYST:COMM:WATC?",
            "SYST:ERR?",
            "SIM:FAUL:CAT?",
        ]
        assert driver.identity.startswith("EA Elektro-Automatik")
        mark = len(proc.lines("stderr"))
        driver.apply({"I": 7.25}, 0.0)
        assert wait_received(proc, "SYST:ERR?", mark) == [
            "SOUR:VOLT 0.000",
            "SOUR:VOLT?",
            "SINK:CURR 7.250",
            "SINK:CURR?",
            "OUTP ON",
            "OUTP?",
            "SYST:ERR?",
        ]
        assert proc.wait_line(r"^< 7\.250 A$", stream="stderr", start=mark)  # units in replies
        assert driver.measure()["I"] == 7.25


@pytest.mark.timeout(30)
def test_out_of_range_setpoint_is_refused_and_changes_nothing(spawn: Spawner) -> None:
    _proc, path = sim(spawn, "--pty")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0")):
        driver.apply({"I": 10.0}, 0.0)
        assert driver.measure()["I"] == 10.0
        with pytest.raises(
            DriverError,
            match=r"sink_current set to 500, reads back 10 "
            r"\(instrument: -222 Data out of range\)",
        ):
            driver.apply({"I": 500.0}, 0.1)  # the simulated unit's range is 200 A
        assert driver.measure()["I"] == 10.0  # the output never saw it
        driver.apply({"I": 10.0}, 0.2)  # known state again: everything re-written and read back
        assert driver.measure()["I"] == 10.0


@pytest.mark.timeout(30)
def test_refusal_in_the_error_queue_raises(spawn: Spawner) -> None:
    _proc, path = sim(spawn, "--pty")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&sink_ocp=30")):
        with pytest.raises(DriverError, match=r"output did not turn on.*204 Sink overcurrent"):
            driver.apply({"I": 35.0}, 0.0)  # accepted setpoint, but the protection trips
        assert driver.measure()["I"] == 0.0


@pytest.mark.timeout(30)
def test_a_tripped_protection_holds_until_an_operators_reset(spawn: Spawner) -> None:
    _proc, path = sim(spawn, "--pty")
    url = f"scpi+serial://{path}?spacing=0&sink_ocp=30"
    with (driver := scpi(url)), pytest.raises(DriverError, match="204 Sink overcurrent"):
        driver.apply({"I": 35.0}, 0.0)
    with (driver := scpi(url)), pytest.raises(DriverError, match="output did not turn on"):
        driver.apply({"I": 5.0}, 0.0)  # opening again does not clear the alarm
    driver = scpi(url)
    driver.reset_fault()  # on the closed driver, as the station's reset calls it
    with driver:
        driver.apply({"I": 5.0}, 0.0)
        assert driver.measure()["I"] == 5.0


@pytest.mark.timeout(30)
def test_instrument_watchdog_armed_by_the_driver_trips(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty")
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&watchdog=0.3")):
        driver.apply({"I": 5.0}, 0.0)
        proc.wait_line(r"^! watchdog tripped: output off$", stream="stderr", timeout=10)
        assert driver.measure()["I"] == 0.0
        with pytest.raises(DriverError, match="301 Communication watchdog expired"):
            driver.apply({"I": 5.0}, 1.0)


@pytest.mark.timeout(30)
def test_lockstep_through_the_serial_path_matches_the_model(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty", "--clock", "command", "--soc", "0.6")
    model = registry.model(registry.rating(RATING))
    state = model.initial(SOC=0.6)
    currents = [0.0, 5.0, 12.5, 40.0, -7.25, -20.0, 3.0, 0.0] * 4
    dt = 0.01
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&clock=command&vmax=14.7&measure=V")):
        for k, current in enumerate(currents):
            driver.apply({"I": current}, k * dt)
            state, out = model.step(state, {"I": current}, dt)
            assert driver.measure()["V"] == pytest.approx(out["V"], rel=1e-8), k
        assert driver.info()["clock"] == "command"
    assert wait_received(proc, "SYST:LOCK OFF").count("SIM:STEP 0.01") == len(currents) - 1


@pytest.mark.timeout(30)
def test_unplugged_instrument_raises_at_once(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty")
    driver = scpi(f"scpi+serial://{path}?spacing=0&timeout=2")
    driver.open()
    driver.apply({"I": 5.0}, 0.0)
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match="unreachable"):
        driver.measure()
    assert time.monotonic() - t0 < 1.0  # no timeout waited for: the port itself failed
    driver.safe()  # never raises, records instead
    assert driver.info()["safe_errors"]
    driver.close()


@pytest.mark.timeout(30)
def test_port_vanishes_while_the_process_lives(spawn: Spawner) -> None:
    proc, path = fake(spawn, {"MEAS:VOLT?": ["12.5"]})
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&timeout=2")):
        assert driver.read_number("measure_voltage") == 12.5
        proc.signal(signal.SIGUSR1)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match="unreachable"):
            for _ in range(100):  # the hang-up reaches the slave a moment after the signal
                driver.read_number("measure_voltage")
        assert time.monotonic() - t0 < 2.0


@pytest.mark.timeout(30)
def test_dead_socket_raises_at_once(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0")
    driver = scpi(f"scpi+tcp://{address}?spacing=0&timeout=2")
    driver.open()
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match="unreachable"):
        driver.measure()
    assert time.monotonic() - t0 < 1.0
    driver.close()
    with pytest.raises(DriverError, match="cannot open instrument"):
        scpi(f"scpi+tcp://{address}?spacing=0").open()


@pytest.mark.timeout(30)
def test_frozen_instrument_fails_after_n_timeouts(spawn: Spawner) -> None:
    proc, path = sim(spawn, "--pty")
    driver = scpi(f"scpi+serial://{path}?spacing=0&timeout=0.2&timeouts=3")
    driver.open()
    try:
        assert driver.measure()["I"] == 0.0
        proc.signal(signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match="3 consecutive timeouts"):
            driver.measure()
        elapsed = time.monotonic() - t0
        assert 0.6 <= elapsed < 5.0
        assert driver.info()["counters"]["timeouts"] == 3
        mark = len(proc.lines("stderr"))
        proc.signal(signal.SIGCONT)  # it thaws and answers the three attempts late
        wait_until(
            lambda: sum(line.startswith("< ") for line in proc.lines("stderr")[mark:]) >= 3,
            timeout=10,
            message="the thawed simulator's late replies",
        )
        # Those late replies must not answer the next questions (a voltage read as a current).
        got = driver.measure()
        assert got["I"] == 0.0 and 10.0 < got["V"] < 14.0
    finally:
        proc.signal(signal.SIGCONT)
        driver.close()


GARBAGE = [
    "12.5abc",
    "nan",
    "inf",
    "1e999",
    "\xff\xfe12",
    "",
    "12.5 V",
    "0x10",
    "1,5",
    "12.5;13",
    "--1",
    "\x0712.5",
]


@pytest.mark.timeout(30)
def test_garbage_replies_are_never_numbers(spawn: Spawner) -> None:
    _proc, path = fake(spawn, {"MEAS:VOLT?": [*GARBAGE, "12.5"]})
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&timeout=0.5")):
        for junk in GARBAGE:
            with pytest.raises(DriverError, match="garbage reply"):
                value = driver.read_number("measure_voltage")
                pytest.fail(f"{junk!r} was read as {value!r}")
        assert driver.info()["counters"]["garbage"] == len(GARBAGE)
        assert driver.read_number("measure_voltage") == 12.5  # a good reply still reads


@pytest.mark.timeout(30)
def test_silently_ignored_setpoint_is_caught_by_read_back(spawn: Spawner) -> None:
    proc, path = fake(spawn, {"SINK:CURR?": ["0"], "SOUR:VOLT?": ["0"]})
    with (driver := scpi(f"scpi+serial://{path}?spacing=0")):
        with pytest.raises(DriverError, match="sink_current set to 5, reads back 0"):
            driver.apply({"I": 5.0}, 0.0)
        assert "OUTP ON" not in received(proc)  # the output is never switched on after that


@pytest.mark.timeout(30)
def test_wrong_instrument_and_spacing(spawn: Spawner) -> None:
    _proc, path = fake(spawn, {})
    with pytest.raises(DriverError, match="is not a ea instrument"):
        scpi(f"scpi+serial://{path}?profile=ea&spacing=0").open()
    with (driver := scpi(f"scpi+serial://{path}?spacing=0.02&timeout=0.5")):
        t0 = time.monotonic()
        for _ in range(5):
            driver.read_number("measure_voltage")
        assert time.monotonic() - t0 >= 4 * 0.02  # five commands, four gaps of >= spacing


def test_bad_settings_are_config_errors() -> None:
    from hilmesh.errors import ConfigError

    for url, what in (
        ("scpi+serial:///dev/null?baudrate=9600", "unknown setting"),
        ("scpi+serial:///dev/null?timeout=0", "timeout"),
        ("scpi+serial:///dev/null?timeout=forever", "not a duration"),
        ("scpi+serial:///dev/null?timeouts=0", "timeouts"),
        ("scpi+serial:///dev/null?clock=sundial", "wall or command"),
        ("scpi+serial:///dev/null?measure=T", "cannot measure"),
        ("scpi+serial:///dev/null?profile=nosuch", "no packaged profile"),
        ("scpi+tcp://127.0.0.1?profile=ea", "host:port"),
    ):
        with pytest.raises(ConfigError, match=what):
            driver_for_url(url)
    assert scpi("scpi+serial:///dev/ttyUSB0?timeout=50ms").settings.timeout == pytest.approx(0.05)


def test_setpoint_validation_before_the_wire() -> None:
    driver = scpi("scpi+serial:///dev/null?spacing=0")
    with pytest.raises(DriverError, match="not open"):
        driver.apply({"I": 1.0}, 0.0)
    with pytest.raises(DriverError, match="not finite"):
        driver.apply({"I": float("nan")}, 0.0)
    with pytest.raises(DriverError, match="no setpoint 'T'"):
        driver.apply({"T": 1.0}, 0.0)
    driver.safe()  # not open: nothing to do, no error
