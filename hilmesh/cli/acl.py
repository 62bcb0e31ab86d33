"""`hilmesh acl RIG`: the router's access control for a rig (deny by default), as JSON5."""

from __future__ import annotations

import argparse
import json

from hilmesh.mesh.security import BY, access_control, render
from hilmesh.rig import load_rig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "acl",
        help="print the router's access control for a rig",
        description="Print the access_control section a router needs for RIG: each station "
        "may only publish its own measurements and events, answer its own queryables and hear "
        "its own commands; coordinator, simhost, recorder and operator get their roles. "
        "`hilmesh router --secure DIR --rig RIG` applies it directly.",
    )
    p.add_argument("rig", metavar="RIG", help="rig TOML file")
    p.add_argument(
        "--by",
        choices=BY,
        default="cert",
        help="identify daemons by TLS certificate CN (default), usrpwd user name, or both",
    )
    p.add_argument(
        "--site",
        metavar="NAME",
        help="the section of one site's router (a rig with [sites]): its own daemons, and the "
        "linked sites' routers by their Zenoh id",
    )
    p.add_argument("--json", action="store_true", help="plain JSON of the section")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    if args.site:
        from hilmesh.errors import ConfigError
        from hilmesh.mesh.security.site_acl import site_access_control

        if args.site not in rig.sites:
            known = ", ".join(rig.sites) or "none"
            raise ConfigError(rig.path, f"--site {args.site}: no such site (sites: {known})")
        acl = site_access_control(rig, args.site, by=args.by)
    else:
        acl = access_control(rig, by=args.by)
    if args.json:
        print(json.dumps(acl, indent=2))
        return 0
    header = (
        f"access control for rig {rig.name!r} ({rig.path}), subjects by {args.by}",
        "paste into the router's JSON5 config, or run `hilmesh router --secure DIR --rig RIG`",
    )
    print(render(acl, header), end="")
    return 0
