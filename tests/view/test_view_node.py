"""The view as a node of a rig: `[processes] host = [..., "view"]` under `hilmesh up`."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import Spawner, free_port
from tests.mesh.test_up import write_rig
from tests.view.foxclient import FoxClient


@pytest.mark.timeout(120)
def test_view_composed_beside_the_coordinator(spawn: Spawner, tmp_path: Path) -> None:
    processes = '\n[processes]\nhost = ["simhost", "coordinator", "recorder", "view"]\n'
    rig = write_rig(tmp_path, "vnode", processes=processes, sync="realtime", duration=30.0)
    port = free_port()
    proc = spawn.hilmesh(
        "up",
        str(rig),
        "--router",
        "tcp/127.0.0.1:0",
        "--out",
        str(tmp_path / "rec"),
        env={"HILMESH_VIEW_PORT": str(port)},
    )
    proc.wait_line(r"hilmesh view: ready on ws://127\.0\.0\.1:\d+", timeout=60, stream="stderr")
    proc.wait_line(r"every node ready", timeout=60, stream="stderr")
    fox = FoxClient(f"ws://127.0.0.1:{port}")
    try:
        out = "/hil/vnode/sim/battery/out"
        fox.wait(lambda: out in fox.channels, 10, "the out channel")
        fox.subscribe(out, "/hil/vnode/view/status")
        fox.wait(lambda: len(fox.of(out)) >= 10, 30, "outputs through the composed view")
        status = fox.wait(
            lambda: [s for s in fox.of("/hil/vnode/view/status") if s["coordinator"] == "ok"],
            10,
            "a status from the coordinator in the same process",
        )[-1]
        assert status["bindings"]["battery"]["station"] == "cycler"
    finally:
        fox.close()
    proc.terminate()
    assert proc.wait(40) in (0, 130)
