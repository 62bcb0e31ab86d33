"""`hilmesh log info|recover|export FILE`: look into, repair and convert MCAP logs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "log",
        help="inspect, recover or export an MCAP log",
        description="Inspect, recover or export hilmesh MCAP logs.",
        epilog="examples:\n  hilmesh log info run.mcap\n"
        "  hilmesh log export run.mcap --format foxglove",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)

    info = sub.add_parser(
        "info",
        help="channels, counts, duration, missing steps, events",
        description="Channels, message counts, duration, missing steps per channel (from the "
        "step k in `sequence`) and events by kind.",
        epilog="example: hilmesh log info hilmesh-out/demo-20260101-120000-000.mcap --json",
    )
    info.add_argument("file", metavar="FILE")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=run_info)

    rec = sub.add_parser(
        "recover",
        help="rebuild an indexed file from a cut-short one",
        description="Write every message that reached the disk into a valid, indexed MCAP file "
        "(for a recorder that was killed or lost power).",
        epilog="example: hilmesh log recover run.mcap -o run.fixed.mcap",
    )
    rec.add_argument("file", metavar="FILE")
    rec.add_argument("-o", "--out", metavar="OUT", help="output (default FILE.recovered.mcap)")
    rec.set_defaults(func=run_recover)

    mer = sub.add_parser(
        "merge",
        help="join the recordings of a rig's sites into one, on one timeline",
        description="Join the recordings of a rig's sites into one MCAP: each file's clock "
        "offset from the first is estimated from the messages both recorded (a step's inputs "
        "and outputs go both ways) and taken off its times; a message recorded at several "
        "sites is written once; the offsets are in the metadata record hilmesh.merge.",
        epilog="example: hilmesh log merge lab/battery-*.mcap office/battery-*.mcap -o run.mcap",
    )
    mer.add_argument("files", nargs="+", metavar="FILE")
    mer.add_argument("-o", "--out", required=True, metavar="OUT", help="the merged MCAP")
    mer.set_defaults(func=run_merge)
    _add_export(sub)


def _add_export(sub: argparse._SubParsersAction) -> None:
    exp = sub.add_parser(
        "export",
        help="export to CSV, MATLAB or a Foxglove-readable MCAP",
        description="csv: one file per channel with k, t, signals, src, log_time_ns; with "
        "--wide one table, a row per step k, units in the headers. mat: a MATLAB file "
        "(scipy.io.savemat), a struct per channel. foxglove: an MCAP with JSON messages and "
        "jsonschemas, events also as foxglove.Log on /hil/<rig>/events, on the sim timeline "
        "(a cycle spans its own length) or the wall clock.",
        epilog="examples:\n"
        "  hilmesh log export run.mcap --format foxglove            # -> run.foxglove.mcap\n"
        "  hilmesh log export run.mcap --format foxglove --time wall -o run-wall.mcap\n"
        "  hilmesh log export run.mcap --format csv --wide           # -> run.wide.csv\n"
        "  hilmesh log export run.mcap --format csv -o csv/          # one CSV per channel\n"
        "  hilmesh log export run.mcap --format mat                  # -> run.mat",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    exp.add_argument("file", metavar="FILE")
    exp.add_argument("--format", required=True, choices=("csv", "foxglove", "mat"))
    exp.add_argument(
        "-o",
        "--out",
        metavar="OUT",
        help="file (foxglove, mat, csv --wide) or directory (csv) to write; default beside FILE: "
        "FILE.foxglove.mcap, FILE.mat, FILE.wide.csv, FILE-csv/",
    )
    exp.add_argument(
        "--wide", action="store_true", help="csv: one table, a row per step k (units in headers)"
    )
    exp.add_argument(
        "--time",
        choices=("sim", "wall"),
        default="sim",
        help="foxglove: the timeline, step k at k x step (sim, default) or receive time (wall)",
    )
    exp.set_defaults(func=run_export)


def run_info(args: argparse.Namespace) -> int:
    from hilmesh.record.info import format_info, log_info

    info = log_info(args.file)
    if args.json:
        print(json.dumps(info.to_dict(), indent=2, sort_keys=True))
    else:
        print(format_info(info))
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from hilmesh.record.recover import recover

    report = recover(args.file, args.out)
    print(f"hilmesh log recover: {report.line()}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from hilmesh.errors import ConfigError, HilmeshError
    from hilmesh.record import export

    src = Path(args.file)
    if not src.is_file():
        raise ConfigError(str(src), "no such file")
    if args.wide and args.format != "csv":
        raise ConfigError("--wide", "only with --format csv")
    if args.time != "sim" and args.format != "foxglove":
        raise ConfigError("--time", "only with --format foxglove")
    default = {
        "foxglove": src.with_name(f"{src.stem}.foxglove.mcap"),
        "mat": src.with_name(f"{src.stem}.mat"),
        "csv": src.with_name(f"{src.stem}.wide.csv" if args.wide else f"{src.stem}-csv"),
    }[args.format]
    out = Path(args.out) if args.out else default
    try:
        if args.format == "csv" and not args.wide:
            files = export.export_csv(src, out)
            print(f"hilmesh log export: {len(files)} CSV file(s) in {out}")
        elif args.format == "csv":
            rows = export.export_wide_csv(src, out)
            print(f"hilmesh log export: {rows} steps, one row each -> {out}")
        elif args.format == "mat":
            n = export.export_mat(src, out)
            print(f"hilmesh log export: {n} channels as MATLAB structs -> {out}")
        else:
            from hilmesh.record.foxglove import export_foxglove

            report = export_foxglove(src, out, args.time)
            print(f"hilmesh log export: {report.line(out)}")
    except OSError as exc:
        raise HilmeshError(f"cannot write {out}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise HilmeshError(f"{out}: {exc}") from None
    return 0


def run_merge(args: argparse.Namespace) -> int:
    from hilmesh.errors import ConfigError, HilmeshError
    from hilmesh.record.merge import merge

    for name in args.files:
        if not Path(name).is_file():
            raise ConfigError(name, "no such file")
    try:
        report = merge(args.files, args.out)
    except OSError as exc:
        raise HilmeshError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(f"hilmesh log merge: {report.line()}")
    return 0
