"""The Model contract every component kind implements.

A model is a pure step function in one domain (prototype or hardware, whichever rating it was
built from): `step(state, inputs, dt) -> (state, outputs)`. The outputs are those at the start of
the step with this step's inputs applied (the algebraic part sees the new input); the returned
state is the state at the end of the step. A station's `sim://` driver and the coordinator's
shadow model use the same convention, so matched ratings give identical traces.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from hilmesh.similitude.spec import Rating, Spec

Signals = Mapping[str, float]


class Model(Protocol):
    """A component's equations, stepped at a fixed dt in the domain of its rating."""

    spec: Spec
    rating: Rating

    def initial(self, **conditions: float) -> Any:
        """The state at rest under the given conditions (e.g. soc=0.5); defaults if omitted."""
        ...

    def step(self, state: Any, inputs: Signals, dt: float) -> tuple[Any, dict[str, float]]:
        """Advance by dt (s) with inputs held; return (new state, outputs)."""
        ...

    def observe(self, state: Any) -> dict[str, float]:
        """Named state values for logs and alignment (e.g. {"SOC": 0.61, "V_c": -0.2})."""
        ...

    def correct(self, state: Any, commanded: Signals, measured: Signals, dt: float) -> Any:
        """The state after the last step's commanded input is replaced by the measured one
        (storage: charge counting of what the hardware really carried); others pass through."""
        ...

    def align_to_rest(self, state: Any, rest: Signals) -> Any:
        """The state that explains a rest measurement (battery: SOC from V_OC(SOC))."""
        ...
