"""What a Binding counts, remembers and answers: plain values, no behaviour."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hilmesh.mesh.codec import Message
from hilmesh.similitude.spec import Rating

Window = tuple[float, float]


@dataclass
class Counters:
    """Per-binding counts reported by `hilmesh ctl status` and the run summary."""

    steps: int = 0
    commands: int = 0
    measurements: int = 0
    clamped: int = 0  # commands held at the station's limits
    clamped_out: int = 0  # outputs held at the prototype's envelope
    unmatched_meas: int = 0  # measurements of no pending step (after its answer, stray)
    malformed: int = 0
    refused: int = 0
    transfers: int = 0
    faults: int = 0
    hardware_steps: int = 0  # steps answered by the hardware
    model_steps: int = 0  # steps answered by the shadow model
    lost_meas: int = 0  # measurements of predicted steps that never came (a lossy link)


@dataclass(slots=True)
class Pending:
    """A step whose command went out and whose measurement has not come back yet."""

    k: int
    t: float
    model_out: dict[str, float]
    sent: float  # wall time (s, monotonic) the command went out
    inputs: Mapping[str, float]  # the prototype-domain inputs of the step
    rest: bool = False  # the pre-conditioning command of the on-line sequence
    answered: bool = False  # a prediction answered the step already (delay compensation)


@dataclass(frozen=True)
class Hardware:
    """What the station told us about its unit: rating, envelope, driver."""

    station: str
    rating: Rating
    limits: Mapping[str, Window]
    driver: str = ""

    @classmethod
    def from_info(cls, station: str, info: Mapping[str, Any], component: str) -> Hardware:
        """Parse a station's `info` answer; ValueError (one line) if it is unusable or holds
        another kind of component than the binding's."""
        try:
            r = info["rating"]
            rating = Rating(
                component=r["component"],
                name=r["name"],
                source=r.get("source", ""),
                values=dict(r["values"]),
            )
            limits = {n: (float(lo), float(hi)) for n, (lo, hi) in info["limits"].items()}
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"station {station!r} sent an unusable info ({exc})") from None
        if rating.component != component:
            raise ValueError(f"station {station!r} holds a {rating.component}, not a {component}")
        return cls(station, rating, limits, str(info.get("driver", "")))


Output = Message
"""Prototype-domain outputs of step k for the vehicle, and which source made them: the step
message itself, as it goes out on `sim/<b>/out`."""


@dataclass(slots=True)
class Result:
    """What the node must do after an input or a measurement.

    `command` goes to the station (hardware domain, time `t_hw`); `model_out` is the shadow's
    output of the step (published as the reference); `outputs` answer steps of the vehicle;
    `refused` says why an input was not taken; `fault` is a fault latched just now; `online`
    marks the measurement that completed the on-line sequence; `aligned` what its re-alignment
    of the shadow changed (old and new state, the rest measurement, why); `events` are (kind,
    detail) for the operator (delay compensation falling back, recovering).
    """

    command: dict[str, float] | None = None
    t_hw: float = 0.0
    model_out: dict[str, float] | None = None
    outputs: list[Output] = field(default_factory=list)
    refused: str | None = None
    fault: str | None = None
    online: bool = False
    aligned: dict[str, Any] | None = None
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
