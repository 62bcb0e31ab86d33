"""The model-form floor: what no pi-group can predict, read from the characterisation's residual.

A rating is a 1-RC reading of its battery (thesis Eqs. 5.3-5.5): its r^2 says how much of the
battery's voltage the form follows on the characterisation profile, and the rest,

    residual RMS = std(V_fit) * sqrt((1 - r^2) / r^2)    (SST = SS_fit + SSE, r^2 = SS_fit/SST)

is what the battery does that its rating cannot. std(V_fit) is the rating's own model run on
that profile (the FreedomCar 50 Wh profile at the battery's divisor, from SOC 0.5), so a
rating with only a printed r^2 (Table 5-2) has a floor too. The floor is carried through the
cycle's current in proportion to its RMS (a residual per ampere, the first-order account: the
form's misfit follows the current that excites it) and rescaled to the prototype with the
output gain, so a hardware run's error is expected near sqrt(pi-mismatch^2 + floor^2), the two
being independent.

Where r^2 comes from: `characterisations.toml` beside this module for the printed ratings and
the packaged `-loqs` readings; the fitted stand-ins' own files (`plants/standins/`) for
`NAME-fitted`. A rating with none has no floor (None), and the report says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from importlib import resources

import numpy as np

from hilmesh.configfile.check import number
from hilmesh.configfile.check import table as check_table
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError
from hilmesh.similitude.spec import Rating

DATA = "characterisations.toml"
SOC = 0.5  # the characterisation point of the shipped batteries
DT = 0.1  # s, the characterisation's sampling
CYCLES = 3  # enough for the fitted part's spread; the floor is a ratio of RMS values


@dataclass(frozen=True)
class Characterisation:
    """How a rating was measured: its r^2 on the FreedomCar profile at `scale` of pack level."""

    rating: str
    r2: float
    scale: float
    source: str


@dataclass(frozen=True)
class Floor:
    """The model-form floor of one run: the residual per ampere times the cycle's current."""

    characterisation: Characterisation
    residual_v: float  # residual RMS on the characterisation profile (hardware volts)
    current_char_a: float  # RMS current of the characterisation profile (hardware amps)
    current_run_a: float  # RMS hardware current of the run
    gain_v: float  # the output rescale, hardware -> prototype volts

    @property
    def rms(self) -> float:
        """The floor in prototype volts."""
        if self.current_char_a <= 0:
            return 0.0
        return self.residual_v / self.current_char_a * self.current_run_a * self.gain_v

    def to_dict(self) -> dict[str, float | str]:
        c = self.characterisation
        return {
            "rms_v": self.rms,
            "r2": c.r2,
            "source": c.source,
            "profile_scale": c.scale,
            "residual_v": self.residual_v,
            "current_char_a": self.current_char_a,
            "current_run_a": self.current_run_a,
            "gain_v": self.gain_v,
        }


def characterisation(rating: Rating) -> Characterisation | None:
    """The recorded characterisation of `rating` (by name), or None."""
    if rating.component != "battery":
        return None
    table = read_toml(resources.files("hilmesh.characterize").joinpath(DATA), "characterisations")
    entry = table.get(rating.name)
    if entry is not None:
        return _entry(rating.name, entry)
    if rating.name.endswith("-fitted"):
        from hilmesh.plants.standin import STANDINS

        base = rating.name.removesuffix("-fitted")
        found = STANDINS.packaged(base)
        if found is not None:
            fitted = check_table(read_toml(found.source, "stand-in"), "characterised", found.where)
            r2 = number(fitted.get("r2"), found.where, "characterised.r2", 0, 1, open_lo=True)
            scale = float(Fraction(str(table.get(base, {}).get("scale", "1/30"))))
            return Characterisation(rating.name, r2, scale, f"plants/standins/{base}.toml")
    return None


def _entry(name: str, entry: object) -> Characterisation:
    values = check_table({name: entry}, name, DATA)
    r2 = number(values.get("r2"), DATA, f"{name}.r2", 0, 1, open_lo=True)
    try:
        scale = float(Fraction(str(values["scale"])))
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
        raise ConfigError(DATA, f'needs a scale such as "1/30" ({exc})', f"{name}.scale") from None
    if not scale > 0:
        raise ConfigError(DATA, f"must be > 0, got {scale:g}", f"{name}.scale")
    return Characterisation(name, r2, scale, str(values.get("source", "")))


def residual(rating: Rating, c: Characterisation) -> tuple[float, float]:
    """(residual RMS V, RMS current A) of the rating's 1-RC model on its characterisation."""
    from hilmesh.characterize.measure import ModelUnit, run_profile
    from hilmesh.characterize.profile import FREEDOMCAR_50WH
    from hilmesh.components import registry

    model = registry.model(rating)
    run = run_profile(
        ModelUnit(model, model.initial(SOC=SOC)),
        FREEDOMCAR_50WH.scaled(c.scale),
        DT,
        CYCLES,
        auto_scale=False,
    )
    m = run.measurement
    fitted = float(np.std(m.V))
    return fitted * math.sqrt((1.0 - c.r2) / c.r2), float(np.sqrt(np.mean(m.I * m.I)))


def form_floor(hardware: Rating, current_h: np.ndarray, gain_v: float) -> Floor | None:
    """The floor of a run whose hardware carries `current_h` (A), rescaled by `gain_v`."""
    c = characterisation(hardware)
    if c is None:
        return None
    res, i_char = residual(hardware, c)
    i_run = float(np.sqrt(np.mean(np.square(current_h)))) if len(current_h) else 0.0
    return Floor(c, res, i_char, i_run, abs(gain_v))
