"""How a driver URL finds its backend: the scheme names it, as pyserial's `serial_for_url` and
python-can's `interface=` choose theirs.

A backend module is imported only when a URL names it; other packages add backends through the
entry-point group `hilmesh.drivers` (name: the scheme, or `family+*` for a whole family; value:
`module:factory`, a callable `(url, query) -> Driver`), as python-can's `can.interface` does.
An unknown scheme is one error that lists the known ones.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Mapping
from importlib import metadata
from urllib.parse import parse_qsl, urlsplit

from hilmesh.errors import HilmeshError
from hilmesh.stations.drivers.base import Driver

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "hilmesh.drivers"

DriverFactory = Callable[[str, Mapping[str, str]], Driver]

# Built-in backends, imported only when a URL names them. `family+*` serves every
# `family+<transport>` scheme; the factory sees the whole URL.
BUILTIN: dict[str, str] = {
    "sim": "hilmesh.stations.drivers.sim:factory",
    "scpi+*": "hilmesh.stations.drivers.scpi:factory",
    "ak+*": "hilmesh.stations.drivers.ak:factory",
    "fc+tcp": "hilmesh.stations.drivers.fuelcell:factory",
    "can+*": "hilmesh.stations.drivers.can.driver:factory",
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
    driver = factory(url, query_of(url))
    if not isinstance(driver, Driver):
        raise HilmeshError(
            f"driver URL {url!r}: the {scheme!r} backend made a {type(driver).__name__}, "
            "not a Driver (subclass hilmesh.stations.drivers.Driver)"
        )
    return driver
