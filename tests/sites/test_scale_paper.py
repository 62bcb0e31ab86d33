"""The scale bench's rigs check clean, and the twenty-site counts on paper hold: a full mesh is
n(n-1)/2 links, a hub n-1, and the hub's spokes hold a fraction of the mesh's rules."""

from __future__ import annotations

from pathlib import Path

from bench.sites import RIGS, rig_text
from bench.sites_paper import count
from hilmesh.rig import load_rig
from hilmesh.rig.sites import site_problems


def test_the_scale_rigs_place_every_node_and_cross_once(tmp_path: Path) -> None:
    ports = {"office": 7501, "lab": 7502, "bench": 7503}
    for name, (lab, stations) in RIGS.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(rig_text(name, 60, ports, [7502, 7503]))
        rig = load_rig(path)
        assert site_problems(rig) == []
        assert rig.sites[lab].nodes == (*(f"station:{s}" for s in stations), "coordinator")
        assert rig.sites["office"].nodes == ("simhost",)
    assert sum(len(s) for _, s in RIGS.values()) == 5


def test_twenty_sites_on_paper() -> None:
    mesh, hub = count(20, hub=False), count(20, hub=True)
    assert mesh["links"] == 190 and hub["links"] == 19
    assert len(mesh["rules"]) == len(hub["rules"]) == 20
    assert max(hub["rules"]) == mesh["rules"][0]  # the hub holds what the mesh's lab holds
    assert min(hub["rules"]) * 5 < min(mesh["rules"])  # a spoke, a fifth of a meshed site
    assert sum(mesh["certs"]) == sum(hub["certs"]) == 43
