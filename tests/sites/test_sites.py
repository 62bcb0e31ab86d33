"""[sites]: parsing, the placement's problems, each site's layout, its router's id."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilmesh.cli.rig import check_file
from hilmesh.errors import ConfigError
from hilmesh.rig import load_rig
from hilmesh.rig.sites import links_of, node_name, site_layout, site_problems, site_zid
from tests.sites.rigs import sites_rig

ROOT = Path(__file__).resolve().parents[2]


def _edit(path: Path, old: str, new: str) -> Path:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_rig_without_sites_has_none_and_no_problem() -> None:
    rig = load_rig(ROOT / "deploy/rigs/battery.toml")
    assert rig.sites == {}
    assert site_problems(rig) == []


def test_the_shipped_three_site_rig_checks_clean() -> None:
    path = ROOT / "deploy/rigs/battery-sites.toml"
    rig = load_rig(path)
    assert list(rig.sites) == ["lab", "office", "hq"]
    assert links_of(rig.sites, "lab") == (
        "tls/router.office.example:7447",
        "tls/router.hq.example:7447",
    )
    assert links_of(rig.sites, "office") == ("tls/router.lab.example:7447",)
    assert check_file(path) == []


def test_each_site_keeps_its_own_nodes(tmp_path: Path) -> None:
    rig = load_rig(sites_rig(tmp_path))
    assert site_layout(rig, "lab") == {
        "station-cycler": ("station:cycler",),
        "coordinator": ("coordinator",),
        "recorder": ("recorder",),
    }
    assert site_layout(rig, "office") == {"recorder": ("recorder",), "simhost": ("simhost",)}
    assert node_name("recorder", "lab") == "recorder-lab"
    assert node_name("coordinator", "lab") == "coordinator"


def test_problems_one_line_each(tmp_path: Path) -> None:
    path = sites_rig(tmp_path, ports=(7501, 7501))
    _edit(path, 'nodes = ["simhost", "recorder"]', 'nodes = ["recorder"]')
    _edit(path, '[sites.office]\nrouter = "tcp/127.0.0.1:7501"\n', "[sites.office]\n")
    _edit(
        path,
        "[stations.cycler]",
        '[sites.spare]\nrouter = "tcp/127.0.0.1:7501"\n\n[stations.cycler]',
    )
    problems = check_file(path)
    where = str(path)
    assert f"{where}: sites: node 'simhost' is at no site (add it to a site's nodes)" in problems
    assert any(
        p.startswith(f"{where}: sites.office.router: the site has no router") for p in problems
    )
    assert any(
        p.startswith(f"{where}: sites.spare.router: endpoint tcp/127.0.0.1:7501 is named twice")
        for p in problems
    )
    assert len(problems) == 3, problems


def test_the_coordinator_runs_at_the_hardware_site(tmp_path: Path) -> None:
    path = sites_rig(tmp_path)
    _edit(path, '["station:cycler", "coordinator", "recorder"]', '["station:cycler", "recorder"]')
    _edit(path, '["simhost", "recorder"]', '["simhost", "coordinator", "recorder"]')
    (line,) = check_file(path)
    assert (
        "bindings.battery: station 'cycler' is at site 'lab', the coordinator at 'office'" in line
    )


def test_only_the_recorder_sits_at_several_sites(tmp_path: Path) -> None:
    path = sites_rig(tmp_path)
    _edit(path, '["simhost", "recorder"]', '["simhost", "recorder", "coordinator"]')
    (line,) = check_file(path)
    assert "node 'coordinator' is at 2 sites (lab, office)" in line


def test_a_process_spanning_sites_is_refused(tmp_path: Path) -> None:
    path = sites_rig(tmp_path)
    path.write_text(path.read_text() + '\n[processes]\nhost = ["simhost", "coordinator"]\n')
    (line,) = check_file(path)
    assert "processes.host: its nodes are at different sites" in line


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ('nodes = ["simhost", "recorder"]', "nodes = 3", "sites.office: must be a list of strings"),
        ("[sites.office]\n", "[sites.office]\nroute = 1\n", "sites.office"),
        ("[sites.office]", "[sites.'of fice']", "sites.of fice"),
    ],
)
def test_a_broken_sites_table_names_the_entry(
    tmp_path: Path, old: str, new: str, needle: str
) -> None:
    path = _edit(sites_rig(tmp_path), old, new)
    with pytest.raises(ConfigError) as err:
        load_rig(path)
    assert needle in str(err.value)


def test_a_site_router_id_is_stable_and_distinct() -> None:
    assert site_zid("r", "lab") == site_zid("r", "lab")
    assert len({site_zid("r", "lab"), site_zid("r", "office"), site_zid("s", "lab")}) == 3
    assert len(site_zid("r", "lab")) == 32 and site_zid("r", "lab")[0] != "0"
