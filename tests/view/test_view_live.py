"""`hilmesh view` on a real rig (router, station, coordinator, recorder, sim host), read by a
plain WebSocket client speaking the Foxglove protocol; values checked against the recording."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

from hilmesh.record.columns import read_columns
from tests.conftest import Proc, Spawner, free_port
from tests.coordinator.rigs import battery_rig
from tests.view.foxclient import FoxClient

RIG = "t"


def _topic(rest: str) -> str:
    return f"/hil/{RIG}/{rest}"


def _start_view(spawn: Spawner, rig: Path, *extra: str) -> tuple[Proc, int]:
    for _ in range(3):
        port = free_port()
        view = spawn.hilmesh("view", str(rig), "--port", str(port), *extra)
        try:
            view.wait_line(r"^hilmesh view: ready on ws://", timeout=30)
            return view, port
        except AssertionError:
            if "address already in use" not in view.stderr_text():
                raise
    raise AssertionError("no free port for the view")


@pytest.mark.timeout(120)
def test_view_shows_the_rig_and_switches_a_binding(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    # miss_limit: about the view, not staleness (5 missed steps trip a binding on a busy machine)
    rig = battery_rig(tmp_path, router, name=RIG, sync="realtime", duration=60.0, miss_limit=50)
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig))
    coord = spawn.hilmesh("coordinator", "--rig", str(rig))
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    recorder = spawn.hilmesh("record", "--rig", str(rig), "-o", str(tmp_path / "rec"))
    line = recorder.wait_line(r"^hilmesh record: (ready, )?writing ", timeout=30)
    log_path = Path(line.split("writing ", 1)[1].split(" (warning", 1)[0])
    view, port = _start_view(spawn, rig, "--rate", "20", "--status-period", "0.3")

    fox = FoxClient(f"ws://127.0.0.1:{port}")
    try:
        info = fox.wait(lambda: [m for m in fox.text if m["op"] == "serverInfo"], 10, "serverInfo")
        assert "services" in info[0]["capabilities"]
        want = [
            _topic("sim/battery/out"),
            _topic("sim/battery/model"),
            _topic("sim/battery/in"),
            _topic("sim/battery/state"),
            _topic("station/cycler/meas"),
            _topic("events"),
            _topic("view/status"),
        ]
        fox.wait(lambda: all(t in fox.channels for t in want), 10, "the rig's channels")
        fox.wait(lambda: len(fox.services) == 5, 10, "five ctl services")
        out_ch = fox.channels[_topic("sim/battery/out")]
        schema = json.loads(out_ch["schema"])
        v = schema["properties"]["signals"]["properties"]["V"]
        assert v["type"] == "number" and "V" in v["description"]
        assert fox.channels[_topic("events")]["schemaName"] == "foxglove.Log"

        # Garbage and empty subscriptions are refused, nothing crashes.
        fox.send_text("this is not json")
        fox.send_bytes(b"\x7fgarbage")
        fox.send_text({"op": "subscribe", "subscriptions": []})
        fox.send_text({"op": "subscribe", "subscriptions": [{"id": 99, "channelId": 424242}]})
        fox.subscribe(*want)

        host = spawn.hilmesh("simhost", "--rig", str(rig))
        out = _topic("sim/battery/out")
        fox.wait(
            lambda: sum(1 for m in fox.of(out) if m["src"] == "hardware") >= 30,
            30,
            "30 hardware outputs",
        )
        status = fox.wait(
            lambda: [s for s in fox.of(_topic("view/status")) if s["bindings"]["battery"]["k"] > 0],
            10,
            "a status with the run under way",
        )[-1]
        b = status["bindings"]["battery"]
        assert b["source"] == "hardware" and b["fault"] == "-" and b["station"] == "cycler"
        assert status["stations"]["cycler"]["state"] == "armed"
        assert status["coordinator"] == "ok"
        # Only what a client watches is subscribed: out, model, in, state, meas.
        assert status["view"]["watched"] == 5

        # A service call with a typo is refused with a hint; the real one switches the binding.
        fox.call(f"/hil/{RIG}/ctl/switch", {"binding": "batery", "to": "model"}, 1)
        kind, message = fox.result(1)
        assert kind == "failed" and "did you mean 'battery'" in message
        fox.call(f"/hil/{RIG}/ctl/switch", b"{not json", 2)
        assert fox.result(2)[0] == "failed"
        fox.call(f"/hil/{RIG}/ctl/switch", {"binding": "battery", "to": "model"}, 3)
        kind, reply = fox.result(3)
        assert kind == "ok" and reply["ok"] and reply["source"] == "model", reply
        n = len(fox.of(out))
        fox.wait(
            lambda: sum(1 for m in fox.of(out)[n:] if m["src"] == "model") >= 10,
            20,
            "outputs from the model after the switch",
        )
        fox.wait(
            lambda: any(
                s["bindings"]["battery"]["source"] == "model" for s in fox.of(_topic("view/status"))
            ),
            10,
            "the status to show the model",
        )
        fox.wait(
            lambda: any(e["file"] == "transfer" for e in fox.of(_topic("events"))),
            10,
            "the transfer event as a log line",
        )
        states = fox.of(_topic("sim/battery/state"))
        assert states and 0.0 < states[-1]["signals"]["SOC"] < 1.0
        assert view.alive()
    finally:
        fox.close()
    host.terminate()
    host.wait(20)
    recorder.terminate()
    assert recorder.wait(30) == 0
    view.terminate()
    assert view.wait(20) == 0
    assert any("refused" in line for line in view.lines()), view.lines()[-20:]

    # Every value shown equals the recorded one of the same step.
    shown = {m["k"]: m for m in fox.of(out)}
    cols = read_columns(log_path, [f"hil/{RIG}/sim/battery/out"])
    col = cols[f"hil/{RIG}/sim/battery/out"]
    recorded: dict[int, list[tuple[float, str]]] = {}
    for i, k in enumerate(col.k.tolist()):
        src = col.sources[col.src[i]] if col.src[i] >= 0 else ""
        recorded.setdefault(int(k), []).append((float(col.signals["V"][i]), src))
    common = sorted(set(shown) & set(recorded))
    assert len(common) >= 30
    for k in common:
        assert (shown[k]["signals"]["V"], shown[k]["src"]) in recorded[k], (
            k,
            shown[k],
            recorded[k],
        )
    print(
        f"\nview: {len(shown)} out frames shown, {len(common)} checked against the recording "
        f"({len(recorded)} steps recorded); view log tail: {view.lines()[-3:]}"
    )
    # Decimated for display: about 20 a second, far fewer than the 100 recorded.
    assert len(shown) < 0.5 * len(recorded)
    ks = np.array(sorted(shown))
    assert np.median(np.diff(ks)) >= 3


@pytest.mark.timeout(60)
def test_port_in_use_is_one_line_and_exit_2(spawn: Spawner, router: str, tmp_path: Path) -> None:
    rig = battery_rig(tmp_path, router, name=RIG)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        view = spawn.hilmesh("view", str(rig), "--port", str(port))
        assert view.wait(30) == 2
    err = [line for line in view.lines("stderr") if line.strip()]
    assert len(err) == 1 and "address already in use" in err[0], err


@pytest.mark.timeout(90)
def test_a_rig_the_router_does_not_carry_is_named(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    running = battery_rig(tmp_path, router, name=RIG)
    station = spawn.hilmesh("station", "cycler", "--rig", str(running))
    station.wait_line("ready", timeout=30)
    other = battery_rig(tmp_path, router, name="other")
    view, _port = _start_view(spawn, other, "--status-period", "0.3")
    line = view.wait_line(r"no answer from rig other", timeout=20)
    assert f"it carries rig(s) {RIG}" in line
    listing = spawn.hilmesh("topic", "list", str(other), "--wait", "0.5")
    assert listing.wait(30) == 0
    assert any(f"carries rig(s) {RIG}" in x for x in listing.lines("stderr"))
    assert all("Hz" not in x for x in listing.lines())  # nothing of rig other is live
    view.terminate()
    assert view.wait(20) == 0
