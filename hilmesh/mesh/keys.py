"""Zenoh key expressions of one rig, all under `hil/<rig>/`.

Every key is built here so that publishers, subscribers, the recorder and access-control rules
agree on one spelling. Names are restricted to `[A-Za-z0-9_-]+` because `/`, `*`, `$`, `?` and
`#` have meaning in key expressions: a station called `a/b` or `*` would silently subscribe to, or
publish on, somebody else's keys.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hilmesh.errors import HilmeshError

ROOT = "hil"
NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]+")

KINDS = (
    "sim_in",
    "sim_out",
    "sim_model",
    "sim_state",
    "cmd",
    "meas",
    "info",
    "station_ctl",
    "alive",
    "ctl",
    "event",
    "stats",
    "group_cmd",
    "group_meas",
    "group_alive",
)


class InvalidKey(HilmeshError):
    """A rig, component or station name, or a key expression, is not valid."""


def check_name(name: object, what: str = "name") -> str:
    """Return `name` if it is usable as one key chunk, else raise InvalidKey saying why."""
    if not isinstance(name, str):
        raise InvalidKey(f"{what} must be a string, got {type(name).__name__}")
    if not name:
        raise InvalidKey(f"{what} must not be empty")
    if NAME_PATTERN.fullmatch(name) is None:
        bad = sorted({c for c in name if NAME_PATTERN.fullmatch(c) is None})
        raise InvalidKey(
            f"{what} {name!r} has characters not allowed in a key ({''.join(bad)!r}); "
            "use letters, digits, '_' and '-'"
        )
    return name


@dataclass(frozen=True, slots=True)
class KeyInfo:
    """What a concrete key names: the rig, the kind of traffic and the component/station/source."""

    rig: str
    kind: str
    name: str


class Keys:
    """The key expressions of one rig.

    >>> Keys("demo").cmd("cycler")
    'hil/demo/station/cycler/cmd'
    """

    __slots__ = ("prefix", "rig")

    def __init__(self, rig: str) -> None:
        self.rig = check_name(rig, "rig name")
        self.prefix = f"{ROOT}/{rig}"

    def __repr__(self) -> str:
        return f"Keys({self.rig!r})"

    # -- concrete keys -------------------------------------------------------------------------
    def sim_in(self, component: str) -> str:
        """Prototype-domain inputs of one component, put by the sim host each step."""
        return f"{self.prefix}/sim/{check_name(component, 'component name')}/in"

    def sim_out(self, component: str) -> str:
        """Prototype-domain outputs of one component, put by the coordinator each step."""
        return f"{self.prefix}/sim/{check_name(component, 'component name')}/out"

    def sim_model(self, component: str) -> str:
        """Prototype-domain outputs of the component's shadow model each step (the reference)."""
        return f"{self.prefix}/sim/{check_name(component, 'component name')}/model"

    def sim_state(self, component: str) -> str:
        """The shadow model's state (e.g. SOC), a few times a second: what the prototype holds."""
        return f"{self.prefix}/sim/{check_name(component, 'component name')}/state"

    def cmd(self, station: str) -> str:
        """Hardware-domain command to one station."""
        return f"{self.prefix}/station/{check_name(station, 'station name')}/cmd"

    def meas(self, station: str) -> str:
        """Hardware-domain measurement from one station."""
        return f"{self.prefix}/station/{check_name(station, 'station name')}/meas"

    def info(self, station: str) -> str:
        """Queryable of one station: rating, limits, driver URL, state."""
        return f"{self.prefix}/station/{check_name(station, 'station name')}/info"

    def station_ctl(self, station: str) -> str:
        """Queryable of one station: arm, safe, reset, status."""
        return f"{self.prefix}/station/{check_name(station, 'station name')}/ctl"

    def alive(self, name: str) -> str:
        """Liveliness token of one daemon."""
        return f"{self.prefix}/alive/{check_name(name, 'daemon name')}"

    def ctl(self) -> str:
        """Queryable of the coordinator: status, switch, arm, reset, stop."""
        return f"{self.prefix}/coordinator/ctl"

    def event(self, source: str) -> str:
        """Events (transfers, faults, deadline misses, limit hits) put by `source`."""
        return f"{self.prefix}/event/{check_name(source, 'event source')}"

    def stats(self, source: str) -> str:
        """Per-step execution statistics (TET, lateness) put by `source`, in blocks."""
        return f"{self.prefix}/stats/{check_name(source, 'stats source')}"

    def group_cmd(self, process: str) -> str:
        """The commands of every station of one process, in one message a step (a batch)."""
        return f"{self.prefix}/group/{check_name(process, 'process name')}/cmd"

    def group_meas(self, process: str) -> str:
        """The measurements of every station of one process, in one message a step."""
        return f"{self.prefix}/group/{check_name(process, 'process name')}/meas"

    def group_alive(self, process: str) -> str:
        """Liveliness token of a process whose stations take their commands together."""
        return f"{self.prefix}/group/{check_name(process, 'process name')}/alive"

    # -- wildcards -----------------------------------------------------------------------------
    def everything(self) -> str:
        """Every key of the rig (what the recorder subscribes to)."""
        return f"{self.prefix}/**"

    def sim_in_all(self) -> str:
        return f"{self.prefix}/sim/*/in"

    def sim_out_all(self) -> str:
        return f"{self.prefix}/sim/*/out"

    def cmd_all(self) -> str:
        return f"{self.prefix}/station/*/cmd"

    def meas_all(self) -> str:
        return f"{self.prefix}/station/*/meas"

    def info_all(self) -> str:
        return f"{self.prefix}/station/*/info"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"

    def events(self) -> str:
        return f"{self.prefix}/event/*"

    def group_cmd_all(self) -> str:
        return f"{self.prefix}/group/*/cmd"

    def group_meas_all(self) -> str:
        return f"{self.prefix}/group/*/meas"

    def group_alive_all(self) -> str:
        return f"{self.prefix}/group/*/alive"


# (chunks after hil/<rig>/) -> kind. `None` marks the name chunk.
_SHAPES: dict[tuple[str | None, ...], str] = {
    ("sim", None, "in"): "sim_in",
    ("sim", None, "out"): "sim_out",
    ("sim", None, "model"): "sim_model",
    ("sim", None, "state"): "sim_state",
    ("station", None, "cmd"): "cmd",
    ("station", None, "meas"): "meas",
    ("station", None, "info"): "info",
    ("station", None, "ctl"): "station_ctl",
    ("alive", None): "alive",
    ("coordinator", "ctl"): "ctl",
    ("event", None): "event",
    ("stats", None): "stats",
    ("group", None, "cmd"): "group_cmd",
    ("group", None, "meas"): "group_meas",
    ("group", None, "alive"): "group_alive",
}


def parse_key(key: object) -> KeyInfo:
    """Tell what a concrete key (e.g. a sample's key_expr) names; InvalidKey if it is not ours.

    For `ctl` the name is "coordinator".
    """
    text = str(key)
    chunks = text.split("/")
    if len(chunks) < 3 or chunks[0] != ROOT:
        raise InvalidKey(f"key {text!r} is not under '{ROOT}/<rig>/'")
    rig = check_name(chunks[1], f"rig name in key {text!r}")
    rest = chunks[2:]
    for shape, kind in _SHAPES.items():
        if len(shape) != len(rest):
            continue
        name = None
        for want, got in zip(shape, rest, strict=True):
            if want is None:
                name = got
            elif want != got:
                break
        else:
            if name is None:
                return KeyInfo(rig, kind, "coordinator")
            return KeyInfo(rig, kind, check_name(name, f"name in key {text!r}"))
    raise InvalidKey(f"key {text!r} does not match any hil/<rig>/ key of the scheme")
