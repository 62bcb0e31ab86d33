"""A prediction set up from names, as a user gives them: ratings, vehicle, cycle, initial state.

Each kind has the thesis's vehicle and cycle as its default (motor: Prius on US06, Sec. 2.3;
battery: Insight on US06, Sec. 3.2; engine: the series hybrid on UDDS, Sec. 4.3; ultracapacitor
and fuel cell: their vehicles on UDDS). A battery starts where the thesis's chapter-5 runs
started when the prototype is its 30-Deka pack (pack OCV 372.5 V Insight, 374 V EV1, Sec. 5.2),
else at the vehicle's initial SOC; an ultracapacitor at the vehicle's initial charge fraction.
Every refusal names the option that resolves it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from hilmesh.characterize.simulate import Loop, Setup, a, repeated, sized_part
from hilmesh.characterize.window import Trip
from hilmesh.components import registry
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.similitude.spec import Rating
from hilmesh.similitude.units import UnitError, to_si
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.params import VehicleParams
from hilmesh.vehicle.presets import load_vehicle

DEFAULTS: dict[str, tuple[str, str]] = {
    "battery": ("insight", "us06"),
    "ultracap": ("insight-uc", "udds"),
    "motor": ("prius", "us06"),
    "engine": ("series", "udds"),
    "fuelcell": ("fcev", "udds"),
}
# Thesis Sec. 5.2: the pack OCV its runs started from, for its 30-Deka prototype.
THESIS_OCV = {("deka-6tagm-pack30", "insight"): 372.5, ("deka-6tagm-pack30", "ev1"): 374.0}


@dataclass(frozen=True)
class Request:
    """What a user asks for; None: the kind's default."""

    prototype: str
    hardware: str
    vehicle: str | None = None
    cycle: str | None = None
    dt: float = 0.05
    duration: float | None = None
    repeat: int = 1
    soc: float | None = None
    ocv: float | None = None
    initial: Mapping[str, float] = field(default_factory=dict)
    time_scaling: bool = False
    loop: Loop = "prototype"
    window: bool = True
    limits: Mapping[str, str] = field(default_factory=dict)  # signal -> "lo, hi" with units


@dataclass(frozen=True)
class Prepared:
    prototype: Rating
    hardware: Rating
    setup: Setup
    initial_ocv: float | None


def pair(prototype: str, hardware: str) -> tuple[Rating, Rating]:
    """The two ratings, of one kind (a different kind is refused with the ratings it could be)."""
    p = registry.rating(prototype)
    h = registry.rating(hardware)
    if h.component != p.component:
        same = ", ".join(registry.ratings(p.component))
        raise ConfigError(
            hardware,
            f"is {a(h.component).split()[0]} {h.component!r} rating, expected "
            f"{a(p.component).split()[0]} {p.component!r} one like the prototype {p.name}: "
            f"give {a(p.component)} HARDWARE ({same})",
        )
    return p, h


def prepare(r: Request) -> Prepared:
    """Ratings, vehicle sized from the prototype, cycle and initial state, all checked."""
    if not (math.isfinite(r.dt) and r.dt > 0):
        raise ConfigError("--dt", f"must be a positive number of seconds, got {r.dt}")
    if r.repeat < 1:
        raise ConfigError("--repeat", f"must be >= 1, got {r.repeat}")
    if r.duration is not None and not (math.isfinite(r.duration) and r.duration > 0):
        raise ConfigError("--duration", f"must be a positive number of seconds, got {r.duration}")
    proto, hw = pair(r.prototype, r.hardware)
    kind = proto.component
    vehicle_name, cycle_name = DEFAULTS[kind]
    vehicle = load_vehicle(r.vehicle or vehicle_name)
    cycle = repeated(load_cycle(r.cycle or cycle_name), r.repeat)
    initial, ocv = _initial(r, proto, vehicle)
    _check_initial(proto, initial)
    params = sized_part(vehicle, proto, initial)
    setup = Setup(
        params,
        cycle,
        r.dt,
        initial,
        duration=r.duration,
        time_scaling=r.time_scaling,
        loop=r.loop,
        window=r.window,
        limits=parse_limits(kind, r.limits) or None,
    )
    return Prepared(proto, hw, setup, ocv)


def _initial(
    r: Request, proto: Rating, vehicle: VehicleParams
) -> tuple[dict[str, float], float | None]:
    """The prototype's initial state and the pack OCV it stands for (None if not given so)."""
    kind = proto.component
    initial = dict(r.initial)
    if (r.soc is not None or r.ocv is not None) and kind != "battery":
        raise ConfigError(
            "--soc/--ocv",
            f"set a battery's start; {a(kind)}'s state is set with --initial NAME=VALUE "
            f"(states: {', '.join(_states(proto)) or 'none'})",
        )
    if (r.soc is not None or r.ocv is not None) and "SOC" in initial:
        raise ConfigError("--initial SOC", "give the start once: --soc, --ocv or --initial")
    if kind == "battery" and "SOC" not in initial:
        if r.soc is not None:
            if not 0.0 <= r.soc <= 1.0:
                raise ConfigError("--soc", f"must be within [0, 1], got {r.soc}")
            initial["SOC"] = r.soc
            return initial, None
        ocv = r.ocv if r.ocv is not None else THESIS_OCV.get((proto.name, vehicle.name))
        if ocv is not None:
            initial["SOC"] = soc_at_ocv(proto, ocv)
            return initial, ocv
        initial["SOC"] = vehicle.storage.soc_initial
    if kind == "ultracap" and "V_OC" not in initial:
        initial["V_OC"] = vehicle.storage.soc_initial * proto.values["V_max"]
    return initial, None


def _states(rating: Rating) -> tuple[str, ...]:
    return registry.spec(rating.component).names("state")


def _check_initial(proto: Rating, initial: Mapping[str, float]) -> None:
    """The start must be a state of the kind, within its range (checked here, not mid-run)."""
    states = _states(proto)
    unknown = sorted(set(initial) - set(states))
    if unknown:
        raise ConfigError(
            f"--initial {', '.join(unknown)}",
            f"not a state of {a(proto.component)} (states: {', '.join(states) or 'none'})",
        )
    try:
        registry.model(proto).initial(**dict(initial))
    except ConfigError as exc:
        raise ConfigError("--initial", f"{exc}; states: {', '.join(_states(proto))}") from None


def soc_at_ocv(rating: Rating, pack_ocv: float) -> float:
    """The SOC at which the rating's rest voltage equals `pack_ocv` (bisection on the model)."""
    model = registry.model(rating)

    def rest(soc: float) -> float:
        return float(model.step(model.initial(SOC=soc), {"I": 0.0}, 0.0)[1]["V"])

    lo, hi = 0.0, 1.0
    if not rest(lo) <= pack_ocv <= rest(hi):
        raise ConfigError(
            "--ocv",
            f"pack OCV {pack_ocv:g} V is outside {rating.name}'s range "
            f"[{rest(lo):.1f}, {rest(hi):.1f}] V: give --ocv within it, or --soc",
        )
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rest(mid) < pack_ocv else (lo, mid)
    return 0.5 * (lo + hi)


def parse_limits(kind: str, limits: Mapping[str, str]) -> dict[str, tuple[float, float]]:
    """`{"Omega": "-5000 rpm, 5000 rpm"}` as SI windows, each checked against its signal."""
    spec = registry.spec(kind)
    signals = (*spec.inputs, *spec.outputs)
    out: dict[str, tuple[float, float]] = {}
    for sig, text in limits.items():
        at = f"--limit {sig}"
        if sig not in signals:
            raise ConfigError(at, f"not a signal of {a(kind)} (signals: {', '.join(signals)})")
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 2:
            raise ConfigError(at, f"give LO,HI with units, e.g. {sig}=-1,1; got {text!r}")
        unit = spec.variable(sig).unit
        try:
            lo, hi = (to_si(p, unit) for p in parts)
        except UnitError as exc:
            raise ConfigError(at, str(exc)) from None
        if not lo < hi:
            raise ConfigError(at, f"low {parts[0]} must be below high {parts[1]}")
        out[sig] = (lo, hi)
    return out


def check_followed(trip: Trip | None, kind: str) -> None:
    """Refuse a run whose hardware output leaves its window (the mesh would stop there)."""
    if trip is None:
        return
    unit = registry.spec(kind).variable(trip.signal).unit
    up_to = max(math.floor(trip.t), 1)
    raise HilmeshError(
        f"the hardware's {trip.signal} = {trip.value:.5g} {unit} leaves its window "
        f"[{trip.lo:.5g}, {trip.hi:.5g}] {unit} at t = {trip.t:.1f} s, where a mesh run falls "
        f"back to the model: predict up to there with --duration {up_to:g}, give the window "
        f"the station allows with --limit '{trip.signal}=LO,HI', or ignore it with --no-window"
    )
