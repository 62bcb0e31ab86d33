"""`hilmesh view` takes clients offering either Foxglove subprotocol name and places every
message on the sim timeline; a client offering neither is refused with a reason on the log.

A real view process, a real router, step messages put on the mesh by the test (prototype time
an hour in, far from any wall clock), read by plain `websockets` clients.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from hilmesh.mesh.codec import Message, encode, encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import Spawner, client_session
from tests.coordinator.rigs import battery_rig
from tests.view.foxclient import FoxClient
from tests.view.test_view_live import _start_view

RIG = "proto"
T0 = 3600.0  # prototype time of step 0 here: an hour in, so no wall-clock stamp can pass
STEP = 0.01  # the battery rig's step
LEGACY, SDK = "foxglove.websocket.v1", "foxglove.sdk.v1"


def _connected(fox: FoxClient, topics: list[str]) -> None:
    info = fox.wait(lambda: [m for m in fox.text if m["op"] == "serverInfo"], 10, "serverInfo")
    assert info[0]["name"] == f"hilmesh {RIG}"
    fox.wait(lambda: all(t in fox.channels for t in topics), 10, "the advertised channels")
    fox.subscribe(*topics)


@pytest.mark.timeout(120)
def test_both_subprotocols_get_data_on_the_sim_timeline(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rig = battery_rig(tmp_path, router, name=RIG)
    view, port = _start_view(spawn, rig, "--rate", "0", "--status-period", "0.3")
    keys = Keys(RIG)
    out, events = f"/{keys.sim_out('battery')}", f"/hil/{RIG}/events"
    clients = {p: FoxClient(f"ws://127.0.0.1:{port}", subprotocols=[p]) for p in (LEGACY, SDK)}
    try:
        for proto, fox in clients.items():
            assert fox.ws.subprotocol == proto  # answered with the name it offered
            _connected(fox, [out, events])
        with client_session(router) as session:
            pub = session.declare_publisher(keys.sim_out("battery"))
            ev = session.declare_publisher(keys.event("coordinator"))
            k = 0

            def enough() -> bool:
                nonlocal k
                pub.put(encode(Message(k, T0 + k * STEP, {"V": 12.0 + k * 1e-3}, "hardware")))
                if k == 50:
                    fault = {"kind": "fault", "source": "coordinator", "k": 50, "wall": time.time()}
                    ev.put(encode_obj({**fault, "binding": "battery", "reason": "stale"}))
                k += 1
                time.sleep(0.005)
                return all(len(f.of(out)) >= 40 and f.of(events) for f in clients.values())

            clients[SDK].wait(enough, 30, "40 outputs and the fault on both clients")
        for proto, fox in clients.items():
            for ns, msg in fox.stamped(out):
                assert set(msg) == {"k", "t", "signals", "src"}, msg
                assert msg["signals"]["V"] == pytest.approx(12.0 + msg["k"] * 1e-3)
                assert ns == round(msg["t"] * 1e9), (proto, ns, msg)  # sim time, not wall
                assert msg["t"] == pytest.approx(T0 + msg["k"] * STEP)
            ns, log = next((ns, m) for ns, m in fox.stamped(events) if m["file"] == "fault")
            assert ns == round(50 * STEP * 1e9)  # at its step k on the timeline
            assert log["timestamp"] == {"sec": 0, "nsec": 500_000_000}
            assert "wall 20" in log["message"] and "reason stale" in log["message"]
    finally:
        for fox in clients.values():
            fox.close()
    connected = [line for line in view.lines() if "client connected" in line]
    assert any(LEGACY in line for line in connected), connected
    assert any(SDK in line for line in connected), connected
    view.terminate()
    assert view.wait(20) == 0


@pytest.mark.timeout(90)
def test_a_client_of_another_subprotocol_is_refused_and_told_why(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rig = battery_rig(tmp_path, router, name=RIG)
    view, port = _start_view(spawn, rig)
    url = f"ws://127.0.0.1:{port}"
    for offer, words in (
        (["ros.bridge.v2"], "offered subprotocol(s) ros.bridge.v2"),
        ([], "offered no subprotocol"),
    ):
        with pytest.raises(InvalidStatus) as refused:
            connect(url, subprotocols=[Subprotocol(p) for p in offer], proxy=None, open_timeout=10)
        response = refused.value.response
        assert response.status_code == 400
        assert words in response.body.decode() and LEGACY in response.body.decode()
        line = view.wait_line(rf"refused client 127\.0\.0\.1:\d+: it {re.escape(words)}", 10)
        assert f"accepts {SDK} or {LEGACY}" in line or "a Foxglove client offers" in line
    # The view goes on serving: a legacy client still connects.
    fox = FoxClient(url, subprotocols=[LEGACY])
    try:
        fox.wait(lambda: any(m["op"] == "serverInfo" for m in fox.text), 10, "serverInfo")
    finally:
        fox.close()
    view.terminate()
    assert view.wait(20) == 0
