"""What the simulation host's run is made of, without the mesh: run statistics, its outages,
the local models it falls back on, the prototype's output envelope, and sizing.

The node that steps the vehicle over the mesh is hilmesh.simhost.node.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hilmesh.components import registry
from hilmesh.rig import Rig
from hilmesh.similitude.envelope import output_envelope
from hilmesh.vehicle.params import VehicleParams
from hilmesh.vehicle.sizing import sized_for

NAME = "simhost"


@dataclass
class RunStats:
    """What a run did, reported at its end and in the `done` event."""

    steps: int = 0
    wall: float = 0.0
    malformed: int = 0
    local_steps: int = 0  # steps answered by the host's own model (mesh unreachable)
    outages: int = 0
    round_trips: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        rt = sorted(self.round_trips)
        n = len(rt)

        def pct(p: float) -> float | None:
            return round(rt[min(n - 1, int(n * p))] * 1e6, 1) if n else None

        return {
            "steps": self.steps,
            "wall_s": round(self.wall, 3),
            "steps_per_s": round(self.steps / self.wall, 1) if self.wall > 0 else None,
            "malformed": self.malformed,
            "local_steps": self.local_steps,
            "outages": self.outages,
            "rt_p50_us": pct(0.5),
            "rt_p99_us": pct(0.99),
        }


class Outages:
    """The gaps in which the sim host answered from its local models (the mesh or the
    coordinator gone): each `{"from_k", "to_k", "gap_steps", "gap_s"}`, `"open": True` for one
    the run ended in."""

    def __init__(self) -> None:
        self.past: list[dict[str, Any]] = []
        self.open: tuple[int, float] | None = None  # since step k, at monotonic time t

    def begin(self, k: int, now: float) -> None:
        self.open = (k, now)

    def end(self, k: int, now: float) -> dict[str, Any]:
        """The mesh answered step k again: the gap that closed."""
        assert self.open is not None
        since, t0 = self.open
        gap = {"from_k": since, "to_k": k - 1, "gap_steps": k - since, "gap_s": round(now - t0, 3)}
        self.past.append(gap)
        self.open = None
        return gap

    def close(self, last_k: int, now: float) -> None:
        """The run ended (at step `last_k`) inside an outage: it stays in the list, open."""
        if self.open is None:
            return
        since, t0 = self.open
        self.past.append(
            {
                "from_k": since,
                "to_k": last_k,
                "gap_steps": last_k - since + 1,
                "gap_s": round(now - t0, 3),
                "open": True,
            }
        )
        self.open = None


def local_models(
    rig: Rig, bound: Mapping[str, str]
) -> tuple[dict[str, tuple[Any, Any]], dict[str, dict[str, float]]]:
    """A local copy of each bound component's prototype model, kind -> (model, state), and its
    answer to a zero input (the first step's feedback). The copy is the sim host's last resort
    when the coordinator or the mesh is gone, so the run goes on."""
    local: dict[str, tuple[Any, Any]] = {}
    feedback: dict[str, dict[str, float]] = {}
    for kind, name in bound.items():
        cfg = rig.bindings[name]
        model = registry.model(registry.rating(cfg.prototype, kind))
        state = model.initial(**dict(cfg.initial))
        zero = {s: 0.0 for s in model.spec.inputs}
        feedback[kind] = dict(model.step(state, zero, 0.0)[1])
        local[kind] = (model, state)
    return local, feedback


def output_windows(rig: Rig, bound: Mapping[str, str]) -> dict[str, dict[str, tuple[float, float]]]:
    """The prototype's physical envelope of each bound kind's outputs: what comes back from the
    mesh outside it (a hostile or broken publisher) never reaches the vehicle."""
    return {
        kind: output_envelope(
            registry.rating(rig.bindings[name].prototype, kind), registry.spec(kind).outputs
        )
        for kind, name in bound.items()
    }


def sized_by_bindings(params: VehicleParams, rig: Rig) -> VehicleParams:
    """The vehicle with every bound part sized from its binding's prototype rating."""
    for b in rig.bindings.values():
        params = sized_for(params, registry.rating(b.prototype, b.component), b.initial)
    return params


def deadline(
    sent: float,
    slot: float,
    dt: float,
    patience: float,
    up: bool,
    lockstep: bool,
    outage: bool,
    recent: Sequence[float] = (),
) -> float:
    """Until when a step sent at `sent` waits for its answers (monotonic seconds).

    Real time waits until the step's slot on the absolute clock. Lockstep waits `patience`
    (the first step more: every daemon's warm-up); with no coordinator it does not wait but
    keeps the step's wall-clock pace, so a coordinator back (a router restart) is heard before
    the run is over. In an outage it keeps the pace too, but waits as long as the `recent`
    answers took before it: over a WAN whose round trip outlasts a step they would otherwise
    always come too late, and the mesh would never be back.
    """
    if not up:
        return sent + dt if lockstep else sent
    if not lockstep:
        return slot
    if outage:
        return sent + min(patience, max(dt, 2 * max(recent, default=0.0)))
    return sent + patience
