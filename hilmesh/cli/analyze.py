"""`hilmesh analyze FILE`: bias, RMS and bias-removed RMS of each binding against a reference."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hilmesh.mesh.vocab import Source


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="compare hardware responses with a reference (bias, RMS, max error)",
        description="Line up each binding's output with a reference by step k and report the "
        "bias (mean difference), RMS, RMS with the bias removed, max |difference|, and that RMS "
        "as %% of the signal's scale (the prototype rating's range, else its nominal value) and "
        "of the reference's initial value where that is not near zero (thesis 5.2).",
        epilog="examples:\n"
        "  hilmesh analyze run.mcap\n"
        "  hilmesh analyze run.mcap --binding battery --signal V --plot run.png\n"
        "  hilmesh analyze run.mcap --reference other.mcap --plot run.pdf   # .png, .pdf, .svg\n"
        "  hilmesh analyze run.mcap --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE")
    p.add_argument(
        "--binding", action="append", metavar="NAME", help="binding to compare (default: all)"
    )
    p.add_argument(
        "--reference",
        default="model",
        metavar="model|FILE",
        help="'model': the shadow model recorded alongside (sim/<binding>/model); or another "
        "log whose sim/<binding>/out is the reference (default model)",
    )
    p.add_argument("--signal", action="append", metavar="NAME", help="output signal(s) to compare")
    p.add_argument(
        "--test-source",
        default=Source.HARDWARE,
        metavar="SRC",
        help="compare only out messages with this src ('any' for all; default hardware)",
    )
    p.add_argument("--test-key", metavar="KEYEXPR", help="custom test channel (with --ref-key)")
    p.add_argument("--ref-key", metavar="KEYEXPR", help="custom reference channel")
    p.add_argument("--ref-source", metavar="SRC", help="reference messages with this src only")
    p.add_argument(
        "--plot",
        metavar="FILE",
        help="write the figure (load, both responses, difference) to FILE: .png (default "
        "150 dpi), .pdf or .svg",
    )
    p.add_argument("--dpi", type=int, default=150, help="resolution of a PNG figure (150)")
    p.add_argument("--title", metavar="TEXT", help="figure title (default: rig, vehicle, ...)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.errors import ConfigError
    from hilmesh.record.analysis import Reference, TraceSpec, analyze, compare_specs

    if not Path(args.file).is_file():
        raise ConfigError(args.file, "no such file")
    if args.dpi <= 0:
        raise ConfigError("--dpi", f"must be > 0, got {args.dpi}")
    if args.plot:
        _check_plot_target(args.plot)
    test_source = None if args.test_source == "any" else args.test_source
    reference: Reference = "model" if args.reference == "model" else Path(args.reference)
    if isinstance(reference, Path) and not reference.is_file():
        raise ConfigError("--reference", f"{reference}: no such file (or say 'model')")
    if bool(args.test_key) != bool(args.ref_key):
        raise ConfigError("--test-key/--ref-key", "give both or neither")
    if not args.test_key:
        _check_names(args)
    if args.test_key:
        if not args.signal:
            raise ConfigError("--signal", "required with --test-key/--ref-key")
        ref_path = reference if isinstance(reference, Path) else None
        results = [
            compare_specs(
                args.file,
                "custom",
                signal,
                TraceSpec(args.test_key, signal, test_source),
                TraceSpec(args.ref_key, signal, args.ref_source, ref_path),
            )
            for signal in args.signal
        ]
    else:
        results = analyze(args.file, args.binding, reference, args.signal, test_source)
    if args.plot:
        from hilmesh.record.plots import plot_comparisons

        plot_comparisons(results, args.plot, dpi=args.dpi, title=args.title)
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=2))
    else:
        for r in results:
            print(_stats_line(r))
            print(f"  test {r.test.label}\n  ref  {r.reference.label}")
    if args.plot:
        where = sys.stderr if args.json else sys.stdout
        print(f"hilmesh analyze: plot written to {args.plot}", file=where)
    return 0


def _check_plot_target(target: str) -> None:
    from hilmesh.errors import ConfigError
    from hilmesh.record.plots import FORMATS

    p = Path(target)
    fmt = p.suffix.lower().lstrip(".")
    if fmt and fmt not in FORMATS:
        raise ConfigError("--plot", f"{target}: use .png, .pdf or .svg, not {p.suffix!r}")
    if not p.parent.is_dir():
        raise ConfigError("--plot", f"{target}: no such directory {p.parent}")


def _check_names(args: argparse.Namespace) -> None:
    """Unknown bindings and signals as one line listing the real ones (with a suggestion)."""
    from hilmesh.errors import ConfigError
    from hilmesh.record.analysis import binding_specs, bindings_in
    from hilmesh.view.services import did_you_mean

    known = bindings_in(args.file)
    for b in args.binding or ():
        if b not in known:
            raise ConfigError(
                "--binding",
                f"no binding {b!r} in {args.file} (bindings: {', '.join(known) or 'none'})"
                + did_you_mean(b, known),
            )
    if args.signal:
        for b in args.binding or known:
            signals = [s for s, _t, _r in binding_specs(args.file, b)]
            for sig in args.signal:
                if sig not in signals:
                    raise ConfigError(
                        "--signal",
                        f"binding {b} has no output signal {sig!r} (signals: "
                        f"{', '.join(signals) or 'none'})" + did_you_mean(sig, signals),
                    )


def _stats_line(r: Any) -> str:
    """One result with units: `battery.V (pack terminal voltage, V): n=..., bias 0.65 V, ...`;
    a percentage only of a scale that means something, saying what it is of."""
    from hilmesh.record.runinfo import describe, run_info
    from hilmesh.record.scales import percent_words

    info = run_info(r.test.file, r.binding) if r.binding != "custom" else None
    _short, unit, words = describe(info.component if info else "", r.signal)
    u = f" {unit}" if unit else ""
    c = r.comparison
    what = f" ({words}, {unit})" if unit else ""
    pct = percent_words(c.pct_of_initial, c.initial, c.pct_of_scale, c.scale_of, unit)
    source = " [from the shadow model: not measured by the hardware]" if r.from_model else ""
    return (
        f"{r.binding}.{r.signal}{what}{source}: n={c.n} bias {c.bias:.6g}{u}, RMS {c.rms:.6g}{u}, "
        f"RMS bias removed {c.rms_unbiased:.6g}{u}{f' ({pct})' if pct else ''}, "
        f"max |difference| {c.max_abs:.6g}{u}"
    )
