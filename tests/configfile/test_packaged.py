"""One lookup for a packaged name or a file: names first, paths when they look like paths, and
one error listing the packaged names when it is neither."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hilmesh.configfile.packaged import Shelf
from hilmesh.errors import ConfigError

RATINGS = Shelf("rating", "hilmesh.components", "ratings")
PRESETS = Shelf("vehicle", "hilmesh.vehicle", "presets", fold_case=True)
CYCLES = Shelf("cycle", "hilmesh.vehicle", "data/cycles", suffix=".csv", fold_case=True)


def test_names_are_the_shipped_files() -> None:
    assert "odyssey-pc680" in RATINGS.names()
    assert CYCLES.names() == ("hwfet", "udds", "us06")
    found = RATINGS.find("odyssey-pc680")
    assert found.packaged and found.name == "odyssey-pc680"
    assert found.source.is_file() and found.where.endswith("odyssey-pc680.toml")


def test_case_folds_where_asked() -> None:
    assert PRESETS.find(" Insight ").name == "insight"
    with pytest.raises(ConfigError):
        RATINGS.find("ODYSSEY-PC680")


def test_a_path_is_a_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mine = tmp_path / "odyssey-pc680.toml"  # a lab's file of the same name as a shipped one
    mine.write_text("")
    assert RATINGS.find(str(mine)).where == str(mine)
    assert not RATINGS.find(mine).packaged
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mycar").write_text("")
    assert PRESETS.find("mycar").where == "mycar"  # not packaged, but a file here
    assert PRESETS.find("insight").packaged  # a packaged name wins over nothing
    assert os.path.exists("odyssey-pc680.toml") and not RATINGS.find("odyssey-pc680.toml").packaged


def test_neither_is_one_error_listing_the_names(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        RATINGS.find("odyssey-pc68", listed=("odyssey-pc680", "deka-6tagm"))
    assert str(err.value) == (
        "rating 'odyssey-pc68': no packaged rating of that name and no such file "
        "(packaged: odyssey-pc680, deka-6tagm; or a path to a .toml file)"
    )
    with pytest.raises(ConfigError) as err:
        CYCLES.find(str(tmp_path / "nedc.csv"))
    assert "cannot read cycle file (no such file; packaged: hwfet, udds, us06)" in str(err.value)
    for sneaky in ("../ratings/odyssey-pc680", ".hidden", ""):
        assert RATINGS.packaged(sneaky) is None
