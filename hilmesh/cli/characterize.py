"""`hilmesh characterize`: a unit's model parameters from its own measurements (thesis Sec. 5.1.1).

Either from a log (`--from-csv FILE`, columns t,I,V) or by running the FreedomCar power-assist
profile on a station of a rig (`RIG STATION` or `STATION --rig RIG`, the log is written with
`-o`). Prints the battery-level values with 95 % intervals and r^2 the way Table 5-2 does, per
cell below; with `--out` writes a rating TOML (fitted per-cell values, the rest from `--like`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError, HilmeshError

if TYPE_CHECKING:
    from hilmesh.characterize.fit import BatteryFit, UltracapFit
    from hilmesh.characterize.measurement import Measurement
    from hilmesh.similitude.spec import Rating

COMPONENTS = ("battery", "ultracap")
HOLDS = ("linear", "zoh")  # hilmesh.characterize.fit.HOLDS, without importing scipy for --help
PROFILES = ("freedomcar-50wh",)  # hilmesh.characterize.profile.PROFILES
EPILOG = """\
examples:
  hilmesh characterize --from-csv log.csv                          # header t,I,V (s, A, V)
  hilmesh characterize --from-csv cycler.csv --columns "t=Time,I=Current (mA),V=Voltage"
  hilmesh characterize --from-csv log.csv --out my.toml --name my-pack --like odyssey-pc680
  hilmesh characterize deploy/rigs/battery.toml cycler -o cycler.csv   # or cycler --rig RIG

--from-csv reads headers with units, `t (s)`, `I (mA)`, `V [V]`, converting to SI; components:
battery, ultracap; profiles: freedomcar-50wh; --like takes a rating of the component (see
`hilmesh components`).
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "characterize",
        help="fit a battery's 1-RC parameters (or an ultracapacitor's C, R) to its measurements",
        description="Dynamic-current regression of thesis Eqs. 5.3-5.5 (erratum 13) on a log "
        "(--from-csv) or on a profile run on a station of a rig (RIG STATION).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig_pos", nargs="?", metavar="RIG", help="rig TOML file naming STATION")
    p.add_argument("station", nargs="?", metavar="STATION", help="station of RIG to run on")
    p.add_argument(
        "--from-csv", metavar="FILE", help="fit a log with columns t, I, V (units in the headers)"
    )
    p.add_argument(
        "--columns",
        metavar="MAP",
        help="which CSV columns are t, I, V: t=Time,I=Current (mA),V=Voltage",
    )
    p.add_argument("--rig", metavar="FILE", help="rig TOML file naming STATION (instead of RIG)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="router endpoint")
    p.add_argument("--component", choices=COMPONENTS, help="what the log measured (battery)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cells", type=int, metavar="N", help="cells in series (per-cell values)")
    p.add_argument("--out", metavar="RATING.toml", help="write the fitted unit as a rating")
    p.add_argument("--name", help="name of the written rating")
    p.add_argument("--like", metavar="RATING", help="rating giving Q, V_nom, limits, tables")
    fit = p.add_argument_group("regression")
    fit.add_argument(
        "--hold",
        choices=HOLDS,
        default="linear",
        help="current between samples: linear (Eq. 5.4, default) or zoh (held, as a cycler)",
    )
    fit.add_argument("--rested", action="store_true", help="the log starts at rest (I_c,0 = 0)")
    fit.add_argument(
        "--charge-term", action="store_true", help="fit V_OC's drift with the charge drawn"
    )
    fit.add_argument("--tau-min", type=float, metavar="S", help="tau search lower bound")
    fit.add_argument("--tau-max", type=float, metavar="S", help="tau search upper bound")
    run = p.add_argument_group("profile run (RIG STATION)")
    run.add_argument("--profile", default="freedomcar-50wh", choices=PROFILES)
    run.add_argument(
        "--scale", metavar="X", help="fraction of the pack profile (1/30; default 1/N of 360 V)"
    )
    run.add_argument("--dt", type=float, default=0.1, metavar="S", help="sample period (0.1 s)")
    run.add_argument("--cycles", type=int, default=10, metavar="N", help="cycles (default 10)")
    run.add_argument("--rest", type=float, default=5.0, metavar="S", help="rest first (5 s)")
    run.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="pace: 1 real time, N times faster (sim:// stations), 0 as fast as answered",
    )
    run.add_argument(
        "--margin", type=float, default=0.05, metavar="F", help="guard band, fraction of window"
    )
    run.add_argument(
        "--no-auto-scale", action="store_true", help="abort instead of halving the profile"
    )
    run.add_argument("--timeout", type=float, default=2.0, metavar="S", help="per command")
    run.add_argument("-o", "--output", metavar="CSV", help="where to write the log")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    if args.station is None and args.rig_pos is not None:
        args.station, args.rig_pos = args.rig_pos, None  # `STATION --rig RIG`: one positional
    if (args.from_csv is None) == (args.station is None):
        raise ConfigError("characterize", "give either --from-csv FILE or RIG STATION")
    if args.cells is not None and args.cells < 1:
        raise ConfigError("characterize", "must be a whole number >= 1", "--cells")
    if args.out and not (args.name and (args.like or args.station)):
        raise ConfigError("characterize", "--out needs --name and --like RATING", "--out")
    if args.columns and args.from_csv is None:
        raise ConfigError("characterize", "--columns is for --from-csv", "--columns")
    header: dict[str, Any] = {}
    like_name = args.like
    if args.from_csv is not None:
        if args.rig or args.rig_pos:
            raise ConfigError("characterize", "a rig is for a station run, not --from-csv")
        from hilmesh.cli.csv_units import parse_columns, read_measurement

        m = read_measurement(args.from_csv, parse_columns(args.columns))
        component = args.component or (_like(like_name).component if like_name else "battery")
        header["source"] = str(args.from_csv)
    else:
        m, component, station_rating = _station_run(args, header)
        like_name = like_name or station_rating
    like = _like(like_name, component) if like_name else None
    n_cells = args.cells or (int(like.values["n_cells"]) if like is not None else None)
    result = _fit(m, component, args)
    out = {**result.to_dict(n_cells), **header}
    if args.out:
        assert like is not None
        path = _write_rating(args, result, like, n_cells or 1, header["source"])
        out["rating_file"] = str(path)
    if args.json:
        print(json.dumps(out))
    else:
        print(_table(result, n_cells, header))
        if args.out:
            print(f"rating {args.name!r} written to {out['rating_file']}")
    return 0


def _like(name: str, kind: str | None = None) -> Rating:
    from hilmesh.components import registry
    from hilmesh.view.services import did_you_mean

    try:
        return registry.rating(name, kind=kind)
    except ConfigError as exc:
        known = list(registry.ratings(kind)) if kind in registry.kinds() else []
        raise ConfigError("--like", f"{exc}{did_you_mean(name, known)}") from None


def _fit(m: Measurement, component: str, args: argparse.Namespace) -> BatteryFit | UltracapFit:
    from hilmesh.characterize.fit import Terms, fit_battery, fit_ultracap

    if component == "ultracap":
        return fit_ultracap(m, hold=args.hold)
    bounds = None
    if args.tau_min is not None or args.tau_max is not None:
        span = float(m.t[-1] - m.t[0])
        lo = args.tau_min if args.tau_min is not None else 0.5 * float(min(m.t[1:] - m.t[:-1]))
        bounds = (lo, args.tau_max if args.tau_max is not None else span / 3.0)
    terms = Terms(hold=args.hold, rested=args.rested, charge=args.charge_term)
    return fit_battery(m, terms, tau_bounds=bounds)


def _station_run(
    args: argparse.Namespace, header: dict[str, Any]
) -> tuple[Measurement, str, str | None]:
    from hilmesh.characterize.measurement import write_csv
    from hilmesh.characterize.profile import default_scale, parse_scale, profile
    from hilmesh.characterize.stationrun import characterize_station
    from hilmesh.cli.common import client_session, rig_from_args
    from hilmesh.components import registry

    if not (args.rig or args.rig_pos):
        raise ConfigError("characterize", "a station run needs its rig: RIG STATION", "RIG")
    rig = rig_from_args(args)
    cfg = rig.stations.get(args.station)
    if cfg is None:
        known = ", ".join(sorted(rig.stations)) or "none"
        raise ConfigError(rig.path, f"no such station (stations: {known})", args.station)
    base = profile(args.profile)
    output = Path(args.output or f"{args.station}-characterize.csv")

    def progress(i: int, n: int) -> None:
        if not args.json and sys.stderr.isatty() and (i % 200 == 0 or i == n - 1):
            print(f"\r{args.station}: {100 * (i + 1) / n:5.1f} %", end="", file=sys.stderr)

    with client_session(rig) as session:
        from hilmesh.characterize.stationrun import station_info
        from hilmesh.mesh.keys import Keys

        info = station_info(session, Keys(rig.name), args.station, timeout=5.0)
        values = info.rating.get("values", {})
        if args.scale is not None:
            scale = parse_scale(args.scale)
        else:
            per_cell = values.get("V_nom") or values.get("V_max") or 0.0
            scale = default_scale(float(per_cell) * float(values.get("n_cells", 1)))
        info, run = characterize_station(
            session,
            rig.name,
            args.station,
            base.scaled(scale),
            dt=args.dt,
            cycles=args.cycles,
            rest=args.rest,
            speed=args.speed,
            margin=args.margin,
            auto_scale=not args.no_auto_scale,
            timeout=args.timeout,
            on_sample=progress,
        )
    if not args.json and sys.stderr.isatty():
        print(file=sys.stderr)
    write_csv(output, run.measurement, {"I_cmd": run.commanded})
    header.update(
        source=str(output),
        station=args.station,
        profile=args.profile,
        scale=run.scale,
        attempts=[
            {"scale": a.scale, "completed": a.completed, "v_min": a.v_min, "v_max": a.v_max}
            for a in run.attempts
        ],
        window=list(run.window) if run.window else None,
    )
    name = info.rating.get("name")
    try:
        built_in = registry.rating(str(name), kind=info.component).name if name else None
    except HilmeshError:
        built_in = None
    if not args.json:
        halved = len(run.attempts) - 1
        note = f" after {halved} halving(s)" if halved else ""
        print(
            f"profile {args.profile} at 1/{1 / run.scale:.4g} of pack level{note}, "
            f"{args.cycles} cycles; log written to {output}"
        )
    return run.measurement, info.component, built_in


def _write_rating(
    args: argparse.Namespace,
    result: BatteryFit | UltracapFit,
    like: Rating,
    n_cells: int,
    source: str,
) -> Path:
    from hilmesh.characterize.fit import BatteryFit
    from hilmesh.characterize.ratingfile import rating_toml
    from hilmesh.components import registry

    spec = registry.spec(like.component)
    if isinstance(result, BatteryFit):
        values = result.per_cell(n_cells)
        summary = (
            f"battery V_OC {result.V_OC:.5g} V, R_c {result.R_c:.5g} ohm, "
            f"R_int {result.R_int:.5g} ohm, tau {result.tau:.4g} s, r2 {result.r2:.4f}"
        )
        method = "dynamic-current regression, thesis Eqs. 5.3-5.5 with erratum 13"
        per_cell = f"per cell: V_OC, R_c, R_int = battery value / {n_cells} cells"
    else:
        cell = result.per_cell(n_cells)
        values = {"C": cell["C"], "R": cell["R"]}
        summary = f"pack C {result.C:.5g} F, R {result.R:.5g} ohm, r2 {result.r2:.4f}"
        method = "linear regression of Eq. 4.2 on the charge drawn"
        per_cell = f"per cell: C = pack C x {n_cells} cells, R = pack R / {n_cells}"
    values["n_cells"] = float(n_cells)
    text, _rating = rating_toml(
        spec,
        like,
        args.name,
        values,
        source=f"hilmesh characterize of {source} ({method}); other values from {like.name}",
        description=f"{summary}; {per_cell}",
        comments=(
            f"{args.name}: characterised from {source} by `hilmesh characterize`.",
            f"Fitted: {summary}; {per_cell}.",
            f"Other values, the limits and the tables of unfitted parameters from {like.name}.",
        ),
    )
    path = Path(args.out)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), f"cannot write: {exc.strerror or exc}") from None
    return path


def _fmt_ci(ci: tuple[float | None, float | None]) -> str:
    lo, hi = ci
    return f"[{'-' if lo is None else f'{lo:.6g}'}, {'-' if hi is None else f'{hi:.6g}'}]"


def _table(result: BatteryFit | UltracapFit, n_cells: int | None, header: dict[str, Any]) -> str:
    from hilmesh.characterize.fit import BatteryFit

    rows: list[tuple[str, str, float, str]]
    if isinstance(result, BatteryFit):
        rows = [
            ("V_OC", "V", result.V_OC, "V_OC"),
            ("R_c", "ohm", result.R_c, "R_c"),
            ("R_int", "ohm", result.R_int, "R_int"),
            ("tau", "s", result.tau, "tau"),
        ]
        what = f"hold {result.terms.hold}" + (", rested" if result.terms.rested else "")
    else:
        rows = [
            ("V_OC", "V", result.V_OC, "V_OC"),
            ("C", "F", result.C, "C"),
            ("R", "ohm", result.R, "R"),
        ]
        what = f"hold {result.hold}"
    cells = result.per_cell(n_cells) if n_cells else {}
    lines = [
        f"{header.get('source', '')}: {result.n} samples, {what}, residual RMS {result.rms:.4g} V",
        f"{'parameter':<12}{'unit':>6}{'estimate':>14}  {'95 % interval':<28}"
        + (f"per cell ({n_cells})" if cells else ""),
    ]
    for label, unit, value, key in rows:
        line = f"{label:<12}{unit:>6}{value:>14.6g}  {_fmt_ci(result.ci[key]):<28}"
        if cells:
            line += f"{cells[key]:.5g}"
        lines.append(line)
    lines.append(f"{'r^2':<12}{'':>6}{result.r2:>14.4f}")
    if isinstance(result, BatteryFit):
        for name, value in result.extra.items():
            lines.append(f"{name:<12}{'':>6}{value:>14.5g}  {_fmt_ci(result.ci[name])}")
        lines.extend(f"note: {n}" for n in result.notes)
    return "\n".join(lines)
