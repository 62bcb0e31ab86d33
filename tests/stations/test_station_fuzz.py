"""Fuzz every key a running station subscribes to (cmd, ctl, info, its own events) and check,
from outside, what reached the instrument.

The station is a real `hilmesh station` process with the sim:// driver's marker file (one line
per apply, safe and close). Hostile input (garbage bytes, wrong types, extremes, k and t games,
operator verbs at random) is interleaved with a plausible command stream, so the rate limiter
and the stream checks are exercised while armed. Afterwards:
- the process never crashed (alive, no traceback, exit 0 on SIGTERM, no internal error);
- every command is accounted for (applied + ignored + malformed + refused = commands);
- every apply that reached the instrument was finite, inside the window, and moved from the
  previous one by at most rate x (steps advanced x dt), one step when k did not advance (a
  new stream after an arm); after a safe state it started from 0.
"""

from __future__ import annotations

import math
import random
import signal
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from hilmesh.mesh.codec import decode_obj, encode_obj
from hilmesh.mesh.keys import Keys
from hilmesh.stations.daemon.stream import MAX_GAP
from tests.conftest import Spawner, client_session, wait_until
from tests.stations.test_station import NAME, URL, Client, start_station, write_rig

pytestmark = pytest.mark.timeout(120)
KEYS = Keys("demo")
STEP = 0.01
LIMIT = 150.0
RATE = 1000.0  # A/s: 10 A per step
SEED = 20261215
N = 4000

WEIRD: list[Any] = [
    0,
    -0.0,
    1e308,
    -1e308,
    math.inf,
    -math.inf,
    math.nan,
    5e-324,
    2**63,
    -(2**63),
    2**64 - 1,
    True,
    None,
    "1 A",
    b"\x00\xff",
    [],
    {},
    [1.0],
    {"I": 1.0},
]


def weird_k(rng: random.Random, k: int) -> Any:
    return rng.choice(
        [-1, 0, 1, 2**64 - 1, 2**63, k, k - 1, k + 1, k + MAX_GAP + 1, True, 1.5, "3", None]
    )


def weird_t(rng: random.Random, k: int) -> Any:
    return rng.choice(
        [0.0, -1e9, 1e9, math.nan, math.inf, k * STEP, k * STEP + 0.004, k * STEP + 0.006, "t"]
    )


def hostile_cmd(rng: random.Random, k: int) -> bytes:
    """One hostile command payload; some are well formed but play with k and t."""
    pick = rng.randrange(10)
    if pick == 0:
        return rng.randbytes(rng.randrange(0, 200))
    if pick == 1:  # well formed, k and t games, plausible or absurd current
        kk = rng.choice([k + 1, k + MAX_GAP + 1, 2**64 - 1, k - 5, k])
        tt = rng.choice([kk * STEP, 1e9, -5.0, kk * STEP + 0.3, 0.0])
        current = rng.choice([140.0, -140.0, 1e308, 5.0])
        return msgpack.packb({"k": kk, "t": tt, "s": {"I": current}})
    if pick == 2:
        return msgpack.packb({"k": weird_k(rng, k), "t": weird_t(rng, k), "s": {"I": 1.0}})
    if pick == 3:
        return msgpack.packb({"k": k + 1, "t": (k + 1) * STEP, "s": {"I": rng.choice(WEIRD)}})
    if pick == 4:  # wrong shapes
        return msgpack.packb(
            rng.choice(
                [
                    [k, k * STEP, {"I": 1.0}],
                    {"k": k},
                    {"k": k, "t": 0.0, "s": [1.0]},
                    {"k": k, "t": 0.0, "s": {"I": 1.0}, "extra": 1},
                    {"k": k, "t": 0.0, "s": {"V": 1.0}},
                    {"k": k, "t": 0.0, "s": {"": 1.0}},
                    {"k": k, "t": 0.0, "s": {"I" * 100: 1.0}},
                    {"k": k, "t": 0.0, "s": {"I": 1.0}, "src": 7},
                    {1: 2},
                    "I=100",
                    2**64 - 1,
                    None,
                ]
            )
        )
    if pick == 5:  # valid then trailing bytes, or truncated
        good = msgpack.packb({"k": k + 1, "t": (k + 1) * STEP, "s": {"I": 100.0}})
        return good + b"\x01" if rng.random() < 0.5 else good[: rng.randrange(1, len(good))]
    if pick == 6:  # nesting and sizes
        depth: Any = 1.0
        for _ in range(rng.randrange(1, 60)):
            depth = {"s": depth}
        return msgpack.packb({"k": k, "t": 0.0, "s": {"I": depth}})
    if pick == 7:
        return bytes(rng.choice([70_000, 65_537, 1]))
    if pick == 8:
        return msgpack.packb({"k": k + 1, "t": (k + 1) * STEP, "s": {"I": 1.0, "I ": 2.0}})
    return msgpack.packb({"k": rng.choice(WEIRD), "t": rng.choice(WEIRD), "s": rng.choice(WEIRD)})


def hostile_ctl(rng: random.Random) -> bytes | None:
    pick = rng.randrange(6)
    if pick == 0:
        return None
    if pick == 1:
        return rng.randbytes(rng.randrange(1, 100))
    if pick == 2:
        return encode_obj({"op": rng.choice(["arm", "safe", "reset", "status"])})
    if pick == 3:
        return encode_obj({"op": "safe", "why": rng.choice([*WEIRD, "x" * 5000, "end of run"])})
    if pick == 4:
        return encode_obj({"op": rng.choice([*WEIRD, "ARM", "launch", "arm "])})
    return msgpack.packb(rng.choice([[1, 2], "arm", 3, None, {"op": {"op": "arm"}}]))


def hostile_event(rng: random.Random) -> bytes:
    if rng.random() < 0.5:
        return rng.randbytes(rng.randrange(0, 50))
    return encode_obj(
        {
            "kind": rng.choice(["intruder", "fault", 3, None]),
            "source": NAME,
            "pid": rng.choice(WEIRD),
            "host": rng.choice([*WEIRD, "x" * 1000]),
        }
    )


def query(session: zenoh.Session, key: str, payload: bytes | None) -> dict[str, Any] | None:
    for reply in session.get(key, payload=payload, timeout=5.0):
        if reply.ok is not None:
            return decode_obj(reply.ok.payload.to_bytes())
    return None


def applies(marker: Path) -> list[tuple[str, float | None]]:
    out: list[tuple[str, float | None]] = []
    for line in marker.read_text().splitlines():
        what = line.split()[0]
        if what == "apply":
            out.append(("apply", float(line.split()[1].split("=", 1)[1])))
        elif what in ("safe", "close"):
            out.append((what, None))
    return out


def test_fuzz_every_subscribed_key(router: str, spawn: Spawner, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    rig = write_rig(tmp_path, router, f'rate_limits = {{ I = "{RATE:g} A/s" }}', cmd_timeout="5 s")
    proc = start_station(spawn, rig, "--arm", "--driver", f"{URL}&marker={marker}")
    rng = random.Random(SEED)
    sent = ctl_asked = ctl_answered = 0
    with client_session(router) as session:
        client = Client(session)
        event_pub = session.declare_publisher(
            KEYS.event(NAME), congestion_control=zenoh.CongestionControl.BLOCK
        )
        k = 0
        for i in range(N):
            if rng.random() < 0.5:  # a plausible stream, with currents beyond the envelope
                k += 1
                client.send(k, rng.uniform(-300.0, 300.0))
            else:
                client.pub.put(hostile_cmd(rng, k))
            sent += 1
            if i % 25 == 0:
                ctl_asked += 1
                reply = query(session, KEYS.station_ctl(NAME), hostile_ctl(rng))
                ctl_answered += reply is not None and "state" in reply
                info = query(session, KEYS.info(NAME), rng.choice([None, rng.randbytes(9)]))
                assert info is not None and info["name"] == NAME
                event_pub.put(hostile_event(rng))
            if i % 200 == 0:
                client.ctl("arm")  # keep it armed often enough to exercise the limits
        wait_until(
            lambda: client.info()["counters"]["commands"] == sent,
            20.0,
            message=lambda: f"{sent} commands counted: {client.info()['counters']}",
        )
        c = client.info()["counters"]
        print(f"\nfuzz seed {SEED}: {sent} commands, counters {c}")
        accounted = c["applied"] + c["ignored"] + c["malformed"] + c["k_refused"] + c["t_refused"]
        assert accounted == sent  # in standby or fault a command is counted as ignored
        assert ctl_answered == ctl_asked
        wait_until(lambda: len(client.measurements()) == c["applied"], 10.0)
        msgs = client.measurements()
        assert c["malformed"] > 0
        # Still serving, and the k and t games once more in a known order.
        client.ctl("reset")
        client.ctl("safe")
        assert client.ctl("arm")["ok"]
        k = 10**12
        client.send(k, 5.0)  # a new stream: any k, granted one step (5 A of 10)
        client.send(k + 1, 140.0, t=1e9)  # t refused
        client.send(k + 1, 140.0, t=-5.0)  # t refused
        client.send(k, 140.0)  # k refused: not advancing
        client.send(k + 1 + MAX_GAP + 1, 140.0)  # k refused: a jump while streaming
        client.send(k + 1, 140.0)  # one step on: 15 A
        wait_until(lambda: len(client.measurements()) == len(msgs) + 2, 10.0)
        msgs = client.measurements()
        assert [m.signals["I"] for m in msgs[-2:]] == pytest.approx([5.0, 15.0])
        after = client.info()["counters"]
        assert after["t_refused"] - c["t_refused"] == 2
        assert after["k_refused"] - c["k_refused"] == 2
        event_pub.undeclare()
    assert proc.alive()
    proc.signal(signal.SIGTERM)
    assert proc.wait(15.0) == 0
    assert "Traceback" not in proc.stderr_text()
    assert not any("internal error" in line for line in proc.lines())
    check_what_reached_the_instrument(applies(marker), [m.k for m in msgs])


def check_what_reached_the_instrument(lines: list[tuple[str, float | None]], ks: list[int]) -> None:
    currents = [value for what, value in lines if what == "apply"]
    assert len(currents) == len(ks), "every apply was answered by one measurement"
    assert all(value is not None and math.isfinite(value) for value in currents)
    assert all(abs(value) <= LIMIT for value in currents if value is not None)
    prev: tuple[int, float] | None = None  # (k, current) since the last safe state
    it = iter(ks)
    for what, value in lines:
        if what != "apply":
            prev = None
            continue
        assert value is not None
        k = next(it)
        if prev is None:
            assert abs(value) <= RATE * STEP * (1 + 1e-9), f"k={k}: {value} A right after safe"
        else:
            k0, v0 = prev
            # k only goes back after an arm (a new stream), whose first command gets one step.
            steps = max(1, k - k0)
            assert abs(value - v0) <= RATE * STEP * steps * (1 + 1e-9) + 1e-9, f"k={k0}->{k}"
        prev = (k, value)
    assert lines[-2:] == [("safe", None), ("close", None)]
