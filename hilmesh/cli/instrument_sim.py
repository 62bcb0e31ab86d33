"""`hilmesh instrument-sim`: a simulated instrument with a component model behind it.

A battery, ultracapacitor or fuel cell sits on a SCPI supply / load speaking the dialect of a
command profile; an engine or motor sits on a dyno controller speaking the AK protocol. Either
is served over a pty (serial) or a TCP port, so the real `scpi+...` / `ak+...` drivers run end
to end without hardware. It prints one
line when it is ready (`hilmesh instrument-sim: pty /dev/pts/N` or `... tcp 127.0.0.1:PORT`) so
scripts and tests wait for that line instead of sleeping, and exits cleanly on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from typing import TYPE_CHECKING, Any, TextIO

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.plants import FORMS, PLANTS  # PyBaMM itself is imported only for --plant pybamm

if TYPE_CHECKING:
    from hilmesh.emulators.instrument import Server

MODELS = ("battery", "ultracap", "fuelcell", "engine", "motor")
DYNO = ("engine", "motor")  # on a dyno controller speaking the AK protocol (STX ... ETX)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "instrument-sim",
        help="simulated SCPI instrument on a pty or TCP port (a component model behind it)",
        description="Serve a simulated bidirectional supply / load speaking SCPI until SIGTERM.",
    )
    parser.add_argument(
        "--model",
        required=True,
        choices=MODELS,
        help="the component behind the instrument (engine, motor: an AK dyno; others: SCPI)",
    )
    parser.add_argument("--rating", required=True, metavar="NAME", help="rating name or TOML path")
    _add_transport(parser)
    _add_wire(parser)
    _add_plant(parser)
    for name, unit in (("voltage", "V"), ("current", "A"), ("power", "W")):
        parser.add_argument(
            f"--max-{name}",
            type=float,
            metavar=unit,
            help=f"the instrument's {name} range (default: the profile's [instrument])",
        )
    parser.add_argument(
        "--trace",
        action="store_true",
        help="print every line received (`> `) and sent (`< `) on stderr",
    )
    parser.set_defaults(func=run)


def _add_transport(parser: argparse.ArgumentParser) -> None:
    """Where the instrument is served: a pty, a TCP port or a CAN interface (and its bus)."""
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT (0: any)")
    where.add_argument(
        "--can",
        metavar="INTERFACE",
        help="a CAN device (motor: inverter on a dyno, battery: behind a BMS) on a python-can "
        "interface: socketcand (served on 127.0.0.1, --bus-option port=N, default a free one), "
        "udp_multicast (across processes, inside a network namespace), virtual "
        "(this process only), socketcan ...",
    )
    can = parser.add_argument_group("CAN device (--can)")
    can.add_argument(
        "--channel", help="bus channel (udp_multicast: 239.74.163.2, socketcand: can0)"
    )
    can.add_argument("--can-map", metavar="NAME", help="CAN map: built-in name or TOML path")
    can.add_argument("--dbc", metavar="FILE", help="DBC file instead of the map's")
    can.add_argument(
        "--bus-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="python-can Bus argument, repeatable (e.g. port=43114)",
    )
    can.add_argument(
        "--cmd-timeout",
        type=float,
        default=0.1,
        metavar="S",
        help="fault COMMAND_TIMEOUT after S seconds without a command while enabled",
    )


def _add_wire(parser: argparse.ArgumentParser) -> None:
    """How the instrument talks and keeps time: baud, watchdog, command profile, clock."""
    parser.add_argument(
        "--baud",
        type=float,
        default=0.0,
        metavar="N",
        help="emulate wire time at N baud (10 bits per byte; default none)",
    )
    parser.add_argument(
        "--watchdog",
        type=float,
        default=0.0,
        metavar="S",
        help="output off after S seconds without a command (default off)",
    )
    parser.add_argument(
        "--profile",
        default="generic",
        metavar="NAME",
        help="command profile: built-in name or TOML path (default generic)",
    )
    parser.add_argument(
        "--clock",
        choices=("wall", "command"),
        default="wall",
        help="wall: the model follows real time; command: only SIM:STEP <dt>",
    )


def _add_plant(parser: argparse.ArgumentParser) -> None:
    """What is behind the terminals and how it starts."""
    parser.add_argument("--soc", type=float, metavar="X", help="initial SOC of a battery (0..1)")
    parser.add_argument(
        "--plant",
        choices=PLANTS,
        default="1rc",
        help="what is on the terminals: 1rc (the rating's model, default) or pybamm (an "
        "electrochemical lead-acid battery scaled to the rating; --initial V_rest=V starts it "
        "at a rest voltage)",
    )
    parser.add_argument(
        "--plant-model",
        choices=FORMS,
        help="PyBaMM's lead-acid model for --plant pybamm (default: fitted if shipped, else loqs)",
    )
    parser.add_argument(
        "--initial",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="initial condition of the model (SI), repeatable, e.g. V_OC=2.0",
    )


def _conditions(args: argparse.Namespace) -> dict[str, float]:
    conditions: dict[str, float] = {}
    for item in args.initial:
        name, sep, text = item.partition("=")
        try:
            conditions[name.strip()] = float(text)
        except ValueError:
            raise ConfigError("--initial", f"expected NAME=VALUE, got {item!r}") from None
        if not sep or not name.strip():
            raise ConfigError("--initial", f"expected NAME=VALUE, got {item!r}")
    if args.soc is not None:
        if args.model != "battery":
            raise ConfigError("--soc", f"only a battery has a SOC (model {args.model})")
        conditions["SOC"] = args.soc
    return conditions


def _scpi_server(args: argparse.Namespace, rating: Any, trace: TextIO | None) -> Server:
    from hilmesh.emulators.instrument import Instrument, Server, plant_for
    from hilmesh.plants import plant_model
    from hilmesh.stations.links.scpi_profile import load_profile

    profile = load_profile(args.profile)
    model = plant_model(rating, args.plant, args.plant_model)
    try:
        plant = plant_for(model, **_conditions(args))
    except ValueError as exc:
        raise HilmeshError(str(exc)) from None
    ranges = {
        f"max_{name}": value
        for name in ("voltage", "current", "power")
        if (value := getattr(args, f"max_{name}")) is not None
    }
    if any(not 0 < v < 1e12 for v in ranges.values()):
        raise ConfigError("instrument-sim", "--max-voltage/--max-current/--max-power must be > 0")
    instrument = Instrument(
        plant,
        dataclasses.replace(profile.emulation, **ranges),
        measured_current=profile.measured_current,
        clock=args.clock,
        watchdog=args.watchdog,
    )
    return Server(instrument, baud=args.baud, terminator=profile.terminator, trace=trace)


def _ak_server(args: argparse.Namespace, rating: Any, trace: TextIO | None) -> Server:
    from hilmesh.components import registry
    from hilmesh.emulators.instrument import Server
    from hilmesh.emulators.instrument.ak import AkDyno

    if args.plant != "1rc" or args.plant_model is not None:
        raise ConfigError("instrument-sim", f"the {args.model} dyno has no --plant choice")
    if args.clock != "wall" or args.initial or args.soc is not None:
        raise ConfigError(
            "instrument-sim",
            f"a {args.model} dyno has no state: no --clock command, --initial or --soc",
        )
    dyno = AkDyno(registry.model(rating), watchdog=args.watchdog)
    return Server(dyno, baud=args.baud, start="\x02", terminator="\x03", trace=trace)


def _can_device(args: argparse.Namespace, rating: Any, trace: TextIO | None) -> int:
    import threading

    from hilmesh.emulators.can.serve import serve

    if args.plant != "1rc" or args.plant_model is not None or args.clock != "wall":
        raise ConfigError("instrument-sim", "a CAN device takes no --plant or --clock")
    if not args.cmd_timeout > 0:
        raise ConfigError("instrument-sim", "--cmd-timeout must be > 0")
    options: dict[str, Any] = {}
    for item in args.bus_option:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError("--bus-option", f"expected NAME=VALUE, got {item!r}")
        options[name.strip()] = int(text) if text.strip().lstrip("-").isdigit() else text
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    device = serve(
        args.can,
        args.channel,
        rating,
        map_name=args.can_map,
        dbc=args.dbc,
        conditions=_conditions(args),
        bus_options=options,
        cmd_timeout=args.cmd_timeout,
        stop=stop,
        ready=lambda where: print(f"hilmesh instrument-sim: {where}", flush=True),
        trace=trace,
    )
    print(f"hilmesh instrument-sim: stopped ({len(device.events)} events)", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    from hilmesh.components import registry

    if args.baud < 0 or args.watchdog < 0:
        raise ConfigError("instrument-sim", "--baud and --watchdog must be >= 0")
    rating = registry.rating(args.rating, kind=args.model)
    if rating.component != args.model:
        raise ConfigError(args.rating, f"is a {rating.component} rating, not a {args.model}")
    trace = sys.stderr if args.trace else None
    if args.can:
        return _can_device(args, rating, trace)
    server = (
        _ak_server(args, rating, trace) if args.model in DYNO else _scpi_server(args, rating, trace)
    )
    try:
        if args.pty:
            where = f"pty {server.open_pty()}"
        else:
            try:
                where = f"tcp 127.0.0.1:{server.listen_tcp(args.tcp)}"
            except OSError as exc:
                raise HilmeshError(
                    f"cannot listen on 127.0.0.1:{args.tcp}: {exc.strerror}"
                ) from None
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: server.stop())
        print(f"hilmesh instrument-sim: {where}", flush=True)
        server.run()
    finally:
        server.close()
    print(f"hilmesh instrument-sim: stopped after {server.lines} lines", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m hilmesh.cli.instrument_sim ...`: this one command without loading the others."""
    parser = argparse.ArgumentParser(prog="hilmesh")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["instrument-sim", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args))
    except HilmeshError as exc:
        print(f"hilmesh instrument-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
