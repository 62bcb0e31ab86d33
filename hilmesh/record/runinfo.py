"""What a log says about its run, in words a figure or a report can show: the rig, vehicle,
cycle, prototype and hardware of a binding, each signal's quantity and unit, and which outputs
the hardware does not measure (`from_model`: the shadow model's values are published instead).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from hilmesh.configfile.read import parse_toml
from hilmesh.errors import HilmeshError


@dataclass(frozen=True)
class RunInfo:
    """Names for a figure, from a log's metadata ("" where the log does not say)."""

    rig: str = ""
    vehicle: str = ""
    cycle: str = ""
    component: str = ""
    prototype: str = ""
    hardware: str = ""


def run_info(file: Path | None, binding: str) -> RunInfo:
    """The rig, vehicle, cycle, prototype and hardware of one binding of a log."""
    if file is None:
        return RunInfo()
    from hilmesh.record.reader import open_log

    try:
        log = open_log(file)
        meta = log.metadata_dict()
    except HilmeshError:
        return RunInfo()
    rig = meta.get("hilmesh.rig", {})
    b = meta.get(f"hilmesh.binding.{binding}", {})
    st = meta.get(f"hilmesh.station.{b.get('station', '')}", {}) if b.get("station") else {}
    hardware = st.get("rating", "") or _url_rating(st.get("driver", ""))
    if not hardware and b.get("station"):
        hardware = _attached(file, binding)
    return RunInfo(
        rig=rig.get("name", ""),
        vehicle=_vehicle_words(rig.get("vehicle", "")),
        cycle=rig.get("cycle", "").upper(),
        component=b.get("component", ""),
        prototype=b.get("prototype", ""),
        hardware=hardware,
    )


def from_model_outputs(file: str | Path | None, binding: str) -> frozenset[str]:
    """The binding's outputs taken from the shadow model: its metadata's `from_model`, else the
    `from_model` of the rig file attached to the log."""
    if file is None:
        return frozenset()
    from hilmesh.record.reader import open_log

    try:
        log = open_log(file)
        meta = log.metadata_dict().get(f"hilmesh.binding.{binding}", {})
        if "from_model" in meta:
            names = json.loads(meta["from_model"])
            return frozenset(n for n in names if isinstance(n, str))
        for att in log.attachments():
            if att.name.endswith(".toml"):
                data = parse_toml(att.data.decode("utf-8"), att.name)
                entry = data.get("bindings", {}).get(binding)
                if isinstance(entry, dict) and isinstance(entry.get("from_model"), list):
                    return frozenset(n for n in entry["from_model"] if isinstance(n, str))
    except (HilmeshError, ValueError, UnicodeDecodeError, AttributeError):
        pass
    return frozenset()


def _url_rating(url: str) -> str:
    values = parse_qs(urlsplit(url).query).get("rating") if url else None
    return values[0] if values else ""


def _attached(file: Path, binding: str) -> str:
    """The hardware rating the coordinator's `attached` event names."""
    from hilmesh.record.columns import read_columns
    from hilmesh.record.reader import decode_payload, open_log

    topics = [c.topic for c in open_log(file).channels().values() if "/event/" in c.topic]
    for col in read_columns(file, topics, payloads=topics).values():
        for payload in col.payloads or []:
            ev = decode_payload(payload)
            if (
                isinstance(ev, dict)
                and ev.get("kind") == "attached"
                and ev.get("binding") == binding
                and isinstance(ev.get("hardware"), str)
            ):
                return str(ev["hardware"])
    return ""


def _vehicle_words(name: str) -> str:
    if not name:
        return ""
    try:
        from hilmesh.vehicle.presets import load_vehicle

        v = load_vehicle(name)
    except HilmeshError:
        return name
    head = v.description.split(",")[0].strip() or name
    arch = getattr(v, "architecture", "")
    return f"{head} ({arch})" if arch else head


def figure_title(info: RunInfo, binding: str) -> str:
    """`rig R: VEHICLE on CYCLE` / `BINDING: hardware H for prototype P`."""
    first = f"rig {info.rig}" if info.rig else "run"
    if info.vehicle or info.cycle:
        first += ": " + " on ".join(x for x in (info.vehicle, info.cycle) if x)
    second = binding
    if info.hardware and info.prototype:
        second += f": hardware {info.hardware} for the prototype {info.prototype}"
    elif info.hardware or info.prototype:
        second += f": {'hardware ' + info.hardware if info.hardware else 'prototype '}"
        second += info.prototype if not info.hardware else ""
    return f"{first}\n{second}"


def quantity(component: str, signal: str) -> tuple[str, str]:
    """(words, unit) of a signal from its component's spec: ("pack terminal voltage", "V")."""
    words, unit, _full = describe(component, signal)
    return words, unit


def describe(component: str, signal: str) -> tuple[str, str, str]:
    """(words, unit, full description) of a signal: the full description tells apart signals
    whose first words agree ("hydrogen flow, cold map" and "hydrogen flow, hot map")."""
    if component:
        from hilmesh.components import registry

        try:
            v = registry.spec(component).variable(signal)
        except (HilmeshError, KeyError):
            return signal, "", signal
        unit = "" if v.unit == "1" else v.unit
        return (v.description.split(",")[0] or signal), unit, (v.description or signal)
    return signal, "", signal


def axis_label(words: str, unit: str) -> str:
    return f"{words} ({unit})" if unit else words
