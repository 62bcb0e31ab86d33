"""The status a viewer shows: the coordinator's bindings and each station's state and link.

Pure: built from the coordinator's `status` reply and the stations' `info` replies (either may
be missing when a daemon does not answer), so the same function serves the Foxglove status
channel and `hilmesh ctl watch`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hilmesh.rig import Rig


def _dash(value: Any) -> str:
    return "-" if value in (None, "") else str(value)


def _ms(us: Any) -> float | None:
    if isinstance(us, int | float) and math.isfinite(us):
        return round(us / 1000.0, 3)
    return None


def _ints(counters: Any) -> dict[str, int]:
    if not isinstance(counters, Mapping):
        return {}
    return {str(k): int(v) for k, v in counters.items() if isinstance(v, int | float)}


def fault_text(b: Mapping[str, Any]) -> str:
    """A binding's fault with its kind: a communication fault clears itself once the station
    answers again, a latched one waits for `reset`."""
    fault, kind = b.get("fault"), b.get("fault_kind")
    if not fault:
        return "-"
    return f"{fault} ({kind})" if kind else str(fault)


def build_status(
    rig: Rig,
    ctl: Mapping[str, Any] | None,
    infos: Mapping[str, Mapping[str, Any] | None],
    view: Mapping[str, int] | None = None,
    ctl_error: str = "no answer",
) -> dict[str, Any]:
    """One status message: bindings (source, state, fault, counters), stations (state, fault,
    link latency, counters, instrument state), and the view's own counters."""
    bindings: dict[str, Any] = {}
    got = (ctl or {}).get("bindings", {}) if ctl else {}
    for name, cfg in rig.bindings.items():
        b = got.get(name) if isinstance(got, Mapping) else None
        if not isinstance(b, Mapping):
            bindings[name] = {
                "source": "-",
                "state": "unknown",
                "fault": "-",
                "station": _dash(cfg.station),
                "hardware": "-",
                "k": -1,
                "pending": 0,
                "counters": {},
            }
            continue
        bindings[name] = {
            "source": _dash(b.get("source")),
            "state": _dash(b.get("state")),
            "fault": fault_text(b),
            "station": _dash(b.get("station")),
            "hardware": _dash(b.get("hardware")),
            "k": int(b.get("k", -1)) if isinstance(b.get("k"), int) else -1,
            "pending": int(b.get("pending", 0)) if isinstance(b.get("pending"), int) else 0,
            # late: the binding's late steps, as the sim host counts them
            "counters": {**_ints(b.get("counters")), **_ints({"late": b.get("late")})},
        }
    links = (ctl or {}).get("links", {}) if ctl else {}
    stations: dict[str, Any] = {}
    for name in rig.stations:
        info = infos.get(name)
        link = links.get(name, {}) if isinstance(links, Mapping) else {}
        link = link if isinstance(link, Mapping) else {}
        entry: dict[str, Any] = {
            "state": "no answer",
            "fault": "-",
            "link_p50_ms": _ms(link.get("p50_us")),
            "link_p99_ms": _ms(link.get("p99_us")),
            "counters": {},
            "driver_state": {},
        }
        if isinstance(info, Mapping):
            driver = info.get("driver_info", {})
            state = driver.get("state", {}) if isinstance(driver, Mapping) else {}
            entry.update(
                state=_dash(info.get("state")),
                fault=_dash(info.get("fault")),
                counters=_ints(info.get("counters")),
                driver_state={
                    str(k): float(v)
                    for k, v in (state.items() if isinstance(state, Mapping) else ())
                    if isinstance(v, int | float) and math.isfinite(v)
                },
            )
        stations[name] = entry
    return {
        "coordinator": "ok" if ctl else ctl_error,
        "bindings": bindings,
        "stations": stations,
        "view": dict(view or {}),
    }


def status_lines(status: Mapping[str, Any]) -> list[str]:
    """A status as a table for a terminal (`hilmesh ctl watch`)."""
    rows: list[tuple[str, ...]] = [
        ("binding", "source", "state", "fault", "station", "k", "steps", "late", "faults")
    ]
    for name, b in status["bindings"].items():
        c = b.get("counters", {})
        rows.append(
            (
                name,
                b["source"],
                b["state"],
                b["fault"],
                b["station"],
                str(b["k"]) if b["k"] >= 0 else "-",
                str(c.get("steps", "-")),
                str(c.get("late", "-")),
                str(c.get("faults", "-")),
            )
        )
    lines = _table(rows)
    if status["stations"]:
        lines.append("")
        srows: list[tuple[str, ...]] = [
            ("station", "state", "fault", "link p50", "link p99", "applied", "clamped")
        ]
        for name, s in status["stations"].items():
            c = s.get("counters", {})
            srows.append(
                (
                    name,
                    s["state"],
                    s["fault"],
                    _fmt_ms(s["link_p50_ms"]),
                    _fmt_ms(s["link_p99_ms"]),
                    str(c.get("applied", "-")),
                    str(c.get("clamped", "-")),
                )
            )
        lines += _table(srows)
    if status["coordinator"] != "ok":
        lines.append(f"coordinator: {status['coordinator']}")
    return lines


def _fmt_ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} ms"


def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
