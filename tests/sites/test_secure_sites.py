"""Secure sites: each child of `up --site --secure` with its own client identity, a run across
two TLS site routers enforcing their access control, and a node joining the wrong site (its
certificate another site's node's) refused and said in one line."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from hilmesh.cli.up_site import identities
from hilmesh.errors import ConfigError
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.security import certs
from hilmesh.mesh.session import open_session
from hilmesh.rig import load_rig
from tests.conftest import Spawner
from tests.sites.rigs import sites_rig
from tests.sites.test_site_acl import _client

pytestmark = pytest.mark.xdist_group("site-pki")
NAMES = ("router-lab", "router-office", "cycler", "coordinator", "recorder-lab", "simhost")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("secure-sites-pki")
    certs.init_ca(folder)
    for name in (*NAMES, "recorder-office"):
        certs.issue(name, folder)
    return folder


def test_each_process_of_a_site_has_its_own_identity(tmp_path: Path, pki: Path) -> None:
    rig = load_rig(sites_rig(tmp_path, proto="tls"))
    lab = identities(rig, "lab", pki)
    files = {p: env["HILMESH_ZENOH_CONFIG"] for p, env in lab.items()}
    assert files == {
        "station-cycler": str((pki / "cycler-client.json5").resolve()),
        "coordinator": str((pki / "coordinator-client.json5").resolve()),
        "recorder": str((pki / "recorder-lab-client.json5").resolve()),
    }
    assert identities(rig, "office", pki)["recorder"]["HILMESH_ZENOH_CONFIG"].endswith(
        "recorder-office-client.json5"
    )
    bare = tmp_path / "bare"
    bare.mkdir()
    with pytest.raises(ConfigError, match="certs issue cycler"):
        identities(rig, "lab", bare)


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(e.decode().split("=", 1) for e in raw if b"=" in e)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_run_across_two_secure_sites_each_node_its_own_certificate(
    spawn: Spawner, tmp_path: Path, pki: Path
) -> None:
    rig = sites_rig(tmp_path, proto="tls", duration=2.0)
    env = {k: v for k, v in os.environ.items() if k != "HILMESH_ZENOH_CONFIG"}
    lab = spawn.hilmesh(
        "up", str(rig), "--site", "lab", "--secure", str(pki), "--out", str(tmp_path / "lab"),
        env=env,
    )  # fmt: skip
    lab.wait_line(r"site lab ready", timeout=150, stream="stderr")
    shown = {_environ(c).get("HILMESH_ZENOH_CONFIG") for c in _children(lab.pid)}
    assert {str((pki / f"{n}-client.json5").resolve()) for n in NAMES[2:5]} <= shown, shown
    office = spawn.hilmesh(
        "up", str(rig), "--site", "office", "--secure", str(pki), "--json",
        "--out", str(tmp_path / "office"), env=env,
    )  # fmt: skip
    assert office.wait(timeout=200) == 0, office.stderr_text()
    result = json.loads(office.lines()[-1])
    # The coordinator's commands reached the cycler and its measurements came back through the
    # lab's access control, and the outputs crossed to the office: each by its own name.
    assert result["bindings"]["battery"]["hardware"] >= 150, result["bindings"]
    lab.signal(signal.SIGTERM)
    assert lab.wait(timeout=60) == 0, lab.stderr_text()
    assert "site lab: refused" not in lab.stderr_text(), lab.stderr_text()


@pytest.mark.timeout(200)
def test_a_node_at_the_wrong_site_is_refused_and_said_once(
    spawn: Spawner, tmp_path: Path, pki: Path
) -> None:
    path = sites_rig(tmp_path, proto="tls")
    rig = load_rig(path)
    lab = spawn.hilmesh(
        "up", str(path), "--site", "lab", "--secure", str(pki), "--out", str(tmp_path / "lab")
    )
    lab.wait_line(r"site lab ready", timeout=150, stream="stderr")
    endpoint = rig.sites["lab"].router
    assert endpoint is not None
    k = Keys(rig.name)
    # The office's sim host, started in the lab by mistake: its certificate is valid (the same
    # CA), so it connects, but the lab's access control knows no simhost.
    with open_session(_client(pki, "simhost", endpoint)) as wrong:
        seen: list[str] = []
        with open_session(_client(pki, "recorder-lab", endpoint)) as recorder:
            recorder.declare_subscriber(k.sim_in_all(), lambda s: seen.append(str(s.key_expr)))
            line = lab.wait_line(r"refused simhost", timeout=30, stream="stderr")
            for _ in range(20):
                wrong.put(k.sim_in("battery"), b"x")
            time.sleep(1.0)  # what would have crossed by now
    assert "site office's node" in line and "(1 refused)" in line, line
    assert not seen, "nothing of the refused node reached the lab"
    said = [ln for ln in lab.lines("stderr") if "site lab: refused" in ln]
    assert len(said) == 1, said
    lab.signal(signal.SIGTERM)
    assert lab.wait(timeout=60) == 0, lab.stderr_text()
