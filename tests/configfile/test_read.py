"""Reading TOML: a missing file, text that is not UTF-8, a syntax error and a key declared twice
each come out as one ConfigError line naming the file (and the line, and the key)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from hilmesh.configfile.read import parse_toml, read_toml
from hilmesh.errors import ConfigError


def _error(text: str | bytes, tmp_path: Path) -> str:
    path = tmp_path / "f.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(ConfigError) as err:
        read_toml(path, "profile")
    message = str(err.value)
    assert "\n" not in message and message.startswith(str(path)), message
    return message.removeprefix(str(path))


def test_a_missing_file_names_what_it_is(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        read_toml(tmp_path / "absent.toml", "rig file")
    assert (
        str(err.value)
        == f"{tmp_path / 'absent.toml'}: cannot read rig file (No such file or directory)"
    )


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("a = 1\nb = \n", ": line 2, column 5: not valid TOML (Invalid value)"),
        ("[rig\n", ": line 1, column 5: not valid TOML (Expected ']' at the end of a table"),
        ("a = 1\na = 2\n", ": a: declared twice (duplicate key, line 2, column 6)"),
        ("[x]\nk = 1\n[x]\n", ": x: declared twice (duplicate key, line 3, column 3)"),
        ('name = "x\n', ": line 1, column 10: not valid TOML (Illegal character"),
        (b'name = "\xff"\n', ": line 1: not valid TOML (not UTF-8 text)"),
        (b"a = 1\n\nb = '\xc3'\n", ": line 3: not valid TOML (not UTF-8 text)"),
    ],
)
def test_bad_text_is_one_line_naming_the_line(tmp_path: Path, text: str | bytes, said: str) -> None:
    assert _error(text, tmp_path).startswith(said)


def test_text_and_packaged_resources_read_alike(tmp_path: Path) -> None:
    assert parse_toml("a = 1", "x") == {"a": 1}
    ref = resources.files("hilmesh.vehicle").joinpath("presets", "insight.toml")
    assert read_toml(ref)["vehicle"]["name"]
    with pytest.raises(ConfigError, match=r"^attachment rig\.toml: line 1: not valid TOML"):
        parse_toml("a =", "attachment rig.toml")
