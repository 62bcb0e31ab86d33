"""SCPI program and response messages: several units in one line, and what a step costs.

SCPI (IEEE 488.2 program messages) lets one line carry several commands and queries separated
by `;`; a `:` after the `;` goes back to the root of the command tree, so every unit after the
first is written `;:UNIT` (common commands `*XXX` need no colon). The instrument answers all the
queries of the line in one response line, their replies separated by `;`. Pure functions, so
the driver's step path and its time budget can be checked without an instrument.
"""

from __future__ import annotations

from collections.abc import Sequence


def program(units: Sequence[str]) -> str:
    """One program message of several units, each after the first from the root (`;:`)."""
    out: list[str] = []
    for i, unit in enumerate(units):
        if i and not unit.startswith((":", "*")):
            out.append(":" + unit)
        else:
            out.append(unit)
    return ";".join(out)


def responses(line: str) -> list[str]:
    """The replies of one response message: split at `;` outside double-quoted strings (an
    error-queue reply `-222,"Data out of range"` may hold anything between its quotes)."""
    fields: list[str] = []
    current: list[str] = []
    quoted = False
    for char in line:
        if char == '"':
            quoted = not quoted
        if char == ";" and not quoted:
            fields.append("".join(current))
            current = []
        else:
            current.append(char)
    fields.append("".join(current))
    return fields


def lines_per_step(compound: bool, n_measure: int, command_clock: bool) -> int:
    """Lines the driver writes for the slowest step after the first (a change of current
    direction: zero the old direction and verify it, then the new limit and current).

    Compound: the zeroing with its read-back and the error query in one line, then the rest
    with the measurement in a second. Separate: three writes, three read-backs, the error
    query, each measured signal, and the clock's step command."""
    if compound:
        return 2
    return 3 + 3 + 1 + n_measure + (1 if command_clock else 0)


def bytes_per_step(units: Sequence[str], replies: int, reply_bytes: int = 16) -> int:
    """Bytes on the wire for a step's units (each with a one-byte separator or terminator)
    and their replies (`reply_bytes` each, an NR3 number is 15 plus its separator)."""
    return sum(len(u) + 1 for u in units) + replies * reply_bytes
