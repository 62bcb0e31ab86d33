"""What one step of the electrochemical plant costs, beside the 1-RC plant and raw PyBaMM.

`python -m bench.plant [--n N] [--dt S] [--rating NAME]`

Rows, each N steps of dt under a current that alternates discharge and charge around a 1 C
pulse train (so the solver sees steps, as in a drive cycle), timed in alternating rounds so
load from other processes on the machine hits all rows alike:
- 1rc: the rating's BatteryModel.step (the plant the instrument had before);
- raw loqs / raw full: `solver.step(solution, model, dt, inputs=..., save=False)` on PyBaMM's
  LOQS / Full model with Sulzer2019 as shipped (the baseline: nothing of hilmesh on the path);
- plant loqs / plant full: LeadAcid.step (scaled set, state object, the start-of-step voltage);
- instrument loqs: one lockstep SCPI exchange on the simulated instrument, without the pty:
  `SINK:CURR`, `SIM:STEP`, `MEAS:VOLT?` through Instrument.handle.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

os.environ.setdefault("PYBAMM_DISABLE_TELEMETRY", "true")

import pybamm

from hilmesh.components import registry
from hilmesh.emulators.instrument import Instrument, plant_for
from hilmesh.plants import plant_model
from hilmesh.stations.links.scpi_profile import load_profile


def currents(n: int, amps: float) -> list[float]:
    """A pulse train: 1 C discharge, rest, 0.5 C charge, rest, 2 s each at 0.05 s."""
    pattern = [amps] * 40 + [0.0] * 40 + [-0.5 * amps] * 40 + [0.0] * 40
    return [pattern[k % len(pattern)] for k in range(n)]


def rc_row(rating: str, dt: float, amps: list[float]) -> Callable[[], None]:
    model = registry.model(registry.rating(rating))
    state = model.initial(SOC=0.5)

    def run() -> None:
        nonlocal state
        for i in amps:
            state, _ = model.step(state, {"I": i}, dt)

    return run


def raw_row(form: str, dt: float, amps: list[float]) -> Callable[[], None]:
    cls = {"loqs": pybamm.lead_acid.LOQS, "full": pybamm.lead_acid.Full}[form]
    params = pybamm.ParameterValues("Sulzer2019")
    params["Current function [A]"] = "[input]"
    sim = pybamm.Simulation(cls(), parameter_values=params)
    sim.build()
    model, solver = sim.built_model, sim.solver
    solution = solver.step(None, model, dt, inputs={"Current function [A]": 0.0}, save=False)
    scale = 17.0 / 13.6  # the same C-rates on Sulzer's 17 Ah cell

    def run() -> None:
        nonlocal solution
        for i in amps:
            solution = solver.step(
                solution, model, dt, inputs={"Current function [A]": i * scale}, save=False
            )

    return run


def plant_row(rating: str, form: str, dt: float, amps: list[float]) -> Callable[[], None]:
    model = plant_model(registry.rating(rating), "pybamm", form)
    state = model.initial(SOC=0.5)

    def run() -> None:
        nonlocal state
        for i in amps:
            state, _ = model.step(state, {"I": i}, dt)

    return run


def instrument_row(rating: str, dt: float, amps: list[float]) -> Callable[[], None]:
    model = plant_model(registry.rating(rating), "pybamm", "loqs")
    profile = load_profile("generic")
    inst = Instrument(plant_for(model, SOC=0.5), profile.emulation, clock="command")
    for line in ("SOUR:VOLT 6", "SOUR:CURR 0", "SINK:CURR 0", "OUTP ON"):
        inst.handle(line)

    def run() -> None:
        for i in amps:
            inst.handle(f"SIM:STEP {dt};:SINK:CURR {max(i, 0.0)};:SOUR:CURR {max(-i, 0.0)}")
            inst.handle("MEAS:VOLT?")
        if inst.errors or inst.trips:
            raise SystemExit(f"instrument row: errors {list(inst.errors)}, trips {inst.trips}")

    return run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.plant", description=__doc__)
    parser.add_argument("--n", type=int, default=2000, help="steps per round (default 2000)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (default 3)")
    parser.add_argument("--dt", type=float, default=0.05, help="step, s (default 0.05)")
    parser.add_argument("--rating", default="odyssey-pc680")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    q = registry.rating(args.rating).values["Q"] / 3600.0
    amps = currents(args.n, q)
    rows = {
        "1rc": rc_row(args.rating, args.dt, amps),
        "raw loqs": raw_row("loqs", args.dt, amps),
        "plant loqs": plant_row(args.rating, "loqs", args.dt, amps),
        "instrument loqs": instrument_row(args.rating, args.dt, amps),
        "raw full": raw_row("full", args.dt, amps[: args.n // 10]),
        "plant full": plant_row(args.rating, "full", args.dt, amps[: args.n // 10]),
    }
    per_step: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(args.rounds):
        for name, run in rows.items():
            n = args.n // 10 if "full" in name else args.n
            t0 = time.perf_counter()
            run()
            per_step[name].append((time.perf_counter() - t0) / n * 1e6)
    result = {name: statistics.median(v) for name, v in per_step.items()}
    if args.json:
        print(json.dumps({"us_per_step": result, "dt": args.dt, "n": args.n}))
        return 0
    base = {"loqs": result["raw loqs"], "full": result["raw full"]}
    print(f"one {args.dt:g} s step, median of {args.rounds} rounds ({args.rating}, us per step)")
    for name, us in result.items():
        form = "full" if "full" in name else "loqs"
        ratio = "" if name.startswith("raw") else f"  {us / base[form]:6.2f} x raw {form}"
        print(
            f"{name:<16}{us:>10.1f}{ratio}   real-time margin at {args.dt:g} s: "
            f"{args.dt * 1e6 / us:7.0f} x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
