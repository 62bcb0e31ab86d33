"""Spec and Rating values: what a component kind is dimensionally, and one physical unit of it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

Role = Literal["parameter", "input", "output", "state", "time"]
ROLES: tuple[Role, ...] = ("parameter", "input", "output", "state", "time")

# Base dimensions in a fixed order; rows of the dimensional matrix follow this order.
BASE_DIMENSIONS: tuple[str, ...] = (
    "[length]",
    "[mass]",
    "[time]",
    "[current]",
    "[temperature]",
    "[substance]",
    "[luminosity]",
)
Dimension = tuple[Fraction, ...]  # exponents over BASE_DIMENSIONS


@dataclass(frozen=True)
class Variable:
    """One variable of a spec.

    `per` names dimensionless parameters that divide this variable's group (the pack voltage
    group is V/(V_nom*n_cells), not V/V_nom). `constant` is False for parameters that depend on
    the operating point (SOC, current); the automatic choice of repeating parameters prefers
    constants.
    """

    name: str
    unit: str
    role: Role
    dimension: Dimension
    per: tuple[str, ...] = ()
    constant: bool = True
    description: str = ""

    @property
    def dimensionless(self) -> bool:
        return all(e == 0 for e in self.dimension)


@dataclass(frozen=True)
class Spec:
    """A component kind: its variables and, optionally, the repeating parameters to use."""

    name: str
    variables: tuple[Variable, ...]
    repeating: tuple[str, ...] | None = None
    origin: str = "<built-in>"
    description: str = ""

    def variable(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)

    def names(self, role: Role) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables if v.role == role)

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.names("input")

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.names("output")

    @property
    def parameters(self) -> tuple[str, ...]:
        return self.names("parameter")


@dataclass(frozen=True)
class Table:
    """A parameter as a function of an operating-point variable (e.g. V_OC(SOC)), in SI."""

    of: str  # the variable it depends on, e.g. "SOC" or "P"
    x: tuple[float, ...]
    y: tuple[float, ...]


@dataclass(frozen=True)
class Rating:
    """The values of one physical unit, in SI, at its characterisation point.

    `values` holds every parameter of the spec as a float in SI base units. `tables` holds
    operating-point curves for the model (absent: the scalar value is used everywhere).
    `limits` are the unit's safe operating envelope (SI), used as station defaults. `maps` are
    the ranges of inputs its curves are defined over ({"Omega": (lo, hi)}, SI; empty: not
    declared): a run that would ask the model beyond them is refused (`similitude.coverage`).
    """

    component: str
    name: str
    source: str
    values: Mapping[str, float]
    tables: Mapping[str, Table] = field(default_factory=dict)
    limits: Mapping[str, float] = field(default_factory=dict)
    origin: str = "<built-in>"
    description: str = ""
    maps: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> float:
        return self.values[name]
