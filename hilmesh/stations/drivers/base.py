"""Driver: the one small abstract base every instrument backend subclasses.

Backends are chosen by URL (see registry): `sim://battery?rating=odyssey-pc680`,
`scpi+serial:///dev/ttyUSB0?baud=115200`, `scpi+tcp://10.0.0.5:5025`, `can+socketcan://can0`.

Everything the station uses is declared here, and only here: a backend must give the four
abstract methods; every other member has a documented default a backend overrides when it
knows better. The station never probes a driver for what it may have.

What the station reads before anything opens (hilmesh.stations.daemon.plan):

    url          the URL it was built from (messages name it)
    component    the component kind the driver is bound to, or None when any fits
    rating       the rating the driver embodies (a simulated unit), or None

The station calls a driver in this order, from one thread:

    configure(limits, rating)   at start, before open: take what it needs, ConfigError if not
    min_step()                  the shortest step it can keep, or None
    open()                      connect, identify, arm protections (again after a close)
    exchange(setpoints, t)      once per step: apply and measure in one go
    check()                     about once a second while no commands flow
    safe()                      whenever the station goes safe
    close()                     safe(), then release; open() may follow
    reset_fault()               at an operator's reset, on the closed driver, before open()
    fault_kinds(), inject(), clear()   physical faults an emulator can be given (tests)
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Mapping
from types import TracebackType
from typing import TYPE_CHECKING, Any

from hilmesh.stations.errors import DriverError as DriverError

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

Window = tuple[float, float]
log = logging.getLogger(__name__)


class Driver(abc.ABC):
    """One instrument. Setpoints and measurements are hardware-domain SI values by signal name."""

    url: str = ""
    """The URL the driver was built from; messages name the instrument by it."""
    component: str | None = None
    """The component kind this driver can only be (a `sim://battery`, a motor dyno, a CAN map's
    kind): a station of another kind refuses it at start. None: the driver fits any kind."""
    rating: Rating | None = None
    """The rating this driver embodies (a simulated unit): the station takes it when the rig
    names none, and refuses a rig that names another. None: the rig must name one."""
    safe_errors: list[str]
    """What went wrong while going safe, oldest first (a backend that can fail there sets it
    to a list of its own in `__init__`; `info()` shows it): never raised, since going safe
    must go on to the end."""

    def configure(self, limits: Mapping[str, Window], rating: Rating) -> None:
        """Take what the driver needs from the station's limits (SI windows by signal, the
        station's own merged with its rating's) and rating, before `open()`; raise ConfigError
        (one line) for whatever is still missing, so a station refuses at start, not at step 100.
        The default needs nothing."""
        return None

    def min_step(self) -> float | None:
        """The shortest step (s) this driver can keep, when it knows one (command spacing times
        exchanges per step, wire time); None when it cannot tell. The station refuses a rig
        whose step is shorter, naming 1 / min_step() as the highest rate."""
        return None

    @abc.abstractmethod
    def open(self) -> None:
        """Connect, identify, arm protections; raise DriverError when that fails. Works again
        after `close()`: an instrument back on the same URL is used again."""

    def reset_fault(self) -> None:
        """Clear the instrument's own latched protection (a dyno controller's fault, a supply's
        over-voltage trip): called only at an operator's reset, on the closed driver, which
        connects for it if it must. Raise DriverError if the instrument refuses. The default
        has nothing to clear."""
        return None

    @abc.abstractmethod
    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        """Command setpoints at hardware time t (s). Limits were checked by the station."""

    @abc.abstractmethod
    def measure(self) -> dict[str, float]:
        """Read the instrument's outputs now."""

    def exchange(self, setpoints: Mapping[str, float], t: float) -> dict[str, float]:
        """One step: command the setpoints at time t and return the measurement that follows.

        Backends that can do both in one round trip (SCPI's compound lines) override this;
        the result is the same as `apply(setpoints, t)` then `measure()`."""
        self.apply(setpoints, t)
        return self.measure()

    def check(self) -> None:
        """A cheap health query while idle; DriverError when the instrument is gone or faulted.
        The station calls it about once a second when no commands flow. Default: nothing."""
        return None

    @abc.abstractmethod
    def safe(self) -> None:
        """Put the instrument in its safe state (e.g. current to zero, output off)."""

    def fault_kinds(self) -> Mapping[str, Mapping[str, str]]:
        """The physical faults this instrument can be given (an emulator's open circuit, a
        stalled dyno): kind -> parameter -> unit ("@": the signal's; a `signal` entry: the kind
        names one). The station refuses every other kind. Default: none."""
        return {}

    def inject(self, fault: str, signal: str | None, params: Mapping[str, float]) -> None:
        """Give the unit physical fault `fault` (SI parameters); DriverError if it cannot."""
        raise DriverError(f"{self.url or 'driver'}: no physical fault {fault!r}")

    def clear(self, fault: str) -> None:
        """Take physical fault `fault` away again. Default: nothing to clear."""
        return None

    def info(self) -> dict[str, Any]:
        """What the station reports about its instrument (identity, firmware, state)."""
        return {"url": self.url}

    def _safe_failed(self, problem: str) -> None:
        """Note a step of going safe that failed, and go on."""
        log.error("%s: safe state incomplete: %s", self.url, problem)
        self.safe_errors.append(problem)

    def close(self) -> None:
        """Release the instrument after putting it in its safe state."""
        self.safe()

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
