"""`log info` (gaps from sequence, events by kind) and the CSV and Foxglove exports."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from hilmesh.display import schemas
from hilmesh.record.export import csv_name, export_csv, export_foxglove
from hilmesh.record.info import format_info, log_info, sequence_gaps
from hilmesh.record.reader import iter_messages
from tests.record.synth import STEP_NS, T0, battery_run, step_payload, write_log


def test_sequence_gaps() -> None:
    assert sequence_gaps(np.array([3, 4, 5])) == (0, 0, 0, [])
    assert sequence_gaps(np.array([0, 1, 4, 5, 9])) == (5, 0, 0, [(1, 4), (5, 9)])
    assert sequence_gaps(np.array([0, 2, 1, 2, 3])) == (0, 1, 1, [])
    assert sequence_gaps(np.array([], np.int64)) == (0, 0, 0, [])


def _gappy(tmp_path: Path) -> Path:
    msgs = [
        m
        for m in battery_run(300)
        if not (m[0].endswith("/meas") and 100 <= int(m[2] - T0) // STEP_NS < 103)
    ]
    msgs = [m for m in msgs if not (m[0].endswith("/out") and int(m[2] - T0) // STEP_NS == 250)]
    return write_log(tmp_path, msgs, metadata={"hilmesh.rig": {"name": "demo"}}, chunk_size=4096)


def test_info_counts_gaps_and_events(tmp_path: Path) -> None:
    path = _gappy(tmp_path)
    info = log_info(path)
    ch = {c.topic: c for c in info.channels}
    meas = ch["hil/demo/station/cycler/meas"]
    assert (meas.messages, meas.missing, meas.gaps) == (297, 3, [(99, 103)])
    out = ch["hil/demo/sim/battery/out"]
    assert (out.messages, out.missing, out.gaps, out.first_k, out.last_k) == (
        299,
        1,
        [(249, 251)],
        0,
        299,
    )
    assert ch["hil/demo/sim/battery/in"].missing == 0
    assert info.events == {"transfer": 2, "deadline_miss": 1}
    assert info.events_by_source == {"coordinator": 3}
    assert ch["hil/demo/event/coordinator"].first_k is None  # events are not stepped
    assert info.duration_s == (299 * STEP_NS + 2000) / 1e9
    assert info.indexed and not info.damaged
    assert info.recorder["written"] == str(info.messages)
    assert "hilmesh.rig" in info.metadata
    text = format_info(info)
    assert "missing 3" in text and "99->103" in text and "transfer 2" in text


def test_info_command_json_on_a_cut_file(tmp_path: Path) -> None:
    path = _gappy(tmp_path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    proc = subprocess.run(
        [sys.executable, "-m", "hilmesh", "log", "info", str(cut), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["indexed"] is False and data["damaged"] is True and data["recorder"] == {}
    assert 0 < data["messages"] < log_info(path).messages
    text = subprocess.run(
        [sys.executable, "-m", "hilmesh", "log", "info", str(cut)],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    assert "NOT indexed" in text and "recorder summary missing" in text


def test_csv_export(tmp_path: Path) -> None:
    msgs = battery_run(120)
    msgs.append(("hil/demo/station/cycler/meas", b"\xc1", T0 + 10**12, T0))
    path = write_log(tmp_path, msgs)
    files = export_csv(path, tmp_path / "csv")
    assert sorted(f.name for f in files) == sorted(csv_name(t) for t in {m[0] for m in msgs})
    assert csv_name("hil/demo/sim/battery/out") == "demo.sim.battery.out.csv"
    with open(tmp_path / "csv" / "demo.sim.battery.out.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 120 and list(rows[0]) == ["k", "t", "V", "src", "log_time_ns"]
    assert rows[7]["k"] == "7" and float(rows[7]["t"]) == 0.07
    assert float(rows[7]["V"]) == 372.5 - 0.07 + 0.1 and rows[7]["src"] == "hardware"
    with open(tmp_path / "csv" / "demo.station.cycler.meas.csv") as f:
        meas = list(csv.DictReader(f))
    assert meas[-1]["k"] == "" and meas[-1]["V"] == ""  # the unreadable payload: a row, no values
    with open(tmp_path / "csv" / "demo.event.coordinator.csv") as f:
        events = list(csv.DictReader(f))
    assert [e["kind"] for e in events] == ["transfer", "deadline_miss"]
    assert json.loads(events[0]["detail"]) == {"binding": "battery"}


def test_foxglove_export_is_json_with_jsonschema(tmp_path: Path) -> None:
    msgs = battery_run(60)
    msgs.append(("hil/demo/station/cycler/meas", b"\xc1", T0 + 10**12, T0))
    path = write_log(
        tmp_path,
        msgs,
        describe=lambda t: {"kind": "meas", "signals": "V", "units": "V"} if "meas" in t else {},
    )
    out = tmp_path / "fox.mcap"
    assert export_foxglove(path, out).messages == len(msgs)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        for s in summary.schemas.values():
            schema = json.loads(s.data)
            assert schema["type"] == "object"
        meas_schema = json.loads(
            next(s for s in summary.schemas.values() if s.name.endswith("meas")).data
        )
        assert meas_schema["properties"]["signals"]["properties"]["V"] == {
            "type": "number",
            "description": "V",
        }
        bodies = [
            (c.topic, json.loads(m.data), m.sequence)
            for _, c, m in reader.iter_messages(log_time_order=False)
            if c.topic != "/hil/demo/events"  # the events again, as foxglove.Log
        ]
    original = list(iter_messages(path))
    shown = [m.data if "event" in m.topic else schemas.shown_form(m.data) for m in original]
    assert [b for _, b, _ in bodies[:-1]] == shown[:-1]  # the view's field names
    assert bodies[-1][1] == {"unreadable_payload": "c1"}
    assert [s for *_, s in bodies] == [m.sequence for m in original]


def test_export_command(tmp_path: Path) -> None:
    path = write_log(
        tmp_path,
        [("hil/demo/sim/b/out", step_payload(k, {"V": 1.0}), T0 + k, T0) for k in range(5)],
    )
    for fmt, target in (("csv", tmp_path / "c"), ("foxglove", tmp_path / "f.mcap")):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "hilmesh",
                "log",
                "export",
                str(path),
                "--format",
                fmt,
                "-o",
                str(target),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        assert target.exists()
