"""CAN across processes on loopback TCP: the simulated device serves socketcand's protocol, the
driver and any logger reach it with python-can's own socketcand client.

- the protocol against python-can's client code (its message converters, then real sockets):
  frames both ways, a hub between clients, a wrong channel refused, junk counted and dropped;
- the driver in one process, `hilmesh instrument-sim --can socketcand` in another: steps
  answered by the inverter's model, then the device killed: a measurement timeout;
- `hilmesh up deploy/rigs/motor-can.toml` as shipped, answered by the hardware, recorded.
"""

from __future__ import annotations

import json
import re
import socket
import textwrap
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from can.interfaces.socketcand import socketcand as client_code
from hypothesis import given
from hypothesis import strategies as st

from hilmesh.components import registry
from hilmesh.emulators.can.socketcand import (
    SocketcandBus,
    frame_line,
    parse_send,
    split_messages,
)
from hilmesh.errors import ConfigError
from hilmesh.record.reader import iter_messages
from hilmesh.stations.drivers import DriverError
from hilmesh.stations.drivers.can.driver import CanDriver
from tests.conftest import REPO, Proc, Spawner, wait_until

frames = st.builds(
    lambda ext, ident, data: can.Message(
        arbitration_id=ident & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext, data=data
    ),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
)


# -- the protocol, against python-can's client code ---------------------------------------------
@given(frames, st.floats(0, 4e9))
def test_frames_we_send_read_back_by_python_cans_client(msg: can.Message, stamp: float) -> None:
    got = client_code.convert_ascii_message_to_can_message(frame_line(msg, stamp).decode())
    assert (got.arbitration_id, got.is_extended_id) == (msg.arbitration_id, msg.is_extended_id)
    assert bytes(got.data) == bytes(msg.data)
    assert got.timestamp == pytest.approx(stamp, abs=1e-6)


@given(frames)
def test_frames_python_cans_client_sends_read_by_us(msg: can.Message) -> None:
    got = parse_send(client_code.convert_can_message_to_ascii_message(msg))
    assert (got.arbitration_id, got.is_extended_id) == (msg.arbitration_id, msg.is_extended_id)
    assert bytes(got.data) == bytes(msg.data)


@pytest.mark.parametrize(
    "text",
    [
        "< send 123 2 1 >",  # fewer bytes than announced
        "< send 123 9 1 2 3 4 5 6 7 8 9 >",  # more than 8
        "< send 800 0 >",  # an 11-bit id out of range
        "< send 12345 0 >",  # neither 3 nor 8 digits
        "< send 123 1 100 >",  # a byte of three digits
        "< send 123 1 zz >",
        "< send >",
        "< frame 123 1.0 00 >",
    ],
)
def test_a_bad_send_is_a_value_error(text: str) -> None:
    with pytest.raises(ValueError):
        parse_send(text)


@given(st.text(max_size=300))
def test_any_text_splits_without_an_exception(text: str) -> None:
    messages, rest, junk = split_messages(text)
    assert all(m.startswith("<") and m.endswith(">") for m in messages)
    assert junk >= 0 and len(rest) <= 200


def test_split_keeps_a_message_cut_in_two() -> None:
    assert split_messages("< ok >< send 1") == (["< ok >"], "< send 1", 0)
    assert split_messages("x< ok >y") == (["< ok >"], "", 2)


def test_driver_url_names_the_server_and_its_channel() -> None:
    driver = CanDriver(
        "can+socketcand://127.0.0.1:29536?channel=vcan1&map=motor-inverter",
        {"channel": "vcan1", "map": "motor-inverter"},
    )
    assert driver.channel == "vcan1"
    assert driver.kwargs == {"host": "127.0.0.1", "port": 29536, "tcp_tune": True}
    with pytest.raises(ConfigError, match="HOST:PORT"):
        CanDriver("can+socketcand://can0?map=motor-inverter", {"map": "motor-inverter"})
    with pytest.raises(ConfigError, match="socketcand"):
        CanDriver("can+virtual://x?channel=y&map=motor-inverter", {"channel": "y", "map": "m"})


@pytest.mark.timeout(30)
def test_no_server_is_one_line_at_once(caplog: pytest.LogCaptureFixture) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        driver = CanDriver(
            f"can+socketcand://127.0.0.1:{port}?map=motor-inverter", {"map": "motor-inverter"}
        )
        with pytest.raises(DriverError, match=f"nothing serves socketcand on 127.0.0.1:{port}"):
            driver.open()
    assert not [r for r in caplog.records if r.name.startswith("can.")]  # no retry flood


# -- the server, with python-can's client on real sockets ---------------------------------------
@pytest.fixture
def server() -> Iterator[SocketcandBus]:
    bus = SocketcandBus("can0", port=0, hold=0.2)
    try:
        yield bus
    finally:
        bus.shutdown()


def client(server: SocketcandBus, channel: str = "can0") -> can.BusABC:
    host, port = server.address
    return can.Bus(interface="socketcand", channel=channel, host=host, port=port, tcp_tune=True)


def recv_until(bus: can.BusABC, ident: int, timeout: float = 5.0) -> can.Message:
    def got() -> can.Message | None:
        msg = bus.recv(0.05)
        return msg if msg is not None and msg.arbitration_id == ident else None

    return wait_until(got, timeout, interval=0, message=f"a frame 0x{ident:X}")


@pytest.mark.timeout(30)
def test_frames_both_ways_and_between_clients(server: SocketcandBus) -> None:
    a, b = client(server), client(server)
    try:
        b.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b""))  # b is up
        assert server.recv(5) is not None
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01\x02"))
        into_device = server.recv(5)
        assert into_device is not None and bytes(into_device.data) == b"\x01\x02"
        assert bytes(recv_until(b, 0x101).data) == b"\x01\x02"  # the hub: b hears a
        b.send(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b""))
        assert recv_until(a, 0x1ABCDEF).is_extended_id
        server.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
        for bus in (a, b):
            assert bytes(recv_until(bus, 0x7FF).data) == bytes(8)
        assert a.recv(0.2) is None  # never its own frame back
    finally:
        a.shutdown()
        b.shutdown()
    wait_until(lambda: not server._clients, 5, message="both clients dropped")
    assert server.counters["clients"] == 2 and server.counters["bad lines"] == 0


@pytest.mark.timeout(30)
def test_a_listener_hears_the_device_without_sending(server: SocketcandBus) -> None:
    listener = client(server)  # its handshake's last `< ok >` arrived alone: frames came later

    def heard() -> can.Message | None:
        server.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b"\x07"))
        return listener.recv(0.05)

    try:
        assert bytes(wait_until(heard, 5, interval=0, message="a device frame").data) == b"\x07"
    finally:
        listener.shutdown()


@pytest.mark.timeout(30)
def test_a_wrong_channel_is_refused(server: SocketcandBus) -> None:
    with pytest.raises(can.CanError, match=r"no bus vcan9 here \(serving can0\)"):
        client(server, "vcan9")


@pytest.mark.timeout(30)
def test_junk_is_counted_and_never_reaches_the_device(server: SocketcandBus) -> None:
    good = client(server)
    with socket.create_connection(server.address, timeout=5) as raw:
        assert raw.recv(64) == b"< hi >"
        raw.sendall(b"< open can0 >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"< rawmode >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"garbage < send 123 5 1 > < send 800 0 >< open can0 >" + b"<" + b"x" * 300)
        raw.sendall(b"< send 321 1 2a >")  # and then a good frame: the connection still serves
        got = server.recv(5)
        assert got is not None and got.arbitration_id == 0x321 and bytes(got.data) == b"\x2a"
    assert server.recv(0.2) is None
    assert server.counters["bad lines"] >= 5, server.counters
    good.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x00"))
    assert server.recv(5) is not None  # the other client was never disturbed
    good.shutdown()


# -- real processes -------------------------------------------------------------------------------
def inverter(spawn: Spawner) -> tuple[int, Proc]:
    # The device's own command timeout as generous as the station's: a stall of a busy machine
    # is a load problem here, not a test of the path.
    proc = spawn.hilmesh(
        "instrument-sim", "--model", "motor", "--rating", "induction-35kw",
        "--can", "socketcand", "--trace", "--cmd-timeout", "0.5",
    )  # fmt: skip
    line = proc.wait_line(r"^hilmesh instrument-sim: tcp 127\.0\.0\.1:\d+ socketcand can0 ", 60)
    return int(line.split()[3].rsplit(":", 1)[1]), proc


DRIVER = textwrap.dedent(
    """
    import json, os, sys, time
    from hilmesh.stations.drivers import DriverError, driver_for_url
    url, gone = sys.argv[1], sys.argv[2]
    driver = driver_for_url(url)
    driver.open()
    steps = []
    for k in range(40):
        inputs = {"theta": 0.1 + 0.02 * (k % 20), "Omega": 200.0 + k, "V": 300.0}
        steps.append([inputs, driver.exchange(inputs, 0.02 * k)])
    print("steps " + json.dumps(steps), flush=True)
    while not os.path.exists(gone):
        time.sleep(0.01)
    try:
        driver.exchange({"theta": 0.1, "Omega": 200.0, "V": 300.0}, 1.0)
        print("after: no error", flush=True)
    except DriverError as exc:
        print(f"after: {exc}", flush=True)
    driver.close()
    print("info " + json.dumps(driver.info()), flush=True)
    """
)


@pytest.mark.timeout(120)
def test_driver_and_device_in_two_processes(spawn: Spawner, tmp_path: Path) -> None:
    port, device = inverter(spawn)
    gone = tmp_path / "gone"
    url = f"can+socketcand://127.0.0.1:{port}?channel=can0&map=motor-inverter&wait=next"
    client_proc = spawn.python("-c", DRIVER, url + "&timeout=0.25", str(gone))
    steps = json.loads(client_proc.wait_line(r"^steps ", timeout=60)[6:])
    model = registry.model(registry.rating("induction-35kw"))
    for inputs, got in steps:
        want = model.step(None, inputs, 0.0)[1]
        assert got["T"] == pytest.approx(want["T"], abs=0.05, rel=1e-3), inputs
        assert got["I"] == pytest.approx(want["I"], abs=0.02, rel=1e-3), inputs
        assert got["V"] == pytest.approx(inputs["V"], abs=0.01)
    device.kill()
    device.wait()
    gone.touch()
    after = client_proc.wait_line(r"^after", timeout=30)
    # TCP tells at once when the peer is gone (a reset); a quiet close leaves the timeout.
    lost = r"CAN interface error: CanError: Failed to receive: .*reset by peer|BrokenPipe"
    timeout = r"no fresh INV_\w+ \(\w+\) within 250 ms \(measurement timeout\)"
    assert re.search(f"{lost}|{timeout}", after), after
    assert "Traceback" not in after  # one line
    info = json.loads(client_proc.wait_line(r"^info ", timeout=30)[5:])
    assert info["counters"]["wrong checksum"] == 0 and info["counters"]["stale alive counter"] == 0
    assert client_proc.wait(30) == 0, client_proc.stderr_text()


@pytest.mark.slow
@pytest.mark.alone  # a real-time rig: 90 % of the steps answered in time
@pytest.mark.timeout(180)
def test_motor_can_rig_comes_up_as_shipped(spawn: Spawner, tmp_path: Path) -> None:
    """`hilmesh up deploy/rigs/motor-can.toml`: its simulator, the socketcand driver, steps
    answered by the inverter's model (read back from the recording, not from up's output)."""
    out = tmp_path / "out"
    steps = 200
    proc = spawn.hilmesh(
        "up", str(REPO / "deploy/rigs/motor-can.toml"), "--router", "tcp/127.0.0.1:0",
        "--steps", str(steps), "--out", str(out),
    )  # fmt: skip
    assert proc.wait(timeout=150) == 0, proc.stderr_text()
    (mcap,) = out.glob("*.mcap")
    topic = "hil/motor-can/station/motordyno/{}"
    cmd, meas = (
        {m.data["k"]: m.data["s"] for m in iter_messages(mcap, topics=[topic.format(name)])}
        for name in ("cmd", "meas")
    )
    assert len(meas) >= 0.9 * steps, len(meas)  # the hardware answered (a few late: misses)
    # US06 idles for its first 5 s: the motor rests, the DC bus is up. Its voltage, set by the
    # coordinator's command, comes back through the inverter's model and the DBC (0.1 V steps);
    # wait=latest answers with the newest frames, so a step may read the one before's.
    model = registry.model(registry.rating("induction-35kw"))
    answered = [k for k in cmd if k in meas and cmd[k]["V"] > 100.0]
    assert len(answered) >= 0.8 * steps, len(answered)
    same = [k for k in answered if abs(meas[k]["V"] - cmd[k]["V"]) <= 0.1]
    assert len(same) >= 0.9 * len(answered), [(k, cmd[k], meas[k]) for k in answered[:5]]
    for k in same:
        assert meas[k]["T"] == pytest.approx(model.step(None, cmd[k], 0.0)[1]["T"], abs=0.05)
