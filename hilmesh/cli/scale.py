"""`hilmesh scale COMPONENT --prototype P --hardware H` or `hilmesh scale RIG [BINDING]`: the
gains between a prototype and a hardware rating, and their similarity (a rig gives the binding's
prototype, its station's hardware rating and whether the run maps time).

Prints the equivalency table the way the thesis does (Tables 2-3, 3-3, 4-3, 4-6, 4-9): the
HIL component on the left, the prototype model on the right, each gain as a formula and as a
number, then the characteristic groups with one `warning:` line per group that differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.similitude.law import Gain, ScalingLaw
    from hilmesh.similitude.spec import Rating, Spec


def ratings_epilog(example: str) -> str:
    """An example and the valid values: component kinds and their built-in ratings."""
    from hilmesh.components import registry

    lines = ["example:", f"  {example}", "", "components and their built-in ratings:"]
    for kind in registry.kinds():
        lines.append(f"  {kind}: {', '.join(registry.ratings(kind)) or '-'}")
    lines.append("a rating may also be a TOML file path (`hilmesh components --json` for details)")
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "scale",
        help="scale/rescale gains and similarity between a prototype and a hardware rating",
        description="Derive the input (P->H) and output (H->P) gains, the time factor and the "
        "similarity of the characteristic pi-groups for one component. Given a rig file and "
        "one of its bindings: the binding's prototype, its station's hardware rating, and real "
        "time unless the rig maps time (time_scaling).",
        epilog=ratings_epilog(
            "hilmesh scale battery --prototype deka-6tagm-pack30 --hardware odyssey-pc680\n"
            "  hilmesh scale deploy/rigs/fuelcell.toml fuelcell"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "component",
        metavar="COMPONENT|RIG",
        help="built-in kind or spec TOML path; or a rig file",
    )
    parser.add_argument(
        "binding",
        metavar="BINDING",
        nargs="?",
        help="after a rig: its binding (may be left out when only one binding has a station)",
    )
    parser.add_argument(
        "--prototype", metavar="RATING", help="name or TOML path (after a rig: its binding's)"
    )
    parser.add_argument(
        "--hardware", metavar="RATING", help="name or TOML path (after a rig: its station's)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.02,
        metavar="X",
        help="a characteristic group matches when |H/P - 1| <= X (default 0.02)",
    )
    add_repeating_option(parser)
    parser.add_argument(
        "--real-time",
        action="store_true",
        help="the run keeps real time (no time scaling): the time group becomes a requirement",
    )
    parser.set_defaults(func=run)


def add_repeating_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--repeating",
        metavar="a,b,c",
        help="repeating parameters, comma separated (default: the spec's, else chosen)",
    )


def repeating_arg(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise ConfigError("--repeating", f"expected names separated by commas, got {text!r}")
    return names


def spec_arg(text: str) -> Spec:
    """A built-in kind or a spec TOML path (an unknown kind suggests the nearest)."""
    from hilmesh.components import registry
    from hilmesh.view.services import did_you_mean

    try:
        return registry.spec(text)
    except ConfigError as exc:
        if registry.SPECS.is_path(text):
            raise
        raise ConfigError(
            "component", f"{exc.problem}{did_you_mean(text, registry.kinds())}", text
        ) from None


def rating_arg(text: str, spec: Spec) -> Rating:
    """A built-in rating name or a rating TOML path, checked against `spec`."""
    from hilmesh.components import registry
    from hilmesh.similitude.load import load_rating
    from hilmesh.view.services import did_you_mean

    if registry.RATINGS.is_path(text):  # a file: checked against `spec`, which may be a file too
        return load_rating(Path(text), spec)
    try:
        found = registry.rating(text)
    except ConfigError as exc:
        known = registry.ratings(spec.name) if spec.name in registry.kinds() else ()
        hint = did_you_mean(text, [*known, *registry.ratings()])
        raise ConfigError(
            "rating",
            f"{text}: no built-in rating of that name (ratings of a {spec.name}: "
            f"{', '.join(known) or 'none'}){hint}",
        ) from exc
    if found.component != spec.name:
        raise ConfigError(
            found.origin, f"rating is for component {found.component!r}, not {spec.name!r}", text
        )
    return found


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.rigargs import is_rig_file, rig_binding
    from hilmesh.similitude.law import ScalingLaw

    rb = rig_binding(args.component, args.binding) if is_rig_file(args.component) else None
    time_scaling = not args.real_time
    if rb is not None:
        spec = spec_arg(rb.binding.component)
        prototype = args.prototype or rb.binding.prototype
        hardware = args.hardware or rb.hardware
        time_scaling = time_scaling and rb.rig.time_scaling
    else:
        if args.binding is not None:
            raise ConfigError(
                "BINDING", f"{args.binding!r}: a binding follows a rig file, not a component"
            )
        for option in ("prototype", "hardware"):
            if getattr(args, option) is None:
                raise ConfigError(f"--{option}", "required with a COMPONENT (or give RIG BINDING)")
        spec = spec_arg(args.component)
        prototype, hardware = args.prototype, args.hardware
    law = ScalingLaw(
        spec,
        rating_arg(prototype, spec),
        rating_arg(hardware, spec),
        repeating=repeating_arg(args.repeating),
        tolerance=args.tolerance,
        time_scaling=time_scaling,
    )
    if args.json:
        out = law_json(law)
        if rb is not None:
            out["rig"] = {"path": rb.rig.path, "name": rb.rig.name, "binding": rb.binding.name}
            out["rig"] |= {"station": rb.station.name, "time_scaling": rb.rig.time_scaling}
        print(json.dumps(out, indent=2))
    else:
        if rb is not None:
            clock = "maps time (time_scaling)" if rb.rig.time_scaling else "keeps real time"
            print(f"from {rb.words()}; the rig {clock}")
        print(render(law))
    for entry in law.similarity.unmatched:
        ratio = "undefined (prototype value 0)" if entry.ratio is None else f"{entry.ratio:.4g}"
        note = f"; {entry.note}" if entry.note else ""
        print(
            f"warning: {entry.group} = {_group_text(law, entry.variable)} differs: "
            f"hardware/prototype = {ratio} (tolerance {law.tolerance:g}){note}",
            file=sys.stderr,
        )
    return 0


def law_json(law: ScalingLaw) -> dict[str, Any]:
    """`law.to_dict()` plus what the table shows besides: the state gains (P->H, as the
    inputs) and every gain's formula."""
    spec = law.spec
    out = law.to_dict()
    out["states"] = {n: float(law.gains[n].value) for n in spec.names("state")}
    order = [*spec.names("time"), *spec.inputs, *spec.outputs, *spec.names("state")]
    out["gains"] = {
        n: {
            "value": float(law.gains[n].value),
            "formula": law.gains[n].formula(),
            "direction": law.gains[n].direction,
            "role": law.gains[n].role,
        }
        for n in order
    }
    return out


def _number(x: float) -> str:
    return f"{x:#.3g}" if 1e-3 <= abs(x) < 1e4 else f"{x:.3e}"


def _group_text(law: ScalingLaw, variable: str) -> str:
    return law.group(variable).formula()


def _row(gain: Gain) -> tuple[str, str, str]:
    s = gain.signal
    f = gain.formula()
    if gain.direction == "scale":
        right = f"{s}_P" if f == "1" else f"{s}_P * {f}"
        return f"{s}_H", right, _number(gain.value)
    left = f"{s}_H" if f == "1" else f"{s}_H * {f}"
    return left, f"{s}_P", _number(gain.value)


def render(law: ScalingLaw) -> str:
    """The human report: equivalency table and similarity."""
    spec = law.spec
    lines = [
        f"{spec.name}: prototype {law.prototype.name} (P), hardware {law.hardware.name} (H)",
        f"repeating parameters: {', '.join(law.repeating)}",
        "",
    ]
    rows: list[tuple[str, ...]] = [("HIL component", "prototype model", "gain", "")]
    order = [*spec.names("time"), *spec.inputs, *spec.outputs, *spec.names("state")]
    for name in order:
        g = law.gains[name]
        kind: str = g.role
        if g.role == "time" and not law.time_scaling:
            kind = "time (not applied: real time)"
        rows.append((*_row(g), kind))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        lines.append(f"{r[0]:<{widths[0]}} | {r[1]:<{widths[1]}} | {r[2]:>{widths[2]}}  {r[3]}")
        if r is rows[0]:
            lines.append("-" * (sum(widths) + 6))
    lines.append("")
    entries = law.similarity.entries
    if not entries:
        lines.append("similarity: no characteristic groups (signal scaling forces every group)")
        return "\n".join(lines)
    lines.append(f"similarity of characteristic groups (tolerance {law.tolerance:g}):")
    table: list[tuple[str, ...]] = [("group", "formula", "prototype", "hardware", "H/P", "")]
    for e in entries:
        ratio = "-" if e.ratio is None else f"{e.ratio:.4g}"
        table.append(
            (
                e.group,
                _group_text(law, e.variable),
                f"{e.prototype:.5g}",
                f"{e.hardware:.5g}",
                ratio,
                "matched" if e.matched else "DIFFERS",
            )
        )
    w = [max(len(r[i]) for r in table) for i in range(5)]
    for r in table:
        lines.append(
            f"  {r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}  {r[3]:>{w[3]}}  {r[4]:>{w[4]}}  "
            f"{r[5]}".rstrip()
        )
    for e in entries:
        if e.note:
            lines.append(f"  note: {e.note}")
    return "\n".join(lines)
