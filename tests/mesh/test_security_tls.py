"""TLS, mutual TLS, passwords and access control through real `hilmesh router` processes.

Every refusal Zenoh reports as "Unable to connect"; each case here checks that the user gets
one line naming the likely cause, against a router configured to refuse exactly that way.
"""

from __future__ import annotations

import contextlib
import json
import socket
import ssl
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import zenoh

from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.security import certs
from hilmesh.mesh.session import MeshError, open_session
from tests.conftest import READY_TIMEOUT, Inbox, Proc, Spawner, free_port, wait_until
from tests.coordinator.rigs import battery_rig

pytestmark = pytest.mark.xdist_group("pki")  # the CAs and keys are made once, on one worker
REPO = Path(__file__).resolve().parents[2]
DAEMONS = ("router", "cycler", "ucap", "coordinator", "simhost", "recorder", "operator")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Folders: `main` (mTLS + passwords), `tls` (mTLS only), `other` (another CA), `badname`."""
    root = tmp_path_factory.mktemp("pki")
    folders = {name: root / name for name in ("main", "tls", "other", "badname")}
    certs.init_ca(folders["main"])
    for name in DAEMONS:
        certs.issue(name, folders["main"], password=True)
    certs.init_ca(folders["tls"])
    for name in ("router", "cycler", "coordinator"):
        certs.issue(name, folders["tls"])
    certs.init_ca(folders["other"])
    certs.issue("cycler", folders["other"])
    certs.init_ca(folders["badname"])
    certs.issue("router", folders["badname"], default_sans=False, sans=["router.invalid"])
    certs.issue("cycler", folders["badname"])
    return folders


def secure_router(spawn: Spawner, folder: Path, *extra: str) -> tuple[str, Proc]:
    for _ in range(3):
        endpoint = f"tls/127.0.0.1:{free_port()}"
        proc = spawn.hilmesh("router", "--secure", str(folder), "--listen", endpoint, *extra)
        try:
            proc.wait_line(r"^hilmesh router: listening on ", timeout=READY_TIMEOUT)
        except AssertionError:
            proc.stop()
            if "already in use" in proc.stderr_text():
                continue
            raise
        return endpoint, proc
    raise AssertionError("no free port for the router")


def tls_settings(ca: Path, cert: Path | None = None, **more: Any) -> dict[str, Any]:
    tls: dict[str, Any] = {"root_ca_certificate": str(ca / "ca.pem")}
    if cert is not None:
        tls.update(
            connect_certificate=f"{cert}.pem",
            connect_private_key=f"{cert}-key.pem",
            enable_mtls=True,
        )
    return {"transport/link/tls": {**tls, **more}}


def password_of(folder: Path, user: str) -> str:
    lines = dict(line.split(":", 1) for line in (folder / "users.txt").read_text().split())
    return lines[user]


def conf_for(endpoint: str, folder: Path, name: str, password: bool = True) -> zenoh.Config:
    extra = tls_settings(folder, folder / name)
    if password:
        extra["transport/auth/usrpwd"] = {"user": name, "password": password_of(folder, name)}
    return session_config("client", connect=[endpoint], extra=extra)


@contextmanager
def sessions(endpoint: str, folder: Path, *names: str) -> Iterator[list[zenoh.Session]]:
    with contextlib.ExitStack() as stack:
        yield [stack.enter_context(open_session(conf_for(endpoint, folder, n))) for n in names]


def refusal(conf: zenoh.Config) -> str:
    start = time.monotonic()
    with pytest.raises(MeshError) as info, open_session(conf):
        pass
    message = str(info.value)
    took = time.monotonic() - start
    print(f"\n{took * 1000:.0f} ms: {message}")
    assert "\n" not in message and ".rs:" not in message
    assert took < 15, f"diagnosis took {took:.1f} s"
    return message


# -- TLS works -----------------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_mutual_tls_handshake_and_traffic_through_a_router(
    spawn: Spawner, pki: dict[str, Path]
) -> None:
    folder = pki["tls"]
    endpoint, _ = secure_router(spawn, folder)
    port = int(endpoint.rsplit(":", 1)[1])
    # A plain TLS client sees the router's certificate, signed by our CA, over TLS 1.3.
    ctx = ssl.create_default_context(cafile=str(folder / "ca.pem"))
    ctx.load_cert_chain(folder / "cycler.pem", folder / "cycler-key.pem")
    with (
        socket.create_connection(("127.0.0.1", port), timeout=5) as raw,
        ctx.wrap_socket(raw, server_hostname="127.0.0.1") as tls,
    ):
        peer = tls.getpeercert()
        assert dict(x[0] for x in peer["subject"])["commonName"] == "router"
        assert dict(x[0] for x in peer["issuer"])["commonName"] == "hilmesh CA"
        assert tls.version() == "TLSv1.3"
    # Zenoh clients with their own certificates exchange data through it.
    a_conf = session_config(
        "client", connect=[endpoint], extra=tls_settings(folder, folder / "cycler")
    )
    b_conf = session_config(
        "client", connect=[endpoint], extra=tls_settings(folder, folder / "coordinator")
    )
    with open_session(a_conf) as a, open_session(b_conf) as b:
        inbox = Inbox()
        b.declare_subscriber("hil/t/**", inbox)
        pub = a.declare_publisher("hil/t/x")
        wait_until(lambda: (pub.put(b"over-tls"), inbox.samples)[1], timeout=10, interval=0.05)
        assert inbox.samples[0][1] == b"over-tls"


@pytest.mark.timeout(30)
def test_shipped_multisite_config_runs_a_router(
    spawn: Spawner, pki: dict[str, Path], tmp_path: Path
) -> None:
    """deploy/zenoh/multisite*.json5 with this CA's paths: a real router, a real client."""
    folder = pki["main"]
    for name in ("multisite.json5", "multisite-client.json5"):
        text = (REPO / "deploy" / "zenoh" / name).read_text()
        text = text.replace("/etc/hilmesh/tls/", f"{folder}/")
        text = text.replace('password: "FILL-IN"', f'password: "{password_of(folder, "cycler")}"')
        (tmp_path / name).write_text(text)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    proc = spawn.hilmesh(
        "router", "--config", str(tmp_path / "multisite.json5"), "--listen", endpoint
    )
    proc.wait_line(r"^hilmesh router: listening on ", timeout=READY_TIMEOUT)
    conf = session_config(
        "client", connect=[endpoint], config_file=tmp_path / "multisite-client.json5"
    )
    with (
        open_session(conf) as station,
        open_session(conf_for(endpoint, folder, "coordinator")) as co,
    ):
        inbox = Inbox()
        co.declare_subscriber(Keys("demo").meas_all(), inbox)
        pub = station.declare_publisher(Keys("demo").meas("cycler"))
        wait_until(lambda: (pub.put(b"m"), inbox.samples)[1], timeout=10, interval=0.05)


# -- refusals ------------------------------------------------------------------------------------
@pytest.fixture
def locked_router(spawn: Spawner, pki: dict[str, Path]) -> str:
    """mTLS + passwords, CA `main`."""
    return secure_router(spawn, pki["main"])[0]


def test_refusal_no_password(locked_router: str, pki: dict[str, Path]) -> None:
    msg = refusal(conf_for(locked_router, pki["main"], "cycler", password=False))
    assert "requires a user and password" in msg and locked_router in msg


def test_refusal_wrong_password(locked_router: str, pki: dict[str, Path]) -> None:
    conf = conf_for(locked_router, pki["main"], "cycler", password=False)
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": "cycler", "password": "nope"}))
    assert "refused user 'cycler': wrong password" in refusal(conf)


def test_refusal_plain_tcp_on_the_tls_port(locked_router: str, pki: dict[str, Path]) -> None:
    plain = locked_router.replace("tls/", "tcp/")
    msg = refusal(session_config("client", connect=[plain]))
    assert "speaks TLS, not plain TCP" in msg and f"connect with {locked_router}" in msg


def test_refusal_client_certificate_from_another_ca(
    locked_router: str, pki: dict[str, Path]
) -> None:
    extra = tls_settings(pki["main"], pki["other"] / "cycler")
    extra["transport/auth/usrpwd"] = {
        "user": "cycler",
        "password": password_of(pki["main"], "cycler"),
    }
    msg = refusal(session_config("client", connect=[locked_router], extra=extra))
    assert "rejected the client certificate" in msg and "other" in msg


def test_refusal_router_certificate_from_another_ca(
    locked_router: str, pki: dict[str, Path]
) -> None:
    extra = tls_settings(pki["other"], pki["main"] / "cycler")
    msg = refusal(session_config("client", connect=[locked_router], extra=extra))
    assert "router's certificate is not signed by" in msg and "different CAs" in msg


def test_refusal_no_client_certificate(locked_router: str, pki: dict[str, Path]) -> None:
    extra = tls_settings(pki["main"])
    msg = refusal(session_config("client", connect=[locked_router], extra=extra))
    assert "requires a client certificate" in msg


@pytest.mark.timeout(60)
def test_refusal_tls_on_a_plain_port_and_a_password_nobody_asked_for(
    router: str, pki: dict[str, Path]
) -> None:
    # Zenoh waits out its whole handshake timeout (10 s) on a port that never answers TLS.
    quick = {"transport/unicast/open_timeout": 1500}
    msg = refusal(session_config("client", connect=[router.replace("tcp/", "tls/")], extra=quick))
    assert "speaks plain TCP, not TLS" in msg
    extra = {"transport/auth/usrpwd": {"user": "cycler", "password": "x"}}
    msg = refusal(session_config("client", connect=[router], extra=extra))
    assert "does not use passwords" in msg


def test_refusal_certificate_without_the_host_name(spawn: Spawner, pki: dict[str, Path]) -> None:
    folder = pki["badname"]
    endpoint, _ = secure_router(spawn, folder)
    msg = refusal(
        session_config("client", connect=[endpoint], extra=tls_settings(folder, folder / "cycler"))
    )
    assert "does not name '127.0.0.1'" in msg and "--san 127.0.0.1" in msg


def test_refusal_nothing_listening() -> None:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    msg = refusal(session_config("client", connect=[endpoint]))
    assert "nothing listens" in msg and "hilmesh router" in msg


def test_router_secure_options_are_checked(
    spawn: Spawner, pki: dict[str, Path], tmp_path: Path
) -> None:
    rig = battery_rig(tmp_path, "tls/127.0.0.1:7447")
    bad = [
        (["--rig", str(rig)], "needs --secure"),
        (["--secure", str(pki["main"]), "--listen", "tcp/127.0.0.1:0"], "is not TLS"),
        (["--secure", str(tmp_path)], "hilmesh certs init"),
    ]
    procs = [spawn.hilmesh("router", *args) for args, _ in bad]
    for proc, (_, says) in zip(procs, bad, strict=True):
        assert proc.wait(timeout=20) == 2
        assert says in proc.stderr_text()


# -- access control ------------------------------------------------------------------------------
@pytest.mark.timeout(45)
def test_access_control_lets_each_daemon_use_only_its_keys(
    spawn: Spawner, pki: dict[str, Path], tmp_path: Path
) -> None:
    folder = pki["main"]
    rig_path = tmp_path / "demo.toml"
    rig_path.write_text(
        '[rig]\nname = "demo"\n'
        + "".join(
            f'[stations.{s}]\ncomponent = "battery"\ndriver = "sim://battery?rating=odyssey-pc680"\n'
            for s in ("cycler", "ucap")
        )
    )
    endpoint, _ = secure_router(spawn, folder, "--rig", str(rig_path))
    k = Keys("demo")
    with sessions(endpoint, folder, "cycler", "coordinator", "simhost", "recorder", "operator") as (
        st,
        co,
        sh,
        rec,
        op,
    ):
        co_meas, co_in, st_cmd, st_sneak, sh_out, rec_all = (Inbox() for _ in range(6))
        co.declare_subscriber(k.meas_all(), co_meas)
        co.declare_subscriber(k.sim_in_all(), co_in)
        st.declare_subscriber(k.cmd("cycler"), st_cmd)
        st.declare_subscriber(k.cmd("ucap"), st_sneak)  # another station's commands: denied
        st.declare_subscriber(k.sim_out_all(), st_sneak)  # not a station's business: denied
        sh.declare_subscriber(k.sim_out_all(), sh_out)
        rec.declare_subscriber(k.everything(), rec_all)

        def answer(query: zenoh.Query) -> None:
            query.reply(query.key_expr, b"info")
            query.drop()

        st.declare_queryable(k.info("cycler"), answer)
        st.declare_queryable(k.info("ucap"), answer)  # posing as another station: denied
        co.declare_queryable(k.ctl(), answer)

        # Allowed traffic arrives (retry until the router has seen every declaration).
        wait_until(
            lambda: (st.put(k.meas("cycler"), b"own"), co_meas.samples)[1], 10, interval=0.05
        )
        wait_until(lambda: (co.put(k.cmd("cycler"), b"cmd"), st_cmd.samples)[1], 10, interval=0.05)
        wait_until(
            lambda: (sh.put(k.sim_in("battery"), b"in"), co_in.samples)[1], 10, interval=0.05
        )
        wait_until(
            lambda: (co.put(k.sim_out("battery"), b"out"), sh_out.samples)[1], 10, interval=0.05
        )

        # Forbidden puts, each followed by an allowed one on the same route as a fence: once
        # the fence arrives, the forbidden one would have too.
        st.put(k.meas("ucap"), b"forged-meas")
        st.put(k.cmd("cycler"), b"self-command")
        sh.put(k.cmd("cycler"), b"simhost-command")
        sh.put(k.sim_out("battery"), b"forged-out")
        rec.put(k.meas("cycler"), b"recorder-meas")
        op.put(k.cmd("ucap"), b"operator-command")
        co.put(k.cmd("ucap"), b"fence-cmd")
        co.put(k.cmd("cycler"), b"fence-cmd")
        st.put(k.meas("cycler"), b"fence-meas")
        co.put(k.sim_out("battery"), b"fence-out")
        wait_until(lambda: b"fence-cmd" in st_cmd.payloads(), 10)
        wait_until(lambda: b"fence-meas" in co_meas.payloads(), 10)
        wait_until(lambda: b"fence-out" in sh_out.payloads(), 10)
        wait_until(lambda: b"fence-meas" in rec_all.payloads(), 10)
        # Who would have heard each forged put (never the sender: it hears itself locally).
        forged = {
            b"forged-meas": (co_meas, rec_all),
            b"simhost-command": (st_cmd, rec_all),
            b"forged-out": (rec_all,),
            b"recorder-meas": (co_meas,),
            b"operator-command": (rec_all,),
        }
        for payload, inboxes in forged.items():
            for inbox in inboxes:
                assert payload not in inbox.payloads(), payload
        assert b"self-command" in st_cmd.payloads()  # local delivery, not the router
        assert st_sneak.samples == []
        # The recorder hears everything allowed, the coordinator only what it subscribed to.
        assert {b"own", b"cmd", b"in", b"out", b"fence-cmd"} <= set(rec_all.payloads())

        def ask(session: zenoh.Session, key: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in session.get(key, timeout=2.0) if r.ok]

        assert ask(co, k.info("cycler")) == [b"info"]
        assert ask(co, k.info("ucap")) == []  # the impostor queryable was never declared
        assert ask(rec, k.info("cycler")) == [b"info"]
        assert ask(rec, k.ctl()) == [b"info"]
        assert ask(op, k.ctl()) == [b"info"]
        assert ask(sh, k.info("cycler")) == []
        assert ask(st, k.ctl()) == []


# -- the whole loop ------------------------------------------------------------------------------
def _locked_rig(spawn: Spawner, folder: Path, tmp_path: Path) -> Path:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    rig = battery_rig(tmp_path, endpoint, name="demo", duration=3.0, miss_limit=50)
    router = spawn.hilmesh(
        "router", "--secure", str(folder), "--rig", str(rig), "--listen", endpoint
    )
    router.wait_line(r"^hilmesh router: listening on ", timeout=READY_TIMEOUT)
    return rig


def _as(folder: Path, name: str) -> dict[str, str]:
    return {"HILMESH_ZENOH_CONFIG": str(folder / f"{name}-client.json5")}


@pytest.mark.timeout(60)
def test_rig_runs_through_a_locked_router(
    spawn: Spawner, pki: dict[str, Path], tmp_path: Path
) -> None:
    folder = pki["main"]
    rig = _locked_rig(spawn, folder, tmp_path)
    # All at once: the coordinator waits for the station, the sim host for the coordinator.
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig), env=_as(folder, "cycler"))
    out = str(tmp_path / "rec")
    recorder = spawn.hilmesh("record", "--rig", str(rig), "--out", out, env=_as(folder, "recorder"))
    coord = spawn.hilmesh("coordinator", "--rig", str(rig), env=_as(folder, "coordinator"))
    recorder.wait_line("writing", timeout=30)  # before the run starts, to hear all of it
    sim = spawn.hilmesh("simhost", "--rig", str(rig), env=_as(folder, "simhost"))
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    assert sim.wait(timeout=40) == 0, sim.stderr_text()
    summary = json.loads(sim.lines()[-1])
    assert summary["steps"] == 300 and summary["local_steps"] < 30
    ctl = spawn.hilmesh("ctl", "--rig", str(rig), "status", "--json", env=_as(folder, "operator"))
    recorder.terminate()
    assert ctl.wait(timeout=30) == 0, ctl.stderr_text()
    status = json.loads("\n".join(ctl.lines()))
    battery = status["bindings"]["battery"]
    # The run is over: back on the model, nothing latched, the hardware answered the run.
    assert battery["state"] == "standby" and battery["fault"] is None, battery
    assert battery["counters"]["measurements"] >= 250
    assert battery["counters"]["hardware_steps"] >= 250
    assert status["links"]["cycler"]["count"] >= 250
    assert recorder.wait(timeout=20) == 0, recorder.stderr_text()
    stats = recorder.wait_line(r"^hilmesh record: received")
    received = int(stats.split("received ", 1)[1].split(",", 1)[0])
    assert received >= 4 * 250, stats  # in, out, model, cmd, meas of each step


@pytest.mark.timeout(60)
def test_impostor_station_is_not_heard_and_anonymous_clients_are_told_why(
    spawn: Spawner, pki: dict[str, Path], tmp_path: Path
) -> None:
    folder = pki["main"]
    rig = _locked_rig(spawn, folder, tmp_path)
    # Without credentials the operator is told why (started now: it needs no one else).
    anonymous = spawn.hilmesh("ctl", "--rig", str(rig), "status")
    # The battery lab holds the ultracapacitor bench's credentials: the router drops everything
    # it declares as `cycler`, so the coordinator never hears of the station.
    impostor = spawn.hilmesh("station", "cycler", "--rig", str(rig), env=_as(folder, "ucap"))
    impostor.wait_line("ready", timeout=30)
    coord = spawn.hilmesh(
        "coordinator", "--rig", str(rig), "--wait", "3", env=_as(folder, "coordinator")
    )
    assert coord.wait(timeout=40) == 2
    assert "station 'cycler' did not answer" in coord.stderr_text()
    assert anonymous.wait(timeout=30) == 2
    assert "not signed by" in anonymous.stderr_text(), anonymous.stderr_text()


def test_pki_folder_keys_are_private(pki: dict[str, Path]) -> None:
    for key in pki["main"].glob("*-key.pem"):
        assert key.stat().st_mode & 0o077 == 0, key
    assert (pki["main"] / "users.txt").stat().st_mode & 0o077 == 0
