"""`hilmesh similarity PROTOTYPE HARDWARE` or `hilmesh similarity RIG [BINDING]`: the HIL error
the pi-groups predict, and its causes.

Any component kind. Simulates the vehicle on its cycle with the prototype in the loop and the
hardware's model on the scaled inputs (held inside the hardware's window), rescales the hardware's
outputs, and reports each output's error in prototype units (bias, bias-removed RMS, max, drift),
then what each cause produces alone: each characteristic group, and the window's clipping on its
own line. Defaults follow the thesis: a battery on the Insight on US06, a motor on the Prius on
US06, an engine on the series hybrid on UDDS (see `hilmesh validate` for its cases). Given a rig
file, the run is the rig's: its step, vehicle, cycle, start and duration, the binding's prototype
and initial state, its station's hardware rating and limits (an option given still wins).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.characterize.predict import Prediction
    from hilmesh.characterize.runs import Prepared, Request
    from hilmesh.cli.rigargs import RigBinding
    from hilmesh.vehicle.cycles import Cycle

DEFAULT_DT = 0.05

# The loops a run may trace (hilmesh.characterize.simulate.LOOPS; spelled here so that
# `hilmesh --help` does not import the simulation and pint).
LOOPS: tuple[str, ...] = ("prototype", "hardware")
FORMS: tuple[str, ...] = ("run", "r2", "none")  # hilmesh.characterize.predict.FORMS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "similarity",
        help="predict the HIL error of a hardware unit from its pi-groups, and which cause "
        "(a group, or the hardware's window) is to blame",
        description="Simulate the prototype and the scaled hardware model on a vehicle's cycle; "
        "report each output's error (prototype units) and each cause's part. Given a rig file, "
        "simulate the rig's run: its step, vehicle, cycle, start, duration, the binding's "
        "prototype and initial state, its station's hardware rating and limits.",
        epilog="examples:\n"
        "  hilmesh similarity deploy/rigs/motor.toml            # the rig's only binding\n"
        "  hilmesh similarity deploy/rigs/fuelcell.toml fuelcell --no-pairs\n"
        "  hilmesh similarity prius-pm-30kw induction-35kw --dt 0.01 --duration 20",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "prototype", metavar="PROTOTYPE|RIG", help="rating name or TOML path; or a rig file"
    )
    p.add_argument(
        "hardware",
        metavar="HARDWARE|BINDING",
        nargs="?",
        help="rating name or TOML path (same kind); after a rig, its binding (may be left out "
        "when only one binding has a station)",
    )
    p.add_argument("--cycle", help="drive cycle (default: the rig's, else the kind's thesis cycle)")
    p.add_argument(
        "--vehicle", help="vehicle preset or TOML (default: the rig's, else the kind's thesis one)"
    )
    p.add_argument(
        "--dt", type=float, metavar="S", help=f"step (default: the rig's, else {DEFAULT_DT} s)"
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="simulate only the first S s (default: the rig's duration, else the whole cycle)",
    )
    p.add_argument("--repeat", type=int, default=1, metavar="N", help="drive the cycle N times")
    _add_model(p)
    p.add_argument("--no-sensitivity", action="store_true", help="the total error only")
    p.add_argument("--no-pairs", action="store_true", help="no pairwise runs")
    p.add_argument("--csv", metavar="FILE", help="write the trace (t, inputs, X_P, X_H, error)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _add_model(p: argparse.ArgumentParser) -> None:
    """What the prediction asks: its error budget, the start, the loop, the window, the form."""
    p.add_argument(
        "--target",
        type=float,
        default=0.1,
        metavar="PCT",
        help="error budget per group, %% of the reference (a storage unit's initial voltage, "
        "else the output's scale), for the allowed H/P (0.1)",
    )
    start = p.add_mutually_exclusive_group()
    start.add_argument("--ocv", type=float, metavar="V", help="battery: initial pack OCV")
    start.add_argument("--soc", type=float, metavar="X", help="battery: initial state of charge")
    p.add_argument(
        "--initial",
        action="append",
        default=[],
        metavar="STATE=X",
        help="an initial state of the prototype (SI), e.g. V_OC=2.2 or T=0.5 (repeatable)",
    )
    p.add_argument(
        "--time-scaling", action="store_true", help="map time by tau_H/tau_P (default real time)"
    )
    p.add_argument(
        "--loop",
        choices=LOOPS,
        default="prototype",
        help="close the vehicle's loop on the prototype (default) or on the hardware (as the mesh)",
    )
    p.add_argument(
        "--no-window",
        action="store_true",
        help="ignore the hardware's limits (the thesis's simulations had none)",
    )
    p.add_argument(
        "--limit",
        action="append",
        default=[],
        metavar="SIG=LO,HI",
        help="the hardware's window of one signal, with units (as a rig's limits), e.g. "
        "'Omega=-5000 rpm,5000 rpm' (repeatable; over a rig's station limits)",
    )
    p.add_argument(
        "--form",
        choices=FORMS,
        default="run",
        help="the model form's part (batteries): run, the hardware's plant (the stand-in that "
        "ships for a NAME-fitted rating) driven by this run's scaled current against its rating "
        "(the r^2 reading where no plant ships; default); r2, the characterisation's residual "
        "carried in proportion to the current; none",
    )


def _pairs(items: list[str], option: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or not name.strip() or not value.strip():
            raise ConfigError(option, f"give NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def _initial(items: list[str]) -> dict[str, float]:
    out = {}
    for name, text in _pairs(items, "--initial").items():
        try:
            out[name] = float(text)
        except ValueError:
            raise ConfigError(f"--initial {name}", f"must be a number (SI), got {text!r}") from None
        if not math.isfinite(out[name]):
            raise ConfigError(f"--initial {name}", f"must be finite, got {text!r}")
    return out


def run(args: argparse.Namespace) -> int:
    from hilmesh.characterize.predict import predict
    from hilmesh.characterize.report import text_report
    from hilmesh.characterize.runs import check_followed, prepare
    from hilmesh.cli.rigargs import is_rig_file, rig_binding
    from hilmesh.cli.similarity_shape import shape_line, shape_part

    if not (math.isfinite(args.target) and args.target > 0):
        raise ConfigError("--target", f"must be a positive percentage, got {args.target}")
    rb = rig_binding(args.prototype, args.hardware) if is_rig_file(args.prototype) else None
    if rb is None and args.hardware is None:
        raise ConfigError("HARDWARE", "give PROTOTYPE HARDWARE (two ratings) or RIG [BINDING]")
    prep = prepare(_request(args, rb))
    if rb is not None:
        prep = _as_in_rig(prep, rb)
    _check_coverage(prep)
    pred = predict(
        prep.setup,
        prep.prototype,
        prep.hardware,
        sensitivity=not args.no_sensitivity,
        pairs=not (args.no_pairs or args.no_sensitivity),
        target_pct=args.target,
        form=args.form,
    )
    check_followed(pred.trip, pred.component)
    shape = shape_part(prep, pred) if not args.no_sensitivity else None
    if args.csv:
        _write_trace(args.csv, pred)
    out = pred.to_dict()
    if shape is not None:
        out["shape"] = shape
    if prep.initial_ocv is not None:
        out["initial_ocv_v"] = prep.initial_ocv
    if rb is not None:
        out["rig"] = _rig_summary(rb, prep)
    if args.json:
        print(json.dumps(out))
    else:
        if rb is not None:
            print(_rig_line(out["rig"]))
        print(text_report(out, abs(pred.error.initial) if pred.storage else None))
        if shape is not None:
            print(shape_line(shape))
    return 0


def _check_coverage(prep: Prepared) -> None:
    """Refuse, before the run, a hardware whose map does not cover what the scaling asks."""
    from hilmesh.characterize.window import windows
    from hilmesh.components import registry
    from hilmesh.similitude.coverage import check_coverage
    from hilmesh.similitude.law import ScalingLaw

    s = prep.setup
    spec = registry.spec(prep.prototype.component)
    law = ScalingLaw(spec, prep.prototype, prep.hardware, time_scaling=s.time_scaling)
    check_coverage(law, windows(prep.hardware, spec, s.limits) if s.window else None)


def _request(args: argparse.Namespace, rb: RigBinding | None) -> Request:
    """What to simulate: the options, over the rig's run when there is one."""
    from hilmesh.characterize.runs import Request

    initial = _initial(args.initial)
    common: dict[str, Any] = dict(
        repeat=args.repeat,
        soc=args.soc,
        ocv=args.ocv,
        loop=args.loop,
        window=not args.no_window,
        limits=_pairs(args.limit, "--limit"),
    )
    if rb is None:
        return Request(
            args.prototype,
            args.hardware,
            vehicle=args.vehicle,
            cycle=args.cycle,
            dt=args.dt if args.dt is not None else DEFAULT_DT,
            duration=args.duration,
            initial=initial,
            time_scaling=args.time_scaling,
            **common,
        )
    rig = rb.rig
    start = _rig_initial(rb)
    if args.soc is not None or args.ocv is not None:
        start.pop("SOC", None)  # the option's start in place of the rig's
    return Request(
        rb.binding.prototype,
        rb.hardware,
        vehicle=args.vehicle or rig.vehicle,
        cycle=args.cycle or rig.cycle,
        dt=args.dt if args.dt is not None else rig.step,
        duration=args.duration if args.duration is not None else rig.duration,
        initial={**start, **initial},
        time_scaling=args.time_scaling or rig.time_scaling,
        **common,
    )


def _rig_initial(rb: RigBinding) -> dict[str, float]:
    """The prototype's state at the rig's start: the binding's `initial`, the model's default
    for the rest (as the coordinator's shadow and the sim host start)."""
    from hilmesh.components import registry

    rating = registry.rating(rb.binding.prototype, rb.binding.component)
    state = registry.model(rating).initial(**dict(rb.binding.initial))
    names = registry.spec(rb.binding.component).names("state")
    return {n: float(getattr(state, n)) for n in names if hasattr(state, n)}


def _as_in_rig(prep: Prepared, rb: RigBinding) -> Prepared:
    """The rig's start into its cycle and its station's limits (a --limit over them)."""
    setup = prep.setup
    limits = {**dict(rb.station.limits), **dict(setup.limits or {})}
    cycle = segment(setup.cycle, rb.rig.start, setup.dt)
    setup = dataclasses.replace(setup, cycle=cycle, limits=limits or None)
    return dataclasses.replace(prep, setup=setup)


def segment(cycle: Cycle, start: float, dt: float) -> Cycle:
    """The cycle from `start` (s, rounded to a whole step, as the sim host starts a rig there)
    on, its time starting at 0."""
    import numpy as np

    from hilmesh.vehicle.cycles import Cycle

    if start <= 0:
        return cycle
    t0 = float(cycle.t[0]) + round(start / dt) * dt
    if t0 >= float(cycle.t[-1]):
        raise ConfigError(
            "rig.start", f"{start:g} s is past the end of cycle {cycle.name} ({cycle.duration:g} s)"
        )
    keep = cycle.t > t0
    t = np.concatenate([[t0], cycle.t[keep]]) - t0
    speed = np.concatenate([[np.interp(t0, cycle.t, cycle.speed)], cycle.speed[keep]])
    grade = np.concatenate([[np.interp(t0, cycle.t, cycle.grade)], cycle.grade[keep]])
    return Cycle(f"{cycle.name} from {start:g} s", t, speed, grade)


def _rig_summary(rb: RigBinding, prep: Prepared) -> dict[str, Any]:
    s = prep.setup
    return {
        "path": rb.rig.path,
        "name": rb.rig.name,
        "binding": rb.binding.name,
        "station": rb.station.name,
        "prototype": prep.prototype.name,
        "hardware": prep.hardware.name,
        "vehicle": s.params.name,
        "cycle": s.cycle.name,
        "start_s": rb.rig.start,
        "duration_s": s.duration,
        "step_s": s.dt,
        "time_scaling": s.time_scaling,
        "limits": {k: list(v) for k, v in (s.limits or {}).items()},
        "initial": dict(s.initial),
    }


def _rig_line(r: dict[str, Any]) -> str:
    """What was taken from the rig, in one paragraph."""
    run = f"{r['duration_s']:g} s" if r["duration_s"] is not None else "to its end"
    limits = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in r["limits"].items()) or "none"
    initial = ", ".join(f"{k}={v:g}" for k, v in r["initial"].items()) or "none"
    return (
        f"from rig {r['name']} ({r['path']}), binding {r['binding']} on station "
        f"{r['station']}: prototype {r['prototype']}, hardware {r['hardware']}; vehicle "
        f"{r['vehicle']}, cycle {r['cycle']} for {run}, step {r['step_s']:g} s"
        f"{', time scaled' if r['time_scaling'] else ''}; station limits (SI) {limits}; "
        f"initial state {initial}\n"
    )


def _write_trace(path: str, pred: Prediction) -> None:
    tr = pred.trace
    columns: list[tuple[str, Any]] = [("t", tr.t)]
    columns += [(f"{s}_P", tr.inputs[s]) for s in tr.inputs]
    for s in tr.prototype:
        columns += [(f"{s}_P", tr.prototype[s]), (f"{s}_H_rescaled", tr.hardware[s])]
        columns.append((f"{s}_error", tr.errors(s)))
    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow([name for name, _ in columns])
            for row in zip(*(col for _, col in columns), strict=True):
                w.writerow([f"{x:.9g}" for x in row])
    except OSError as exc:
        raise ConfigError(path, f"cannot write: {exc.strerror or exc}") from None
