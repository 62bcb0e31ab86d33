"""How long the sim host waits for a step's answers: pure policy, each case its own rule."""

from __future__ import annotations

from hilmesh.simhost.host import deadline

DT, PATIENCE = 0.05, 1.0


def test_real_time_waits_until_the_slot() -> None:
    assert deadline(10.0, 10.05, DT, PATIENCE, up=True, lockstep=False, outage=False) == 10.05


def test_lockstep_waits_its_patience_and_without_a_coordinator_keeps_the_pace() -> None:
    assert deadline(10.0, 0.0, DT, PATIENCE, up=True, lockstep=True, outage=False) == 11.0
    assert deadline(10.0, 0.0, DT, PATIENCE, up=False, lockstep=True, outage=False) == 10.05
    assert deadline(10.0, 0.0, DT, PATIENCE, up=False, lockstep=False, outage=False) == 10.0


def test_in_an_outage_lockstep_waits_as_long_as_the_answers_took_before_it() -> None:
    # a WAN whose round trip (65 ms) outlasts the step (50 ms): wait for it, not one step
    at = deadline(10.0, 0.0, DT, PATIENCE, True, True, True, recent=[0.06, 0.065, 0.055])
    assert at == 10.0 + 2 * 0.065
    # a fast link: at least one step
    assert deadline(10.0, 0.0, DT, PATIENCE, True, True, True, recent=[0.001]) == 10.0 + DT
    # never longer than the patience, and one step when nothing was answered yet
    assert deadline(10.0, 0.0, DT, PATIENCE, True, True, True, recent=[3.0]) == 11.0
    assert deadline(10.0, 0.0, DT, PATIENCE, True, True, True) == 10.0 + DT
