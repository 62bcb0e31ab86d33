"""Certificates, the rig's access control and the shipped Zenoh configs (no router needed)."""

from __future__ import annotations

import datetime as dt
import json
import stat
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from hilmesh.cli import main
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.mesh.config import load_file, session_config
from hilmesh.mesh.security import (
    CLIENT_CONFIG_ENV,
    access_control,
    allowed,
    certs,
    render,
    secure_router_settings,
    with_client_file,
)
from hilmesh.rig import rig_from_dict

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy" / "zenoh"


def rig_of(*stations: str, name: str = "demo"):
    table = {
        s: {"component": "battery", "driver": "sim://battery?rating=odyssey-pc680"}
        for s in stations
    }
    return rig_from_dict({"rig": {"name": name}, "stations": table}, "test rig")


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def dense(value: Any) -> Any:
    """Zenoh fills absent fields with null when it reads a config back: drop them to compare."""
    if isinstance(value, dict):
        return {k: dense(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [dense(v) for v in value]
    return value


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


# -- certificates --------------------------------------------------------------------------------
def test_ca_is_a_ca_for_five_years(tmp_path: Path) -> None:
    files = certs.init_ca(tmp_path / "ca")
    cert = load(files.cert)
    bc = cert.extensions.get_extension_for_class(x509.BasicConstraints)
    assert bc.critical and bc.value.ca and bc.value.path_length == 0
    ku = cert.extensions.get_extension_for_class(x509.KeyUsage)
    assert ku.critical and ku.value.key_cert_sign and ku.value.crl_sign
    years = (cert.not_valid_after_utc - cert.not_valid_before_utc).days / 365.25
    assert 4.9 < years < 5.1
    assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
    assert cert.public_key().curve.name == "secp256r1"
    assert mode(files.key) == 0o600
    cert.verify_directly_issued_by(cert)  # self-signed


def test_existing_ca_is_not_overwritten(tmp_path: Path) -> None:
    certs.init_ca(tmp_path)
    before = (tmp_path / "ca-key.pem").read_bytes()
    with pytest.raises(HilmeshError, match="already there"):
        certs.init_ca(tmp_path)
    assert (tmp_path / "ca-key.pem").read_bytes() == before
    certs.init_ca(tmp_path, force=True)
    assert (tmp_path / "ca-key.pem").read_bytes() != before


def test_issued_certificate_serves_and_authenticates(tmp_path: Path) -> None:
    certs.init_ca(tmp_path / "ca")
    done = certs.issue(
        "cycler", tmp_path / "ca", tmp_path / "out", sans=["lab-b.example", "192.0.2.7"]
    )
    cert = load(done.cert)
    ca = load(tmp_path / "ca" / "ca.pem")
    cert.verify_directly_issued_by(ca)
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "cycler"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    dns = set(san.get_values_for_type(x509.DNSName))
    ips = {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    assert dns == {"cycler", "localhost", "lab-b.example"}
    assert ips == {"127.0.0.1", "::1", "192.0.2.7"}
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    days = (cert.not_valid_after_utc - dt.datetime.now(dt.UTC)).days
    assert 390 <= days <= 397
    assert mode(done.key) == 0o600 and mode(done.client_config) == 0o600
    # The client config it wrote is a valid Zenoh config naming these very files.
    tls = json.loads(load_file(done.client_config).get_json("transport/link/tls"))
    assert tls["connect_certificate"] == str(done.cert.resolve())
    assert tls["root_ca_certificate"] == str((tmp_path / "ca" / "ca.pem").resolve())
    assert tls["enable_mtls"] is True


def test_rsa_keys_and_no_default_names(tmp_path: Path) -> None:
    certs.init_ca(tmp_path, key_type="rsa")
    assert load(tmp_path / "ca.pem").public_key().key_size == 3072
    done = certs.issue("dyno_1", tmp_path, key_type="rsa", default_sans=False, sans=["dyno.lab"])
    cert = load(done.cert)
    assert isinstance(cert.public_key(), rsa.RSAPublicKey)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert list(san.get_values_for_type(x509.DNSName)) == ["dyno.lab"]
    assert cert.extensions.get_extension_for_class(x509.KeyUsage).value.key_encipherment


def test_certificate_never_outlives_its_ca(tmp_path: Path) -> None:
    certs.init_ca(tmp_path, days=30)
    cert = load(certs.issue("router", tmp_path, days=397).cert)
    assert cert.not_valid_after_utc <= load(tmp_path / "ca.pem").not_valid_after_utc


@pytest.mark.parametrize(
    ("name", "sans", "says"),
    [("a/b", (), "letters, digits"), ("ok", ("bad host!",), "neither an IP"), ("", (), "letters")],
)
def test_bad_names_are_clear_errors(
    tmp_path: Path, name: str, sans: tuple[str, ...], says: str
) -> None:
    certs.init_ca(tmp_path)
    with pytest.raises(ConfigError, match=says):
        certs.issue(name, tmp_path, sans=sans)


def test_issue_without_a_ca_says_how_to_make_one(tmp_path: Path) -> None:
    with pytest.raises(HilmeshError, match="hilmesh certs init"):
        certs.issue("cycler", tmp_path / "nowhere")


def test_passwords_go_to_the_dictionary_once_per_user(tmp_path: Path) -> None:
    certs.init_ca(tmp_path)
    first = certs.issue("cycler", tmp_path, password=True).password
    certs.issue("dyno", tmp_path, password=True)
    second = certs.issue("cycler", tmp_path, password=True).password
    lines = (tmp_path / "users.txt").read_text().split()
    assert first != second and f"cycler:{second}" in lines and len(lines) == 2
    assert mode(tmp_path / "users.txt") == 0o600
    auth = json.loads(load_file(tmp_path / "cycler-client.json5").get_json("transport/auth/usrpwd"))
    assert auth["user"] == "cycler" and auth["password"] == second


# -- access control ------------------------------------------------------------------------------
def test_acl_is_deny_by_default_with_one_subject_per_daemon() -> None:
    acl = access_control(rig_of("cycler", "ucap"), by="both")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == {
        "cycler",
        "ucap",
        "coordinator",
        "simhost",
        "recorder",
        "operator",
    }
    cycler = next(s for s in acl["subjects"] if s["id"] == "cycler")
    assert cycler == {"id": "cycler", "usernames": ["cycler"], "cert_common_names": ["cycler"]}
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert len({r["id"] for r in acl["rules"]}) == len(acl["rules"])


def test_a_station_may_use_only_its_own_keys() -> None:
    acl = access_control(rig_of("cycler", "ucap"))
    p = "hil/demo"
    assert sorted(allowed(acl, "cycler", "ingress", "put")) == sorted(
        [f"{p}/station/cycler/meas", f"{p}/event/cycler"]
    )
    assert allowed(acl, "cycler", "ingress", "declare_subscriber") == [
        f"{p}/station/cycler/cmd",
        f"{p}/event/cycler",  # an intruder's report on its own name
    ]
    assert allowed(acl, "cycler", "egress", "put") == [
        f"{p}/station/cycler/cmd",
        f"{p}/event/cycler",
    ]
    assert sorted(allowed(acl, "cycler", "ingress", "declare_queryable")) == sorted(
        [f"{p}/station/cycler/info", f"{p}/station/cycler/ctl"]
    )
    assert allowed(acl, "cycler", "ingress", "liveliness_token") == [f"{p}/alive/cycler"]
    assert allowed(acl, "cycler", "ingress", "query") == []
    everything = [k for r in acl["rules"] if r["id"].startswith("cycler-") for k in r["key_exprs"]]
    assert not any("ucap" in k or "/sim/" in k for k in everything)


def test_roles() -> None:
    acl = access_control(rig_of("cycler"))
    p = "hil/demo"
    assert sorted(allowed(acl, "coordinator", "ingress", "put")) == sorted(
        [
            f"{p}/station/*/cmd",
            f"{p}/sim/*/out",
            f"{p}/sim/*/model",
            f"{p}/sim/*/state",
            f"{p}/event/coordinator",
        ]
    )
    assert allowed(acl, "coordinator", "ingress", "declare_queryable") == [f"{p}/coordinator/ctl"]
    assert f"{p}/station/*/info" in allowed(acl, "coordinator", "ingress", "query")
    assert sorted(allowed(acl, "simhost", "ingress", "put")) == [
        f"{p}/event/simhost",
        f"{p}/sim/*/in",
        f"{p}/stats/simhost",
    ]
    assert allowed(acl, "recorder", "ingress", "put") == [f"{p}/event/recorder"]
    assert allowed(acl, "recorder", "ingress", "declare_subscriber") == [f"{p}/**"]
    assert allowed(acl, "recorder", "ingress", "query") == [
        f"{p}/station/*/info",
        f"{p}/coordinator/ctl",
    ]
    assert allowed(acl, "operator", "ingress", "put") == []
    assert f"{p}/coordinator/ctl" in allowed(acl, "operator", "ingress", "query")


def test_subjects_by_user_or_cert_and_renamed_identities() -> None:
    by_user = access_control(rig_of("cycler"), by="user", names={"cycler": "lab-b-cycler"})
    cycler = next(s for s in by_user["subjects"] if s["id"] == "cycler")
    assert cycler == {"id": "cycler", "usernames": ["lab-b-cycler"]}
    by_cert = access_control(rig_of("cycler"), by="cert")
    assert all(set(s) == {"id", "cert_common_names"} for s in by_cert["subjects"])
    with pytest.raises(ConfigError, match="by must be"):
        access_control(rig_of("cycler"), by="ip")


def test_station_named_like_a_role_is_refused() -> None:
    with pytest.raises(ConfigError, match="collide"):
        access_control(rig_of("cycler", "recorder"))


def test_zenoh_accepts_the_section_as_data_and_as_json5_text() -> None:
    acl = access_control(rig_of("cycler", "dyno"), by="both")
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl))
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    text = render(acl, ["header line"])
    parsed = zenoh.Config.from_json5("{" + text + "}")
    assert dense(json.loads(parsed.get_json("access_control"))) == acl


def test_acl_command_prints_the_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "lab.toml"
    rig.write_text(
        '[rig]\nname = "lab"\n[stations.cycler]\ncomponent = "battery"\n'
        'driver = "sim://battery?rating=odyssey-pc680"\n'
    )
    assert main(["acl", str(rig), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == access_control(rig_of("cycler", name="lab"))
    assert main(["acl", str(rig), "--by", "both"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("// access control for rig 'lab'")
    zenoh.Config.from_json5("{" + out + "}")


def test_certs_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["certs", "init", str(tmp_path)]) == 0
    assert (
        main(
            [
                "certs",
                "issue",
                "coordinator",
                "--ca",
                str(tmp_path),
                "--san",
                "sim.lab",
                "--password",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "HILMESH_ZENOH_CONFIG=" in out and "users.txt" in out
    assert main(["certs", "show", str(tmp_path / "coordinator.pem")]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["subject"] == "coordinator" and shown["issuer"] == "hilmesh CA"
    assert "sim.lab" in shown["sans"] and shown["ca"] is False
    assert main(["certs", "issue", "x/y", "--ca", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


# -- router and client settings ------------------------------------------------------------------
def test_secure_router_settings(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="hilmesh certs init"):
        secure_router_settings(tmp_path)
    certs.init_ca(tmp_path)
    with pytest.raises(ConfigError, match="hilmesh certs issue router"):
        secure_router_settings(tmp_path)
    certs.issue("router", tmp_path)
    plain = secure_router_settings(tmp_path, rig_of("cycler"))
    assert plain["transport/link/tls"]["enable_mtls"] is True
    assert "transport/auth/usrpwd/dictionary_file" not in plain
    assert all("usernames" not in s for s in plain["access_control"]["subjects"])
    certs.add_user(tmp_path, "cycler")
    both = secure_router_settings(tmp_path, rig_of("cycler"))
    assert both["transport/auth/usrpwd/dictionary_file"].endswith("users.txt")
    assert all("usernames" in s for s in both["access_control"]["subjects"])
    conf = session_config("router", listen=["tls/127.0.0.1:0"], extra=both)
    assert json.loads(conf.get_json("access_control/enabled")) is True


def test_client_file_adds_only_credentials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    certs.init_ca(tmp_path)
    done = certs.issue("cycler", tmp_path, password=True)
    monkeypatch.delenv(CLIENT_CONFIG_ENV, raising=False)
    conf = session_config("client", connect=["tls/127.0.0.1:7447"])
    assert json.loads(with_client_file(conf).get_json("transport/auth/usrpwd/user")) is None
    monkeypatch.setenv(CLIENT_CONFIG_ENV, str(done.client_config))
    conf = with_client_file(session_config("client", connect=["tls/127.0.0.1:7447"]))
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "cycler"
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(conf.get_json("mode")) == "client"
    router = with_client_file(session_config("router", listen=["tcp/127.0.0.1:0"]))
    assert json.loads(router.get_json("transport/auth/usrpwd/user")) is None
    (tmp_path / "broken.json5").write_text("{ transport: ")
    monkeypatch.setenv(CLIENT_CONFIG_ENV, str(tmp_path / "broken.json5"))
    with pytest.raises(ConfigError, match=r"broken\.json5"):
        with_client_file(session_config("client", connect=["tcp/127.0.0.1:7447"]))


# -- shipped configs -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["local", "lab", "lab-client", "multisite", "multisite-client"])
def test_shipped_zenoh_configs_load(name: str) -> None:
    path = DEPLOY / f"{name}.json5"
    zenoh.Config.from_file(str(path))
    conf = load_file(path)
    if not name.endswith("-client"):
        assert json.loads(conf.get_json("mode")) == "router"
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_multisite_acl_is_what_the_generator_makes() -> None:
    shipped = json.loads(load_file(DEPLOY / "multisite.json5").get_json("access_control"))
    assert dense(shipped) == access_control(rig_of("cycler"), by="both")


def test_a_process_of_several_stations_may_carry_its_batches_and_no_more() -> None:
    table = {
        s: {"component": "battery", "driver": "sim://battery?rating=odyssey-pc680"}
        for s in ("a", "b", "c")
    }
    rig = rig_from_dict(
        {
            "rig": {"name": "demo"},
            "stations": table,
            "processes": {"lab": ["station:a", "station:b"]},
        },
        "test rig",
    )
    acl = access_control(rig)
    p = "hil/demo"
    for s in ("a", "b"):
        assert f"{p}/group/lab/meas" in allowed(acl, s, "ingress", "put")
        assert f"{p}/group/lab/cmd" in allowed(acl, s, "ingress", "declare_subscriber")
    assert not [k for k in allowed(acl, "c", "ingress", "put") if "/group/" in k]
    assert f"{p}/group/*/cmd" in allowed(acl, "coordinator", "ingress", "put")
    assert f"{p}/group/*/meas" in allowed(acl, "coordinator", "ingress", "declare_subscriber")
    plain = access_control(rig_of("a", "b"))
    assert not [k for k in allowed(plain, "coordinator", "ingress", "put") if "/group/" in k]
