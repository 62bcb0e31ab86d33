"""The states of a Binding and the one table of transitions between them.

The source that feeds the vehicle is a function of the state, never a second variable: only
`ONLINE` is answered by the hardware, so state and source cannot disagree.

    MODEL_ONLY        no station in the rig: the model answers, for ever
    OFFLINE           a station is named but not attached yet (no rating, no gains)
    STANDBY           attached and healthy, the model answers; the station may be safe
    PRECONDITIONING   on the way on line: the next step holds the hardware at rest, its
                      measurement aligns the shadow, then ONLINE (bounded by a timeout)
    ONLINE            the hardware answers every step
    FAULT             a latched fault: the model answers until an operator resets it
"""

from __future__ import annotations

import enum
from collections.abc import Mapping

from hilmesh.coordinator.transfer import Target
from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source


class State(enum.Enum):
    MODEL_ONLY = "model-only"
    OFFLINE = "offline"
    STANDBY = "standby"
    PRECONDITIONING = "preconditioning"
    ONLINE = "online"
    FAULT = "fault"


TRANSITIONS: Mapping[State, frozenset[State]] = {
    State.MODEL_ONLY: frozenset(),
    State.OFFLINE: frozenset({State.STANDBY, State.FAULT}),
    State.STANDBY: frozenset({State.PRECONDITIONING, State.ONLINE, State.FAULT}),
    State.PRECONDITIONING: frozenset({State.ONLINE, State.STANDBY, State.FAULT}),
    State.ONLINE: frozenset({State.STANDBY, State.FAULT}),
    State.FAULT: frozenset({State.STANDBY}),
}

STABLE = frozenset({State.MODEL_ONLY, State.OFFLINE, State.STANDBY, State.ONLINE, State.FAULT})
"""States a binding may stay in indefinitely; every other one has a timeout and an exit."""

ATTACHED = frozenset({State.STANDBY, State.PRECONDITIONING, State.ONLINE})
"""States in which the station is in use or ready for use (its faults trip the binding)."""


class Did:
    """What a step did, for the node (`Binding.take_input`, `take_measurement`, `take_read`)."""

    NOTHING = 0  # a measurement of no pending step (counted)
    REFUSED = 1  # the input was refused: `refused` says why
    COMMAND = 2  # `cmd_values` at `t_hw` go to the station; `model_out` is the reference
    MODEL = 3  # the model answered the input: `out` (of `out_k`), and `model_out`
    HARDWARE = 4  # the measurement answered its step: `out` (of `out_k`, at `out_t`)
    SLOW = 5  # `result` says it all (a fault, the on-line sequence, compensation)


class InvalidTransition(HilmeshError):
    """A transition the table does not allow (a bug, or a verb that cannot apply now)."""


def check(old: State, new: State) -> None:
    if new is not old and new not in TRANSITIONS[old]:
        raise InvalidTransition(f"cannot go from {old.value} to {new.value}")


def source_of(state: State) -> Target:
    """Which source feeds the vehicle in `state`."""
    return Source.HARDWARE if state is State.ONLINE else Source.MODEL
