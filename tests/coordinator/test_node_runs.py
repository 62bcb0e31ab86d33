"""The coordinator's run boundaries (no mesh): a run's first steps may arrive before the sim
host's token does."""

from __future__ import annotations

from pathlib import Path

from hilmesh.components import registry
from hilmesh.coordinator.binding import Hardware
from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.coordinator.states import State
from hilmesh.rig import load_rig
from hilmesh.similitude.law import ScalingLaw
from tests.coordinator.rigs import battery_rig


def test_a_late_token_does_not_restart_a_run_already_under_way(tmp_path: Path) -> None:
    node = CoordinatorNode(load_rig(battery_rig(tmp_path, "tcp/127.0.0.1:7447")))
    b = node.bindings["battery"]
    hw = registry.rating("deka-6tagm")
    b.attach(Hardware("cycler", hw, {"I": (-100.0, 200.0)}), ScalingLaw(b.spec, b.prototype, hw))
    b.begin_online()  # armed at start: the first step pre-conditions
    r = b.on_input(0, 0.0, {"I": 5.0}, now=0.0)
    assert b.state is State.PRECONDITIONING and r.command == {"I": 0.0}
    node._begin_run()  # the sim host's token, after its first step
    assert b.last_k == 0 and b.pending, "the step in flight keeps its run"
    assert b.on_input(0, 0.0, {"I": 5.0}, now=0.0).refused is not None  # no replay of step 0
    b.on_measurement(0, {"V": 12.7, "I": 0.0})
    assert b.state is State.ONLINE and b.last_k == 0
    b.end_run(b.last_t)
    node._run_active = False
    b.on_input(0, 0.0, {"I": 5.0}, now=0.0)  # model only now, nothing in flight
    node._begin_run()
    assert b.last_k == -1  # a binding with no step in flight may start the run at any k
