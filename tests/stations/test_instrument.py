"""The simulated SCPI instrument: parser, setpoints and protections in-process, then the real
`hilmesh instrument-sim` child over TCP and a pty, driven by plain sockets and os.read (not by
our driver).
"""

from __future__ import annotations

import os
import re
import socket
import time
import tty

import pytest

from hilmesh.components import registry
from hilmesh.emulators.instrument import Instrument, plant_for
from hilmesh.emulators.instrument import scpi as scpi_parse
from hilmesh.stations.drivers import scpi_settings
from hilmesh.stations.links.scpi_profile import load_profile
from tests.conftest import Proc, Spawner

RATING = "odyssey-pc680"


class Clock:
    """A hand-driven monotonic clock for the simulator's wall-clock and watchdog logic."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def make(
    profile: str = "generic", clock: str = "wall", watchdog: float = 0.0, soc: float = 0.8
) -> tuple[Instrument, Clock]:
    now = Clock()
    prof = load_profile(profile)
    model = registry.model(registry.rating(RATING))
    inst = Instrument(
        plant_for(model, SOC=soc),
        prof.emulation,
        measured_current=prof.measured_current,
        clock=clock,
        watchdog=watchdog,
        now=now,
    )
    return inst, now


def drain(inst: Instrument) -> list[str]:
    out = []
    while (reply := inst.handle("SYST:ERR?")) != '0,"No error"':
        assert reply is not None
        out.append(reply)
    return out


def num(reply: str | None) -> float:
    assert reply is not None
    return float(reply.split()[0])


# -- parser --------------------------------------------------------------------------------------
def test_header_long_short_and_optional_nodes() -> None:
    nodes = scpi_parse.compile_header("[SOURce:]CURRent[:LEVel][:IMMediate][:AMPLitude]")
    for spelling in ("SOUR:CURR", "source:current", "CURR", "curr:lev:imm:ampl", "SOURce:CURR:LEV"):
        assert scpi_parse.header_matches(nodes, spelling.split(":")), spelling
    for spelling in ("SOU:CURR", "SOUR:CURR:PROT", "SOUR", "CURRENTS", "SOUR:LEV"):
        assert not scpi_parse.header_matches(nodes, spelling.split(":")), spelling


def test_numbers_suffixes_and_keywords() -> None:
    assert scpi_parse.number(["1.5"], "A", 0, 10) == 1.5
    assert scpi_parse.number(["+2.5E+00"], "A", 0, 10) == 2.5
    assert scpi_parse.number(["250mA"], "A", 0, 10) == pytest.approx(0.25)
    assert scpi_parse.number(["MAX"], "A", 0, 10) == 10
    for bad, code in (("1.5V", -131), ("nan", -104), ("1,5", -104), ("11", -222), ("-1", -222)):
        with pytest.raises(scpi_parse.ScpiError) as info:
            scpi_parse.number([bad], "A", 0, 10)
        assert info.value.code == code, bad


# -- instrument in-process -----------------------------------------------------------------------
def test_identity_error_queue_and_unknown_header() -> None:
    inst, _ = make()
    assert inst.handle("*IDN?") == "hilmesh,generic-supply,SIM0001,1.0"
    assert inst.handle("SYST:ERR?") == '0,"No error"'
    assert inst.handle("FOO:BAR 3") is None
    assert inst.handle("SOUR:CURR") is None  # missing parameter
    assert inst.handle("\ufffd\ufffd") is None  # bytes that were not ASCII
    assert drain(inst) == [
        '-113,"Undefined header"',
        '-109,"Missing parameter"',
        '-102,"Syntax error"',
    ]
    for _ in range(15):
        inst.handle("FOO")
    errors = drain(inst)
    assert len(errors) == 10 and errors[-1] == '-350,"Queue overflow"'


def test_out_of_range_setpoint_keeps_the_old_one_and_the_output() -> None:
    inst, _ = make()
    inst.handle("SINK:CURR 10")
    inst.handle("OUTP ON")
    before = inst.port()
    assert before.I == 10.0
    assert inst.handle("SINK:CURR 500") is None  # instrument max is 200 A
    assert inst.handle("SINK:CURR -3") is None
    assert drain(inst) == ['-222,"Data out of range"', '-222,"Data out of range"']
    assert num(inst.handle("SINK:CURR?")) == 10.0
    assert inst.port() == before


def test_compound_line_follows_the_scpi_header_path() -> None:
    inst, _ = make()
    # `;` continues from the current path, `;:` goes back to the root, `*` commands keep it.
    assert inst.handle("SOUR:VOLT 2;CURR 3;*CLS;VOLT?;CURR?") == "+2.00000000E+00;+3.00000000E+00"
    assert inst.handle("MEAS:VOLT?;CURR?") == inst.handle("MEAS:VOLT?;:MEAS:CURR?")
    assert (
        inst.handle("SINK:CURR 4;:SINK:CURR?;:SYST:ERR?;:OUTP?") == '+4.00000000E+00;0,"No error";0'
    )
    # Without the colon MEAS is looked up under SOUR: an undefined header, as on a real unit.
    assert inst.handle("SOUR:CURR 1;MEAS:VOLT?") is None
    assert drain(inst) == ['-113,"Undefined header"']


def test_compound_line_after_an_error() -> None:
    inst, _ = make()
    inst.handle("SINK:CURR 10")
    # An execution error (-222) leaves the setpoint as it was and the next units still run.
    reply = inst.handle("SINK:CURR 500;:SINK:CURR?;:SYST:ERR?;:SYST:ERR?")
    assert reply == '+1.00000000E+01;-222,"Data out of range";0,"No error"'
    # A command error (-1xx) discards the rest of the line; earlier replies still go out.
    assert inst.handle("SINK:CURR?;:BOGUS 1;:SINK:CURR 20;:SINK:CURR?") == "+1.00000000E+01"
    assert num(inst.handle("SINK:CURR?")) == 10.0
    assert drain(inst) == ['-113,"Undefined header"']


def test_sign_convention_and_cc_cv() -> None:
    inst, _ = make()
    # Discharge: the instrument sinks, the battery current is +, MEAS:CURR? (source positive) is -.
    inst.handle("SOUR:CURR 0;:SOUR:VOLT 0;:SINK:CURR 20;:OUTP ON")
    assert inst.port().I == 20.0
    assert num(inst.handle("MEAS:CURR?")) == -20.0
    # Charge toward 13.0 V with a large source limit: the supply holds the voltage (CV).
    inst.handle("SINK:CURR 0;:SOUR:VOLT 13.0;:SOUR:CURR 150")
    port = inst.port()
    assert -150.0 < port.I < 0.0
    assert port.V == pytest.approx(13.0, abs=1e-9)
    assert drain(inst) == []


def test_wall_clock_advances_the_model_between_commands() -> None:
    inst, now = make()
    q = registry.rating(RATING)["Q"]
    inst.handle("SINK:CURR 10;:OUTP ON")
    soc0 = float(inst.handle("SIM:STAT?").split(",")[0].split("=")[1])  # type: ignore[union-attr]
    now.t += 2.0
    soc1 = float(inst.handle("SIM:STAT?").split(",")[0].split("=")[1])  # type: ignore[union-attr]
    assert soc1 == pytest.approx(soc0 - 10.0 * 2.0 / q, rel=1e-9)
    assert inst.handle("SIM:STEP 0.01") is None  # only in command-clock mode
    assert drain(inst) == ['-221,"Settings conflict"']


def test_the_clock_is_one_closed_set_for_the_driver_and_the_instrument() -> None:
    """Parsed at each edge (the driver's URL, the instrument's argument) into a Clock, one line
    naming the two words otherwise; a member equals its word, so the URL stays the same."""
    wall, command = scpi_settings.Clock
    assert (wall, command) == ("wall", "command")
    assert make(clock="command")[0].clock is command
    assert make()[0].clock is wall
    with pytest.raises(ValueError, match="clock must be 'wall' or 'command', not 'sundial'"):
        make(clock="sundial")
    url = "scpi+serial:///dev/null"
    assert scpi_settings.resolve(url, {"clock": "command"})[1].clock is command
    assert scpi_settings.resolve(url, {})[1].clock is wall


def test_command_clock_steps_exactly_like_the_model() -> None:
    inst, now = make(clock="command")
    model = registry.model(registry.rating(RATING))
    state = model.initial(SOC=0.8)
    inst.handle("SOUR:VOLT 0;:SINK:CURR 0;:OUTP ON")
    for k, current in enumerate([5.0, 12.5, 40.0, 0.0, 3.25]):
        now.t += 7.0  # wall time passes; the model must not see it
        inst.handle(f"SINK:CURR {current}")
        _, out = model.step(state, {"I": current}, 0.0)
        assert num(inst.handle("MEAS:VOLT?")) == float(f"{out['V']:+.8E}"), k
        inst.handle("SIM:STEP 0.01")
        state, _ = model.step(state, {"I": current}, 0.01)
    assert inst.plant.observe()["SOC"] == model.observe(state)["SOC"]  # bit for bit
    assert drain(inst) == []


def test_watchdog_turns_the_output_off() -> None:
    inst, now = make(watchdog=2.0)
    inst.handle("SINK:CURR 5;:OUTP ON")
    now.t += 1.5
    assert inst.poll() == pytest.approx(0.1)  # model/protection tick while the output is on
    assert inst.handle("OUTP?") == "1"
    now.t += 1.9  # talked at 1.5 s: still alive at 3.4 s
    inst.poll()
    assert inst.handle("OUTP?") == "1"
    now.t += 2.5
    inst.poll()
    assert inst.handle("OUTP?") == "0"
    assert drain(inst) == ['301,"Communication watchdog expired"']
    assert inst.port().I == 0.0


def test_protection_trips_and_latches_until_cleared() -> None:
    inst, _ = make()
    inst.handle("CURR:PROT 30;:SINK:CURR:PROT 30;:SOUR:VOLT 0;:SINK:CURR 25;:OUTP ON")
    assert inst.handle("OUTP?") == "1"
    inst.handle("SINK:CURR 35")
    assert inst.handle("OUTP?") == "0"
    assert drain(inst) == ['204,"Sink overcurrent protection tripped"']
    inst.handle("SINK:CURR 10;:OUTP ON")
    assert inst.handle("OUTP?") == "0"
    assert drain(inst) == ['-221,"Settings conflict"']
    inst.handle("OUTP:PROT:CLE;:OUTP ON")
    assert inst.handle("OUTP?") == "1"
    inst.handle("*RST")
    assert inst.handle("OUTP?") == "0" and num(inst.handle("SINK:CURR?")) == 0.0


def test_ea_profile_needs_the_remote_lock_and_replies_with_units() -> None:
    inst, _ = make("ea")
    assert str(inst.handle("*IDN?")).startswith("EA ")
    inst.handle("SINK:CURR 5")
    assert drain(inst) == ['-203,"Command protected"']
    inst.handle("SYST:LOCK ON;:SINK:CURR 5")
    assert inst.handle("SINK:CURR?") == "5.000 A"
    assert drain(inst) == []


# -- the real child: TCP and pty ----------------------------------------------------------------
READY = re.compile(r"^hilmesh instrument-sim: (pty /dev/\S+|tcp 127\.0\.0\.1:\d+)$")


def start(spawn: Spawner, *extra: str) -> tuple[Proc, str]:
    proc = spawn.hilmesh("instrument-sim", "--model", "battery", "--rating", RATING, *extra)
    line = proc.wait_line(READY, timeout=20)
    assert READY.match(line), line
    return proc, line.split()[-1]


class LineClient:
    """A plain socket SCPI client (not the driver)."""

    def __init__(self, address: str) -> None:
        host, port = address.rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=5)
        self.file = self.sock.makefile("rwb", buffering=0)

    def ask(self, line: str) -> str:
        self.sock.sendall(line.encode() + b"\n")
        return self.file.readline().decode().rstrip("\n")

    def tell(self, line: str) -> None:
        self.sock.sendall(line.encode() + b"\n")

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.mark.timeout(30)
def test_plain_socket_client_drives_the_tcp_instrument(spawn: Spawner) -> None:
    proc, address = start(spawn, "--tcp", "0", "--soc", "0.7")
    client = LineClient(address)
    try:
        assert client.ask("*IDN?") == "hilmesh,generic-supply,SIM0001,1.0"
        client.tell("SOUR:CURR 5")
        client.tell("SOUR:VOLT 14.4")
        client.tell("OUTP ON")
        assert float(client.ask("MEAS:CURR?")) == 5.0  # sourcing 5 A into the battery
        assert 10.0 < float(client.ask("MEAS:VOLT?")) < 14.4
        assert client.ask("SYST:ERR?") == '0,"No error"'
        client.tell("SOUR:CURR 9999")
        assert client.ask("SYST:ERR?") == '-222,"Data out of range"'
        assert float(client.ask("MEAS:CURR?")) == 5.0
        assert client.ask("SYST:ERR?") == '0,"No error"'
    finally:
        client.close()
    proc.terminate()
    assert proc.wait(timeout=10) == 0
    assert proc.wait_line(r"stopped after \d+ lines", stream="stderr", timeout=5)


@pytest.mark.timeout(30)
def test_pty_instrument_with_raw_os_io_and_wire_time(spawn: Spawner) -> None:
    proc, path = start(spawn, "--pty", "--baud", "9600")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        query = b"MEAS:VOLT?\n"
        t0 = time.monotonic()
        os.write(fd, query)
        reply = b""
        while not reply.endswith(b"\n"):
            reply += os.read(fd, 256)
        elapsed = time.monotonic() - t0
        assert re.fullmatch(rb"[-+]\d\.\d{8}E[-+]\d\d\n", reply), reply
        # Ten bit times per byte each way at 9600 baud: the emulated wire cannot be faster.
        assert elapsed >= (len(query) + len(reply)) * 10 / 9600
    finally:
        os.close(fd)
    proc.terminate()
    assert proc.wait(timeout=10) == 0


@pytest.mark.timeout(30)
def test_bad_arguments_give_one_line(spawn: Spawner) -> None:
    proc = spawn.hilmesh("instrument-sim", "--model", "ultracap", "--rating", RATING, "--pty")
    assert proc.wait(timeout=20) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and err[0].startswith("hilmesh instrument-sim: error:"), err
    proc = spawn.hilmesh(
        "instrument-sim", "--model", "battery", "--rating", RATING, "--pty", "--profile", "nosuch"
    )
    assert proc.wait(timeout=20) == 2
    assert "no packaged profile" in proc.stderr_text()
