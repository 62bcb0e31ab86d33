"""How the SCPI driver talks to one instrument: the URL query over the profile's `[settings]`
over the defaults, checked into one Settings value (the profile itself is the vendor's dialect,
hilmesh.stations.links.scpi_profile; this is the lab's choice of port, timing and protections).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers.settings import flag_setting, number_setting, seconds_setting
from hilmesh.stations.links.scpi_profile import PROTECTIONS, SIGNALS, Profile, load_profile

SETTINGS = (
    "profile",
    "baud",
    "timeout",
    "timeouts",
    "spacing",
    "watchdog",
    "clock",
    "vmin",
    "vmax",
    "measure",
    "compound",
    "trace",
    "backend",
    *PROTECTIONS,
)


class Clock(StrEnum):
    """What advances an instrument's model: real time, or only the profile's step command (so a
    lockstep rig's instrument follows the sim's steps however long each takes)."""

    WALL = "wall"
    COMMAND = "command"


DEFAULTS: dict[str, Any] = {
    "baud": 115200,
    "timeout": 0.2,
    "timeouts": 3,
    "spacing": 0.005,
    "clock": Clock.WALL,
    "measure": "V,I",
}


@dataclass(frozen=True)
class Settings:
    """How the driver talks to one instrument (SI: seconds, volts, amps, watts)."""

    baud: int
    timeout: float  # per read
    timeouts: int  # consecutive timeouts before the instrument counts as frozen
    spacing: float  # minimum time between commands
    watchdog: float | None  # instrument communication watchdog to arm (None: leave it)
    clock: Clock  # command: send the profile's step before each setpoint
    vmin: float | None  # voltage setpoint while discharging (sinking); None: from the V limit
    vmax: float | None  # voltage setpoint while charging (sourcing); None: from the V limit
    measure: tuple[str, ...]  # signals measure() returns
    armed: Mapping[str, float]  # protections to arm and read back on connect
    compound: bool = True  # one line per step (the profile's flag unless the URL says)
    trace: str | None = None  # pyserial spy output file of a serial port ("" = stderr)
    backend: str | None = None  # VISA library (`@py` for pyvisa-py); None: PyVISA's default
    wire: bool = False  # `baud` was given: a real UART whose wire time counts in min_step


def resolve(url: str, query: Mapping[str, str]) -> tuple[Profile, Settings]:
    """The profile a driver URL names and its settings; ConfigError names the bad one."""
    for key in query:
        if key not in SETTINGS:
            raise ConfigError(url, f"unknown setting (known: {', '.join(SETTINGS)})", key)
    profile = load_profile(query.get("profile", "generic"))
    for key in profile.settings:
        if key not in SETTINGS or key == "profile":
            raise ConfigError(profile.origin, "unknown setting", f"settings.{key}")
    merged: dict[str, Any] = {**DEFAULTS, **profile.settings, **query}
    if str(merged["clock"]) not in tuple(Clock):
        raise ConfigError(url, "must be wall or command", "clock")
    clock = Clock(str(merged["clock"]))
    if clock is Clock.COMMAND and "step" not in profile.commands:
        raise ConfigError(url, f"profile {profile.name} has no `step` command", "clock")
    measure = tuple(s.strip() for s in str(merged["measure"]).split(",") if s.strip())
    for signal in measure:
        if signal not in SIGNALS or SIGNALS[signal] not in profile.commands:
            raise ConfigError(url, f"cannot measure {signal!r} with this profile", "measure")
    armed: dict[str, float] = {}
    for name in (*PROTECTIONS, "watchdog"):
        if merged.get(name) is not None and name not in profile.setpoints:
            raise ConfigError(url, f"profile {profile.name} cannot set it", name)
    for name in PROTECTIONS:
        if merged.get(name) is not None:
            armed[name] = number_setting(url, name, merged[name], 0.0, 1e9)
    watchdog, vmin, vmax = merged.get("watchdog"), merged.get("vmin"), merged.get("vmax")
    compound = flag_setting(url, "compound", merged.get("compound", profile.compound))
    trace, backend = merged.get("trace"), merged.get("backend")
    settings = Settings(
        baud=int(number_setting(url, "baud", merged["baud"], 1, 10_000_000)),
        timeout=seconds_setting(url, "timeout", merged["timeout"], 1e-3, 60.0),
        timeouts=int(number_setting(url, "timeouts", merged["timeouts"], 1, 1000)),
        spacing=seconds_setting(url, "spacing", merged["spacing"], 0.0, 10.0),
        watchdog=None
        if watchdog is None
        else seconds_setting(url, "watchdog", watchdog, 0.0, 3600.0),
        clock=clock,
        vmin=None if vmin is None else number_setting(url, "vmin", vmin, 0.0, 1e6),
        vmax=None if vmax is None else number_setting(url, "vmax", vmax, 0.0, 1e6),
        measure=measure,
        armed=armed,
        compound=compound,
        trace=None if trace is None else str(trace),
        backend=None if backend is None else str(backend),
        wire="baud" in query or "baud" in profile.settings,
    )
    return profile, settings
