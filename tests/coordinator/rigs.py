"""Rig files for multi-process tests, written to a temporary folder per test."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tests.conftest import Proc, Spawner


def battery_rig(
    tmp: Path,
    endpoint: str,
    *,
    name: str = "t",
    hardware: str = "deka-6tagm",
    sync: str = "lockstep",
    duration: float | None = None,
    driver_extra: str = "",
    miss_limit: int = 5,
    soc: float = 0.5,
    t_b: float = 0.5,
    online: bool = True,
    lease: str | None = None,
    vehicle: str = "insight",
    auto_return: bool = False,
    start: float | None = None,
) -> Path:
    dur = f'duration = "{duration} s"\n' if duration is not None else ""
    if start is not None:
        dur += f'start = "{start} s"\n'
    lease_line = f'lease = "{lease}"\n' if lease else ""
    text = f"""\
[rig]
name = "{name}"
step = "10 ms"
sync = "{sync}"
cycle = "us06"
vehicle = "{vehicle}"
{dur}
[mesh]
connect = ["{endpoint}"]
{lease_line}
[stations.cycler]
component = "battery"
driver = "sim://battery?rating={hardware}&SOC={soc}{driver_extra}"
miss_limit = {miss_limit}

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = {soc} }}
transfer = {{ method = "offset", T_b = "{t_b} s" }}
online = {"true" if online else "false"}
auto_return = {"true" if auto_return else "false"}
"""
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def start_pair(spawn: Spawner, rig: Path) -> tuple[Proc, Proc]:
    """The rig's cycler station and its coordinator, each up to its ready line."""
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig))
    coord = spawn.hilmesh("coordinator", "--rig", str(rig))
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    return station, coord


def start_battery(spawn: Spawner, rig: Path, *host_args: str) -> tuple[Proc, Proc, Proc]:
    """`start_pair`, then the sim host (`host_args` on its command line): the run begins."""
    station, coord = start_pair(spawn, rig)
    return station, coord, spawn.hilmesh("simhost", "--rig", str(rig), *host_args)
