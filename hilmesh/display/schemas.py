"""JSON schemas and JSON messages for Foxglove, from the component specs (pure, no I/O).

Foxglove decodes JSON with a jsonschema, not msgpack, so every step message is shown as JSON,
`{"k", "t", "signals": {signal: number}, "src"}` (the mesh's one-letter `s` spelt out, so a
plot path reads `/hil/demo/sim/battery/out.signals.V`), and its schema lists each signal of the
component with its unit in the description. Events are `foxglove.Log` messages, which
Foxglove's Log panel understands (hilmesh.display.eventlog). The topics and fields are the same
live and in exported recordings, so one layout works for both. On the timeline a step sits at
its prototype time.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from typing import Any

from hilmesh.mesh.keys import InvalidKey, parse_key
from hilmesh.rig import Rig
from hilmesh.similitude.spec import Spec

SIGNALS = "signals"
"""The field of a shown step message that holds its signals (`s` on the mesh)."""

# key kind -> (domain, which signals, words for descriptions)
_STEP_KINDS: dict[str, tuple[str, str, str]] = {
    "sim_in": ("prototype", "inputs", "inputs from the sim host"),
    "sim_out": ("prototype", "outputs", "outputs fed back to the vehicle (hardware or model)"),
    "sim_model": ("prototype", "outputs", "outputs of the prototype model under the same inputs"),
    "cmd": ("hardware", "inputs", "command to the station"),
    "meas": ("hardware", "outputs", "measurement of the station"),
}


def topic(key: str) -> str:
    """The Foxglove topic of a key: `hil/demo/sim/battery/out` -> `/hil/demo/sim/battery/out`."""
    return key if key.startswith("/") else "/" + key


def events_topic(rig: str) -> str:
    return f"/hil/{rig}/events"


def status_topic(rig: str) -> str:
    return f"/hil/{rig}/view/status"


def _signal_props(spec: Spec, names: tuple[str, ...], domain: str) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for name in names:
        v = spec.variable(name)
        unit = "dimensionless" if v.unit in ("1", "") else v.unit
        text = f"{v.description or name}, {unit} ({domain} domain)"
        props[name] = {"type": "number", "description": text}
    return props


def step_schema(spec: Spec, kind: str, title: str) -> dict[str, Any]:
    """The jsonschema of a step message on a key of `kind` (sim_in, sim_out, sim_model, cmd,
    meas) for a component of `spec`: every signal a number with its unit in the description."""
    domain, which, words = _STEP_KINDS[kind]
    names = spec.inputs if which == "inputs" else spec.outputs
    props = _signal_props(spec, names, domain)
    if kind == "meas":  # drivers also report what they applied
        for name, p in _signal_props(spec, spec.inputs, domain).items():
            props.setdefault(name, {**p, "description": p["description"] + ", as applied"})
    return {
        "title": title,
        "description": f"{spec.name}: {words}",
        "type": "object",
        "properties": {
            "k": {"type": "integer", "description": "step index"},
            "t": {
                "type": "number",
                "description": "time, s (prototype time; hardware time on a time-scaled cmd)",
            },
            SIGNALS: {
                "type": "object",
                "description": "the signals, SI units",
                "properties": props,
                "additionalProperties": {"type": "number"},
            },
            "src": {"type": "string", "description": "sender, or hardware/model on sim out"},
        },
    }


def state_schema(spec: Spec, title: str) -> dict[str, Any]:
    """The shadow model's states (SOC, ...) as the coordinator puts them on sim/<b>/state."""
    return {
        "title": title,
        "description": (
            f"{spec.name}: the prototype model's state in the coordinator (its shadow, "
            "corrected by each measurement and aligned at each on-line sequence)"
        ),
        "type": "object",
        "properties": {
            "k": {"type": "integer", "description": "step index"},
            "t": {"type": "number", "description": "prototype time, s"},
            SIGNALS: {
                "type": "object",
                "description": "the states",
                "properties": _signal_props(spec, spec.names("state"), "prototype"),
                "additionalProperties": {"type": "number"},
            },
        },
    }


def event_schema(title: str) -> dict[str, Any]:
    """An event as recorded (kind, source, k, wall, detail), for exports that keep them as is."""
    return {
        "title": title,
        "type": "object",
        "properties": {
            "kind": {"type": "string"},
            "source": {"type": "string"},
            "k": {"type": ["integer", "null"], "description": "step index, if any"},
            "wall": {"type": "number", "description": "Unix time, s"},
        },
        "additionalProperties": True,
    }


def status_schema(title: str) -> dict[str, Any]:
    """The view's periodic status: bindings, stations, the view's own counters."""
    counters = {"type": "object", "additionalProperties": {"type": "integer"}}
    text = {"type": "string"}
    return {
        "title": title,
        "type": "object",
        "properties": {
            "coordinator": {"type": "string", "description": "ok, or why there is no status"},
            "bindings": {
                "type": "object",
                "additionalProperties": {
                    "type": "object",
                    "properties": {
                        "source": text,
                        "state": text,
                        "fault": {"type": "string", "description": "'-' when none"},
                        "station": text,
                        "hardware": text,
                        "k": {"type": "integer"},
                        "pending": {"type": "integer"},
                        "counters": counters,
                    },
                },
            },
            "stations": {
                "type": "object",
                "additionalProperties": {
                    "type": "object",
                    "properties": {
                        "state": text,
                        "fault": {"type": "string", "description": "'-' when none"},
                        "link_p50_ms": {"type": ["number", "null"], "description": "one way, ms"},
                        "link_p99_ms": {"type": ["number", "null"], "description": "one way, ms"},
                        "counters": counters,
                        "driver_state": {
                            "type": "object",
                            "additionalProperties": {"type": "number"},
                            "description": "the instrument's own state, where it tells",
                        },
                    },
                },
            },
            "view": counters,
            "wall": {"type": "number", "description": "Unix time of this status, s"},
        },
    }


def request_schema(op: str) -> dict[str, Any]:
    """The request of one ctl service (switch needs `to`)."""
    props: dict[str, Any] = {"binding": {"type": "string", "description": "binding name"}}
    required = ["binding"]
    if op == "switch":
        props["to"] = {"type": "string", "enum": ["hardware", "model"]}
        required.append("to")
    return {
        "title": f"hilmesh.ctl.{op}",
        "type": "object",
        "properties": props,
        "required": required,
    }


# -- messages --------------------------------------------------------------------------------------
def step_message(k: int, t: float, signals: Mapping[str, float], src: str) -> dict[str, Any]:
    return {"k": k, "t": t, SIGNALS: dict(signals), "src": src}


def shown_form(data: Any) -> Any:
    """A recorded step message (`{"k", "t", "s", "src"}`) in the form the view shows; anything
    else (events, unreadable payloads) as it is."""
    if isinstance(data, dict) and isinstance(data.get("s"), dict) and SIGNALS not in data:
        return {(SIGNALS if name == "s" else name): value for name, value in data.items()}
    return data


def sim_ns(kind: str, k: int, t: float, step: float, time_scaled: bool) -> int:
    """Where a step message sits on the timeline: its prototype time, ns. That is the `t` it
    carries, except on a station's cmd and meas of a time-scaled rig, whose `t` is hardware
    time: there it is the prototype time of its step, k x step (the sim host's t)."""
    seconds = k * step if time_scaled and kind in ("cmd", "meas") else t
    return max(0, round(seconds * 1e9)) if math.isfinite(seconds) else 0


def stats_schema(title: str) -> dict[str, Any]:
    """One step's execution statistics, as the view shows the sim host's `stats/simhost`."""
    return {
        "title": title,
        "type": "object",
        "properties": {
            "k": {"type": "integer", "description": "step"},
            "tet_us": {"type": "number", "description": "task execution time of the step (us)"},
            "late_us": {"type": "number", "description": "how far past its deadline (us)"},
            "late": {"type": "integer", "description": "late steps of the run so far"},
        },
    }


def stats_rows(block: Any) -> list[dict[str, Any]]:
    """The per-step rows of one stats block; ValueError for a block of the wrong shape."""
    if not isinstance(block, dict):
        raise ValueError("a stats block is a map")
    k0, tet, late = block.get("k0"), block.get("tet_us"), block.get("late_us")
    if type(k0) is not int or not isinstance(tet, list) or not isinstance(late, list):
        raise ValueError("a stats block has k0, tet_us and late_us")
    total = block.get("late") if type(block.get("late")) is int else 0
    return [
        {"k": k0 + i, "tet_us": float(a), "late_us": float(b), "late": total}
        for i, (a, b) in enumerate(zip(tet, late, strict=False))
        if isinstance(a, int | float) and isinstance(b, int | float)
    ]


def schema_for(kind: str, component: str, title: str) -> tuple[str, dict[str, Any]]:
    """(schema name, jsonschema) of a key of `kind` carrying a `component` ("" if unknown)."""
    if kind == "event":
        return "hilmesh.event", event_schema(title)
    if kind == "stats":
        return "hilmesh.stats", stats_schema(title)
    if kind == "sim_state" and component:
        from hilmesh.components import registry

        with contextlib.suppress(Exception):  # other kinds than this build's: loosely
            return f"hilmesh.{component}.state", state_schema(registry.spec(component), title)
    if kind in _STEP_KINDS and component:
        from hilmesh.components import registry

        try:
            spec = registry.spec(component)
        except Exception:  # a log from a build with other kinds: still exportable, loosely
            spec = None
        if spec is not None:
            return f"hilmesh.{component}.{kind}", step_schema(spec, kind, title)
    return f"hilmesh.{kind or 'unknown'}", {
        "title": title,
        "type": "object",
        "additionalProperties": True,
    }


def schema_for_key(rig: Rig | None, key: str) -> tuple[str, dict[str, Any]]:
    """(schema name, jsonschema) of one key of a rig; an unknown key gets a loose schema."""
    try:
        info = parse_key(key)
    except InvalidKey:
        return schema_for("", "", topic(key))
    return schema_for(info.kind, _component(rig, info.kind, info.name), topic(key))


def _component(rig: Rig | None, kind: str, name: str) -> str:
    if rig is None:
        return ""
    if kind.startswith("sim_"):
        b = rig.bindings.get(name)
        return b.component if b is not None else ""
    st = rig.stations.get(name)
    return st.component if st is not None else ""
