"""Rig files: every broken reference fails at start with one line naming the file and the entry."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.rig import check, load_rig

REPO = Path(__file__).resolve().parent.parent
GOOD = """\
[rig]
name = "r"
step = "10 ms"
[stations.cycler]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680"
limits = { I = ["-100 A", "100 A"] }
[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = { SOC = 0.5 }
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "path", sorted((REPO / "deploy" / "rigs").glob("*.toml")), ids=lambda p: p.stem
)
def test_shipped_rigs_load_and_check(path: Path) -> None:
    check(load_rig(path))


def test_good_rig(tmp_path: Path) -> None:
    rig = load_rig(write(tmp_path, GOOD))
    check(rig)
    assert rig.step == pytest.approx(0.01)
    assert rig.stations["cycler"].limits == {"I": (-100.0, 100.0)}
    assert rig.station_of("battery") is rig.stations["cycler"]


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (('station = "cycler"', 'station = "nope"'), "unknown station 'nope'"),
        (
            ('prototype = "deka-6tagm-pack30"', 'prototype = "no-such"'),
            "bindings.battery.prototype",
        ),
        (('I = ["-100 A", "100 A"]', 'X = ["-1 A", "1 A"]'), "unknown signal 'X'"),
        (('I = ["-100 A", "100 A"]', 'I = ["100 A", "-100 A"]'), "must be below"),
        (('step = "10 ms"', 'step = "ten"'), "rig.step"),
        (('step = "10 ms"', 'step = "10 V"'), "rig.step"),
        (("SOC = 0.5", "soc = 0.5"), "unknown state 'soc'"),
        (('component = "battery"\ndriver', 'component = "flux"\ndriver'), "is a flux"),
        (('name = "r"', 'name = "a/b"'), "rig.name"),
        (("[rig]", "[rig]\nbogus = 1"), "rig.bogus"),
    ],
)
def test_broken_rig_names_the_entry(tmp_path: Path, change: tuple[str, str], needle: str) -> None:
    path = write(tmp_path, GOOD.replace(*change, 1))
    with pytest.raises(ConfigError) as err:
        check(load_rig(path))
    assert needle in str(err.value)
    assert str(path) in str(err.value)


def test_not_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig(write(tmp_path, "[rig\n"))


@pytest.mark.timeout(60)
def test_daemon_with_broken_rig_prints_one_line(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD.replace('station = "cycler"', 'station = "nope"'))
    proc = subprocess.run(
        [sys.executable, "-m", "hilmesh", "coordinator", "--rig", str(path)],
        capture_output=True,
        text=True,
        timeout=50,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown station 'nope'" in lines[0], proc.stderr


def test_session_args_client_and_peer(tmp_path: Path) -> None:
    client = load_rig(write(tmp_path, GOOD))
    assert client.session_args() == {
        "mode": "client",
        "connect": ("tcp/127.0.0.1:7447",),
        "lease_ms": None,
    }
    peer = load_rig(
        write(
            tmp_path,
            GOOD.replace("[stations.cycler]", '[mesh]\nmode = "peer"\n\n[stations.cycler]'),
        )
    )
    assert peer.session_args()["listen"] == ("tcp/127.0.0.1:0",)
    with pytest.raises(ConfigError, match=r"mesh\.mode"):
        load_rig(
            write(
                tmp_path,
                GOOD.replace("[stations.cycler]", '[mesh]\nmode = "mesh"\n\n[stations.cycler]'),
            )
        )


def test_closed_words_are_read_into_their_vocabulary(tmp_path: Path) -> None:
    """rig.sync and mesh.mode come out as their enums (equal to their strings); a word outside
    the set is one line naming the entry and every allowed word."""
    from hilmesh.mesh.vocab import MeshMode
    from hilmesh.rig import SyncMode

    rig = load_rig(
        write(tmp_path, GOOD.replace('step = "10 ms"', 'step = "10 ms"\nsync = "realtime"'))
    )
    assert rig.sync is SyncMode.REALTIME and rig.sync == "realtime"
    assert rig.mode is MeshMode.CLIENT
    with pytest.raises(ConfigError) as err:
        load_rig(write(tmp_path, GOOD.replace('step = "10 ms"', 'step = "10 ms"\nsync = "fast"')))
    text = str(err.value)
    assert "rig.sync" in text and "'lockstep' or 'realtime'" in text and "'fast'" in text
    assert "\n" not in text
