"""Dimensional set matrix: ranks, the pi-group tables of the thesis (with errata), the choice
of repeating parameters, and dimensionless groups for random dimension sets."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hilmesh.errors import ConfigError
from hilmesh.similitude.matrix import choose_repeating, dimensional_set, full_rank, rank
from hilmesh.similitude.spec import BASE_DIMENSIONS, Spec, Variable
from hilmesh.similitude.units import dimension_of

from .conftest import KINDS, builtin


def table(kind: str) -> dict[str, dict[str, str]]:
    ds = dimensional_set(builtin(kind))
    return {g.name: {n: str(e) for n, e in g.exponents.items()} for g in ds.groups}


@pytest.mark.parametrize(
    ("kind", "expected"),
    [("motor", 3), ("battery", 3), ("ultracap", 3), ("engine", 2), ("fuelcell", 3)],
)
def test_ranks(kind: str, expected: int) -> None:
    assert full_rank(builtin(kind)) == expected
    assert dimensional_set(builtin(kind)).rank == expected


def test_mass_row_dropped_for_electrical_components_only() -> None:
    # m and kg appear only as m^2*kg in the electrical components: [mass] is dependent there,
    # while the fuel cell keeps kg on its own because of the mass flows (errata, method facts).
    for kind in ("motor", "battery", "ultracap"):
        assert dimensional_set(builtin(kind)).rows == ("[length]", "[time]", "[current]")
    assert dimensional_set(builtin("engine")).rows == ("[length]", "[time]")
    assert dimensional_set(builtin("fuelcell")).rows == ("[length]", "[mass]", "[time]")


def test_table_2_2_motor() -> None:
    """Table 2-2's five groups, then the machine's shape parameters, each a group by itself."""
    assert table("motor") == {
        "pi1": {"I": "1", "I_max": "-1"},
        "pi2": {"T": "1", "T_max": "-1"},
        "pi3": {"V": "1", "I_max": "1", "P_max": "-1"},
        "pi4": {"Omega": "1", "P_max": "-1", "T_max": "1"},
        "pi5": {"theta": "1"},
        "pi6": {"chi": "1"},
        "pi7": {"k_bd": "1"},
        "pi8": {"k_cu": "1"},
        "pi9": {"k_fe": "1"},
    }


def test_table_3_2_battery_erratum_1() -> None:
    # Erratum 1: Table 3-2 is right, pi5 = I*R_int/V_nom and pi6 = V_OC/V_nom.
    assert table("battery") == {
        "pi1": {"Q": "1", "R_int": "1", "tau": "-1", "V_nom": "-1"},
        "pi2": {"R_c": "1", "R_int": "-1"},
        "pi3": {"V": "1", "V_nom": "-1"},
        "pi4": {"V_c": "1", "V_nom": "-1"},
        "pi5": {"I": "1", "R_int": "1", "V_nom": "-1"},
        "pi6": {"V_OC": "1", "V_nom": "-1"},
        "pi7": {"t": "1", "tau": "-1"},
        "pi8": {"n_cells": "1"},
        "pi9": {"SOC": "1"},
    }


def test_battery_composite_groups() -> None:
    ds = dimensional_set(builtin("battery"))
    # The pack voltage group is V/(V_nom*n_cells) (errata method note), not V/V_nom.
    assert ds.group("V").composite == {"V": 1, "V_nom": -1, "n_cells": -1}
    assert ds.group("V_c").composite == {"V_c": 1, "V_nom": -1, "n_cells": -1}
    assert ds.group("I").composite == ds.group("I").exponents


def test_table_4_2_ultracap_errata_4_6() -> None:
    # Erratum 4: C is m^-2 kg^-1 s^4 A^2; erratum 6: pi3 = V_OC / V_max.
    assert table("ultracap") == {
        "pi1": {"t": "1", "C": "-1", "R": "-1"},
        "pi2": {"V": "1", "V_max": "-1"},
        "pi3": {"V_OC": "1", "V_max": "-1"},
        "pi4": {"I": "1", "R": "1", "V_max": "-1"},
        "pi5": {"n_cells": "1"},
    }


def test_table_4_5_engine_erratum_9() -> None:
    assert table("engine") == {
        "pi1": {"T": "1", "P_max": "-1", "omega_Pmax": "1"},
        "pi2": {"omega": "1", "omega_Pmax": "-1"},
        "pi3": {"P1": "1"},
        "pi4": {"P2": "1"},
        "pi5": {"theta_cmd": "1"},
    }


def test_table_4_8_fuelcell_errata_10_11() -> None:
    # Erratum 10: repeating P_max_h, mdot_max, tau; erratum 11: pi7, pi8 = mdot / mdot_max.
    assert dimensional_set(builtin("fuelcell")).repeating == ("P_max_h", "mdot_max", "tau")
    assert table("fuelcell") == {
        "pi1": {"t": "1", "tau": "-1"},
        "pi2": {"tau_h": "1", "tau": "-1"},
        "pi3": {"tau_c": "1", "tau": "-1"},
        "pi4": {"P_ref": "1", "P_max_h": "-1"},
        "pi5": {"P": "1", "P_max_h": "-1"},
        "pi6": {"P_max_c": "1", "P_max_h": "-1"},
        "pi7": {"mdot_c": "1", "mdot_max": "-1"},
        "pi8": {"mdot_h": "1", "mdot_max": "-1"},
        "pi9": {"T": "1"},
    }


@pytest.mark.parametrize(
    ("kind", "characteristic"),
    [
        ("motor", {"pi6", "pi7", "pi8", "pi9"}),  # the shape only: Eq. 2.5's three all repeat
        ("battery", {"pi1", "pi2", "pi6"}),  # Eq. 3.6 (pi7 is the time group, erratum 18)
        ("ultracap", set()),  # Eq. 4.5: only the time group pi1
        ("engine", {"pi3", "pi4"}),  # P1 and P2 (Section 4.2)
        ("fuelcell", {"pi2", "pi3", "pi6"}),  # Eq. 4.18 (flows are model outputs here)
    ],
)
def test_characteristic_groups(kind: str, characteristic: set[str]) -> None:
    groups = dimensional_set(builtin(kind)).groups
    assert {g.name for g in groups if g.characteristic} == characteristic


def test_automatic_choice_battery() -> None:
    spec = dataclasses.replace(builtin("battery"), repeating=None)
    assert choose_repeating(spec) == ("tau", "R_int", "V_nom")
    assert dimensional_set(spec).repeating == ("tau", "R_int", "V_nom")


def test_automatic_choice_is_full_rank_for_every_builtin() -> None:
    for kind in KINDS:
        spec = dataclasses.replace(builtin(kind), repeating=None)
        chosen = choose_repeating(spec)
        assert len(chosen) == full_rank(spec)
        assert rank([spec.variable(n).dimension for n in chosen]) == full_rank(spec)
        assert chosen == choose_repeating(spec)  # deterministic


def test_explicit_repeating_changes_groups() -> None:
    ds = dimensional_set(builtin("battery"), ("Q", "R_int", "V_nom"))
    assert {n: str(e) for n, e in ds.group("t").exponents.items()} == {
        "t": "1",
        "Q": "-1",
        "R_int": "-1",
        "V_nom": "1",
    }


@pytest.mark.parametrize(
    ("repeating", "needle"),
    [
        (("tau", "R_int"), "needs 3 repeating parameters"),
        (("tau", "R_int", "V_nom", "Q"), "needs 3 repeating parameters"),
        (("tau", "R_int", "R_c"), "not dimensionally independent"),
        (("tau", "R_int", "V"), "role output, not parameter"),
        (("tau", "R_int", "n_cells"), "dimensionless"),
        (("tau", "R_int", "nope"), "not a variable"),
        (("tau", "tau", "V_nom"), "listed twice"),
    ],
)
def test_bad_repeating(repeating: tuple[str, ...], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle) as info:
        dimensional_set(builtin("battery"), repeating)
    assert info.value.variable == "repeating"


def test_cannot_reach_full_rank() -> None:
    amp, sec = dimension_of("A"), dimension_of("s")
    spec = Spec(
        "x",
        (Variable("I", "A", "input", amp), Variable("tau", "s", "parameter", sec)),
        origin="x.toml",
    )
    with pytest.raises(ConfigError, match="rank 1 of 2"):
        choose_repeating(spec)


# ---------------------------------------------------------------- random dimension sets


@st.composite
def dimension_sets(draw: st.DrawFn) -> tuple[Spec, tuple[str, ...]]:
    """A random spec with integer dimension vectors and a random valid repeating choice."""
    n_dims = draw(st.integers(1, 5))
    vector = st.lists(st.integers(-3, 3), min_size=n_dims, max_size=n_dims)
    params = draw(st.lists(vector, min_size=1, max_size=6))
    signals = draw(st.lists(vector, min_size=0, max_size=5))
    variables = []
    for i, vec in enumerate(params):
        dim = tuple(Fraction(e) for e in vec) + (Fraction(0),) * (len(BASE_DIMENSIONS) - n_dims)
        variables.append(Variable(f"p{i}", "?", "parameter", dim))
    for i, vec in enumerate(signals):
        dim = tuple(Fraction(e) for e in vec) + (Fraction(0),) * (len(BASE_DIMENSIONS) - n_dims)
        variables.append(Variable(f"s{i}", "?", draw(st.sampled_from(["input", "output"])), dim))
    spec = Spec("random", tuple(draw(st.permutations(variables))), origin="random")
    target = full_rank(spec)
    order = draw(st.permutations([v for v in spec.variables if v.role == "parameter"]))
    chosen: list[Variable] = []
    for v in order:
        if rank([*(c.dimension for c in chosen), v.dimension]) > len(chosen):
            chosen.append(v)
    if len(chosen) < target:  # signals carry a dimension no parameter has: no valid set
        return spec, ()
    return spec, tuple(v.name for v in chosen)


@settings(max_examples=200, deadline=None)
@given(dimension_sets())
def test_random_dimension_sets_give_dimensionless_groups(
    case: tuple[Spec, tuple[str, ...]],
) -> None:
    spec, repeating = case
    if not repeating and full_rank(spec) > 0:
        with pytest.raises(ConfigError):
            dimensional_set(spec, repeating)
        return
    ds = dimensional_set(spec, repeating)
    assert len(ds.groups) == len(spec.variables) - ds.rank
    assert {g.variable for g in ds.groups} == {v.name for v in spec.variables} - set(repeating)
    for g in ds.groups:
        for i in range(len(BASE_DIMENSIONS)):
            total = sum(spec.variable(n).dimension[i] * e for n, e in g.exponents.items())
            assert total == 0, (g, BASE_DIMENSIONS[i])
