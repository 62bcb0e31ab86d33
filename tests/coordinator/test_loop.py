"""The whole data path in separate processes: router, station, coordinator, sim host.

With a matched hardware rating (a Deka 6TAGM standing in for a pack of them) and an exact sim://
driver, the rescaled hardware voltage must equal the prototype model's to rounding: dynamic
similarity through Zenoh, msgpack and two domain changes.
"""

from __future__ import annotations

import json
import math

import pytest

from hilmesh.mesh.codec import decode
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, client_session
from tests.coordinator.rigs import battery_rig, start_pair


@pytest.mark.timeout(60)
def test_matched_hardware_reproduces_the_prototype(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = battery_rig(tmp_path, router, hardware="deka-6tagm", t_b=0.0)  # no mixing: exact
    keys = Keys("t")
    with client_session(router) as s:
        outs, models = Inbox(), Inbox()
        s.declare_subscriber(keys.sim_out("battery"), outs)
        s.declare_subscriber(keys.sim_model("battery"), models)
        start_pair(spawn, rig)
        host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", "1500")
        assert host.wait(timeout=40) == 0, host.stderr_text()
        summary = json.loads(host.lines()[-1])
        assert summary["steps"] == 1500
        assert summary["local_steps"] == 0, summary
        got_out = {m.k: m for m in map(decode, (p for _, p, _ in outs.wait_count(1500, 10)))}
        got_model = {m.k: m for m in map(decode, (p for _, p, _ in models.wait_count(1500, 10)))}
    assert sorted(got_out) == list(range(1500))
    # Step 0 is the on-line sequence's pre-conditioning step: the hardware rests, the model answers.
    assert got_out[0].source == "model"
    assert all(got_out[k].source == "hardware" for k in range(1, 1500))
    worst = max(abs(got_out[k].signals["V"] - got_model[k].signals["V"]) for k in got_out)
    print(
        f"matched hardware: worst |V_hw - V_model| = {worst:.3e} V over 1500 steps, "
        f"{summary['steps_per_s']} steps/s, round trip p50 {summary['rt_p50_us']} us"
    )
    assert worst < 1e-9 * 400


@pytest.mark.timeout(60)
def test_unmatched_hardware_differs_and_status_reports_it(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = battery_rig(tmp_path, router, hardware="odyssey-pc680")
    start_pair(spawn, rig)
    host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", "1000")
    assert host.wait(timeout=40) == 0, host.stderr_text()
    status = spawn.hilmesh("ctl", "--rig", str(rig), "status", "--json")
    assert status.wait(timeout=20) == 0, status.stderr_text()
    st = json.loads("\n".join(status.lines()))
    b = st["bindings"]["battery"]
    # The run is over: the binding is back on the model, the station safe, nothing latched.
    assert b["source"] == "model" and b["state"] == "standby" and b["fault"] is None
    assert b["counters"]["measurements"] == 999  # step 0 is the on-line pre-conditioning
    assert b["counters"]["hardware_steps"] == 999
    summary = json.loads(host.lines()[-1])
    assert summary["bindings"]["battery"] == {
        "hardware": 999,
        "model": 1,
        "local": 0,
        "refused": 0,
        "late": 0,
    }
    assert math.isclose(b["inputs"]["I"], 0.00145 / 0.00404, rel_tol=1e-12)
    assert b["outputs"]["V"] == 30.0
    assert st["links"]["cycler"]["count"] >= 1000
