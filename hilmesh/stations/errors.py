"""What every layer of a station raises when an instrument fails: the daemon faults on a
DriverError, whichever driver or link it came from."""

from __future__ import annotations

from hilmesh.errors import HilmeshError


class DriverError(HilmeshError):
    """The instrument cannot be reached or answers wrongly; the station faults on it."""


class LinkDown(DriverError):
    """The port itself failed (unplugged adapter, closed socket): nothing more will get through."""
