"""The view's pure pieces: schemas from specs, event log lines, shown/skipped, replay, status,
service requests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hilmesh.components import registry
from hilmesh.display import eventlog, schemas
from hilmesh.mesh.keys import Keys
from hilmesh.rig import load_rig
from hilmesh.view.services import RequestError, parse_request
from hilmesh.view.status import build_status, status_lines
from hilmesh.view.throttle import Shown

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "deploy" / "rigs" / "demo.toml"


@pytest.mark.parametrize("kind", ["sim_in", "sim_out", "sim_model", "cmd", "meas"])
@pytest.mark.parametrize("component", registry.kinds())
def test_every_signal_is_a_number_with_its_unit(component: str, kind: str) -> None:
    spec = registry.spec(component)
    schema = schemas.step_schema(spec, kind, "/x")
    props = schema["properties"]["signals"]["properties"]
    names = spec.inputs if kind in ("sim_in", "cmd") else spec.outputs
    assert set(names) <= set(props)
    for name in names:
        unit = spec.variable(name).unit
        assert props[name]["type"] == "number"
        assert (unit if unit != "1" else "dimensionless") in props[name]["description"]
    json.dumps(schema)  # serialisable as it is


def test_rig_keys_get_their_component_schema() -> None:
    rig = load_rig(DEMO)
    name, schema = schemas.schema_for_key(rig, "hil/demo/station/cycler/meas")
    assert name == "hilmesh.battery.meas"
    assert "V" in schema["properties"]["signals"]["properties"]
    name, _ = schemas.schema_for_key(rig, "hil/demo/sim/nosuch/out")
    assert name == "hilmesh.sim_out"  # a key of no binding: a loose schema, no crash
    assert schemas.schema_for_key(rig, "not/ours")[0] == "hilmesh.unknown"


def test_events_become_log_lines_with_levels() -> None:
    fault = {
        "kind": "fault",
        "source": "coordinator",
        "k": 120,
        "wall": 1700000000.25,
        "binding": "battery",
        "reason": "stale",
    }
    log = eventlog.event_to_log(fault, 0)
    assert log["level"] == eventlog.ERROR and log["name"] == "coordinator"
    assert log["timestamp"] == {"sec": 1700000000, "nsec": 250000000}
    assert log["message"].startswith("fault at k=120") and "reason stale" in log["message"]
    assert log["line"] == 120 and log["file"] == "fault"
    assert eventlog.level_of("clamp") == eventlog.WARNING
    assert eventlog.level_of("attached") == eventlog.INFO
    assert log["message"].endswith("; wall 2023-11-14T22:13:20.250Z")  # kept on any timeline
    odd = eventlog.event_to_log({"kind": "x", "wall": float("nan"), "k": None}, 5)
    assert odd["timestamp"] == {"sec": 0, "nsec": 5} and odd["line"] == 0
    assert "wall" not in odd["message"]
    moved = eventlog.placed(log, 1_200_000_000)
    assert moved["timestamp"] == {"sec": 1, "nsec": 200_000_000}
    assert moved["message"] == log["message"] and log["timestamp"]["sec"] == 1700000000


def test_steps_sit_at_their_prototype_time() -> None:
    assert schemas.sim_ns("sim_out", 7, 3600.07, 0.01, False) == 3_600_070_000_000
    assert schemas.sim_ns("meas", 7, 0.07, 0.01, False) == 70_000_000
    # A time-scaled station's cmd and meas carry hardware time: placed at k x step instead.
    assert schemas.sim_ns("cmd", 7, 0.35, 0.01, True) == 70_000_000
    assert schemas.sim_ns("sim_in", 7, 0.07, 0.01, True) == 70_000_000
    assert schemas.sim_ns("sim_out", 1, -0.5, 0.01, False) == 0  # no negative log time


def test_recorded_steps_take_the_shown_field_names() -> None:
    recorded = {"k": 3, "t": 0.03, "s": {"V": 12.5}, "src": "hardware"}
    shown = schemas.shown_form(recorded)
    assert shown == schemas.step_message(3, 0.03, {"V": 12.5}, "hardware")
    assert list(shown) == ["k", "t", "signals", "src"]
    event = {"kind": "fault", "s": "not a map"}
    assert schemas.shown_form(event) is event and schemas.shown_form(None) is None


def test_skipped_steps_are_counted_from_k() -> None:
    shown = Shown()
    for k in (0, 1, 5, 6, 10):
        shown.show("a", k)
    shown.show("b", 3)  # keys count apart
    assert shown.counters() == {"shown": 6, "skipped": 6}  # 2, 3, 4 and 7, 8, 9
    shown.show("a", 0)  # the run starts again: no negative gap, no skip
    shown.show("a", 2)
    assert shown.counters() == {"shown": 8, "skipped": 7}


def test_the_shadow_state_has_its_own_schema_and_a_stateless_kind_none() -> None:
    rig = load_rig(DEMO)
    name, schema = schemas.schema_for_key(rig, Keys(rig.name).sim_state("battery"))
    assert name == "hilmesh.battery.state"
    props = schema["properties"]["signals"]["properties"]
    assert set(registry.spec("battery").names("state")) <= set(props)
    assert "SOC" in props and "shadow" in schema["description"]
    loose = schemas.schema_for("sim_state", "no-such-kind", "/x")[1]
    assert loose["additionalProperties"] is True


def test_status_from_replies_and_from_silence() -> None:
    rig = load_rig(DEMO)
    silent = build_status(rig, None, {"cycler": None})
    assert silent["coordinator"] == "no answer"
    assert silent["bindings"]["battery"]["state"] == "unknown"
    assert silent["stations"]["cycler"]["state"] == "no answer"
    ctl = {
        "bindings": {
            "battery": {
                "source": "hardware",
                "state": "online",
                "fault": None,
                "station": "cycler",
                "hardware": "odyssey-pc680",
                "k": 42,
                "pending": 1,
                "counters": {"steps": 43, "late": 0, "faults": 0},
            }
        },
        "links": {"cycler": {"count": 40, "p50_us": 850.0, "p99_us": 1500.0}},
    }
    info = {"state": "armed", "fault": None, "counters": {"applied": 40, "clamped": 2}}
    info["driver_info"] = {"state": {"SOC": 0.43, "V_c": 0.01}}
    st = build_status(rig, ctl, {"cycler": info}, {"dropped": 3})
    b, s = st["bindings"]["battery"], st["stations"]["cycler"]
    assert b["fault"] == "-" and b["k"] == 42 and b["counters"]["steps"] == 43
    assert s["link_p50_ms"] == 0.85 and s["driver_state"]["SOC"] == 0.43
    assert st["view"] == {"dropped": 3}
    text = "\n".join(status_lines(st))
    assert "battery" in text and "hardware" in text and "0.85 ms" in text


def test_service_requests_are_checked() -> None:
    bindings = ["battery", "motor"]
    ok = parse_request("switch", b'{"binding": "battery", "to": "model"}', "json", bindings)
    assert ok == {"op": "switch", "binding": "battery", "to": "model"}
    assert parse_request("reset", b'{"binding": "motor"}', "json", bindings)["op"] == "reset"
    bad = [
        ("switch", b'{"binding": "battery"}', "json", "hardware"),
        ("switch", b'{"binding": "batery", "to": "model"}', "json", "did you mean 'battery'"),
        ("arm", b"[1, 2]", "json", "JSON object"),
        ("arm", b"\xff\xfe", "json", "not JSON"),
        ("arm", b'{"binding": "battery"}', "cbor", "encoding"),
        ("arm", b'{"binding": "battery", "op": "stop"}', "json", "unexpected"),
        ("stop", b'{"binding": "battery"}', "json", "unknown service"),
    ]
    for op, payload, enc, words in bad:
        with pytest.raises(RequestError, match=words):
            parse_request(op, payload, enc, bindings)


def test_a_stats_block_becomes_one_row_per_step() -> None:
    from hilmesh.display.schemas import schema_for, stats_rows

    rows = stats_rows({"k0": 10, "tet_us": [100.0, 250.5], "late_us": [0.0, 12.0], "late": 1})
    assert rows == [
        {"k": 10, "tet_us": 100.0, "late_us": 0.0, "late": 1},
        {"k": 11, "tet_us": 250.5, "late_us": 12.0, "late": 1},
    ]
    assert schema_for("stats", "", "/hil/r/stats/simhost")[0] == "hilmesh.stats"
    for bad in (None, [], {"k0": "x", "tet_us": [], "late_us": []}, {"k0": 1}):
        with pytest.raises(ValueError):
            stats_rows(bad)
