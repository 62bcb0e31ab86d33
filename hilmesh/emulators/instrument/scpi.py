"""SCPI message parsing for the instrument simulator: headers with long/short forms, parameters.

A header pattern is written the way instrument manuals write it, `[SOURce:]CURRent[:LEVel]`:
upper-case letters are the short form, the whole word the long form, brackets mark optional
nodes. `SOUR:CURR`, `source:current:level` and `CURR` all match that pattern. Parsing is pure;
an `ScpiError` carries the SCPI error code and message the instrument puts in its queue.

One line may hold several message units separated by `;`. As in SCPI-99, a unit after a `;`
continues from the current path (`SOUR:VOLT 1;CURR 2` sets SOUR:CURR), a leading `:` goes back
to the root (`SOUR:CURR 2;:MEAS:VOLT?`), and common commands (`*IDN?`) leave the path alone.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass


class ScpiError(Exception):
    """A command the instrument refuses: code and message as `SYST:ERR?` reports them."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(f'{code},"{message}"')
        self.code = code
        self.message = message


SYNTAX = ScpiError(-102, "Syntax error")
DATA_TYPE = ScpiError(-104, "Data type error")
PARAM_NOT_ALLOWED = ScpiError(-108, "Parameter not allowed")
MISSING_PARAM = ScpiError(-109, "Missing parameter")
UNDEFINED_HEADER = ScpiError(-113, "Undefined header")
INVALID_SUFFIX = ScpiError(-131, "Invalid suffix")
PROTECTED = ScpiError(-203, "Command protected")
CONFLICT = ScpiError(-221, "Settings conflict")
OUT_OF_RANGE = ScpiError(-222, "Data out of range")


@dataclass(frozen=True)
class Node:
    short: str
    long: str
    optional: bool

    def matches(self, token: str) -> bool:
        upper = token.upper()
        return upper == self.short or upper == self.long


def compile_header(pattern: str) -> tuple[Node, ...]:
    """`[SOURce:]VOLTage[:LEVel]` -> nodes; common commands (`*IDN`) are one node."""
    nodes: list[Node] = []
    for optional, word in re.findall(r"(\[?):?([*A-Za-z]+):?\]?", pattern):
        short = "".join(c for c in word if c.isupper() or c == "*")
        nodes.append(Node(short or word.upper(), word.upper(), bool(optional)))
    return tuple(nodes)


def header_matches(nodes: tuple[Node, ...], tokens: list[str]) -> bool:
    """Every token consumed by the nodes in order; optional nodes may be skipped."""
    if not nodes:
        return not tokens
    head, rest = nodes[0], nodes[1:]
    if tokens and head.matches(tokens[0]) and header_matches(rest, tokens[1:]):
        return True
    return head.optional and header_matches(rest, tokens)


@dataclass(frozen=True)
class Unit:
    """One message unit: `SOUR:CURR 5` -> tokens ["SOUR", "CURR"], query False, params ["5"]."""

    tokens: list[str]
    query: bool
    params: list[str]
    rooted: bool = False  # written with a leading `:`
    common: bool = False  # an IEEE 488.2 common command (`*IDN?`)


def resolve_path(unit: Unit, path: list[str]) -> tuple[Unit, list[str]]:
    """The unit with the current path applied, and the path the next unit continues from."""
    if unit.common:
        return unit, path
    tokens = unit.tokens if unit.rooted else [*path, *unit.tokens]
    return Unit(tokens, unit.query, unit.params, True, False), tokens[:-1]


def is_command_error(error: ScpiError) -> bool:
    """-1xx errors: the parser cannot go on, so the rest of the line is discarded (IEEE 488.2);
    execution errors (-2xx, device errors) leave the following units to run."""
    return -200 < error.code <= -100


_HEADER = re.compile(r"^:?(\*[A-Za-z]+\??|[A-Za-z][A-Za-z0-9]*(?::[A-Za-z][A-Za-z0-9]*)*\??)")


def split_units(line: str) -> list[str]:
    """A program message split at `;` (the simulator has no string parameters to protect)."""
    return [u.strip() for u in line.split(";") if u.strip()]


def parse_unit(text: str) -> Unit:
    match = _HEADER.match(text)
    if match is None:
        raise SYNTAX
    header = match.group(1)
    rest = text[match.end() :]
    if rest and not rest[0].isspace():
        raise SYNTAX
    query = header.endswith("?")
    header = header.rstrip("?")
    # Numeric suffixes (OUTP1, MEAS2) select channels; this instrument has one.
    tokens = [re.sub(r"(?<=[A-Za-z])1$", "", t) for t in header.split(":")]
    params = [p.strip() for p in rest.split(",")] if rest.strip() else []
    if any(not p for p in params):
        raise SYNTAX
    return Unit(tokens, query, params, text.startswith(":"), header.startswith("*"))


_NUMBER = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]*)$")
_PREFIX = {"": 1.0, "M": 1e-3, "U": 1e-6, "K": 1e3}


def number(params: list[str], unit: str, minimum: float, maximum: float) -> float:
    """The one numeric parameter (NR1/NR2/NR3, MIN/MAX/DEF, optional suffix like `mA`)."""
    if not params:
        raise MISSING_PARAM
    if len(params) > 1:
        raise PARAM_NOT_ALLOWED
    text = params[0]
    keyword = text.upper()
    if keyword in ("MIN", "MINIMUM"):
        return minimum
    if keyword in ("MAX", "MAXIMUM"):
        return maximum
    if keyword in ("DEF", "DEFAULT"):
        return max(minimum, 0.0)
    match = _NUMBER.match(text)
    if match is None:
        raise DATA_TYPE
    value = float(match.group(1))
    suffix = match.group(2).upper()
    if suffix:
        if not suffix.endswith(unit.upper()) or suffix[: -len(unit)] not in _PREFIX:
            raise INVALID_SUFFIX
        value *= _PREFIX[suffix[: -len(unit)]]
    if not math.isfinite(value):
        raise DATA_TYPE
    if not minimum <= value <= maximum:
        raise OUT_OF_RANGE
    return value


def boolean(params: list[str]) -> bool:
    if not params:
        raise MISSING_PARAM
    if len(params) > 1:
        raise PARAM_NOT_ALLOWED
    word = params[0].upper()
    if word in ("ON", "1"):
        return True
    if word in ("OFF", "0"):
        return False
    raise DATA_TYPE


def no_params(params: list[str]) -> None:
    if params:
        raise PARAM_NOT_ALLOWED
