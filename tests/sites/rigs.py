"""Rig files with sites for the tests: two or three sites on loopback, free ports each."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import free_port

SITES_RIG = """\
[rig]
name = "{name}"
step = "{step}"
sync = "lockstep"
cycle = "us06"
vehicle = "ev1"
duration = "{duration} s"

[mesh]
lease = "1 s"

[sites.lab]
router = "{lab}"
nodes = ["station:cycler", "coordinator", "recorder"]
{lab_links}
[sites.office]
router = "{office}"
nodes = ["simhost", "recorder"]
{office_links}
[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.6"
rating = "deka-6tagm"
miss_limit = 20

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.6 }}
auto_return = {auto_return}
"""


def sites_rig(
    tmp: Path,
    name: str = "sites",
    *,
    proto: str = "tcp",
    host: str = "127.0.0.1",
    duration: float = 5.0,
    lab_links: list[str] | None = None,
    office_links: list[str] | None = None,
    auto_return: bool = False,
    ports: tuple[int, int] | None = None,
    routers: tuple[str, str] | None = None,
    step: str = "10 ms",
) -> Path:
    """A battery rig at two sites: the cycler and coordinator in `lab`, the sim host in
    `office`, a recorder at each; routers on free ports of `host` (or at `routers`)."""
    lab_port, office_port = ports or (free_port(), free_port())

    def links(value: list[str] | None) -> str:
        return "" if value is None else f"links = {value!r}\n".replace("'", '"')

    path = tmp / f"{name}.toml"
    path.write_text(
        SITES_RIG.format(
            name=name,
            duration=duration,
            lab=routers[0] if routers else f"{proto}/{host}:{lab_port}",
            office=routers[1] if routers else f"{proto}/{host}:{office_port}",
            step=step,
            lab_links=links(lab_links),
            office_links=links(office_links),
            auto_return=str(auto_return).lower(),
        )
    )
    return path
