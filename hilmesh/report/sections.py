"""The sections of a run's report, each a function of the gathered run returning HTML."""

from __future__ import annotations

import json
from typing import Any

from hilmesh.report.html import esc, note, pairs, section, table
from hilmesh.report.run import RunData, json_field

QUIET = ("progress", "recorder_stats")
"""Periodic events: counted, not listed."""
MAX_EVENTS = 400


def _short(value: Any, n: int = 160) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str, sort_keys=True)
    return text if len(text) <= n else text[: n - 1] + "…"


def _done(run: RunData) -> dict[str, Any]:
    done = [e for e in run.events if e.get("kind") == "done" and e.get("source") == "simhost"]
    return done[-1] if done else {}


def summary(run: RunData) -> str:
    rig = run.meta.get("hilmesh.rig", {})
    done = _done(run)
    rows: list[tuple[str, object]] = [
        ("recording", run.path.name),
        ("rig", f"{rig.get('name', run.rig)} ({rig.get('path', '?')})"),
        ("vehicle, cycle", f"{rig.get('vehicle', '')}, {rig.get('cycle', '').upper()}"),
        ("step", f"{float(rig.get('step_s') or run.dt or 0) * 1e3:g} ms, {rig.get('sync', '')}"),
    ]
    if done:
        rows += [
            ("steps run", f"{done.get('steps')} of {done.get('n')}"),
            ("late steps", f"{float(done.get('late_share') or 0):.2%}"),
            ("fell back", str(done.get("fell_back", ""))),
        ]
    else:
        rows.append(("end of run", "no end-of-run count in the recording"))
    verdict = _overall(run)
    head = f'<p class="overall {verdict[0]}" data-check="overall">{esc(verdict[1])}</p>'
    return section("summary", "Run", head + pairs(rows, check="summary"))


def _overall(run: RunData) -> tuple[str, str]:
    if not run.outcomes:
        return "none", "not a scenario run: no verdicts kept beside the recording"
    ok = all(o.get("as_expected") for o in run.outcomes)
    names = ", ".join(str(o.get("scenario")) for o in run.outcomes)
    return ("pass", f"as expected: {names}") if ok else ("fail", f"NOT as expected: {names}")


def verdicts(run: RunData) -> str:
    if not run.outcomes:
        return section("verdicts", "Verdicts", note("No verdicts: not run by `hilmesh test`."))
    body = []
    for o in run.outcomes:
        vs = [v for v in o.get("verdicts", []) if isinstance(v, dict)]
        bad = sum(not v.get("passed") for v in vs)
        head = "FAILED" if o.get("failed") else "PASSED"
        must = " (expected to fail)" if o.get("expect") == "fail" else ""
        body.append(
            f"<h3>{esc(o.get('scenario'))}: {head}, {bad} of {len(vs)} checks failed{esc(must)}"
            f'</h3><p class="note">{esc(o.get("file", ""))}</p>'
        )
        rows = [
            ("PASS" if v.get("passed") else "FAIL", v.get("check"), v.get("measured"), v["bound"])
            for v in vs
        ]
        cls = ["pass" if v.get("passed") else "fail" for v in vs]
        body.append(
            table(("", "check", "measured", "bound"), rows, "verdicts", cls, check="verdicts")
        )
    return section("verdicts", "Verdicts", "".join(body))


def analysis(run: RunData) -> str:
    if not run.results:
        return section("analysis", "Hardware against the model", note(run.analysis_note))
    from hilmesh.record.runinfo import describe
    from hilmesh.record.scales import percent_words

    rows = []
    for r in run.results:
        meta = run.meta.get(f"hilmesh.binding.{r.binding}", {})
        _w, unit, words = describe(meta.get("component", ""), r.signal)
        c = r.comparison
        pct = percent_words(c.pct_of_initial, c.initial, c.pct_of_scale, c.scale_of, unit)
        u = f" {unit}" if unit else ""
        rows.append(
            (
                f"{r.binding}.{r.signal} ({words})",
                c.n,
                f"{c.bias:.4g}{u}",
                f"{c.rms:.4g}{u}",
                f"{c.rms_unbiased:.4g}{u}",
                f"{c.max_abs:.4g}{u}",
                pct,
            )
        )
    head = ("signal", "steps", "bias", "RMS", "RMS, bias removed", "max |difference|", "% of")
    text = note("hilmesh analyze: each output on the hardware against its shadow model, by step.")
    return section(
        "analysis", "Hardware against the model", text + table(head, rows, check="analysis")
    )


def markers(run: RunData) -> str:
    ms = run.markers()
    if not ms:
        return section("markers", "Markers", note("No markers in the recording."))
    rows = [(_t(run, m), m.get("k", ""), m.get("text", "")) for m in ms]
    return section("markers", "Markers", table(("t (s)", "k", "text"), rows, check="markers"))


def _t(run: RunData, ev: dict[str, Any]) -> str:
    t = run.sim_time(ev)
    if t is not None:
        return f"{t:.3f}"
    wall = ev.get("wall")
    return f"({float(wall) - run.t0_wall:+.3f} wall)" if isinstance(wall, int | float) else ""


def events(run: RunData) -> str:
    shown = [e for e in run.events if e.get("kind") not in (*QUIET, "marker")]
    quiet = {q: sum(1 for e in run.events if e.get("kind") == q) for q in QUIET}
    rows = []
    for e in shown[:MAX_EVENTS]:
        rest = {k: v for k, v in e.items() if k not in ("kind", "source", "k", "wall", "binding")}
        rows.append(
            (_t(run, e), e.get("source", ""), e.get("kind", ""), e.get("binding", ""), _short(rest))
        )
    cls = ["fault" if e.get("kind") == "fault" else "" for e in shown[:MAX_EVENTS]]
    more = f" ({len(shown) - MAX_EVENTS} more not listed)" if len(shown) > MAX_EVENTS else ""
    counted = ", ".join(f"{n} {q}" for q, n in quiet.items() if n)
    text = note(f"{len(shown)} events{more}; periodic, counted only: {counted or 'none'}.")
    body = table(("t (s)", "source", "kind", "binding", "details"), rows, "events", cls, "events")
    return section("events", "Events", text + body)


def rig(run: RunData) -> str:
    r = run.meta.get("hilmesh.rig", {})
    body = pairs(sorted(r.items()), check="rig")
    if run.attachments:
        body += note(f"attached to the recording: {', '.join(run.attachments)}")
    return section("rig", "Rig", body)


def bindings(run: RunData) -> str:
    """Per binding: its configuration, the prototype's rating, the hardware's, the gains."""
    parts = []
    for b in run.bindings:
        meta = run.meta.get(f"hilmesh.binding.{b}", {})
        station = meta.get("station", "")
        info = run.meta.get(f"hilmesh.station.{station}.info", {}) if station else {}
        hw = json_field(info, "rating") or {}
        attached = next(
            (e for e in run.events if e.get("kind") == "attached" and e.get("binding") == b), {}
        )
        rows: list[tuple[str, object]] = [
            (k, meta[k])
            for k in ("component", "prototype", "station", "initial", "transfer_method", "T_b_s")
            if k in meta
        ]
        rows += [("prototype rating: source", meta.get("prototype.rating.source", ""))]
        rows += _flat("prototype rating", json_field(meta, "prototype.rating.values"))
        rows += _flat("prototype limits", json_field(meta, "prototype.rating.limits"))
        if isinstance(hw, dict) and hw:
            rows += [("hardware rating", hw.get("name", ""))]
            rows += _flat("hardware rating", hw.get("values"))
        rows += _flat("hardware limits", json_field(info, "limits"))
        if attached:
            rows += [("hardware (attached)", attached.get("hardware", ""))]
            rows += _flat("gain, input", attached.get("inputs"))
            rows += _flat("gain, output", attached.get("outputs"))
            rows += [("time factor", attached.get("time_factor", ""))]
        rows += [(k, v) for k, v in sorted(meta.items()) if k.startswith("law.")]
        parts.append(f"<h3>{esc(b)}</h3>" + pairs(rows, check=f"binding:{b}"))
    if not parts:
        return section("bindings", "Bindings", note("No binding outputs in the recording."))
    return section("bindings", "Bindings: ratings and gains", "".join(parts))


def _flat(head: str, value: Any) -> list[tuple[str, object]]:
    if not isinstance(value, dict):
        return []
    return [(f"{head}: {k}", _short(v)) for k, v in sorted(value.items())]


def versions(run: RunData) -> str:
    """Software (of the recorder's host) and each instrument as its station reported it."""
    soft = pairs(sorted(run.meta.get("hilmesh.software", {}).items()), check="software")
    host = run.meta.get("hilmesh.host", {})
    host_rows = [(k, host[k]) for k in ("hostname", "platform", "machine", "cpus") if k in host]
    body = "<h3>software</h3>" + soft + "<h3>host</h3>" + pairs(host_rows)
    for name, rec in sorted(run.meta.items()):
        if name.startswith("hilmesh.station.") and name.endswith(".info"):
            station = name[len("hilmesh.station.") : -len(".info")]
            rows: list[tuple[str, object]] = [("driver", rec.get("driver", ""))]
            rows += _flat("instrument", json_field(rec, "driver_info"))
            rows += [("state at start", rec.get("state", ""))]
            body += f"<h3>instrument of station {esc(station)}</h3>" + pairs(rows)
    return section("versions", "Software and instruments", body)
