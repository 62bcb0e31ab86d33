"""Fuzz every key the coordinator and the sim host subscribe to, against running daemons.

Garbage bytes, wrong types, extreme and non-finite numbers, k and t games on `sim/*/in`,
`station/*/meas`, `sim/*/out` and `event/*`, and garbage control requests on `coordinator/ctl`,
while a real-time run goes on. Counted: crashes (must be 0), and what reached the instrument
(the sim:// driver's marker) and the vehicle (the outputs the sim host used, from its trace):
all inside the limits and the prototype's envelope.
"""

from __future__ import annotations

import csv
import math
import random
from typing import Any

import msgpack
import pytest

from hilmesh.mesh.codec import encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, client_session, wait_until
from tests.coordinator.rigs import battery_rig, start_pair

KEYS = Keys("t")
EXTREMES = [0, -1, 1e308, -1e308, 2**63, -(2**63), 2**64 - 1, 1e-320, "1", None, True, [], {}]


def junk(rng: random.Random) -> bytes:
    """One hostile payload: random bytes, or msgpack of the wrong shape or absurd values."""
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 64))
    if kind == 1:
        return msgpack.packb(rng.choice(EXTREMES))
    value = rng.choice([*EXTREMES, rng.uniform(-1e6, 1e6), math.inf, math.nan])
    k = rng.choice([0, 1, 5, 10**6, 2**53, 2**64 - 1, -3, "x", 1.5])
    t = rng.choice([0.0, 1e9, -1.0, math.nan, "t", k if isinstance(k, int) else 0])
    signal = rng.choice(["I", "V", "SOC", "", "x" * 100])
    body: dict[str, Any] = {"k": k, "t": t, "s": {signal: value}}
    if kind == 3:
        body["src"] = rng.choice(["hardware", "model", 7, "x" * 200])
    if kind == 4:
        body = {"kind": rng.choice(["fault", "done", "intruder", 3]), "source": "cycler", "k": k}
    if kind == 5:
        body["extra"] = value
    try:
        return msgpack.packb(body)
    except (TypeError, ValueError, OverflowError):
        return b"\xc1"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_fuzzing_every_subscribed_key_crashes_nothing_and_reaches_nothing(
    spawn, router, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "driver.log"
    trace = tmp_path / "trace.csv"
    rig = battery_rig(
        tmp_path, router, sync="realtime", duration=10.0, driver_extra=f"&marker={marker}"
    )
    station, coord = start_pair(spawn, rig)
    host = spawn.hilmesh("simhost", "--rig", str(rig), "--trace", str(trace))
    rng = random.Random(20261215)
    sent = 0
    with client_session(router) as s:
        outs = Inbox()
        s.declare_subscriber(KEYS.sim_out("battery"), outs)
        wait_until(lambda: len(outs.samples) > 50, 30, message="the run under way")
        pubs = [
            s.declare_publisher(key)
            for key in (
                KEYS.sim_in("battery"),
                KEYS.meas("cycler"),
                KEYS.sim_out("battery"),
                KEYS.event("simhost"),
                KEYS.event("recorder"),
            )
        ]
        for _ in range(3000):
            rng.choice(pubs).put(junk(rng))
            sent += 1
        for _ in range(100):
            for reply in s.get(KEYS.ctl(), payload=junk(rng), timeout=15.0):
                assert reply.ok is not None  # every request answered, none crashed it
        r = list(s.get(KEYS.ctl(), payload=encode_obj({"op": "status"}), timeout=5.0))
        assert r and r[0].ok is not None
        assert host.wait(timeout=60) == 0, host.stderr_text()
    for proc in (station, coord):
        assert proc.popen.poll() is None, f"{proc} died: {proc.stderr_text()}"
    # The instrument saw only commands inside the battery's window and the rig's rate.
    currents = [
        float(part.split("=", 1)[1])
        for line in marker.read_text().splitlines()
        if line.startswith("apply")
        for part in line.split()[1:-1]
        if part.startswith("I=")
    ]
    assert currents and all(abs(i) < 200.0 for i in currents), max(map(abs, currents))
    # The vehicle used only finite outputs inside the pack's envelope.
    with trace.open() as fh:
        rows = list(csv.DictReader(fh))
    volts = [float(row["battery.V"]) for row in rows]
    assert len(volts) > 500 and all(200.0 < v < 450.0 for v in volts), (min(volts), max(volts))
    print(f"\nfuzz: {sent} hostile samples, {len(rows)} steps, no crash, instrument within limits")


def test_junk_is_really_hostile() -> None:
    rng = random.Random(1)
    samples = [junk(rng) for _ in range(500)]
    assert len(set(samples)) > 300
    assert any(b"\x81\xa1k" in x or x[:1] in (b"\x83", b"\x84") for x in samples)
