"""A site router's access control: on paper (the grants) and through two real site routers
linked by mutual TLS, each enforcing its site's rules on the link."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
import zenoh

from hilmesh.launch.site_router import RETRY, site_router_config
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.security import allowed, certs
from hilmesh.mesh.security.site_acl import site_access_control
from hilmesh.mesh.session import open_session
from hilmesh.rig import load_rig
from hilmesh.rig.sites import links_of, site_zid
from tests.conftest import Inbox, wait_until
from tests.sites.rigs import sites_rig

pytestmark = pytest.mark.xdist_group("site-pki")
K = Keys("sites")


def _put_keys(acl: dict, who: str, flow: str) -> set[str]:
    return set(allowed(acl, who, flow, "put"))


def test_a_site_takes_in_only_the_other_sites_keys(tmp_path: Path) -> None:
    rig = load_rig(sites_rig(tmp_path))
    lab = site_access_control(rig, "lab")
    office = site_access_control(rig, "office")
    # The lab takes the sim host's inputs from the office, never a command.
    took = _put_keys(lab, "site-office", "ingress")
    assert K.sim_in_all() in took and K.event("recorder-office") in took
    assert not any("/station/" in key for key in took)
    # The lab sends the office its outputs and the cycler's measurements, not its commands.
    sent = _put_keys(lab, "site-office", "egress")
    assert {K.sim_out_all(), K.meas("cycler"), K.event("coordinator")} <= sent
    assert not any(key.endswith("/cmd") for key in sent)
    # The office mirrors that; its local daemons are its own nodes and the operator.
    assert _put_keys(office, "site-lab", "egress") == took
    subjects = {s["id"]: s for s in lab["subjects"]}
    assert set(subjects) == {"cycler", "coordinator", "recorder-lab", "operator", "site-office"}
    assert subjects["site-office"] == {"id": "site-office", "zids": [site_zid("sites", "office")]}
    # A station's control answers only for the site's own stations.
    assert allowed(lab, "site-office", "ingress", "query") == [
        K.ctl(),
        K.info_all(),
        K.station_ctl("cycler"),
    ]


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("site-pki")
    certs.init_ca(folder)
    for name in ("router-lab", "router-office", "cycler", "coordinator", "recorder-office"):
        certs.issue(name, folder)
    return folder


def _client(pki: Path, who: str, endpoint: str) -> zenoh.Config:
    conf = session_config("client", connect=[endpoint])
    tls = {
        "root_ca_certificate": str(pki / "ca.pem"),
        "connect_certificate": str(pki / f"{who}.pem"),
        "connect_private_key": str(pki / f"{who}-key.pem"),
        "enable_mtls": True,
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


@pytest.fixture
def linked(tmp_path: Path, pki: Path) -> Iterator[tuple[Path, dict[str, str]]]:
    path = sites_rig(tmp_path, proto="tls")
    rig = load_rig(path)
    with ExitStack() as stack:
        for site in ("lab", "office"):
            stack.enter_context(open_session(site_router_config(rig, site, secure=pki)))
        routers = {name: s.router or "" for name, s in rig.sites.items()}
        yield path, routers


def test_through_linked_site_routers_only_the_allowed_crosses(
    linked: tuple[Path, dict[str, str]], pki: Path
) -> None:
    _, routers = linked
    with ExitStack() as stack:
        recorder = stack.enter_context(
            open_session(_client(pki, "recorder-office", routers["office"]))
        )
        seen = Inbox()
        recorder.declare_subscriber(K.everything(), seen)
        cycler = stack.enter_context(open_session(_client(pki, "cycler", routers["lab"])))
        coordinator = stack.enter_context(open_session(_client(pki, "coordinator", routers["lab"])))
        cmds = Inbox()
        cycler.declare_subscriber(K.cmd("cycler"), cmds)

        def crossed() -> bool:
            cycler.put(K.meas("cycler"), b"m")
            coordinator.put(K.cmd("cycler"), b"c")
            return any(k == K.meas("cycler") for k, *_ in list(seen.samples))

        wait_until(
            crossed, timeout=20.0, interval=0.2, message="the lab's measurement at the office"
        )
        coordinator.put(K.cmd("ghost"), b"c")  # allowed to the coordinator, owned by no site
        coordinator.put(K.event("coordinator"), b"e")
        wait_until(
            lambda: any(k == K.event("coordinator") for k, *_ in list(seen.samples)),
            timeout=10.0,
            interval=0.2,
            message="the coordinator's event at the office",
        )
        keys = {k for k, *_ in list(seen.samples)}
        assert cmds.samples, "the lab's own command reached its station"
        assert not any(k.endswith("/cmd") for k in keys), keys


def _set(value: Any) -> Any:
    """A config section as written: the fields Zenoh fills in with null left out."""
    if isinstance(value, dict):
        return {k: _set(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_set(v) for v in value]
    return value


@pytest.mark.parametrize("site", ["lab", "office", "hq"])
def test_the_shipped_site_router_configs_are_the_generated_ones(site: str) -> None:
    root = Path(__file__).resolve().parents[2]
    rig = load_rig(root / "deploy/rigs/battery-sites.toml")
    conf = zenoh.Config.from_json5((root / f"deploy/zenoh/sites/{site}.json5").read_text())
    assert _set(json.loads(conf.get_json("access_control"))) == site_access_control(rig, site)
    assert json.loads(conf.get_json("id")) == site_zid(rig.name, site)
    assert json.loads(conf.get_json("listen/endpoints")) == [rig.sites[site].router]
    assert json.loads(conf.get_json("connect/endpoints")) == list(links_of(rig.sites, site))
    # A lost link is retried as `up --site` retries it: every 0.1 s, doubling to 1 s.
    assert json.loads(conf.get_json("connect/retry")) == RETRY
    assert json.loads(conf.get_json("connect/exit_on_failure")) is False
