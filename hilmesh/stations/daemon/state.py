"""The station's explicit states and the one table of transitions between them, like a
ros2_control hardware component's lifecycle (the behaviour of each state: see core).

- `standby`: driver open and safe; commands are counted and ignored;
- `armed`: commands are checked, clamped and go to the driver;
- `fault`: latched; only an operator's reset leaves it, to standby.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping


class StationState(enum.StrEnum):
    STANDBY = "standby"
    ARMED = "armed"
    FAULT = "fault"


STANDBY, ARMED, FAULT = StationState.STANDBY, StationState.ARMED, StationState.FAULT
TRANSITIONS: Mapping[StationState, frozenset[StationState]] = {
    STANDBY: frozenset({ARMED, FAULT}),
    ARMED: frozenset({STANDBY, FAULT}),
    FAULT: frozenset({STANDBY}),
}
"""The only state changes a station makes; anything else is a bug, raised at once."""
