"""Driver: the one small abstract base every instrument backend subclasses.

Backends are chosen by URL, the way pyserial's `serial_for_url` and python-can's `interface=`
choose theirs: the scheme names the backend (`sim://battery?rating=odyssey-pc680`,
`scpi+serial:///dev/ttyUSB0?baud=115200`, `scpi+tcp://10.0.0.5:5025`, `can+socketcan://can0`).
A backend module is imported only when a URL names it; other packages add backends through the
entry-point group `hilmesh.drivers` (name: the scheme, or `family+*` for a whole family; value:
`module:factory`, a callable `(url, query) -> Driver`), as python-can's `can.interface` does.

The station calls a driver in this order, from one thread:

    configure(limits, rating)   at start, before open: take what it needs, ConfigError if not
    min_step()                  the shortest step it can keep, or None
    open()                      connect, identify, arm protections (again after a close)
    exchange(setpoints, t)      once per step: apply and measure in one go
    check()                     about once a second while no commands flow
    safe()                      whenever the station goes safe
    close()                     safe(), then release; open() may follow
    reset_fault()               at an operator's reset, on the closed driver, before open()
"""

from __future__ import annotations

import abc
import importlib
import logging
import math
from collections.abc import Callable, Mapping
from importlib import metadata
from types import TracebackType
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, urlsplit

from hilmesh.errors import HilmeshError

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

log = logging.getLogger(__name__)

Window = tuple[float, float]
ENTRY_POINT_GROUP = "hilmesh.drivers"


class DriverError(HilmeshError):
    """The instrument cannot be reached or answers wrongly; the station faults on it."""


class Driver(abc.ABC):
    """One instrument. Setpoints and measurements are hardware-domain SI values by signal name."""

    url: str = ""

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

    def info(self) -> dict[str, Any]:
        """What the station reports about its instrument (identity, firmware, state)."""
        return {"url": self.url}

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


def step_rate(step: float | None) -> str:
    """'the highest rate it can keep' as text for refusals: 1 / step in Hz."""
    if step is None or not step > 0 or not math.isfinite(step):
        return "any rate"
    return f"{1.0 / step:.4g} Hz"


DriverFactory = Callable[[str, Mapping[str, str]], Driver]

# Built-in backends, imported only when a URL names them. `family+*` serves every
# `family+<transport>` scheme; the factory sees the whole URL.
BUILTIN: dict[str, str] = {
    "sim": "hilmesh.stations.sim:factory",
    "scpi+*": "hilmesh.stations.scpi:factory",
    "ak+*": "hilmesh.stations.ak:factory",
    "fc+tcp": "hilmesh.stations.fuelcell:factory",
    "can+*": "hilmesh.stations.can.driver:factory",
}
# What each family accepts after the `+`, for the list of known schemes.
FAMILY_HELP: dict[str, str] = {
    "scpi+*": "scpi+serial|tcp|visa|socket|loop|spy|rfc2217",
    "ak+*": "ak+serial|tcp|socket|loop|spy|rfc2217",
    "can+*": "can+<python-can interface>",
}
_REGISTERED: dict[str, DriverFactory] = {}
_LOADED: dict[str, DriverFactory] = {}


def register(scheme: str, factory: DriverFactory) -> None:
    """Make a backend available under a URL scheme (or `family+*`) in this process."""
    _REGISTERED[scheme] = factory


def _plugins() -> dict[str, metadata.EntryPoint]:
    try:
        found = metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception as exc:  # a broken installed distribution must not hide the built-ins
        log.warning("entry points %s unreadable: %s", ENTRY_POINT_GROUP, exc)
        return {}
    return {ep.name: ep for ep in found}


def _known() -> dict[str, str]:
    """Scheme (or family) -> where it comes from, for lookups and the error listing."""
    known = {name: target for name, target in BUILTIN.items()}
    for name, ep in _plugins().items():
        known.setdefault(name, ep.value)
    for name in _REGISTERED:
        known.setdefault(name, "registered")
    return known


def schemes() -> tuple[str, ...]:
    """Every scheme a URL may use, families spelled as their help text (`scpi+serial|tcp|...`)."""
    return tuple(sorted(FAMILY_HELP.get(name, name) for name in _known()))


def scheme_of(url: str) -> str:
    """The scheme of a driver URL; python-can interfaces such as udp_multicast contain `_`,
    which urlsplit does not accept in a scheme, so the part before `://` is taken as it is."""
    head, sep, _ = url.partition("://")
    if sep and head and " " not in head:
        return head.lower()
    return urlsplit(url).scheme


def query_of(url: str) -> dict[str, str]:
    """The query settings of a driver URL (`?a=1&b=x`), blank values kept."""
    _, _, rest = url.partition("://")
    query = urlsplit("x://" + rest).query if rest else urlsplit(url).query
    return dict(parse_qsl(query, keep_blank_values=True))


def _factory(scheme: str) -> DriverFactory | None:
    for name in (scheme, scheme.split("+", 1)[0] + "+*" if "+" in scheme else None):
        if name is None:
            continue
        if name in _REGISTERED:
            return _REGISTERED[name]
        if name in _LOADED:
            return _LOADED[name]
        target = BUILTIN.get(name)
        if target is not None:
            module, _, attr = target.partition(":")
            factory = getattr(importlib.import_module(module), attr)
        else:
            ep = _plugins().get(name)
            if ep is None:
                continue
            try:
                factory = ep.load()
            except Exception as exc:
                raise HilmeshError(
                    f"driver backend {name!r} from {ep.value!r} does not load: {exc}"
                ) from None
        _LOADED[name] = factory
        return factory
    return None


def driver_for_url(url: str) -> Driver:
    """Build (not open) the driver a URL names; one clear error for an unknown scheme."""
    scheme = scheme_of(url)
    factory = _factory(scheme) if scheme else None
    if factory is None:
        known = ", ".join(schemes()) or "none"
        raise HilmeshError(f"driver URL {url!r}: unknown scheme {scheme!r} (known: {known})")
    return factory(url, query_of(url))
