"""`hilmesh ...`: thin sub-commands that parse, call the library and print.

Each sub-command lives in its own module here with `register(subparsers)`; the module sets
`func` on its parser to a function `(args) -> int`. Errors a user can fix print as one line.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hilmesh import __version__
from hilmesh.errors import HilmeshError

# Module names under hilmesh.cli, in the order `hilmesh --help` lists them.
COMMANDS: tuple[str, ...] = (
    "demo",
    "up",
    "node",
    "scale",
    "components",
    "groups",
    "router",
    "station",
    "simhost",
    "coordinator",
    "ctl",
    "instrument_sim",
    "record",
    "log",
    "replay",
    "analyze",
    "characterize",
    "similarity",
    "validate",
    "certs",
    "acl",
    "relay",
    "view",
    "topic",
    "station_info",
    "rig",
    "rt",
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with `only`, just that sub-command's module is imported (daemons start fast:
    some commands pull in scipy or matplotlib, which every other command would pay for)."""
    parser = argparse.ArgumentParser(
        prog="hilmesh",
        description="Distributed hardware-in-the-loop mesh for hybrid-electric powertrain labs.",
    )
    parser.add_argument("--version", action="version", version=f"hilmesh {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"hilmesh.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hilmesh.cli.{name}":
                continue  # sub-command not part of this build
            raise
        module.register(sub)
    return parser


def _chosen(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if arg.startswith("-"):
            return None  # options before the command (--help, --version): the full parser
        name = arg.replace("-", "_")
        return name if name in COMMANDS else None
    return None


def _alias(argv: list[str]) -> list[str]:
    """`hilmesh station info RIG NAME` is `hilmesh station-info RIG NAME` (a station daemon is
    `hilmesh station NAME --rig RIG`: a rig path after `info` tells the two apart)."""
    if len(argv) >= 3 and argv[:2] == ["station", "info"] and not argv[2].startswith("-"):
        return ["station-info", *argv[2:]]
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    argv = _alias(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser(_chosen(argv))
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except HilmeshError as exc:
        print(f"hilmesh {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
