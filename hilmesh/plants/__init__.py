"""What stands behind a simulated instrument or a `sim://` station: the unit's own physics.

`1rc` is the rating's Model (thesis Eq. 3.1), the same model family as the prototype and the
coordinator's shadow model, so a matched rating reproduces the prototype exactly. `pybamm` is an
electrochemical lead-acid battery (PyBaMM's LOQS or Full model, `plants.leadacid`): hardware
that is not the model, with rate- and state-dependent resistance, less capacity at high rate and
its own open-circuit curve. Its forms: `fitted`, the default where one ships for the rating
(`plants/standins/RATING.toml`: LOQS with a double layer and a series resistance, fitted so that
the thesis's characterisation of it gives the battery's Table 5-2 values, `plants.standin`);
`loqs` and `full`, Sulzer2019's cell scaled by capacity alone. PyBaMM is imported only when that
plant is chosen.
"""

from __future__ import annotations

from hilmesh.components.base import Model
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.similitude.spec import Rating

PLANTS = ("1rc", "pybamm")
FORMS = ("fitted", "loqs", "full")  # a fitted stand-in (LOQS), PyBaMM's lead-acid models as shipped


class PlantTrip(HilmeshError):
    """The unit cannot do what it is asked (voltage out of its window, electrolyte depleted, the
    solver cannot take the step): a real cycler trips its output on this, so the instrument does.

    `state` is where the unit got to (the instant it reached its limit), or None when the step
    was not taken at all and the state is as it was.
    """

    def __init__(self, message: str, state: object = None) -> None:
        super().__init__(message)
        self.state = state


def plant_model(rating: Rating, plant: str = "1rc", form: str | None = None) -> Model:
    """The Model that stands for the unit of `rating` on an instrument's terminals."""
    from hilmesh.components import registry

    if plant not in PLANTS:
        raise ConfigError("plant", f"unknown plant {plant!r} (known: {', '.join(PLANTS)})")
    if plant == "1rc":
        if form is not None:
            raise ConfigError("plant", "a model form (loqs | full) is for the pybamm plant only")
        return registry.model(rating)
    if form is not None and form not in FORMS:
        raise ConfigError("plant", f"unknown model {form!r} (known: {', '.join(FORMS)})")
    if rating.component != "battery":
        raise ConfigError(
            "plant", f"the pybamm plant is a lead-acid battery; {rating.name} is not a battery"
        )
    from hilmesh.plants.standin import shipped

    standin = shipped(rating.name) if form in (None, "fitted") else None
    if form == "fitted" and standin is None:
        raise ConfigError("plant", f"no fitted stand-in ships for {rating.name} (use loqs or full)")
    try:
        from hilmesh.plants.leadacid import LeadAcid
    except ModuleNotFoundError as exc:
        if exc.name is None or not exc.name.startswith(("pybamm", "casadi")):
            raise
        raise HilmeshError("the pybamm plant needs PyBaMM: pip install 'hilmesh[pybamm]'") from None
    return LeadAcid(rating, "loqs" if form in (None, "fitted") else form, standin=standin)


__all__ = ["FORMS", "PLANTS", "PlantTrip", "plant_model"]
