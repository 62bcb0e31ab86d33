"""The shipped Foxglove layout is the generated one, and names only topics the view serves."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import foxglove

from hilmesh.rig import load_rig
from hilmesh.view.layout import layout_json, topics_of
from hilmesh.view.node import ViewNode

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "deploy" / "rigs" / "demo.toml"
SHIPPED = REPO / "deploy" / "foxglove" / "demo-layout.json"


def test_shipped_layout_is_up_to_date() -> None:
    assert SHIPPED.read_text() == layout_json(load_rig(DEMO))


def test_layout_topics_are_served() -> None:
    rig = load_rig(DEMO)
    view = ViewNode(rig)
    view._make_channels(foxglove, foxglove.Context())
    served = set(view._channels)
    used = topics_of(SHIPPED.read_text())
    assert used and used <= served, used - served
    text = json.loads(SHIPPED.read_text())
    assert text["version"] == 1
    kinds = json.dumps(text)
    for panel in ('"Plot"', '"Log"', '"ServiceCall"', '"RawMessages"'):
        assert panel in kinds


def _field(schema: dict, path: list[str]) -> dict | None:
    """The schema of `path` inside `schema` (properties, else additionalProperties), or None."""
    for name in path:
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties")
        schema = props.get(name) or (extra if isinstance(extra, dict) else None)
        if schema is None:
            return None
    return schema


def test_every_plotted_field_is_in_its_channel_schema() -> None:
    """A plot path names a field of the message, not just its topic (`out.signals.V`)."""
    rig = load_rig(DEMO)
    view = ViewNode(rig)
    view._make_channels(foxglove, foxglove.Context())
    schemas = {t: json.loads(ch.schema().data) for t, ch in view._channels.items()}
    paths = re.findall(r'"value": "([^"]+)"', SHIPPED.read_text())
    assert len(paths) >= 5
    for path in paths:
        topic, *fields = path.split(".")
        found = _field(schemas[topic], fields)
        assert found is not None and found.get("type") == "number", path
        if "/view/status" not in topic:
            assert fields[0] == "signals", path


def test_layout_command(tmp_path: Path) -> None:
    target = tmp_path / "l.json"
    res = subprocess.run(
        [sys.executable, "-m", "hilmesh", "view", str(DEMO), "--layout", str(target)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert target.read_text() == SHIPPED.read_text()
    bad = subprocess.run(
        [sys.executable, "-m", "hilmesh", "view", str(DEMO), "--layout", "/nonexistent/dir/l.json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
