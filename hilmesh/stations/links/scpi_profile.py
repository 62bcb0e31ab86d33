"""Command profiles: one TOML file maps a vendor's SCPI dialect to the driver's abstract operations.

No public protocol exists for some cyclers (AeroVironment ABC-150) and every vendor spells its
commands a little differently, so the line protocol is data, not code: a lab adds an instrument
by writing a profile from its manual. A profile has

- `[commands]`: plain commands and queries (`identify = "*IDN?"`, `output_on = "OUTP ON"`);
- `[setpoints]`: each setpoint as `[set template with {value}, read-back query]`, so a setpoint
  without a read-back cannot be written (supplies can ignore an out-of-range value silently);
- `[replies]`: regular expressions for numbers, the error queue and the output state, and the
  tolerance a read-back may differ from the value sent;
- `[settings]`: defaults for the driver's URL settings (spacing, timeout, protections ...);
- `compound` in `[profile]` (default true): the instrument takes several commands and queries in
  one line separated by `;` and answers the queries in one line, as SCPI allows; then a step is
  one exchange. False makes the driver send every command and query on its own line;
- `[instrument]`: what the instrument simulator emulates under this profile (identity, ranges,
  reply format).

`load_profile(name_or_path)` accepts a built-in name (`generic`, `ea`) or a path to a file; the
driver's URL settings over a profile's `[settings]` are hilmesh.stations.drivers.scpi_settings.
"""

from __future__ import annotations

import re
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.configfile.check import choice, flag, number, only, table, text
from hilmesh.configfile.packaged import Shelf
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError

PROFILES = Shelf("profile", "hilmesh.stations.links", "profiles")

# A plain decimal or exponent number, nothing around it: "nan", "inf", "0x10", "1,5" never pass.
DEFAULT_NUMBER = r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$"
DEFAULT_ERROR = r'^\s*([-+]?\d+)\s*,\s*"?([^"]*)"?\s*$'
DEFAULT_ON = r"^\s*(?:1|ON)\s*$"
DEFAULT_OFF = r"^\s*(?:0|OFF)\s*$"

COMMANDS = (
    "identify",  # query: the *IDN? string
    "clear",  # clear status and the error queue
    "reset",  # instrument reset
    "remote",  # take the remote lock
    "local",  # give the front panel back
    "output_on",
    "output_off",
    "output",  # query: output state
    "error",  # query: next error queue entry
    "measure_voltage",
    "measure_current",
    "measure_power",
    "step",  # non-standard: advance a simulated instrument's model by {value} seconds
    "contactor_open",  # extra safe-state action of a cycler with a DC contactor
    "contactor_close",  # sent on connect, with the output off, when the profile has it
    "protection_clear",
)
REQUIRED_COMMANDS = (
    "identify",
    "error",
    "output_on",
    "output_off",
    "measure_voltage",
    "measure_current",
)
SETPOINTS = (
    "voltage",  # voltage setpoint (the charge / discharge voltage limit of a cycler)
    "source_current",  # current the instrument may source (charges a battery)
    "sink_current",  # current the instrument may sink (discharges a battery)
    "sink_power",  # power the instrument sinks (a load in power mode)
    "ovp",  # over-voltage protection
    "ocp",  # over-current protection (sourcing)
    "opp",  # over-power protection
    "sink_ocp",  # over-current protection (sinking)
    "watchdog",  # communication watchdog (s); 0 disables it
)
CONVENTIONS = ("source_positive", "sink_positive")
PROTECTIONS = ("ovp", "ocp", "opp", "sink_ocp")
SIGNALS = {"V": "measure_voltage", "I": "measure_current", "P": "measure_power"}


@dataclass(frozen=True)
class Setpoint:
    """How to write one setpoint and how to read it back."""

    set: str  # template with {value}
    get: str  # query


@dataclass(frozen=True)
class Emulation:
    """What the instrument simulator emulates under this profile (`[instrument]`)."""

    idn: str = "hilmesh,instrument-sim,0,1.0"
    reply_format: str = "{value:.9g}"  # may use {unit}: "{value:.3f} {unit}"
    require_lock: bool = False  # refuse setpoints until the remote lock is taken
    max_voltage: float = 100.0
    max_current: float = 200.0
    max_power: float = 10000.0


@dataclass(frozen=True)
class Profile:
    """One vendor's command set, validated."""

    name: str
    origin: str
    description: str
    commands: Mapping[str, str]
    setpoints: Mapping[str, Setpoint]
    number: re.Pattern[str]
    error: re.Pattern[str]
    on: re.Pattern[str]
    off: re.Pattern[str]
    identity: re.Pattern[str] | None
    terminator: str
    value_format: str
    abs_tolerance: float
    rel_tolerance: float
    measured_current: str  # which sign the instrument's MEAS:CURR? reports as positive
    compound: bool = True  # several `;`-separated commands and queries in one line
    settings: Mapping[str, Any] = field(default_factory=dict)
    emulation: Emulation = field(default_factory=Emulation)

    def command(self, operation: str, value: float | None = None) -> str:
        """The line for an operation, with a value formatted the way the instrument takes it."""
        template = self.commands[operation]
        return template if value is None else template.format(value=self.format(value))

    def format(self, value: float) -> str:
        return format(value, self.value_format)

    def close_enough(self, sent: float, read: float) -> bool:
        """A read-back agrees with the value sent, within the instrument's resolution."""
        return abs(read - sent) <= self.abs_tolerance + self.rel_tolerance * abs(sent)


def builtin_profiles() -> tuple[str, ...]:
    return PROFILES.names()


def load_profile(name_or_path: str) -> Profile:
    """A built-in profile by name, or a profile file by path; ConfigError names what is wrong."""
    found = PROFILES.find(name_or_path)
    return profile_from_dict(read_toml(found.source, "profile"), found.where)


def profile_from_dict(data: Mapping[str, Any], where: str) -> Profile:
    only(data, {"profile", "commands", "setpoints", "replies", "settings", "instrument"}, where, "")
    head = table(data, "profile", where)
    only(
        head,
        {
            "name",
            "description",
            "identity",
            "terminator",
            "value_format",
            "measured_current",
            "compound",
        },
        where,
        "profile",
    )
    commands = _commands(table(data, "commands", where), where)
    setpoints = _setpoints(table(data, "setpoints", where), where)
    replies = table(data, "replies", where)
    only(
        replies,
        {"number", "error", "on", "off", "abs_tolerance", "rel_tolerance"},
        where,
        "replies",
    )
    value_format = text(head.get("value_format", ".9g"), where, "profile.value_format")
    try:
        format(1.5, value_format)
    except ValueError:
        raise ConfigError(
            where, f"not a number format: {value_format!r}", "profile.value_format"
        ) from None
    convention = choice(
        head.get("measured_current", "source_positive"),
        CONVENTIONS,
        where,
        "profile.measured_current",
    )
    identity = head.get("identity")
    terminator = choice(
        head.get("terminator", "\n"), ("\n", "\r\n", "\r"), where, "profile.terminator"
    )
    settings = table(data, "settings", where)
    compound = flag(head.get("compound", True), where, "profile.compound")
    return Profile(
        name=text(head.get("name", Path(where).stem), where, "profile.name"),
        origin=where,
        description=text(head.get("description", ""), where, "profile.description"),
        commands=commands,
        setpoints=setpoints,
        number=_regex(replies, "number", DEFAULT_NUMBER, where, groups=1),
        error=_regex(replies, "error", DEFAULT_ERROR, where, groups=2),
        on=_regex(replies, "on", DEFAULT_ON, where, groups=0),
        off=_regex(replies, "off", DEFAULT_OFF, where, groups=0),
        identity=None if identity is None else _regex(head, "identity", "", where, groups=0),
        terminator=terminator,
        value_format=value_format,
        abs_tolerance=number(
            replies.get("abs_tolerance", 1e-6), where, "replies.abs_tolerance", lo=0
        ),
        rel_tolerance=number(
            replies.get("rel_tolerance", 1e-6), where, "replies.rel_tolerance", lo=0
        ),
        measured_current=convention,
        compound=compound,
        settings=dict(settings),
        emulation=_emulation(table(data, "instrument", where), where),
    )


def _commands(entries: Mapping[str, Any], where: str) -> dict[str, str]:
    only(entries, set(COMMANDS), where, "commands")
    out: dict[str, str] = {}
    for name, value in entries.items():
        line = _line(value, where, f"commands.{name}")
        if name == "step":
            _template(line, where, "commands.step")
        elif "{" in line:
            raise ConfigError(where, "only `step` takes a {value}", f"commands.{name}")
        out[name] = line
    missing = [c for c in REQUIRED_COMMANDS if c not in out]
    if missing:
        raise ConfigError(where, f"missing required commands: {', '.join(missing)}", "commands")
    return out


def _setpoints(entries: Mapping[str, Any], where: str) -> dict[str, Setpoint]:
    only(entries, set(SETPOINTS), where, "setpoints")
    out: dict[str, Setpoint] = {}
    for name, pair in entries.items():
        var = f"setpoints.{name}"
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ConfigError(where, "must be [set template, read-back query]", var)
        set_line, get_line = _line(pair[0], where, var), _line(pair[1], where, var)
        _template(set_line, where, var)
        if "{" in get_line:
            raise ConfigError(where, "the read-back query takes no {value}", var)
        out[name] = Setpoint(set_line, get_line)
    return out


def _emulation(entries: Mapping[str, Any], where: str) -> Emulation:
    fields = {"idn", "reply_format", "require_lock", "max_voltage", "max_current", "max_power"}
    only(entries, fields, where, "instrument")
    base = Emulation()

    def positive(key: str) -> float:
        value = entries.get(key, getattr(base, key))
        return number(value, where, f"instrument.{key}", lo=0, hi=1e12, open_lo=True)

    reply_format = text(
        entries.get("reply_format", base.reply_format), where, "instrument.reply_format"
    )
    try:
        reply_format.format(value=1.5, unit="V")
    except (KeyError, ValueError, IndexError):
        raise ConfigError(
            where, f"not a reply format: {reply_format!r}", "instrument.reply_format"
        ) from None
    return Emulation(
        idn=text(entries.get("idn", base.idn), where, "instrument.idn"),
        reply_format=reply_format,
        require_lock=flag(
            entries.get("require_lock", base.require_lock), where, "instrument.require_lock"
        ),
        max_voltage=positive("max_voltage"),
        max_current=positive("max_current"),
        max_power=positive("max_power"),
    )


def _template(line: str, where: str, var: str) -> None:
    names = [f for _, f, _, _ in string.Formatter().parse(line) if f is not None]
    if names != ["value"]:
        raise ConfigError(where, f"template must contain {{value}} exactly once: {line!r}", var)


def _line(value: object, where: str, var: str) -> str:
    line = text(value, where, var)
    if not line.strip():
        raise ConfigError(where, "must be a non-empty string", var)
    if any(c in line for c in "\r\n") or not line.isascii() or not line.isprintable():
        raise ConfigError(where, "must be one line of printable ASCII", var)
    return line


def _regex(
    entries: Mapping[str, Any], key: str, default: str, where: str, groups: int
) -> re.Pattern[str]:
    source = entries.get(key, default)
    var = f"replies.{key}" if key != "identity" else "profile.identity"
    if not isinstance(source, str):
        raise ConfigError(where, "must be a regular expression string", var)
    try:
        pattern = re.compile(source)
    except re.error as exc:
        raise ConfigError(where, f"not a regular expression: {exc}", var) from None
    if pattern.groups != groups:
        raise ConfigError(where, f"needs exactly {groups} capture group(s)", var)
    return pattern
