"""Unit conversions remembered across processes, so a daemon starts without importing pint.

pint, and the numpy it imports, cost every daemon about 0.4 CPU-s at start, for the same few unit
strings each time (its spec's, its rating's, its rig's step). What pint answered for a unit text
with no offset (its SI factor and its dimension) is kept here, in memory and in a small JSON file
beside pint's own cache; a later process reads the file and multiplies, as pint does. The file's
name carries this format's number and pint's version; a file that cannot be read is ignored and
written anew. The unit modules decide what is remembered (never an error: a text pint refuses
goes to pint every time, so its message stays pint's).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from fractions import Fraction
from importlib import metadata
from pathlib import Path

FORMAT = 1
Dimension = tuple[Fraction, ...]
Entry = tuple[float, Dimension]  # SI factor, exponents over the base dimensions

_table: dict[str, Entry] | None = None


def table_path(folder: Path | None) -> Path | None:
    """The file the conversions live in, in `folder` (None: kept in memory only)."""
    if folder is None:
        return None
    try:
        version = metadata.version("pint")
    except metadata.PackageNotFoundError:
        return None
    return folder / f"conversions-{FORMAT}-pint-{version}.json"


def _read(path: Path | None) -> dict[str, Entry]:
    if path is None:
        return {}
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        return {
            str(key): (float(factor), tuple(Fraction(e) for e in dim))
            for key, (factor, dim) in raw.items()
        }
    except (OSError, ValueError, TypeError, AttributeError, ZeroDivisionError):
        return {}


def lookup(key: str, folder: Path | None) -> Entry | None:
    """The remembered conversion of `key` ("unit:ohm", "quantity:ms", ...), if any."""
    global _table
    if _table is None:
        _table = _read(table_path(folder))
    return _table.get(key)


def remember(key: str, entry: Entry, folder: Path | None) -> None:
    """Keep `entry` for `key`, and in the file (merged with what other processes wrote there)."""
    global _table
    if _table is None:
        _table = _read(table_path(folder))
    _table[key] = entry
    path = table_path(folder)
    if path is None:
        return
    merged = {**_read(path), **_table}
    text = json.dumps({k: [f, [str(e) for e in d]] for k, (f, d) in sorted(merged.items())})
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as out:
                out.write(text)
            os.replace(tmp, path)  # readers see the old file or the new one, never a part
        finally:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def forget() -> None:
    """Drop what this process remembers (the next lookup reads the file again)."""
    global _table
    _table = None
