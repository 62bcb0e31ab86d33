"""Drivers: the `Driver` contract (base) and its backends, chosen by URL (registry).

The layer between the station daemon and the line links: a backend turns setpoints and
measurements (hardware-domain SI by signal name) into an instrument's protocol. `sim` is a
component Model behind the contract, `scpi` a supply / load through a profile, `ak` a dyno
controller, `fuelcell` a load plus a Modbus sub-device, `can` a device on python-can behind a
map. A backend module is imported only when a URL names it, so this package imports only the
contract and the registry. Line-based backends talk through hilmesh.stations.links.
"""

from hilmesh.stations.drivers.base import Driver, DriverError, Window
from hilmesh.stations.drivers.registry import (
    driver_for_url,
    query_of,
    register,
    scheme_of,
    schemes,
)

__all__ = [
    "Driver",
    "DriverError",
    "Window",
    "driver_for_url",
    "query_of",
    "register",
    "scheme_of",
    "schemes",
]
