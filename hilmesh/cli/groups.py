"""`hilmesh groups`: the pi-groups of a component, as in Tables 2-2, 3-2, 4-2, 4-5 and 4-8."""

from __future__ import annotations

import argparse
import json
from typing import Any

from hilmesh.cli.scale import add_repeating_option, repeating_arg, spec_arg

EPILOG = """\
examples:
  hilmesh groups battery                      # thesis Table 3-2
  hilmesh groups motor --repeating I_max,P_max,T_max
  hilmesh groups battery --json
components: battery, ultracap, motor, engine, fuelcell (or a spec TOML path)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "groups",
        help="the pi-groups of a component (dimensional set method)",
        description="Solve the dimensional set matrix of a component and print its pi-groups.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("component", metavar="COMPONENT", help="built-in kind or spec TOML path")
    add_repeating_option(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def groups_json(spec: Any, ds: Any) -> dict[str, Any]:
    from hilmesh.similitude.units import format_dimension

    return {
        "component": spec.name,
        "rank": ds.rank,
        "rows": list(ds.rows),
        "repeating": list(ds.repeating),
        "groups": [
            {
                "name": g.name,
                "variable": g.variable,
                "role": spec.variable(g.variable).role,
                "formula": g.formula(),
                "composite": g.formula(composite=True) if g.per else None,
                "exponents": {n: str(e) for n, e in g.exponents.items()},
                "characteristic": g.characteristic,
            }
            for g in ds.groups
        ],
        "variables": [
            {
                "name": v.name,
                "unit": v.unit,
                "role": v.role,
                "dimension": format_dimension(v.dimension),
                "description": v.description,
            }
            for v in spec.variables
        ],
    }


def run(args: argparse.Namespace) -> int:
    from hilmesh.similitude.matrix import dimensional_set
    from hilmesh.similitude.units import format_dimension

    spec = spec_arg(args.component)
    ds = dimensional_set(spec, repeating_arg(args.repeating))
    if args.json:
        print(json.dumps(groups_json(spec, ds), indent=2))
        return 0
    print(f"{spec.name}: {len(spec.variables)} variables, rank {ds.rank}")
    print(f"independent dimension rows: {', '.join(ds.rows) or 'none'}")
    print(f"repeating parameters: {', '.join(ds.repeating) or 'none'}")
    print()
    rows = [("group", "variable grouping", "role", "")]
    for g in ds.groups:
        v = spec.variable(g.variable)
        extra = []
        if g.characteristic:
            extra.append("characteristic")
        if g.per:
            extra.append(f"composite {g.formula(composite=True)}")
        rows.append((g.name, g.formula(), v.role, ", ".join(extra)))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:<{w[2]}}  {r[3]}".rstrip())
    print()
    print("variables:")
    wn = max(len(v.name) for v in spec.variables)
    for v in spec.variables:
        print(f"  {v.name:<{wn}}  {v.role:<9}  {format_dimension(v.dimension)}")
    return 0
