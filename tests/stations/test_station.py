"""`hilmesh station` as a real process behind a real router, driven by an in-test client session."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from hilmesh.components import registry
from hilmesh.mesh.codec import Message, decode, decode_obj, encode, encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import READY_TIMEOUT, Inbox, Proc, Spawner, client_session, wait_until

pytestmark = pytest.mark.timeout(30)
KEYS = Keys("demo")
NAME = "cycler"
URL = "sim://battery?rating=odyssey-pc680"
READY = r"^hilmesh station cycler: ready \(driver sim://battery\S*, state (standby|armed)\)$"


@pytest.fixture(scope="module")
def router(module_router: str) -> str:
    """One router for the module: each test's station and session go with the test."""
    return module_router


def write_rig(
    tmp_path: Path,
    endpoint: str,
    extra: str = "",
    driver: str = URL,
    limits: str = 'I = ["-150 A", "150 A"]',
    cmd_timeout: str = "10 s",
) -> Path:
    """A one-station rig; the long command timeout keeps `--arm` armed on a loaded machine."""
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f"""
[rig]
name = "demo"
[mesh]
connect = ["{endpoint}"]
[stations.{NAME}]
component = "battery"
driver = "{driver}"
limits = {{ {limits} }}
cmd_timeout = "{cmd_timeout}"
{extra}
""",
        encoding="utf-8",
    )
    return rig


def start_station(spawn: Spawner, rig: Path, *args: str) -> Proc:
    proc = spawn.hilmesh("station", NAME, "--rig", str(rig), *args)
    proc.wait_line(READY, timeout=READY_TIMEOUT)
    return proc


def up(session: zenoh.Session, spawn: Spawner, rig: Path, *args: str) -> tuple[Proc, Client]:
    """Start the station, then the client (whose publisher waits for the station's subscriber)."""
    proc = start_station(spawn, rig, *args)
    return proc, Client(session)


def ask(session: zenoh.Session, key: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    replies = session.get(key, payload=encode_obj(body) if body is not None else None, timeout=5.0)
    for reply in replies:
        if reply.ok is not None:
            return decode_obj(reply.ok.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


class Client:
    """The coordinator's side of one station: cmd publisher, meas and event inboxes, queries."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.meas = Inbox()
        self.events = Inbox()
        self._subs = [
            session.declare_subscriber(KEYS.meas(NAME), self.meas),
            session.declare_subscriber(KEYS.event(NAME), self.events),
        ]
        # BLOCK: a loaded test machine must not drop the (large) malformed payloads.
        self.pub = session.declare_publisher(
            KEYS.cmd(NAME), congestion_control=zenoh.CongestionControl.BLOCK
        )
        wait_until(
            lambda: self.pub.matching_status.matching, 10.0, message="the station's cmd subscriber"
        )

    def send(self, k: int, current: float, t: float | None = None) -> None:
        self.pub.put(encode(Message(k, k * 0.01 if t is None else t, {"I": current})))

    def ctl(self, op: str) -> dict[str, Any]:
        return ask(self.session, KEYS.station_ctl(NAME), {"op": op})

    def info(self) -> dict[str, Any]:
        return ask(self.session, KEYS.info(NAME))

    def measurements(self) -> list[Message]:
        return [decode(p) for p in self.meas.payloads()]

    def event_list(self, kind: str | None = None) -> list[dict[str, Any]]:
        evs = [decode_obj(p) for p in self.events.payloads()]
        return [e for e in evs if kind is None or e["kind"] == kind]

    def wait_event(self, kind: str, timeout: float = 10.0) -> dict[str, Any]:
        return wait_until(
            lambda: (self.event_list(kind) or [None])[-1], timeout, message=f"a {kind!r} event"
        )


@pytest.fixture
def session(router: str) -> Iterator[zenoh.Session]:
    with client_session(router) as s:
        yield s


def test_info_answers_rating_values_and_limits(router: str, spawn: Spawner, tmp_path: Path) -> None:
    start_station(spawn, write_rig(tmp_path, router))
    with client_session(router) as session:
        info = ask(session, KEYS.info(NAME))
    rating = registry.rating("odyssey-pc680")
    assert info["name"] == NAME and info["component"] == "battery"
    assert info["rating"]["name"] == "odyssey-pc680"
    assert info["rating"]["values"] == dict(rating.values)
    # I from the rig, V from the rating's envelope.
    assert info["limits"] == {"I": [-150.0, 150.0], "V": [7.2, 14.7]}
    assert info["driver"] == URL and info["driver_info"]["rating"] == "odyssey-pc680"
    assert info["state"] == "standby" and info["fault"] is None
    assert set(info["counters"]) >= {
        "commands",
        "applied",
        "clamped",
        "malformed",
        "ignored",
        "faults",
    }


def test_arm_then_commands_answered_with_same_k(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    _proc, client = up(session, spawn, write_rig(tmp_path, router))
    for k in range(3):  # standby: counted and ignored
        client.send(k, 20.0)
    wait_until(lambda: client.info()["counters"]["ignored"] == 3, 10.0)
    assert client.measurements() == []
    assert client.ctl("arm") == {"ok": True, "state": "armed", "fault": None}
    model = registry.model(registry.rating("odyssey-pc680"))
    state, prev = model.initial(), None
    n = 50
    for k in range(3, 3 + n):
        current = 5.0 * (k % 7) - 10.0
        client.send(k, current)
        if prev is not None:
            state, _ = model.step(state, {"I": prev}, 0.01)
        prev = current
    got = [m for _, m in zip(range(n), client.meas.wait_count(n, 10.0), strict=False)]
    msgs = [decode(p) for _, p, _ in got]
    assert [m.k for m in msgs] == list(range(3, 3 + n))
    assert all(m.source == NAME for m in msgs)
    # Through the mesh, the station is exactly the model path (realism off).
    _, expected = model.step(state, {"I": prev}, 0.0)
    assert msgs[-1].signals == {"V": expected["V"], "I": prev}
    status = client.ctl("status")
    assert status["counters"]["applied"] == n and status["counters"]["ignored"] == 3


def test_malformed_counted_evented_and_station_survives(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    proc, client = up(session, spawn, write_rig(tmp_path, router), "--arm")
    bad = [
        b"\xc1\xff garbage",
        msgpack.packb({"k": 1, "t": 0.0, "s": {"I": math.nan}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"X": 3.0}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"I": "1 A"}}),
        bytes(200_000),
    ]
    for payload in bad:
        client.pub.put(payload)
    wait_until(
        lambda: client.info()["counters"]["malformed"] == len(bad),
        10.0,
        message=lambda: f"malformed == {len(bad)}: {client.info()['counters']}",
    )
    # First event at once, the rest summarised (at most 10/s): every one is accounted for.
    wait_until(
        lambda: sum(1 + e["suppressed"] for e in client.event_list("malformed")) == len(bad),
        10.0,
        message="malformed events covering every payload",
    )
    first = client.event_list("malformed")[0]
    assert "not msgpack" in first["error"]
    assert client.measurements() == []
    client.send(7, 10.0)
    msg = decode(client.meas.wait_count(1, 10.0)[0][1])
    assert msg.k == 7 and msg.signals["I"] == 10.0
    assert proc.alive()


def test_out_of_limit_command_is_clamped_before_the_driver(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    wide = 'I = ["-150 A", "150 A"], V = ["5 V", "20 V"]'  # charging at 150 A lifts V to 16 V
    _proc, client = up(session, spawn, write_rig(tmp_path, router, limits=wide), "--arm")
    client.send(0, 500.0)
    client.send(1, -1e6)
    client.send(2, 100.0)
    msgs = [decode(p) for _, p, _ in client.meas.wait_count(3, 10.0)]
    # The driver echoes the current it was given: it never saw the out-of-limit values.
    assert [m.signals["I"] for m in msgs] == [150.0, -150.0, 100.0]
    ev = client.wait_event("clamp")
    assert ev["k"] == 0 and ev["signals"]["I"]["requested"] == 500.0
    assert ev["signals"]["I"]["applied"] == 150.0
    wait_until(lambda: client.info()["counters"]["clamped"] == 2, 10.0)


def test_rate_limit_ramps(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    _proc, client = up(
        session, spawn, write_rig(tmp_path, router, 'rate_limits = { I = "1000 A/s" }')
    )
    client.send(0, 0.0, t=0.0)  # ignored in standby, but it fixes the reference time
    wait_until(lambda: client.info()["counters"]["ignored"] == 1, 10.0)
    client.ctl("arm")
    for k in (1, 2, 3):
        client.send(k, 100.0, t=k * 0.01)
    msgs = [decode(p) for _, p, _ in client.meas.wait_count(3, 10.0)]
    assert [m.signals["I"] for m in msgs] == pytest.approx([10.0, 20.0, 30.0])


def test_driver_fault_latches_until_reset(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    _proc, client = up(
        session, spawn, write_rig(tmp_path, router), "--driver", URL + "&fail_after=3"
    )
    assert client.ctl("arm")["ok"]
    for k in range(3):
        client.send(k, 10.0)
    ev = client.wait_event("fault")
    assert ev["k"] == 2 and "injected failure" in ev["reason"]
    assert [m.k for m in client.measurements()] == [0, 1]
    client.send(3, 10.0)
    wait_until(lambda: client.info()["counters"]["ignored"] == 1, 10.0)
    info = client.info()
    assert info["state"] == "fault" and "injected failure" in info["fault"]
    assert info["counters"]["faults"] == 1
    refused = client.ctl("arm")
    assert refused["ok"] is False and refused["state"] == "fault"
    assert client.ctl("reset") == {"ok": True, "state": "standby", "fault": None}
    assert client.ctl("arm")["ok"]
    client.send(4, 10.0)
    wait_until(lambda: [m.k for m in client.measurements()] == [0, 1, 4], 10.0)


def test_measurement_outside_envelope_faults(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    narrow = 'I = ["-150 A", "150 A"], V = ["12 V", "14.7 V"]'
    path = write_rig(tmp_path, router, limits=narrow)
    _proc, client = up(session, spawn, path, "--arm")
    client.send(0, 150.0)  # pack sags to about 8.9 V
    ev = client.wait_event("fault")
    assert "measured V" in ev["reason"] and ev["k"] == 0
    assert client.info()["state"] == "fault"


def test_cmd_timeout_returns_to_standby(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    marker = tmp_path / "marker"
    _proc, client = up(
        session,
        spawn,
        write_rig(tmp_path, router, cmd_timeout="0.3 s"),
        "--driver",
        f"{URL}&marker={marker}",
    )
    client.ctl("arm")
    client.send(0, 40.0)
    client.meas.wait_count(1, 10.0)
    t0 = time.monotonic()
    ev = client.wait_event("cmd_timeout")
    print(f"\ncmd_timeout event {time.monotonic() - t0:.3f} s after the last meas (limit 0.3 s)")
    assert ev["state"] == "standby" and ev["after_s"] >= 0.3
    assert client.info()["state"] == "standby"
    assert "safe" in marker.read_text()


def test_sigterm_exits_zero_after_safe_state(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    marker = tmp_path / "marker"
    proc, client = up(
        session, spawn, write_rig(tmp_path, router), "--arm", "--driver", f"{URL}&marker={marker}"
    )
    client.send(0, 80.0)
    client.meas.wait_count(1, 10.0)
    assert "safe" not in marker.read_text()  # nothing made it safe yet
    t0 = time.monotonic()
    proc.signal(signal.SIGTERM)
    assert proc.wait(10.0) == 0
    print(f"\nSIGTERM -> exit {1000 * (time.monotonic() - t0):.0f} ms")
    assert [line.split()[0] for line in marker.read_text().splitlines()][-2:] == ["safe", "close"]
    assert proc.lines()[-1].startswith("hilmesh station cycler: stopped (driver safe and closed;")
    assert client.wait_event("stopped", 5.0)["counters"]["applied"] == 1


def test_sigterm_with_frozen_driver_still_makes_it_safe(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    marker = tmp_path / "marker"
    proc, client = up(
        session,
        spawn,
        write_rig(tmp_path, router),
        "--arm",
        "--driver",
        f"{URL}&freeze_after=1&marker={marker}",
    )
    client.send(0, 80.0)
    wait_until(
        lambda: marker.exists() and "freeze" in marker.read_text(),
        10.0,
        message="the driver blocking inside apply()",
    )
    proc.signal(signal.SIGTERM)
    assert proc.wait(15.0) == 1
    assert "driver blocked" in proc.stderr_text()
    assert "safe" in marker.read_text()


def test_sigkill_liveliness_token_disappears(
    router: str, spawn: Spawner, tmp_path: Path, session: zenoh.Session
) -> None:
    proc, client = up(session, spawn, write_rig(tmp_path, router))
    alive = Inbox()
    _sub = client.session.liveliness().declare_subscriber(KEYS.alive(NAME), alive, history=True)
    alive.wait_count(1, 10.0)  # the token, from history
    t0 = time.monotonic()
    proc.kill()
    samples = alive.wait_count(2, 10.0)
    latency = time.monotonic() - t0
    print(f"\nliveliness token gone {1000 * latency:.1f} ms after SIGKILL")
    assert samples[0][0] == KEYS.alive(NAME) and samples[1][0] == KEYS.alive(NAME)
    assert latency < 5.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["nosuch"], "stations.nosuch: no such station (stations: cycler)"),
        (["cycler", "--driver", "warp://x"], "unknown scheme 'warp'"),
        (["cycler", "--driver", "sim://battery?rating=no-such-cell"], "no-such-cell"),
        (["cycler", "--driver", "sim://battery?rating=odyssey-pc680&SOCC=1"], "SOCC"),
    ],
)
def test_bad_rig_one_line_exit_2(
    spawn: Spawner, tmp_path: Path, argv: list[str], message: str
) -> None:
    rig = write_rig(tmp_path, "tcp/127.0.0.1:9")  # never reached: checks come first
    proc = spawn.hilmesh("station", argv[0], "--rig", str(rig), *argv[1:])
    assert proc.wait(20.0) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and err[0].startswith("hilmesh station: error: ") and message in err[0]


def test_instrument_that_cannot_open_is_one_line(
    router: str, spawn: Spawner, tmp_path: Path
) -> None:
    """Opened after the session (the station first asks whether its name is taken)."""
    rig = write_rig(tmp_path, router)
    proc = spawn.hilmesh("station", NAME, "--rig", str(rig), "--driver", f"{URL}&fail_open=1")
    assert proc.wait(20.0) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and err[0].startswith("hilmesh station cycler: error: "), err
    assert "cannot open sim://" in err[0] and "injected failure" in err[0]


def test_unreachable_router_is_one_line(spawn: Spawner, tmp_path: Path) -> None:
    from tests.conftest import free_port

    proc = spawn.hilmesh(
        "station", NAME, "--rig", str(write_rig(tmp_path, f"tcp/127.0.0.1:{free_port()}"))
    )
    assert proc.wait(20.0) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and "cannot reach the Zenoh router" in err[0]
