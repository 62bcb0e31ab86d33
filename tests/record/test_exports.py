"""Exports for other tools: Foxglove on the sim timeline with foxglove.Log events, one wide CSV
per run with units in the headers, MATLAB files; and the command's one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.io import loadmat

from hilmesh.mesh.codec import encode_obj
from hilmesh.record.export import export_mat, export_wide_csv
from hilmesh.record.foxglove import export_foxglove
from hilmesh.record.meta import channel_metadata
from hilmesh.rig import rig_from_dict
from tests.record.synth import T0, step_payload, write_log

N = 200
WALL_NS = 1_000_000  # a lockstep run: 10 ms steps went by every 1 ms of wall time

RIG = rig_from_dict(
    {
        "rig": {"name": "demo", "step": "10 ms"},
        "stations": {
            "cycler": {"component": "battery", "driver": "sim://battery?rating=odyssey-pc680"}
        },
        "bindings": {
            "battery": {
                "component": "battery",
                "prototype": "deka-6tagm-pack30",
                "station": "cycler",
            }
        },
    },
    "demo.toml",
)


def _fast_run(tmp_path: Path) -> Path:
    msgs = []
    for k in range(N):
        t = T0 + k * WALL_NS
        msgs.append(("hil/demo/sim/battery/in", step_payload(k, {"I": 10.0 + k}, "simhost"), t, t))
        msgs.append(
            ("hil/demo/sim/battery/out", step_payload(k, {"V": 370.0 - k}, "hardware"), t + 9, t)
        )
        if k == 120:
            ev = {"kind": "fault", "source": "coordinator", "k": 120, "wall": 1.7e9}
            ev["reason"] = "stale"
            msgs.append(("hil/demo/event/coordinator", encode_obj(ev), t + 50, t))
    ev = {"kind": "done", "source": "simhost", "k": None, "wall": 1.7e9}
    msgs.append(("hil/demo/event/simhost", encode_obj(ev), T0 + N * WALL_NS, T0))
    return write_log(
        tmp_path,
        msgs,
        metadata={"hilmesh.rig": {"name": "demo", "step_s": "0.01"}},
        describe=lambda topic: channel_metadata(RIG, topic),
    )


def _read(path: Path) -> tuple[dict, list[tuple[str, int, dict]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        rows = [
            (c.topic, m.log_time, json.loads(m.data))
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]
        return {c.topic: (c, summary.schemas[c.schema_id]) for c in summary.channels.values()}, rows


def test_foxglove_export_on_the_sim_timeline(tmp_path: Path) -> None:
    path = _fast_run(tmp_path)
    report = export_foxglove(path, tmp_path / "sim.mcap")
    assert report.timeline == "sim" and report.log_lines == 2
    channels, rows = _read(tmp_path / "sim.mcap")
    out = [(lt, body) for topic, lt, body in rows if topic == "/hil/demo/sim/battery/out"]
    assert len(out) == N
    times = np.array([lt for lt, _ in out])
    assert np.all(np.diff(times) == 10_000_000)  # k x 10 ms, not the 1 ms the wall clock saw
    assert times[0] == T0  # anchored at the recording's first step; every channel alike
    assert report.span_s == pytest.approx((N - 1) * 0.01, abs=0.011)
    # The schema comes from the battery spec: V a number, its unit in the description.
    _, schema = channels["/hil/demo/sim/battery/out"]
    v = json.loads(schema.data)["properties"]["signals"]["properties"]["V"]
    assert v["type"] == "number" and "V" in v["description"] and "terminal" in v["description"]
    # Events twice: as recorded, and as foxglove.Log on /hil/demo/events at their step.
    logs = [(lt, body) for topic, lt, body in rows if topic == "/hil/demo/events"]
    _, log_schema = channels["/hil/demo/events"]
    assert log_schema.name == "foxglove.Log" and log_schema.encoding == "jsonschema"
    fault = next(body for _, body in logs if body["file"] == "fault")
    assert fault["level"] == 4 and fault["name"] == "coordinator" and "stale" in fault["message"]
    fault_time = next(lt for lt, body in logs if body["file"] == "fault")
    assert fault_time == T0 + 120 * 10_000_000  # k=120 on the sim timeline
    done = next(lt for lt, body in logs if body["file"] == "done")
    assert done >= times[-1] - 10_000_000  # no k: placed by its wall time, at the end


def test_foxglove_export_on_the_wall_clock(tmp_path: Path) -> None:
    path = _fast_run(tmp_path)
    report = export_foxglove(path, tmp_path / "wall.mcap", "wall")
    _, rows = _read(tmp_path / "wall.mcap")
    out = [lt for topic, lt, _ in rows if topic == "/hil/demo/sim/battery/out"]
    assert np.all(np.diff(out) == WALL_NS)
    assert report.span_s == pytest.approx(N * WALL_NS / 1e9, rel=0.05)
    with pytest.raises(ValueError, match="overwrite"):
        export_foxglove(path, path)


def test_wide_csv_has_a_row_per_step_and_units(tmp_path: Path) -> None:
    path = _fast_run(tmp_path)
    target = tmp_path / "wide.csv"
    assert export_wide_csv(path, target) == N
    with open(target, newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    assert head[:2] == ["k", "t (s)"]
    assert "sim.battery.in.I (A)" in head and "sim.battery.out.V (V)" in head
    assert "sim.battery.out.src" in head
    assert len(rows) == N + 1
    r = dict(zip(head, rows[1 + 42], strict=True))
    assert r["k"] == "42" and float(r["t (s)"]) == pytest.approx(0.42)
    assert float(r["sim.battery.out.V (V)"]) == 370.0 - 42
    assert float(r["sim.battery.in.I (A)"]) == 52.0
    assert r["sim.battery.out.src"] == "hardware"


def test_wide_csv_has_one_k_one_t_and_a_unit_on_every_signal(tmp_path: Path) -> None:
    """A station measures its inputs too (a cycler its current): their units come from the
    component's spec; the run's time is one column, not one per channel."""
    msgs = []
    for k in range(20):
        t = T0 + k * WALL_NS
        msgs.append(("hil/demo/sim/battery/in", step_payload(k, {"I": 10.0}, "simhost"), t, t))
        meas = step_payload(k, {"V": 12.5, "I": 10.0 / 30}, "cycler")
        msgs.append(("hil/demo/station/cycler/meas", meas, t + 5, t))
        state = step_payload(k, {"V_c": 0.1, "SOC": 0.7, "SOC_clamped": 0.0}, "coordinator")
        msgs.append(("hil/demo/sim/battery/state", state, t + 6, t))
    path = write_log(
        tmp_path,
        msgs,
        metadata={
            "hilmesh.rig": {"name": "demo"},  # no step: the time is the channels' own
            "hilmesh.binding.battery": {"component": "battery"},
        },
        describe=lambda topic: channel_metadata(RIG, topic),
    )
    target = tmp_path / "wide.csv"
    export_wide_csv(path, target)
    with open(target, newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    assert [h for h in head if h.split(" ")[0] in ("k", "t") or ".t " in h] == ["k", "t (s)"]
    assert "station.cycler.meas.I (A)" in head and "station.cycler.meas.V (V)" in head
    assert "sim.battery.state.V_c (V)" in head and "sim.battery.state.SOC (1)" in head
    assert "sim.battery.state.SOC_clamped (1)" in head
    signals = [h for h in head[2:] if not h.endswith(".src")]
    assert signals and all(h.endswith(")") and "unknown" not in h for h in signals), head
    r = dict(zip(head, rows[1 + 7], strict=True))
    assert float(r["t (s)"]) == pytest.approx(0.07)


def test_mat_file_holds_every_channel(tmp_path: Path) -> None:
    path = _fast_run(tmp_path)
    target = tmp_path / "run.mat"
    assert export_mat(path, target) == 2
    mat = loadmat(str(target), simplify_cells=True)
    out = mat["sim_battery_out"]
    assert out["V"].shape == (N,) and out["V"][7] == 363.0 and out["k"][7] == 7
    assert out["src"][0] == "hardware"
    assert mat["units"]["sim_battery_in"]["I"] == "A"
    assert mat["rig"]["step_s"] == "0.01"
    events = [json.loads(e) for e in np.atleast_1d(mat["events"])]
    assert {e["kind"] for e in events} == {"fault", "done"}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hilmesh", "log", "export", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_export_command_defaults_and_errors(tmp_path: Path) -> None:
    path = _fast_run(tmp_path)
    ok = _cli(str(path), "--format", "foxglove")
    assert ok.returncode == 0, ok.stderr
    assert path.with_name(f"{path.stem}.foxglove.mcap").is_file()
    assert "sim time" in ok.stdout and "foxglove.Log" in ok.stdout
    assert _cli(str(path), "--format", "csv", "--wide").returncode == 0
    assert path.with_name(f"{path.stem}.wide.csv").is_file()
    assert _cli(str(path), "--format", "mat").returncode == 0
    assert path.with_name(f"{path.stem}.mat").is_file()
    for args, words in (
        ((str(path), "--format", "mat", "-o", str(tmp_path / "no" / "such" / "x.mat")), "cannot"),
        ((str(path), "--format", "foxglove", "--wide"), "--wide"),
        ((str(path), "--format", "csv", "--time", "wall"), "--time"),
        ((str(tmp_path / "missing.mcap"), "--format", "csv"), "no such file"),
        ((str(path), "--format", "foxglove", "-o", str(path)), "overwrite"),
    ):
        res = _cli(*args)
        err = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(err) == 1 and words in err[0], (args, res.stderr)
