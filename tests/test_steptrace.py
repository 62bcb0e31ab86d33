"""Step traces: marks written at exit, read back and lined up across processes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hilmesh.realtime import steptrace
from hilmesh.realtime.steptrace import StepTrace, load, segments, step_path
from tests.conftest import Spawner
from tests.mesh.test_up import COMPOSED, write_rig


def test_marks_are_written_and_read_back_as_segments(tmp_path: Path) -> None:
    trace = StepTrace(tmp_path)
    a, b, c = trace.point("a"), trace.point("b"), trace.point("c")
    assert trace.point("b") == b  # registered once
    for k in range(20):
        base = 1_000_000 * k
        trace.mark(k, a, base)
        trace.mark(k, b, base + 10_000)
        if k != 15:  # a step that never reached c is left out
            trace.mark(k, c, base + 30_000 + 1000 * k)
    trace.mark(3, b, 0)  # a second mark of a step at a point: the first counts
    path = trace.write()
    assert path is not None and path.name == f"steptrace-{os.getpid()}.csv"
    points = load(tmp_path)
    assert sorted(points) == ["a", "b", "c"] and len(points["c"]) == 19
    (ab, ab_q), (bc, bc_q), (ac, ac_q) = segments(points, ["a", "b", "c"], skip=2)
    assert (ab, bc, ac) == ("a -> b", "b -> c", "a -> c")
    assert ab_q["n"] == 17 and ab_q["p50"] == pytest.approx(10.0)  # k = 2..19 without 15
    assert bc_q["p50"] == pytest.approx(30.0)  # 20 us + 1 us x the median k, 10
    assert ac_q["p99"] > ac_q["p50"]


def test_an_empty_trace_writes_nothing(tmp_path: Path) -> None:
    assert StepTrace(tmp_path / "none").write() is None
    assert not (tmp_path / "none").exists()


def test_the_null_tracer_takes_every_call_and_keeps_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(steptrace, "TRACE", None)
    null = steptrace.tracer()
    assert null is steptrace.NULL
    point = null.point("coordinator.battery.cmd")
    null.mark(0, point)
    null.mark(1, point, null.now())
    assert null.now() == 0 and not vars(null)  # no state: nothing to grow, nothing to write
    real = StepTrace(tmp_path)
    monkeypatch.setattr(steptrace, "TRACE", real)
    assert steptrace.tracer() is real and real.now() > 0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_traced_run_lines_up_across_its_processes(spawn: Spawner, tmp_path: Path) -> None:
    """Composed sim host and coordinator in one process, the station in another: every step
    passes the points in order on the one clock the processes share."""
    rig = write_rig(tmp_path, "traced", COMPOSED, duration=2.0)
    where = tmp_path / "trace"
    proc = spawn.hilmesh(
        *("up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(tmp_path / "out")),
        "--json",
        env={steptrace.ENV: str(where)},
    )
    assert proc.wait(timeout=90) == 0, proc.stderr_text()
    assert json.loads(proc.lines()[-1])["steps"] == 200
    files = sorted(where.glob("steptrace-*.csv"))
    assert len(files) == 2, files  # the host process and the station's
    points = load(where)
    path = step_path("battery", "cycler")
    assert set(path) == set(points), sorted(points)  # every point marked is on the path
    pieces = segments(points, path, skip=2)
    whole = pieces[-1][1]
    assert whole["n"] >= 190, pieces  # the on-line step at rest is answered by the model
    steps = set.intersection(*(set(points[p]) for p in path))
    for k in steps:
        stamps = [points[p][k] for p in path]
        assert stamps == sorted(stamps), (k, stamps)
