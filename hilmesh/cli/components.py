"""`hilmesh components`: the built-in component kinds and their ratings."""

from __future__ import annotations

import argparse
import json
from typing import Any

EPILOG = """\
examples:
  hilmesh components
  hilmesh components --json            # every kind's signals with units, every rating's values
  hilmesh components --kind battery
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "components",
        help="list the built-in component kinds and their ratings",
        description="List the built-in component kinds, their signals and their ratings.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--kind", metavar="KIND", help="only this kind")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def _kinds(args: argparse.Namespace) -> tuple[str, ...]:
    from hilmesh.components import registry
    from hilmesh.errors import ConfigError
    from hilmesh.view.services import did_you_mean

    kinds = registry.kinds()
    if args.kind is None:
        return kinds
    if args.kind not in kinds:
        raise ConfigError(
            "--kind",
            f"unknown component {args.kind!r} (kinds: {', '.join(kinds)})"
            + did_you_mean(args.kind, kinds),
        )
    return (args.kind,)


def components_json(kinds: tuple[str, ...]) -> dict[str, Any]:
    """Each kind: description, variables (unit, role, description), ratings with SI values."""
    from hilmesh.components import registry

    out: dict[str, Any] = {}
    for kind in kinds:
        spec = registry.spec(kind)
        ratings = {}
        for name in registry.ratings(kind):
            r = registry.rating(name, kind)
            ratings[name] = {
                "source": r.source,
                "description": r.description,
                "values": {
                    k: {"value": float(v), "unit": spec.variable(k).unit}
                    for k, v in r.values.items()
                },
                "limits": dict(r.limits),
                "tables": sorted(r.tables),
            }
        out[kind] = {
            "description": spec.description,
            "inputs": list(spec.inputs),
            "outputs": list(spec.outputs),
            "states": list(spec.names("state")),
            "parameters": list(spec.parameters),
            "variables": {
                v.name: {"unit": v.unit, "role": v.role, "description": v.description}
                for v in spec.variables
            },
            "ratings": ratings,
        }
    return out


def run(args: argparse.Namespace) -> int:
    from hilmesh.components import registry

    kinds = _kinds(args)
    if args.json:
        print(json.dumps(components_json(kinds), indent=2))
        return 0
    for kind in kinds:
        spec = registry.spec(kind)
        print(f"{kind}: {spec.description}")
        print(
            f"  inputs {', '.join(spec.inputs) or '-'}; outputs {', '.join(spec.outputs) or '-'}; "
            f"parameters {', '.join(spec.parameters)}"
        )
        names = registry.ratings(kind)
        if not names:
            print("  ratings: none")
        width = max((len(n) for n in names), default=0)
        for name in names:
            r = registry.rating(name, kind)
            print(f"  {name:<{width}}  {_summary(r.description or r.source)}".rstrip())
    return 0


def _summary(text: str, limit: int = 90) -> str:
    """The first clause of a description, short enough for one line."""
    first = text.split("; ")[0].split(". ")[0].strip()
    return first if len(first) <= limit else first[: limit - 3].rstrip() + "..."
