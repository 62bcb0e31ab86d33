"""The built-in component kinds, their specs and ratings, and the Model for each kind.

Specs live in `hilmesh/components/specs/<kind>.toml`, ratings in
`hilmesh/components/ratings/<name>.toml` (package data, found with importlib.resources so an
installed wheel works like the source tree). Anywhere a name is accepted a path to a TOML
file is accepted too, so a lab can keep its own ratings next to its rig files.
Loaded specs and ratings are cached: a file is parsed once per process (a path is re-read
when its modification time changes).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from importlib import resources
from pathlib import Path

from hilmesh.components.base import Model
from hilmesh.components.battery import BatteryModel
from hilmesh.components.engine import EngineModel
from hilmesh.components.fuelcell import FuelCellModel
from hilmesh.components.motor import MotorModel
from hilmesh.components.ultracap import UltracapModel
from hilmesh.configfile.packaged import Found, Shelf
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError
from hilmesh.similitude.spec import Rating, Spec

_MODELS: dict[str, Callable[[Rating, Spec], Model]] = {
    "battery": BatteryModel,
    "ultracap": UltracapModel,
    "motor": MotorModel,
    "engine": EngineModel,
    "fuelcell": FuelCellModel,
}


def kinds() -> tuple[str, ...]:
    """The component kinds that have a model (and a built-in spec)."""
    return tuple(_MODELS)


SPECS = Shelf("spec", "hilmesh.components", "specs")
RATINGS = Shelf("rating", "hilmesh.components", "ratings")


def _data_dir(name: str) -> Path:
    return Path(str(resources.files("hilmesh.components").joinpath(name)))


def _file(found: Found) -> tuple[Path, int]:
    """The file's resolved path and modification time: the key of the parse caches."""
    path = Path(str(found.source)).resolve()
    try:
        return path, path.stat().st_mtime_ns
    except OSError as e:
        raise ConfigError(str(path), f"cannot read file: {e.strerror}") from None


def spec(kind_or_path: str | Path) -> Spec:
    """The Spec of a built-in kind (`"battery"`) or of a spec TOML file."""
    if not SPECS.is_path(kind_or_path) and str(kind_or_path) not in _MODELS:
        raise ConfigError(
            "spec", f"unknown component kind (known: {', '.join(kinds())})", str(kind_or_path)
        )
    return _spec_file(*_file(SPECS.find(kind_or_path)))


@cache
def _spec_file(path: Path, mtime: int) -> Spec:
    from hilmesh.similitude.load import load_spec

    return load_spec(path)


def ratings(kind: str | None = None) -> tuple[str, ...]:
    """Names of the built-in ratings, all or of one kind, sorted."""
    if kind is not None and kind not in _MODELS:
        raise ConfigError("ratings", f"unknown component kind (known: {', '.join(kinds())})", kind)
    names = RATINGS.names()
    if kind is None:
        return names
    return tuple(n for n in names if _component_of(*_file(RATINGS.find(n))) == kind)


def rating(name_or_path: str | Path, kind: str | None = None) -> Rating:
    """A built-in rating by name (`"odyssey-pc680"`) or a rating TOML file.

    With `kind`, the rating must be of that kind: a battery station given a motor rating is a
    configuration error, not something to discover mid-run.
    """
    listed = ratings(kind) if kind is not None else None
    path, mtime = _file(RATINGS.find(name_or_path, listed))
    component = _component_of(path, mtime)
    if kind is not None and component != kind:
        raise ConfigError(
            str(path), f"is a {component!r} rating, expected a {kind!r} one", "rating.component"
        )
    return _rating_file(path, mtime, component)


@cache
def _component_of(path: Path, mtime: int) -> str:
    """The `[rating] component` of a rating file, read before its spec is known."""
    head = read_toml(path, "rating file").get("rating")
    component = head.get("component") if isinstance(head, dict) else None
    if not isinstance(component, str):
        raise ConfigError(str(path), 'missing [rating] component = "<kind>"', "rating.component")
    if component not in _MODELS:
        raise ConfigError(
            str(path),
            f"unknown component kind {component!r} (known: {', '.join(kinds())})",
            "rating.component",
        )
    return component


@cache
def _rating_file(path: Path, mtime: int, component: str) -> Rating:
    from hilmesh.similitude.load import load_rating

    return load_rating(path, spec(component))


def model(rating: Rating, spec_: Spec | None = None) -> Model:
    """The Model of the rating's kind, built from the rating (and the kind's built-in spec)."""
    factory = _MODELS.get(rating.component)
    if factory is None:
        raise ConfigError(
            rating.origin, f"no model for component kind {rating.component!r}", "rating.component"
        )
    return factory(rating, spec_ if spec_ is not None else spec(rating.component))
