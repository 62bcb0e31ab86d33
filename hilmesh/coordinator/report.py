"""A Binding's and the coordinator's status as `hilmesh ctl status` and the view show it:
plain values."""

from __future__ import annotations

from typing import Any


def status(b: Any) -> dict[str, Any]:
    """Source, state, gains, counters and the transfer in progress of Binding `b`."""
    hw = b.hardware
    return {
        "source": b.source,
        "fault": b.fault,
        "fault_kind": b.fault_kind,
        "state": b.state.value,
        "want_online": b.want_online,
        "station": b.config.station,
        "prototype": b.prototype.name,
        "hardware": hw.rating.name if hw else None,
        "inputs": dict(b._in_gains),
        "outputs": dict(b._out_gains),
        "from_model": list(b._from_model),
        "time_factor": b._time_factor,
        "pending": len(b.pending),
        "k": b.last_k,
        "counters": vars(b.counters).copy(),
        "compensation": None if b.predictor is None else b.predictor.status(),
        "transfer": None
        if b.transfer is None
        else {
            "to": b.transfer.to,
            "t0": b.transfer.t0,
            "method": b.transfer.method,
            "T_b": b.transfer.T_b,
            "offset": dict(b.transfer.offset),
        },
    }


def node_status(node: Any) -> dict[str, Any]:
    """What `hilmesh ctl status` shows of a CoordinatorNode: the rig, the run, every binding."""
    return {
        "rig": node.rig.name,
        "sync": node.rig.sync,
        "step": node.rig.step,
        "malformed": node.malformed,
        "run": dict(node.host),
        "bindings": {
            n: {**b.status(), "late": node.host.get("late_by_binding", {}).get(n, 0)}
            for n, b in node.bindings.items()
        },
        "links": {n: link.summary() for n, link in node.links.items()},
    }


def node_summary(node: Any) -> dict[str, Any]:
    """The run summary's part of a CoordinatorNode: each binding's state and counts."""
    return {
        "bindings": {
            n: {
                "state": b.state.value,
                "fault": b.fault,
                "fault_kind": b.fault_kind,
                "hardware_steps": b.counters.hardware_steps,
                "model_steps": b.counters.model_steps,
                "refused": b.counters.refused,
            }
            for n, b in node.bindings.items()
        }
    }
