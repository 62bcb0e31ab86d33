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

# Sub-commands in the order `hilmesh --help` lists them, with the one line it shows for each
# (`hilmesh --help` imports none of their modules; a test keeps these lines equal to theirs).
SUMMARIES: dict[str, str] = {
    "demo": "run the thesis's chapter-5 battery experiment end to end",
    "up": "bring a whole rig up on this machine (router, stations, coordinator, recorder, sim "
    "host) and run it",
    "node": "run nodes of a rig in one process (station:NAME, coordinator, recorder, simhost)",
    "scale": "scale/rescale gains and similarity between a prototype and a hardware rating",
    "components": "list the built-in component kinds and their ratings",
    "groups": "the pi-groups of a component (dimensional set method)",
    "router": "run a Zenoh router (the hub stations and daemons connect to)",
    "station": "run one station daemon (one instrument through a driver); `station info`: ask a "
    "running one",
    "simhost": "run the simulation host of a rig",
    "coordinator": "run the coordinator of a rig",
    "ctl": "status and control of a running coordinator, its events, a live status table",
    "instrument_sim": "simulated SCPI instrument on a pty or TCP port (a component model behind "
    "it)",
    "record": "record a rig's traffic to MCAP",
    "log": "inspect, recover or export an MCAP log",
    "replay": "republish a recorded run into the mesh",
    "analyze": "compare hardware responses with a reference (bias, RMS, max error)",
    "characterize": "fit a battery's 1-RC parameters (or an ultracapacitor's C, R) to its "
    "measurements",
    "similarity": "predict the HIL error of a hardware unit from its pi-groups, and which cause "
    "(a group, or the hardware's window) is to blame",
    "validate": "rerun the thesis's simulation cases (motor, batteries, engine, fuel cell) and "
    "print each result beside the thesis's number",
    "certs": "make a CA and daemon certificates (TLS, mutual TLS)",
    "acl": "print the router's access control for a rig",
    "relay": "forward a TCP port with delay, jitter, loss, a bandwidth cap, cuts (a long link)",
    "view": "show a running rig live in Foxglove (WebSocket server)",
    "topic": "list, echo or time the keys of a running rig",
    "station_info": "rating, envelope, driver, state and counters of a running station",
    "test": "run HIL scenarios (steps, verbs, checks) on a rig and judge them on the recording",
    "report": "one self-contained HTML page of a run: verdicts, numbers, plots, events, rig",
    "rig": "static checks of rig files (no network)",
    "rt": "real time: the machine's floor at a step rate (`rt check`)",
}
COMMANDS: tuple[str, ...] = tuple(SUMMARIES)
DESCRIPTION = "Distributed hardware-in-the-loop mesh for hybrid-electric powertrain labs."
EPILOG = """\
Every command that works on one rig takes the rig file first: `hilmesh up RIG`,
`hilmesh ctl RIG status`, `hilmesh station RIG NAME`, `hilmesh topic list RIG`
(or `--rig FILE` anywhere). `hilmesh COMMAND --help` for each command's own."""


def _top() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(
        prog="hilmesh",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hilmesh {__version__}")
    # (a prog given here spares argparse a help formatter, and its terminal-size probe)
    return parser, parser.add_subparsers(dest="command", metavar="COMMAND", prog="hilmesh")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with `only`, just that sub-command's module is imported (daemons start fast:
    some commands pull in scipy or matplotlib, which every other command would pay for)."""
    parser, sub = _top()
    for name in COMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"hilmesh.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hilmesh.cli.{name}":
                continue  # sub-command not part of this build
            raise
        module.register(sub)
    return parser


def summary_parser() -> argparse.ArgumentParser:
    """`hilmesh --help`, `--version` and a mistyped command: every command by its one line,
    none of their modules imported."""
    parser, sub = _top()
    for name, text in SUMMARIES.items():
        sub.add_parser(name.replace("_", "-"), help=text, add_help=False)
    return parser


def _chosen(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if arg.startswith("-"):
            return None  # options before the command (--help, --version): the summary
        name = arg.replace("-", "_")
        return name if name in COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = _chosen(argv)
    parser = build_parser(chosen) if chosen is not None else summary_parser()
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
