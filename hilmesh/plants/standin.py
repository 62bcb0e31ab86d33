"""A fitted stand-in: the few PyBaMM parameters that make Sulzer's cell read as a named battery.

Scaled by capacity alone (`plants.leadacid`), Sulzer2019's LOQS cell has no polarisation branch:
its kinetic overpotential is instantaneous, so a 1-RC characterisation finds it as R_int and
finds no R_c worth the name. A stand-in adds what the thesis's batteries showed (Table 5-2):
- PyBaMM's differential surface form (`"surface form": "differential"`): each electrode's
  charge-transfer overpotential charges its double layer, a Butler-Volmer resistance in parallel
  with a capacitance, so the kinetic drop now builds with time constant R_ct*C_dl. The fitted
  C_dl is an effective capacitance (tens of F/m^2, against about 0.2 for a bare double layer): it
  stands for the concentration polarisation inside the pores that LOQS (uniform electrolyte)
  does not resolve and that sets the tens-of-seconds branch a lead-acid cell shows;
- PyBaMM's "Contact resistance [Ohm]", added to LOQS's voltage by `leadacid` (LOQS accepts
  the option but leaves the drop out): a series resistance per cell, the grid, straps and terminals
  (and the electrolyte's ohmic drop LOQS leaves out): what the profile sees as R_int;
- the exchange-current densities of both electrodes times one factor (plate area, active mass
  and surface per Ah differ between a high-rate and a deep-cycle design): R_c;
- a shift of the positive electrode's open-circuit potential: the rest voltage at the
  characterisation's SOC (Table 5-2's V_OC).
Capacity is untouched: it stays the rating's Q (the plate count still scales Sulzer's cell).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hilmesh.configfile.check import number, only, table, text
from hilmesh.configfile.packaged import Shelf
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError

OPTIONS = {"surface form": "differential"}
KNOBS = ("R_contact", "j0_scale", "C_dl", "ocp_shift")
# Physical bounds of the knobs: a fit that needs more is not a battery (it is not written).
BOUNDS = {
    "R_contact": (0.0, 0.05),  # ohm per cell
    "j0_scale": (0.01, 100.0),  # of Sulzer's exchange-current densities
    "C_dl": (0.01, 1000.0),  # F/m^2, effective (see above)
    "ocp_shift": (-0.3, 0.3),  # V per cell
}
UNITS = {"R_contact": "ohm", "j0_scale": "", "C_dl": "F/m^2", "ocp_shift": "V"}
PACKAGE = "hilmesh.plants.standins"
STANDINS = Shelf("stand-in", PACKAGE)
FITTED = "-fitted"  # the suffix of a stand-in's characterised rating


@dataclass(frozen=True)
class StandIn:
    """The fitted knobs of one battery's stand-in (per cell), and how they were made."""

    rating: str
    R_contact: float
    j0_scale: float
    C_dl: float
    ocp_shift: float
    made_by: str = ""

    def __post_init__(self) -> None:
        for k in KNOBS:
            v = getattr(self, k)
            lo, hi = BOUNDS[k]
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"stand-in {self.rating}", f"{k} = {v!r} outside [{lo}, {hi}]")

    @classmethod
    def of(cls, rating: str, knobs: Mapping[str, float], made_by: str = "") -> StandIn:
        """From a map of the four knobs (KNOBS)."""
        k = {n: float(knobs[n]) for n in KNOBS}
        return cls(rating, k["R_contact"], k["j0_scale"], k["C_dl"], k["ocp_shift"], made_by)

    def knobs(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in KNOBS}

    def updates(self, params: Any) -> dict[str, Any]:
        """PyBaMM parameter values for Sulzer2019 `params` (read before they are replaced)."""
        j0_n = params["Negative electrode exchange-current density [A.m-2]"]
        j0_p = params["Positive electrode exchange-current density [A.m-2]"]
        u_p = params["Positive electrode open-circuit potential [V]"]
        k, du = self.j0_scale, self.ocp_shift

        def neg(c_e: Any, T: Any) -> Any:
            return k * j0_n(c_e, T)

        def pos(c_e: Any, T: Any) -> Any:
            return k * j0_p(c_e, T)

        def ocp(m: Any) -> Any:
            return u_p(m) + du

        return {
            "Contact resistance [Ohm]": self.R_contact,
            "Negative electrode exchange-current density [A.m-2]": neg,
            "Positive electrode exchange-current density [A.m-2]": pos,
            "Positive electrode open-circuit potential [V]": ocp,
            "Negative electrode double-layer capacity [F.m-2]": self.C_dl,
            "Positive electrode double-layer capacity [F.m-2]": self.C_dl,
        }


def shipped(name: str) -> StandIn | None:
    """The stand-in shipped for rating `name`, or None. `NAME-fitted` (the rating that
    characterising NAME's stand-in gives) stands for the same battery: a station scaling with it
    and building its plant from it gets the stand-in it was measured on."""
    base = name.removesuffix(FITTED)
    found = STANDINS.packaged(base)
    if found is None:
        return None
    where = found.where
    data = read_toml(found.source, "stand-in")
    knobs = table(data, "knobs", where, required=True)
    only(knobs, KNOBS, where, "knobs")
    values = {}
    for k in KNOBS:
        if k not in knobs:
            raise ConfigError(
                where, f"missing (a stand-in needs knobs {', '.join(KNOBS)})", f"knobs.{k}"
            )
        entry = table(knobs, k, where, at="knobs")
        values[k] = number(entry.get("value"), where, f"knobs.{k}.value")
    made = text(table(data, "standin", where).get("made_by", ""), where, "standin.made_by")
    return StandIn.of(base, values, made)
