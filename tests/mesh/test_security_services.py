"""systemd units of services/: they parse, they are hardened, and they run real hilmesh commands."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hilmesh.cli import COMMANDS, build_parser

SERVICES = Path(__file__).resolve().parents[2] / "services"
UNITS = sorted(SERVICES.glob("*.service"))
INSTANCE = "cycler"


def sections(path: Path) -> dict[str, dict[str, list[str]]]:
    """A unit file as {section: {key: [values]}} (keys repeat in systemd units)."""
    out: dict[str, dict[str, list[str]]] = {}
    current = None
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            assert line.endswith("]"), f"{path.name}:{n}: bad section header"
            current = out.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"{path.name}:{n}: entry before any section"
        key, sep, value = line.partition("=")
        assert sep and re.fullmatch(r"[A-Za-z]+", key), f"{path.name}:{n}: not key=value"
        current.setdefault(key, []).append(value)
    return out


def env_file() -> dict[str, str]:
    env = {}
    for line in (SERVICES / "hilmesh.env").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            key, _, value = line.partition("=")
            env[key] = value
    return env


def test_there_is_a_unit_per_daemon() -> None:
    assert {u.name for u in UNITS} == {
        "hilmesh-router.service",
        "hilmesh-station@.service",
        "hilmesh-coordinator.service",
        "hilmesh-simhost.service",
        "hilmesh-recorder.service",
        "hilmesh-site@.service",
    }


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_is_hardened_and_stops_gracefully(unit: Path) -> None:
    service = sections(unit)["Service"]

    def one(key: str) -> str:
        assert key in service, f"{unit.name}: no {key}="
        return service[key][-1]

    assert one("User") == "hilmesh" and one("Group") == "hilmesh"
    assert one("Restart") == "on-failure"
    assert one("RestartPreventExitStatus") == "2"  # config errors do not heal by restarting
    assert one("NoNewPrivileges") == "yes"
    assert one("ProtectSystem") == "strict"
    assert one("ProtectHome") == "yes"
    assert one("CapabilityBoundingSet") == ""
    assert one("KillSignal") == "SIGTERM"
    assert float(one("TimeoutStopSec")) >= 10
    assert one("EnvironmentFile") == "/etc/hilmesh/hilmesh.env"
    assert "network-online.target" in " ".join(sections(unit)["Unit"]["After"])
    if unit.name != "hilmesh-router.service":
        assert one("Environment").startswith("HILMESH_ZENOH_CONFIG=/etc/hilmesh/zenoh/")
        rig = "/etc/hilmesh/${HILMESH_RIG}.toml"
        if unit.name == "hilmesh-site@.service":  # `up RIG --site %i`: the rig is positional
            assert f"up {rig} --site %i" in one("ExecStart")
        else:
            assert f"--rig {rig}" in one("ExecStart")


def test_station_keeps_time_for_its_safe_state_and_reaches_serial_ports() -> None:
    service = sections(SERVICES / "hilmesh-station@.service")["Service"]
    assert float(service["TimeoutStopSec"][0]) >= 15
    assert service["KillMode"] == ["mixed"]
    assert service["SupplementaryGroups"] == ["dialout"]
    assert "char-ttyUSB rw" in service["DeviceAllow"]
    assert service["Environment"] == ["HILMESH_ZENOH_CONFIG=/etc/hilmesh/zenoh/%i.json5"]


def test_recorder_may_write_only_its_output() -> None:
    service = sections(SERVICES / "hilmesh-recorder.service")["Service"]
    assert service["ReadWritePaths"] == ["/var/lib/hilmesh/recordings"]
    assert "--out /var/lib/hilmesh/recordings" in service["ExecStart"][0]


def _exec_args(unit: Path) -> list[str]:
    """ExecStart as argv after systemd's expansion: %i, ${VAR} (one word), $VAR (split)."""
    env = env_file()
    line = sections(unit)["Service"]["ExecStart"][0].replace("%i", INSTANCE)
    line = re.sub(r"\$\{(\w+)\}", lambda m: env.get(m.group(1), ""), line)
    words: list[str] = []
    for word in shlex.split(line):
        m = re.fullmatch(r"\$(\w+)", word)
        words.extend(env.get(m.group(1), "").split() if m else [word])
    return words


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_exec_start_is_a_valid_hilmesh_command(unit: Path) -> None:
    argv = _exec_args(unit)
    assert argv[0] == "/opt/hilmesh/bin/hilmesh"
    command = argv[1]
    assert command in COMMANDS
    parser = build_parser()
    if command not in parser._subparsers._group_actions[0].choices:  # type: ignore[union-attr]
        pytest.skip(f"`hilmesh {command}` is not part of this build yet")
    args = parser.parse_args(argv[1:])
    assert args.command == command
    if command != "router":
        assert args.rig == f"/etc/hilmesh/{env_file()['HILMESH_RIG']}.toml"


def test_sysusers_makes_the_unprivileged_user() -> None:
    lines = [ln.split() for ln in (SERVICES / "hilmesh.sysusers").read_text().splitlines()]
    entries = [ln for ln in lines if ln and not ln[0].startswith("#")]
    assert ["u", "hilmesh", "-"] == entries[0][:3]
    assert ["m", "hilmesh", "dialout"] in entries


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not found")
def test_systemd_analyze_verify_accepts_every_unit(tmp_path: Path) -> None:
    """`systemd-analyze verify` with the binary and env file pointed at this environment.

    verify exits 0 on many parse problems and only prints them, so any output fails the test.
    """
    exe = Path(sys.executable).with_name("hilmesh")
    if not exe.exists():
        pytest.skip(f"no hilmesh entry point next to {sys.executable}")
    shutil.copy(SERVICES / "hilmesh.env", tmp_path / "hilmesh.env")
    paths = []
    for unit in UNITS:
        text = unit.read_text().replace("/opt/hilmesh/bin/hilmesh", str(exe))
        text = text.replace("/etc/hilmesh/hilmesh.env", str(tmp_path / "hilmesh.env"))
        name = unit.name.replace("@.", f"@{INSTANCE}.")
        (tmp_path / name).write_text(text)
        paths.append(str(tmp_path / name))
    done = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", *paths],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert done.returncode == 0 and not done.stderr.strip() and not done.stdout.strip(), (
        done.stdout + done.stderr
    )
    # The same check does catch a broken unit.
    bad = tmp_path / "hilmesh-bad.service"
    bad.write_text(Path(paths[0]).read_text().replace("Restart=on-failure", "Restart=sometimes"))
    done = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "Failed to parse" in done.stderr


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_step_path_units_may_run_at_real_time_priority_and_the_others_may_not(unit: Path) -> None:
    service = sections(unit)["Service"]
    if unit.name in (
        "hilmesh-station@.service",
        "hilmesh-coordinator.service",
        "hilmesh-simhost.service",
        "hilmesh-site@.service",  # a site's station, coordinator or sim host
    ):
        assert service["RestrictRealtime"] == ["no"], unit.name
        assert int(service["LimitRTPRIO"][0]) >= 50 and service["LimitMEMLOCK"] == ["infinity"]
    elif unit.name == "hilmesh-router.service":  # every step of a client-mode rig passes it
        assert service["RestrictRealtime"] == ["no"], unit.name
        assert service["CPUSchedulingPolicy"] == ["fifo"], unit.name
        assert int(service["CPUSchedulingPriority"][0]) >= 50, unit.name
    else:
        assert service["RestrictRealtime"] == ["yes"], unit.name
