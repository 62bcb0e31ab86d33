"""Events as `foxglove.Log` messages: the one form the view, `ctl events` and exports show them in.

The seam with hilmesh.display.schemas: that module says what each channel's messages look like
(jsonschemas, step messages); this one has the Log's schema and turns an event of the mesh,
live or recorded, into a Log entry: its level from its kind, its text from its fields, its place
on the timeline.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

LOG_SCHEMA_NAME = "foxglove.Log"

# Foxglove's LogLevel values.
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

_ERROR_KINDS = frozenset(
    {"fault", "station_lost", "error", "auto_return_failed", "driver_error", "mesh_lost"}
)
_WARNING_KINDS = frozenset(
    {
        "malformed",
        "clamp",
        "cmd_timeout",
        "late",
        "deadline",
        "deadline_miss",
        "overrun",
        "offline",
        "standby",
        "stale",
        "dropped",
    }
)
_DEBUG_KINDS = frozenset({"progress"})


def log_schema() -> dict[str, Any]:
    """`foxglove.Log` as a jsonschema (timestamp, level, message, name, file, line)."""
    levels = [
        {"title": title, "const": value}
        for title, value in (
            ("UNKNOWN", 0),
            ("DEBUG", DEBUG),
            ("INFO", INFO),
            ("WARNING", WARNING),
            ("ERROR", ERROR),
            ("FATAL", FATAL),
        )
    ]
    return {
        "title": LOG_SCHEMA_NAME,
        "description": "hilmesh events as log lines",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
                },
            },
            "level": {"title": "foxglove.LogLevel", "oneOf": levels},
            "message": {"type": "string"},
            "name": {"type": "string", "description": "the event's source"},
            "file": {"type": "string", "description": "the event's kind"},
            "line": {"type": "integer", "minimum": 0, "description": "step k (0 when none)"},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    }


def placed(entry: dict[str, Any], ns: int) -> dict[str, Any]:
    """A `foxglove.Log` entry moved to `ns` on the timeline (its text keeps the wall time)."""
    ns = max(ns, 0)
    return {**entry, "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}}


def level_of(kind: str) -> int:
    if kind in _ERROR_KINDS:
        return ERROR
    if kind in _WARNING_KINDS:
        return WARNING
    if kind in _DEBUG_KINDS:
        return DEBUG
    return INFO


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)


def wall_text(ns: int) -> str:
    """A Unix time in ns as UTC ISO 8601 to the millisecond: `2023-11-14T22:13:20.250Z`."""
    day = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ns // 1_000_000_000))
    return f"{day}.{ns % 1_000_000_000 // 1_000_000:03d}Z"


def event_to_log(event: Mapping[str, Any], fallback_ns: int) -> dict[str, Any]:
    """A recorded or live event as a `foxglove.Log` message (JSON form), stamped with its wall
    time, which its text also names (so it survives `placed` on the sim timeline)."""
    kind = str(event.get("kind", "event"))
    source = str(event.get("source", ""))
    k = event.get("k")
    wall = event.get("wall")
    walled = isinstance(wall, int | float) and math.isfinite(wall) and wall >= 0
    if isinstance(wall, int | float) and walled:
        sec = math.floor(wall)  # split first: a float's ns of a 2020s date are off by ~100 ns
        ns = sec * 1_000_000_000 + min(999_999_999, round((wall - sec) * 1e9))
    else:
        ns = max(fallback_ns, 0)
    detail = ", ".join(
        f"{name} {_text(value)}"
        for name, value in event.items()
        if name not in ("kind", "source", "k", "wall") and value not in (None, "", {}, [])
    )
    at = f" at k={k}" if isinstance(k, int) else ""
    if walled:
        detail += ("; " if detail else "") + f"wall {wall_text(ns)}"
    return {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "level": level_of(kind),
        "message": f"{kind}{at}" + (f": {detail}" if detail else ""),
        "name": source,
        "file": kind,
        "line": k if isinstance(k, int) and k >= 0 else 0,
    }
