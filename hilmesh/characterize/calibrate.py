"""Fit a stand-in (`plants.standin`) so that the thesis's characterisation of it gives the
battery's Table 5-2 values.

The target is not a voltage trace but the four numbers the characterisation returns: the plant
runs the FreedomCar profile at the thesis's divisor from SOC 0.5 (10 cycles of 0.1 s samples, the
station's window guard), `hilmesh characterize`'s fit (Eqs. 5.3-5.5, erratum 13, no extra terms)
reads V_OC, R_c, R_int and tau, and four knobs are solved for so that they equal the rating's. It
is a square system whose Jacobian is nearly triangular in the coordinates below (R_int follows the
series resistance, R_c the exchange current, tau the double layer times R_c, V_OC the potential
shift), so a quasi-Newton root finder (scipy's Broyden method started from that Jacobian) needs a
handful of characterisations, each tens of seconds. A calibration that does not converge, or
needs a knob outside its physical bounds, says so in one line with its residual and writes
nothing.

    python -m hilmesh.characterize.calibrate odyssey-pc680 [--write] [--maxiter 8]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import optimize

from hilmesh.characterize.fit import BatteryFit, fit_battery
from hilmesh.characterize.measure import ModelUnit, run_profile
from hilmesh.characterize.profile import FREEDOMCAR_50WH
from hilmesh.components import registry
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.plants.standin import BOUNDS, KNOBS, UNITS, StandIn
from hilmesh.similitude.load import envelope

SCALE = {"odyssey-pc680": 1 / 60, "deka-6tagm": 1 / 30}  # the thesis's divisors (Sec. 5.1.1)
PARAMS = ("V_OC", "R_c", "R_int", "tau")
SOC = 0.5  # the characterisation point (see the ratings' V_OC tables)
CYCLES = 10
TOLERANCE = 0.02  # the calibration's own convergence (each parameter, relative); the check is 15 %
HERE = Path(__file__).parent.parent / "plants" / "standins"
RATINGS = Path(__file__).parent.parent / "components" / "ratings"


def characterise(name: str, standin: StandIn | None, cycles: int = CYCLES) -> BatteryFit:
    """The thesis's characterisation of the pybamm plant of rating `name` (with `standin`)."""
    from hilmesh.plants.leadacid import LeadAcid

    rating = registry.rating(name)
    plant = LeadAcid(rating, "loqs", standin=standin)
    win = envelope(rating)
    run = run_profile(
        ModelUnit(plant, plant.initial(SOC=SOC)),
        FREEDOMCAR_50WH.scaled(SCALE.get(name, 1 / 30)),
        0.1,
        cycles,
        rest=5.0,
        window=win["V"],
        r_hint=rating.values["n_cells"] * rating.values["R_int"],
        current_window=win["I"],
    )
    return fit_battery(run.measurement)


def targets(name: str) -> dict[str, float]:
    """Table 5-2's battery values of rating `name` (its cell values times its cells)."""
    v = registry.rating(name).values
    n = v["n_cells"]
    return {"V_OC": v["V_OC"] * n, "R_c": v["R_c"] * n, "R_int": v["R_int"] * n, "tau": v["tau"]}


def errors(fit: BatteryFit, want: dict[str, float]) -> dict[str, float]:
    """Relative error of each characterised value against its target."""
    got = {"V_OC": fit.V_OC, "R_c": fit.R_c, "R_int": fit.R_int, "tau": fit.tau}
    return {p: (got[p] - want[p]) / want[p] for p in PARAMS}


def _to_x(knobs: dict[str, float], n: int) -> np.ndarray:
    return np.array(
        [
            math.log(max(knobs["R_contact"], 1e-9)),
            math.log(knobs["j0_scale"]),
            math.log(knobs["C_dl"]),
            knobs["ocp_shift"] * n,
        ]
    )


def _from_x(x: np.ndarray, n: int) -> dict[str, float]:
    return {
        "R_contact": math.exp(x[0]),
        "j0_scale": math.exp(x[1]),
        "C_dl": math.exp(x[2]),
        "ocp_shift": float(x[3]) / n,
    }


def _residual(fit: BatteryFit, want: dict[str, float]) -> np.ndarray:
    """In the coordinates of `_to_x` the Jacobian is close to the identity (see the module)."""
    return np.array(
        [
            math.log(max(fit.R_int, 1e-9) / want["R_int"]),
            -math.log(max(fit.R_c, 1e-9) / want["R_c"]),
            math.log(fit.tau / want["tau"]) - math.log(max(fit.R_c, 1e-9) / want["R_c"]),
            fit.V_OC - want["V_OC"],
        ]
    )


@dataclass(frozen=True)
class Calibration:
    standin: StandIn
    fit: BatteryFit
    errors: dict[str, float]
    evaluations: int

    @property
    def worst(self) -> float:
        return max(abs(e) for e in self.errors.values())


class CalibrationFailed(HilmeshError):
    """The fit did not converge or left the physical bounds; nothing is written."""


def first_guess(name: str) -> dict[str, float]:
    """Knobs from the targets alone: R_contact from R_int, the rest from a typical stand-in."""
    want = targets(name)
    n = registry.rating(name).values["n_cells"]
    return {"R_contact": 0.95 * want["R_int"] / n, "j0_scale": 0.6, "C_dl": 25.0, "ocp_shift": 0.06}


def calibrate(
    name: str, start: dict[str, float] | None = None, maxiter: int = 8, cycles: int = CYCLES
) -> Calibration:
    """Solve the four knobs of `name`'s stand-in (see the module); raises CalibrationFailed."""
    want = targets(name)
    n = int(registry.rating(name).values["n_cells"])
    seen: list[tuple[float, np.ndarray, BatteryFit, dict[str, float]]] = []

    def fun(x: np.ndarray) -> np.ndarray:
        knobs = _from_x(x, n)
        try:
            standin = StandIn.of(name, knobs)
        except ConfigError as exc:
            best = min(seen, key=lambda s: s[0])[2] if seen else None
            where = f"; best residual {_residual_text(best, want)}" if best else ""
            raise CalibrationFailed(
                f"{name}: the fit leaves the physical bounds ({exc}){where}"
            ) from None
        try:
            fit = characterise(name, standin, cycles)
        except HilmeshError as exc:  # the plant trips, the profile leaves the window
            raise CalibrationFailed(
                f"{name}: the characterisation failed at {knobs}: {exc}"
            ) from None
        r = _residual(fit, want)
        worst = max(abs(e) for e in errors(fit, want).values())
        seen.append((worst, x.copy(), fit, knobs))
        print(_line(name, knobs, fit, want), file=sys.stderr, flush=True)
        if worst < TOLERANCE:
            raise _Done
        return r

    x0 = _to_x(start or first_guess(name), n)
    try:
        with np.errstate(divide="ignore", invalid="ignore"):
            optimize.root(
                fun,
                x0,
                method="broyden1",
                options={"maxiter": maxiter, "jac_options": {"alpha": -1.0}, "ftol": 1e-3},
            )
    except _Done:
        pass
    except (FloatingPointError, ValueError, np.linalg.LinAlgError) as exc:
        raise CalibrationFailed(f"{name}: the root finder failed: {exc}") from None
    if not seen:
        raise CalibrationFailed(f"{name}: no characterisation ran")
    worst, _x, fit, knobs = min(seen, key=lambda s: s[0])
    if worst >= TOLERANCE:
        raise CalibrationFailed(
            f"{name}: not converged in {len(seen)} characterisations; "
            f"best residual {_residual_text(fit, want)}"
        )
    return Calibration(StandIn.of(name, knobs), fit, errors(fit, want), len(seen))


class _Done(Exception):
    """Raised from inside the root finder once every parameter is within TOLERANCE."""


def _residual_text(fit: BatteryFit, want: dict[str, float]) -> str:
    e = errors(fit, want)
    return ", ".join(f"{p} {100 * e[p]:+.1f} %" for p in PARAMS)


def _line(name: str, knobs: dict[str, float], fit: BatteryFit, want: dict[str, float]) -> str:
    k = ", ".join(f"{k} {v:.5g}" for k, v in knobs.items())
    return f"{name}: {k} -> {_residual_text(fit, want)}, r2 {fit.r2:.4f}"


def render(cal: Calibration, command: str) -> str:
    """The stand-in's TOML: knobs, targets, what the characterisation gave, how it was made."""
    s, fit = cal.standin, cal.fit
    want = targets(s.rating)
    lines = [
        f"# The PyBaMM stand-in for {s.rating}: Sulzer2019's LOQS cell scaled to its capacity",
        "# (hilmesh.plants.leadacid) with the knobs of hilmesh.plants.standin, fitted so that the",
        "# thesis's characterisation of it (FreedomCar 50 Wh profile, SOC 0.5, 10 cycles, Eqs.",
        "# 5.3-5.5) gives the rating's Table 5-2 values. Remade by the command below.",
        "[standin]",
        f'rating = "{s.rating}"',
        'model = "loqs"',
        'surface_form = "differential"',
        f'made_by = "{command}"',
        f"evaluations = {cal.evaluations}",
        "",
        "[knobs]",
    ]
    for k in KNOBS:
        lo, hi = BOUNDS[k]
        unit = f', unit = "{UNITS[k]}"' if UNITS[k] else ""
        lines.append(f"{k} = {{ value = {getattr(s, k)!r}{unit}, bounds = [{lo}, {hi}] }}")
    lines += ["", "# battery values: Table 5-2 and what characterising the stand-in gives"]
    got = {"V_OC": fit.V_OC, "R_c": fit.R_c, "R_int": fit.R_int, "tau": fit.tau}
    lines.append("[table_5_2]")
    lines += [f"{p} = {want[p]!r}" for p in PARAMS]
    lines += ["", "[characterised]"]
    lines += [f"{p} = {got[p]!r}" for p in PARAMS]
    lines.append(f"r2 = {fit.r2!r}")
    return "\n".join(lines) + "\n"


def rating_text(cal: Calibration, command: str) -> str:
    """The 1-RC rating the characterisation gives for the stand-in (`RATING-fitted`): what a
    station scaling with this battery uses, as the thesis's stations used Table 5-2."""
    from hilmesh.characterize.ratingfile import rating_toml

    like = registry.rating(cal.standin.rating)
    n = int(like.values["n_cells"])
    fit = cal.fit
    name = f"{like.name}-fitted"
    text, _ = rating_toml(
        registry.spec("battery"),
        like,
        name,
        fit.per_cell(n),
        f"hilmesh characterize (thesis Eqs. 5.3-5.5, erratum 13) of the fitted PyBaMM stand-in "
        f"for {like.name} (hilmesh/plants/standins/{like.name}.toml), FreedomCar 50 Wh profile, "
        f"SOC {SOC}, {CYCLES} cycles; Q, V_nom, cells, limits from {like.name}",
        f"the 1-RC reading of the stand-in for {like.name}: battery V_OC {fit.V_OC:.4f} V, "
        f"R_c {fit.R_c:.5g} ohm, R_int {fit.R_int:.5g} ohm, tau {fit.tau:.4g} s, r2 {fit.r2:.4f}",
        (
            f"{name}: what characterising the fitted stand-in for {like.name} gives (per cell;",
            "V_OC(SOC) is the like rating's shape through the fitted V_OC at SOC 0.5).",
            f"Remade by `{command}`.",
        ),
    )
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hilmesh.characterize.calibrate", description=__doc__
    )
    ap.add_argument("rating", choices=sorted(SCALE))
    ap.add_argument("--maxiter", type=int, default=8, help="root-finder iterations (default 8)")
    ap.add_argument("--cycles", type=int, default=CYCLES, help="FreedomCar cycles (default 10)")
    ap.add_argument(
        "--write",
        action="store_true",
        help="write the stand-in (plants/standins/RATING.toml) and its characterised rating "
        "(components/ratings/RATING-fitted.toml)",
    )
    ap.add_argument("--start", help="first knobs: R_contact,j0_scale,C_dl,ocp_shift (per cell)")
    args = ap.parse_args(argv)
    start = None
    from hilmesh.plants.standin import shipped

    old = shipped(args.rating)
    if old is not None:
        start = old.knobs()
    if args.start:
        start = dict(zip(KNOBS, (float(v) for v in args.start.split(",")), strict=True))
    try:
        cal = calibrate(args.rating, start, args.maxiter, args.cycles)
    except CalibrationFailed as exc:
        print(f"calibration failed, nothing written: {exc}", file=sys.stderr)
        return 1
    command = f"python -m hilmesh.characterize.calibrate {args.rating} --write"
    text = render(cal, command)
    rating = rating_text(cal, command)
    if args.write:
        (HERE / f"{args.rating}.toml").write_text(text)
        (RATINGS / f"{args.rating}-fitted.toml").write_text(rating)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
