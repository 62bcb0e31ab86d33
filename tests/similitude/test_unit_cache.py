"""The shared unit registry read from pint's disk cache: the same answers as without it, and a
cache that cannot be written or read only costs the uncached build."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from hilmesh.similitude import conversions, units
from hilmesh.similitude.units import CACHE_ENV, dimension_of, from_si, to_si

CASES = [
    ("1.45 mohm", "ohm"),
    ("13.6 A*h", "A*s"),
    ("3000 rpm", "rad/s"),
    ("25 kW", "W"),
    (2, "kV"),
]


def answers() -> list[object]:
    out: list[object] = [to_si(value, unit) for value, unit in CASES]
    out += [dimension_of(unit) for _, unit in CASES]
    out.append(from_si(1000.0, "kW"))
    return out


def fresh() -> None:
    units.registry.cache_clear()
    units._parsed_unit.cache_clear()
    conversions.forget()


@pytest.fixture(scope="module")
def plain() -> list[object]:
    """The answers of a registry built without a cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, "")
        fresh()
        out = answers()
        assert units.registry().cache_folder is None
        fresh()
    return out


@pytest.fixture
def rebuilt() -> Iterator[None]:
    """Each registry() in the test built anew; the one after it too (no Unit of a test's registry
    is left in the parse memo for the next test)."""
    fresh()
    yield
    fresh()


def test_the_cached_registry_answers_as_the_uncached_one(
    plain: list[object], rebuilt: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    assert answers() == plain  # the first build writes the cache ...
    assert sorted(folder.glob("*.pickle"))
    fresh()
    assert answers() == plain  # ... the next one reads it
    assert units.registry().cache_folder == folder


def test_a_cache_folder_that_cannot_be_made_costs_only_the_cache(
    plain: list[object], rebuilt: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "cache"))
    assert answers() == plain
    assert units.registry().cache_folder is None


def test_a_cache_cut_short_is_removed_and_written_anew(
    plain: list[object], rebuilt: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    answers()
    pickles = sorted(folder.glob("*.pickle"))
    for item in pickles:  # as a process killed while writing it leaves it
        item.write_bytes(item.read_bytes()[: item.stat().st_size // 2])
    fresh()
    assert answers() == plain
    assert not any(item.exists() for item in pickles)
    fresh()
    answers()
    assert sorted(folder.glob("*.pickle")) == pickles
