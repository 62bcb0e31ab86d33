"""A packaged name or a file: the one lookup behind every argument that takes either.

A rating, a spec, a vehicle preset, a drive cycle, a SCPI profile, a CAN map, a stand-in battery:
each is the name of a file the package ships (found with `importlib.resources`, so an installed
wheel answers like the source tree) or a path to a lab's own file. A `Shelf` is one such folder;
`find` turns what the user wrote into the file to read, or one `ConfigError` that lists the
packaged names when it is neither.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from hilmesh.errors import ConfigError


@dataclass(frozen=True)
class Found:
    """The file a name or path stands for; `name` is the packaged name (None for a path)."""

    source: Traversable
    name: str | None = None

    @property
    def packaged(self) -> bool:
        return self.name is not None

    @property
    def where(self) -> str:
        """How messages name the file: its path."""
        return str(self.source)


@dataclass(frozen=True)
class Shelf:
    """The files of one kind a package ships: `Shelf("rating", "hilmesh.components", "ratings")`.

    A name is looked up here first; text with a path separator or ending in `suffix` is a path.
    `fold_case`: a name is found whatever its case (`US06` is the packaged `us06`)."""

    what: str
    package: str
    folder: str = ""
    suffix: str = ".toml"
    fold_case: bool = False

    def _folder(self) -> Traversable:
        root = resources.files(self.package)
        return root.joinpath(self.folder) if self.folder else root

    def names(self) -> tuple[str, ...]:
        """The packaged names, sorted."""
        end = len(self.suffix)
        return tuple(
            sorted(
                p.name[:-end]
                for p in self._folder().iterdir()
                if p.name.endswith(self.suffix) and p.is_file()
            )
        )

    def packaged(self, name: str) -> Found | None:
        """The packaged file `name`, or None."""
        key = name.strip().lower() if self.fold_case else name
        if not key or any(c in key for c in "/\\") or key.startswith("."):
            return None
        ref = self._folder().joinpath(key + self.suffix)
        return Found(ref, key) if ref.is_file() else None

    def is_path(self, text: str | Path) -> bool:
        """Whether `text` is meant as a path rather than a packaged name."""
        if isinstance(text, Path):
            return True
        return "/" in text or "\\" in text or text.lower().endswith(self.suffix)

    def find(self, name_or_path: str | Path, listed: Iterable[str] | None = None) -> Found:
        """The packaged file of that name, else the file at that path; else one error listing
        the packaged names (`listed` narrows them: a battery's ratings for a battery)."""
        if not self.is_path(name_or_path):
            found = self.packaged(str(name_or_path))
            if found is not None:
                return found
        path = Path(name_or_path)
        if path.is_file():
            return Found(path)
        raise self.unknown(str(name_or_path), listed, as_path=self.is_path(name_or_path))

    def unknown(
        self, text: str, listed: Iterable[str] | None = None, as_path: bool = False
    ) -> ConfigError:
        """The error for what is neither a packaged name nor a file: it lists the names."""
        names = ", ".join(self.names() if listed is None else listed) or "none"
        if as_path:
            return ConfigError(
                text, f"cannot read {self.what} file (no such file; packaged: {names})"
            )
        return ConfigError(
            f"{self.what} {text!r}",
            f"no packaged {self.what} of that name and no such file "
            f"(packaged: {names}; or a path to a {self.suffix} file)",
        )
