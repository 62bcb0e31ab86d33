"""A simulated SCPI instrument (bidirectional supply / load) with a component Model behind it.

`hilmesh instrument-sim` serves it on a pty or a TCP port so the real SCPI driver, pyserial and
all, can be tested and demonstrated without hardware: the role pyserial's `loop://` and
`socket://` play for serial code.
"""

from hilmesh.emulators.instrument.device import Instrument
from hilmesh.emulators.instrument.plant import Drive, Plant, Port, plant_for
from hilmesh.emulators.instrument.server import Server

__all__ = ["Drive", "Instrument", "Plant", "Port", "Server", "plant_for"]
