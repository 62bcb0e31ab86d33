"""Sites on paper: what the routers, access control and certificates of a rig come to at N sites.

The shipped three-site battery rig (deploy/rigs/battery-sites.toml: the lab with the cycler and
coordinator, the office with the sim host, an archive) padded with sites that each run a
recorder, linked two ways: a full mesh (every router connects to every other, the default
`links`) and a hub (every site linked to the lab only). For each, the router-to-router links,
and per site router the access-control rules, subjects and distinct key expressions it holds
(`site_access_control`, as `hilmesh acl RIG --site NAME` prints it), and the certificates a site
needs (its router's and one per daemon placed there). Nothing runs; it counts what is generated.

    python -m bench.sites_paper [--sites 20]
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent


def padded_rig(n: int, hub: bool, folder: Path) -> Path:
    """The shipped rig at `n` sites (n >= 3), full mesh or hub-and-spoke around the lab."""
    text = (REPO / "deploy/rigs/battery-sites.toml").read_text()
    text = re.sub(r"^links = .*\n", "", text, flags=re.M)
    lab = '"tls/router.lab.example:7447"'
    extra = "".join(
        f'\n[sites.s{i}]\nrouter = "tls/router.s{i}.example:7447"\nnodes = ["recorder"]\n'
        for i in range(4, n + 1)
    )
    text = text.replace("\n[stations.cycler]", extra + "\n[stations.cycler]", 1)
    text = re.sub(r"^(\[sites\.\w+\]).*$", r"\1", text, flags=re.M)  # their comments off
    if hub:  # every site but the lab links to the lab; the lab to nobody
        text = re.sub(r"^(\[sites\.(?!lab\])\w+\]\n)", rf"\1links = [{lab}]\n", text, flags=re.M)
        text = text.replace("[sites.lab]\n", "[sites.lab]\nlinks = []\n")
    path = folder / f"paper-{n}-{'hub' if hub else 'mesh'}.toml"
    path.write_text(text)
    return path


def count(n: int, hub: bool) -> dict[str, Any]:
    from hilmesh.mesh.security.site_acl import site_access_control
    from hilmesh.rig import load_rig
    from hilmesh.rig.sites import links_of, node_name

    with tempfile.TemporaryDirectory() as tmp:
        rig = load_rig(padded_rig(n, hub, Path(tmp)))
    pairs = {
        frozenset((s, o))
        for s in rig.sites
        for o in rig.sites
        if o != s and rig.sites[o].router in links_of(rig.sites, s)
    }
    rules, subjects, keys = [], [], []
    for site in rig.sites:
        acl = site_access_control(rig, site)
        rules.append(len(acl["rules"]))
        subjects.append(len(acl["subjects"]))
        keys.append(len({k for r in acl["rules"] for k in r["key_exprs"]}))
    certs = [1 + len({node_name(x, s.name) for x in s.nodes}) for s in rig.sites.values()]
    return {
        "sites": n, "hub": hub, "links": len(pairs), "rules": rules, "subjects": subjects,
        "keys": keys, "certs": certs,
    }  # fmt: skip


def _span(values: list[int]) -> str:
    return f"{min(values)}-{max(values)}" if min(values) != max(values) else str(values[0])


def line(c: dict[str, Any]) -> str:
    return (
        f"{c['sites']} sites, {'hub (all to the lab)' if c['hub'] else 'full mesh'}: "
        f"{c['links']} router links; per router {_span(c['rules'])} rules "
        f"(the lab {c['rules'][0]}), {_span(c['subjects'])} subjects, {_span(c['keys'])} key "
        f"expressions; {sum(c['certs'])} certificates ({_span(c['certs'])} a site) + the CA"
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sites_paper", description=__doc__)
    p.add_argument("--sites", type=int, default=20)
    args = p.parse_args(argv)
    for n in sorted({3, args.sites}):
        for hub in (False, True):
            print(line(count(n, hub)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
