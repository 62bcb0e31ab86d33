"""The key scheme: every key under hil/<rig>/, names validated, parse_key inverts the builders."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from hilmesh.errors import HilmeshError
from hilmesh.mesh.keys import KINDS, InvalidKey, KeyInfo, Keys, check_name, parse_key

names = st.from_regex(r"[A-Za-z0-9_-]{1,24}", fullmatch=True)
keys = Keys("demo")

BUILT = {
    "sim_in": (keys.sim_in, "hil/demo/sim/battery/in"),
    "sim_out": (keys.sim_out, "hil/demo/sim/battery/out"),
    "sim_model": (keys.sim_model, "hil/demo/sim/battery/model"),
    "sim_state": (keys.sim_state, "hil/demo/sim/battery/state"),
    "cmd": (keys.cmd, "hil/demo/station/battery/cmd"),
    "meas": (keys.meas, "hil/demo/station/battery/meas"),
    "info": (keys.info, "hil/demo/station/battery/info"),
    "station_ctl": (keys.station_ctl, "hil/demo/station/battery/ctl"),
    "alive": (keys.alive, "hil/demo/alive/battery"),
    "event": (keys.event, "hil/demo/event/battery"),
    "stats": (keys.stats, "hil/demo/stats/battery"),
    "group_cmd": (keys.group_cmd, "hil/demo/group/battery/cmd"),
    "group_meas": (keys.group_meas, "hil/demo/group/battery/meas"),
    "group_alive": (keys.group_alive, "hil/demo/group/battery/alive"),
}


@pytest.mark.parametrize("kind", sorted(BUILT))
def test_each_key_and_its_parse(kind: str) -> None:
    build, text = BUILT[kind]
    assert build("battery") == text
    assert parse_key(text) == KeyInfo("demo", kind, "battery")


def test_every_kind_is_built_and_parsed() -> None:
    assert set(KINDS) == {*BUILT, "ctl"}
    assert keys.ctl() == "hil/demo/coordinator/ctl"
    assert parse_key(keys.ctl()) == KeyInfo("demo", "ctl", "coordinator")


@pytest.mark.parametrize(
    ("wildcard", "member", "outsider"),
    [
        (keys.everything(), keys.meas("x"), "hil/other/station/x/meas"),
        (keys.sim_in_all(), keys.sim_in("motor"), keys.sim_out("motor")),
        (keys.sim_out_all(), keys.sim_out("motor"), keys.sim_in("motor")),
        (keys.cmd_all(), keys.cmd("dyno"), keys.meas("dyno")),
        (keys.meas_all(), keys.meas("dyno"), keys.cmd("dyno")),
        (keys.info_all(), keys.info("dyno"), keys.station_ctl("dyno")),
        (keys.alive_all(), keys.alive("dyno"), keys.event("dyno")),
        (keys.events(), keys.event("coordinator"), keys.alive("coordinator")),
        (keys.group_cmd_all(), keys.group_cmd("lab"), keys.group_meas("lab")),
        (keys.group_meas_all(), keys.group_meas("lab"), keys.meas("lab")),
        (keys.group_alive_all(), keys.group_alive("lab"), keys.alive("lab")),
    ],
)
def test_wildcards_match_as_zenoh_sees_them(wildcard: str, member: str, outsider: str) -> None:
    expr = zenoh.KeyExpr(wildcard)
    assert expr.intersects(zenoh.KeyExpr(member))
    assert not expr.intersects(zenoh.KeyExpr(outsider))


@given(rig=names, name=names)
def test_parse_inverts_builders(rig: str, name: str) -> None:
    k = Keys(rig)
    for kind in ("sim_in", "sim_out", "sim_model", "cmd", "meas", "info", "station_ctl", "alive"):
        key = getattr(k, kind)(name)
        zenoh.KeyExpr(key)  # a valid Zenoh key expression
        assert parse_key(key) == KeyInfo(rig, kind, name)
    assert parse_key(k.event(name)) == KeyInfo(rig, "event", name)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "x$", "é", "a?b", "a#b", "ab/"])
def test_bad_names_are_refused_with_the_reason(bad: str) -> None:
    with pytest.raises(InvalidKey) as info:
        keys.cmd(bad)
    assert "station name" in str(info.value)
    assert isinstance(info.value, HilmeshError)
    with pytest.raises(InvalidKey, match="rig name"):
        Keys(bad)


def test_non_string_name() -> None:
    with pytest.raises(InvalidKey, match="must be a string"):
        check_name(3, "component name")


@pytest.mark.parametrize(
    "key",
    [
        "hil",
        "hil/demo",
        "other/demo/alive/x",
        "hil/demo/station/x",
        "hil/demo/station/x/cmd/extra",
        "hil/demo/sim/x/sideways",
        "hil/demo/alive/*",
        "hil/de mo/alive/x",
        "hil/demo/coordinator/status",
    ],
)
def test_parse_refuses_foreign_keys(key: str) -> None:
    with pytest.raises(InvalidKey):
        parse_key(key)


def test_parse_accepts_zenoh_key_expr() -> None:
    assert parse_key(zenoh.KeyExpr(keys.meas("cycler"))).kind == "meas"
