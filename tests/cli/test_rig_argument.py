"""Every command takes its rig the same way: a positional RIG first (of the command, or of its
verb), or `--rig FILE` before or after the verb; the parsers only, no network."""

from __future__ import annotations

import argparse

import pytest

from hilmesh.cli import build_parser, main
from hilmesh.cli.common import rig_path
from hilmesh.errors import HilmeshError

R = "deploy/rigs/battery.toml"


def _parse(*argv: str) -> argparse.Namespace:
    return build_parser(argv[0].replace("-", "_")).parse_args(list(argv))


@pytest.mark.parametrize(
    "argv",
    [
        ("ctl", R, "status"),
        ("ctl", "--rig", R, "status"),
        ("ctl", "status", "--rig", R),
        ("ctl", R, "--timeout", "1", "status"),
        ("coordinator", R),
        ("coordinator", "--rig", R),
        ("simhost", R, "--steps", "10"),
        ("record", R, "-o", "runs"),
        ("station-info", R, "cycler"),
        ("station-info", "cycler", "--rig", R),
        ("topic", "echo", R, "sim/battery/out"),
        ("topic", "echo", "sim/battery/out", "--rig", R),
        ("topic", "list", "--rig", R),
    ],
)
def test_rig_first_or_with_rig_option(argv: tuple[str, ...]) -> None:
    assert rig_path(_parse(*argv)) == R


def test_ctl_verbs_keep_their_arguments_whichever_way_the_rig_comes() -> None:
    a = _parse("ctl", R, "switch", "battery", "hardware", "--now", "--no-wait")
    b = _parse("ctl", "switch", "battery", "hardware", "--rig", R, "--now", "--no-wait")
    c = _parse("ctl", "--rig", R, "--timeout", "2", "switch", "battery", "hardware", "--now")
    for ns in (a, b, c):
        assert (ns.op, ns.binding, ns.to, ns.now, rig_path(ns)) == (
            "switch",
            "battery",
            "hardware",
            True,
            R,
        )
    assert not a.wait and not b.wait and c.wait and c.timeout == 2.0
    assert _parse("ctl", R, "--timeout", "1", "reset", "battery").timeout == 1.0
    assert _parse("ctl", "events", "x.mcap").recording == "x.mcap"
    assert rig_path(_parse("ctl", "events", "x.mcap"), required=False) is None


def test_station_daemon_and_station_info() -> None:
    for argv in (("station", R, "cycler"), ("station", "cycler", "--rig", R, "--arm")):
        ns = _parse(*argv)
        assert (ns.name, rig_path(ns), ns.station_verb) == ("cycler", R, None)
    assert _parse("station", "--rig", R, "cycler", "--driver", "sim://battery").driver == (
        "sim://battery"
    )
    ns = _parse("station", "info", R, "cycler", "--json")
    assert (ns.station_verb, ns.name, rig_path(ns), ns.json) == ("info", "cycler", R, True)
    ns = _parse("station", "info", "cycler", "--rig", R)
    assert (ns.name, rig_path(ns)) == ("cycler", R)


def test_station_info_has_its_own_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["station", "info", "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: hilmesh station info ") and "NAME" in text
    assert "running station" in text and "example" in text
    assert "--driver" not in text and "--arm" not in text  # the daemon's options are not its


def test_characterize_rig_then_station() -> None:
    ns = _parse("characterize", R, "cycler", "--speed", "0")
    assert (ns.rig_pos, ns.station) == (R, "cycler")
    ns = _parse("characterize", "cycler", "--rig", R)  # one positional: the station
    assert (ns.rig_pos, ns.station, ns.rig) == ("cycler", None, R)


def test_a_rig_given_twice_or_not_at_all_is_one_line() -> None:
    with pytest.raises(HilmeshError, match="given twice"):
        rig_path(_parse("ctl", R, "status", "--rig", "other.toml"))
    with pytest.raises(HilmeshError, match=r"no rig given: name the rig file \(RIG or --rig"):
        rig_path(_parse("ctl", "status"))
    with pytest.raises(SystemExit):
        _parse("ctl", R, "statsu")  # no verb: a usage error, not a rig named 'R'


def test_replay_rig_takes_a_file_or_a_name() -> None:
    from hilmesh.cli.replay import _rig_option

    assert _rig_option("lab2") == ("lab2", ())
    name, connect = _rig_option(R)
    assert name == "battery" and connect == ("tcp/127.0.0.1:7447",)


def test_rig_from_words_takes_the_first_word_without_rig_option() -> None:
    """The helper `hilmesh node RIG NODE...` can use (its parser takes `--rig` today)."""
    from hilmesh.cli.common import rig_from_words

    ns = argparse.Namespace(rig=None, nodes=[R, "simhost", "coordinator"])
    rig_from_words(ns, "nodes")
    assert (rig_path(ns), ns.nodes) == (R, ["simhost", "coordinator"])
    ns = argparse.Namespace(rig=R, nodes=["simhost"])
    rig_from_words(ns, "nodes")
    assert (rig_path(ns), ns.nodes) == (R, ["simhost"])
