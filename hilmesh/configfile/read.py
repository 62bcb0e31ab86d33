"""Reading a TOML file or text: every reader goes through here, so a missing file, a file that
is not UTF-8 and a syntax error all read the same, one `ConfigError` line naming the file and,
for a syntax error, the line (and the key, for one declared twice).

Accepts a path or a packaged resource (`importlib.resources`), so a file shipped in an
installed wheel is read the same way as a lab's own.
"""

from __future__ import annotations

import re
import tomllib
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from hilmesh.errors import ConfigError

_AT = re.compile(r"\s*\(at (?:line (\d+), column (\d+)|end of document)\)\s*$")
_KEY = re.compile(r"^\s*\[*\s*([^=\]]+?)\s*(?:\]|=)")


def read_toml(source: str | Path | Traversable, what: str = "file") -> dict[str, Any]:
    """Parse the TOML file `source`; `what` names it in the message when it cannot be read
    ("rig file", "profile", ...)."""
    where = str(source)
    try:
        raw = (source if isinstance(source, Traversable) else Path(source)).read_bytes()
    except OSError as exc:
        raise ConfigError(where, f"cannot read {what} ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(where, "not valid TOML (not UTF-8 text)", f"line {line}") from None
    return parse_toml(text, where)


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """Parse TOML text that `where` names (a file, a packaged preset, a recording's attachment)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _decode_error(str(exc), text, where) from None


def _decode_error(message: str, text: str, where: str) -> ConfigError:
    found = _AT.search(message)
    problem = message[: found.start()] if found else message
    lines = text.splitlines()
    if found and found.group(1):
        line, column = int(found.group(1)), int(found.group(2))
        at = f"line {line}, column {column}"
    else:  # tomllib says "end of document" when a key is overwritten by a table
        line, at = len(lines), f"line {len(lines)}"
    if "overwrite" in problem or "twice" in problem:
        key = _key_at(lines, line)
        return ConfigError(where, f"declared twice (duplicate key, {at})", key or at)
    return ConfigError(where, f"not valid TOML ({problem})", at)


def _key_at(lines: list[str], line: int) -> str | None:
    """The key a line declares (`name = ...`, `[table]`), for a duplicate's message."""
    if not 1 <= line <= len(lines):
        return None
    key = _KEY.match(lines[line - 1])
    return key.group(1).strip().strip('"') if key else None
