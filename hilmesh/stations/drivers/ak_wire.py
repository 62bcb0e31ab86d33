"""The AK protocol's words that are not a component's set and read codes: the controller's modes
and the function codes that query or configure it. Both ends import this (the driver in
hilmesh.stations.drivers.ak to send, the dyno emulator in hilmesh.emulators.instrument.ak to
answer), so the two cannot drift apart. A member equals its four letters, so it goes on the
wire as it is.
"""

from __future__ import annotations

from enum import StrEnum


class AkMode(StrEnum):
    """Who is in charge of the dyno; each is also the function code that switches to it, and the
    first word of the status (`ASTZ`) reply."""

    REMOTE = "SREM"  # the host, drive enabled
    STANDBY = "STBY"  # the host, drive disabled (torque command zero)
    MANUAL = "SMAN"  # the front panel


class AkCode(StrEnum):
    """The function codes beside the modes and the set / read codes."""

    STATUS = "ASTZ"  # the mode, then FAULT or OK
    ERRORS = "ASTF"  # the error statuses since the last ask, and clears them
    RESET = "SRES"  # clear a latched fault
    WATCHDOG = "EWDG"  # the communication watchdog, s (0: off)
