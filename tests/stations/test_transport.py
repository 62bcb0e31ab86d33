"""The line transport on pyserial URLs: loop:// and spy:// in tests and traces, socket:// through
the drivers, and the failure behaviour (dead port at once, silent port after N timeouts).
Real ptys and sockets throughout; nothing is mocked."""

from __future__ import annotations

import contextlib
import os
import socket
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import DriverError, driver_for_url
from hilmesh.stations.errors import LinkDown
from hilmesh.stations.links.transport import Link, address_of, open_port, port_url
from tests.conftest import Spawner
from tests.stations.test_scpi import received, scpi, sim, wait_received


def link(target: str, timeout: float = 0.2, **kw: object) -> Link:
    port = open_port("test", target, 115200, timeout)
    return Link(port, "\n", timeout, 0.0, 3, target, **kw)  # type: ignore[arg-type]


def test_port_urls_of_driver_urls() -> None:
    assert port_url("scpi+serial:///dev/ttyUSB0?baud=9600", "serial") == "/dev/ttyUSB0"
    assert port_url("scpi+tcp://10.0.0.5:5025?profile=ea", "tcp") == "socket://10.0.0.5:5025"
    assert port_url("scpi+socket://10.0.0.5:5025", "socket") == "socket://10.0.0.5:5025"
    assert port_url("scpi+loop://", "loop") == "loop://"
    assert port_url("scpi+rfc2217://host:2217", "rfc2217") == "rfc2217://host:2217"
    assert port_url("scpi+spy:///dev/pts/3", "spy") == "spy:///dev/pts/3"
    assert port_url("scpi+serial:///dev/pts/3", "serial", "t.txt") == "spy:///dev/pts/3?file=t.txt"
    assert address_of("scpi+tcp://10.0.0.5:5025", "tcp") == "10.0.0.5:5025"
    assert address_of("scpi+visa://GPIB0::12::INSTR?profile=ea", "visa") == "GPIB0::12::INSTR"
    for url, transport, what in (
        ("scpi+tcp://10.0.0.5", "tcp", "needs host:port"),
        ("scpi+serial://", "serial", "no serial device path"),
        ("scpi+tcp://h:1", "tcp?", "unknown transport"),
        ("scpi+tcp://h:1", "tcp", "wraps a serial device only"),
        ("scpi+visa://?profile=ea", "visa", "no VISA resource"),
    ):
        with pytest.raises(ConfigError, match=what):
            address_of(url, transport) if transport == "visa" else port_url(
                url, transport, "x" if what.startswith("wraps") else None
            )


def test_loop_echoes_lines_through_the_link() -> None:
    lines = link("loop://")
    assert lines.query("MEAS:VOLT?") == "MEAS:VOLT?"  # the echo is the reply
    lines.send("A")
    lines.send("B")
    assert lines.query("C") == "C"  # input is flushed before a query: A and B are gone
    assert lines.counters() == {"sent": 4, "queries": 2, "timeouts": 0, "garbage": 0}
    lines.close()


def test_framed_lines_on_loop() -> None:
    """The AK framing (STX ... ETX) over the same transport."""
    port = open_port("test", "loop://", 9600, 0.2)
    lines = Link(port, "\x03", 0.2, 0.0, 3, "loop", start="\x02")
    assert lines.query(" ASTZ K0") == " ASTZ K0"
    lines.close()


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        with contextlib.suppress(OSError):
            os.close(fd)


def test_silent_port_is_frozen_after_n_timeouts(pty: tuple[int, str]) -> None:
    _master, path = pty
    lines = link(path, timeout=0.1)
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=r"3 consecutive timeouts of 0\.1 s"):
        lines.query("*IDN?")
    assert 0.3 <= time.monotonic() - t0 < 3.0
    assert lines.counters()["timeouts"] == 3
    lines.close()


def test_repeated_query_after_a_timeout_is_the_retry_line(pty: tuple[int, str]) -> None:
    master, path = pty
    lines = link(path, timeout=0.1)
    with pytest.raises(DriverError):
        lines.query("SINK:CURR 5;:SINK:CURR?", retry="SINK:CURR?")
    seen = b""
    while True:
        try:
            os.set_blocking(master, False)
            seen += os.read(master, 4096)
        except BlockingIOError:
            break
    assert seen == b"SINK:CURR 5;:SINK:CURR?\nSINK:CURR?\nSINK:CURR?\n"
    lines.close()


def test_dead_port_is_link_down_at_once(pty: tuple[int, str]) -> None:
    master, path = pty
    lines = link(path, timeout=2.0)
    os.write(master, b"late\n")
    os.close(master)  # the other side hangs up, as an unplugged adapter
    t0 = time.monotonic()
    with pytest.raises(LinkDown, match="unreachable"):
        for _ in range(10):
            lines.query("*IDN?")
    assert time.monotonic() - t0 < 1.0
    lines.close()


def test_refused_socket_and_missing_device() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        dead = sock.getsockname()[1]
    with pytest.raises(DriverError, match="cannot open instrument"):
        open_port("scpi+tcp://x", f"socket://127.0.0.1:{dead}", 115200, 0.2)
    with pytest.raises(DriverError, match="cannot open instrument"):
        open_port("scpi+serial://x", "/dev/no-such-tty", 115200, 0.2)


def dumped(text: str, direction: str) -> bytes:
    """The bytes of one direction of a pyserial spy hex dump (`000000.001 TX   0000  2A 49 ...`)."""
    out = b""
    for line in text.splitlines():
        parts = line.split()
        if len(parts) > 3 and parts[1] == direction:
            out += bytes.fromhex(line[22:71].replace(" ", ""))
    return out


@pytest.mark.timeout(30)
def test_spy_trace_of_a_whole_dialogue(spawn: Spawner, tmp_path: Path) -> None:
    proc, path = sim(spawn, "--pty")
    trace = tmp_path / "trace.txt"
    with (driver := scpi(f"scpi+serial://{path}?spacing=0&trace={trace}")):
        driver.exchange({"I": 1.5}, 0.0)
    wait_received(proc, "SYST:LOCK OFF")
    text = trace.read_text(encoding="utf-8")
    assert b"*IDN?\n" in dumped(text, "TX") and b"SINK:CURR 1.5\n" in dumped(text, "TX")
    assert b"hilmesh,generic-supply,SIM0001,1.0\n" in dumped(text, "RX")
    with (driver := scpi(f"scpi+spy://{path}?spacing=0&trace={trace}")):  # the same, spelled spy
        driver.check()


@pytest.mark.timeout(30)
def test_socket_url_and_ak_on_the_shared_transport(spawn: Spawner) -> None:
    proc, address = sim(spawn, "--tcp", "0")
    with (driver := scpi(f"scpi+socket://{address}?spacing=0")):
        assert driver.exchange({"I": 2.0}, 0.0)["I"] == 2.0
    assert "SYST:LOCK OFF" in wait_received(proc, "SYST:LOCK OFF")
    dyno = spawn.python(
        "-m",
        "hilmesh.cli.instrument_sim",
        "--model",
        "engine",
        "--rating",
        "toyota-1p8l-90kw",
        "--tcp",
        "0",
        "--trace",
    )
    where = dyno.wait_line(r"^hilmesh instrument-sim: tcp ", timeout=20).split()[-1]
    ak = driver_for_url(f"ak+socket://{where}?spacing=0")
    with ak:
        ak.check()
        assert set(ak.exchange({"omega": 100.0, "theta_cmd": 0.2}, 0.0)) == {"T", "omega"}
    assert received(proc)[0] == "*CLS"
