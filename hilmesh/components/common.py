"""What every component model shares: its rating, its spec, checked inputs and conditions."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.similitude.spec import Rating, Spec


class ModelInputError(HilmeshError, ValueError):
    """A model was stepped with a non-finite input or time step (it would poison the state)."""


class ModelBase:
    """Holds the rating and, lazily, the spec of the model's kind.

    The spec is loaded from the registry on first use, so a model can be built (and unit
    tested) from a hand-made Rating alone.
    """

    kind: str = ""

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        if rating.component != self.kind:
            raise ConfigError(
                rating.origin,
                f"is a {rating.component!r} rating, a {self.kind} model needs a {self.kind!r} one",
                rating.name,
            )
        self.rating = rating
        self._spec = spec

    @property
    def spec(self) -> Spec:
        if self._spec is None:
            from hilmesh.components.registry import spec  # the registry imports the models

            self._spec = spec(self.kind)
        return self._spec

    @spec.setter
    def spec(self, spec: Spec) -> None:
        self._spec = spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.rating.name!r})"

    # Shadow-model corrections (see hilmesh.coordinator.shadow): kinds whose state the hardware
    # cannot reveal pass through unchanged.
    def correct(self, state: Any, commanded: Any, measured: Any, dt: float) -> Any:
        """The state after replacing the commanded input of the last step by the measured one."""
        return state

    def align_to_rest(self, state: Any, rest: Any) -> Any:
        """The state that explains a rest measurement (this model's domain, zero input)."""
        return state


def bad_input(kind: str, name: str, v: float) -> ModelInputError:
    return ModelInputError(f"{kind} model: input {name} must be a finite number, got {v!r}")


def bad_dt(kind: str, dt: float) -> ModelInputError:
    return ModelInputError(f"{kind} model: dt must be a finite number >= 0 s, got {dt!r}")


def storage_current(kind: str, inputs: Any, dt: float, guard: float) -> float:
    """A storage's input current, checked finite and held within +-guard (a pi-group bound, so
    similar packs stay similar even there), after checking the step."""
    current = inputs["I"]
    if not -math.inf < current < math.inf:
        raise bad_input(kind, "I", current)
    if not 0.0 <= dt < math.inf:
        raise bad_dt(kind, dt)
    if current > guard:
        return guard
    if current < -guard:
        return -guard
    return float(current)


def no_conditions(kind: str, conditions: dict[str, float], allowed: Sequence[str]) -> None:
    """Reject initial conditions a model does not know (a typo must not be silently ignored)."""
    unknown = sorted(set(conditions) - set(allowed))
    if unknown:
        names = ", ".join(allowed) if allowed else "none"
        raise ConfigError(
            f"{kind} model", f"unknown initial condition (known: {names})", ", ".join(unknown)
        )


def condition(kind: str, name: str, v: object, lo: float, hi: float) -> float:
    """An initial condition as a float inside [lo, hi]."""
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{kind} model", f"must be a number, got {v!r}", name) from None
    if not (math.isfinite(f) and lo <= f <= hi):
        raise ConfigError(f"{kind} model", f"must be within [{lo:g}, {hi:g}], got {v!r}", name)
    return f
