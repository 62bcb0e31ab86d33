"""The shared value checks: each bad value is one ConfigError naming the file and the entry."""

from __future__ import annotations

from typing import Any

import pytest

from hilmesh.configfile import check
from hilmesh.errors import ConfigError

W = "f.toml"


def _said(fn: Any, *args: Any, **kw: Any) -> str:
    with pytest.raises(ConfigError) as err:
        fn(*args, **kw)
    assert "\n" not in str(err.value)
    return str(err.value)


def test_integer_in_a_range() -> None:
    assert check.integer(5, W, "n", lo=1) == 5
    assert _said(check.integer, 0, W, "n", lo=1) == "f.toml: n: must be a whole number >= 1, got 0"
    assert "from 0 to 65535, got 70000" in _said(check.integer, 70000, W, "n", lo=0, hi=65535)
    assert "got True" in _said(check.integer, True, W, "n")
    assert "got 1.5" in _said(check.integer, 1.5, W, "n")


def test_choice_of_a_closed_set() -> None:
    assert check.choice("peer", ("client", "peer"), W, "mesh.mode") == "peer"
    said = _said(check.choice, "router", ("client", "peer"), W, "mesh.mode")
    assert said == "f.toml: mesh.mode: must be 'client' or 'peer', got 'router'"
    said = _said(check.choice, "x", ("input", "output", "state"), W, "I", what="role")
    assert said == "f.toml: I: unknown role 'x' (one of input, output, state)"


def test_lists_of_strings() -> None:
    assert check.strings(["a", "b"], W, "k") == ("a", "b")
    assert check.strings("a", W, "k", one=True) == ("a",)
    assert "must be a list of tunable names" in _said(check.strings, "T_b", W, "k", "tunable names")
    assert "must be a list of strings" in _said(check.strings, ["a", 1], W, "k")
    assert "must be a list of strings" in _said(check.strings, ["a", ""], W, "k")


def test_plain_numbers_and_strings() -> None:
    assert check.number(0, W, "x", lo=0) == 0.0
    assert "must be >= 0, got -1" in _said(check.number, -1, W, "x", lo=0)
    assert "must be > 0 and <= 1e+12, got 0" in _said(
        check.number, 0, W, "x", lo=0, hi=1e12, open_lo=True
    )
    assert "must be a number, got 'a'" in _said(check.number, "a", W, "x")
    assert "must be a number, got nan" in _said(check.number, float("nan"), W, "x")
    assert check.text("", W, "d") == ""
    assert "must be a string, got 3" in _said(check.text, 3, W, "d")
    assert "missing or not a string" in _said(check.string, "", W, "d")


def test_tables_and_tables_of_tables() -> None:
    data = {"stations": {"a": {"k": 1}, "b-2": {}}}
    assert [(n, at) for n, _, at in check.tables(data, "stations", W)] == [
        ("a", "stations.a"),
        ("b-2", "stations.b-2"),
    ]
    said = _said(list, check.tables({"stations": {"a": 1}}, "stations", W))
    assert said == "f.toml: stations.a: must be a table"
    said = _said(list, check.tables({"stations": {"a/b": {}}}, "stations", W))
    assert "stations.a/b: must be a name" in said
    said = _said(check.table, {"t": 1}, "t", W, at="bindings.b")
    assert said == "f.toml: bindings.b.t: must be a table"
    assert "[rig]: missing section" in _said(check.table, {}, "rig", W, required=True)
    said = _said(check.only, {"a": 1, "zz": 2}, {"a"}, W, "head")
    assert said == "f.toml: head.zz: unknown entry (allowed: a)"


def test_quantities_with_and_without_units() -> None:
    assert check.quantity("10 ms", "s", W, "step") == pytest.approx(0.01)
    assert check.quantity(0.5, "s", W, "step") == 0.5
    said = _said(check.quantity, 1347, "kg", W, "body.mass", bare=False)
    assert said == 'f.toml: body.mass: 1347 needs a unit (e.g. "1347 kg")'
    assert check.quantity(0.9, "dimensionless", W, "eff", bare=False) == 0.9
    assert check.quantity("90 %", "dimensionless", W, "eff", bare=False) == pytest.approx(0.9)
    assert "cannot read '1 V' as a quantity in s" in _said(check.quantity, "1 V", "s", W, "t")
