"""How fast the operator's CLI acts, beside what Python and Zenoh alone take in the same run.

Every row is the wall time of one fresh process (median and best of `--n`, alternated so load
drifts hit every row alike):
- baselines: `python -c pass`; a raw Zenoh client session opened to the router, one `get`
  on the coordinator's ctl key answered, closed (no hilmesh code);
- `hilmesh --version`, `hilmesh --help`;
- `hilmesh ctl RIG status` against a running rig (router, station, coordinator, real-time sim
  host, each its own process);
- `hilmesh ctl RIG switch battery model` and `... hardware`: the command returns once the
  switch is in effect (to the hardware: after the rest step and the join), so its wall time
  is the time to effect.
Each row twice: with the bytecode cached (as an installed package has it) and compiled from
source at every start (`PYTHONDONTWRITEBYTECODE=1` in the environment: every hilmesh module
imported is compiled again). The load average is printed first: the goals are
`--help`/`--version` under 0.3 s and a verb in effect under 0.5 s at load 4.

    python -m bench.cli [--n 7]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RIG = """\
[rig]
name = "benchcli"
step = "10 ms"
sync = "realtime"
cycle = "us06"
vehicle = "insight"
duration = "3600 s"

[mesh]
connect = ["{endpoint}"]

[record]
enabled = false

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.5"
miss_limit = 50

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.5 }}
"""
RAW = """\
import sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", '["' + sys.argv[1] + '"]')
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
replies = [r for r in s.get(sys.argv[2], payload=b"\\x81\\xa2op\\xa6status", timeout=3.0)]
s.close()
sys.exit(0 if replies else 1)
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


PYCACHE = tempfile.mkdtemp(prefix="hilmesh-bench-pycache-")


def _env(cached: bool = True) -> dict[str, str]:
    """Children import this tree; `cached`: with bytecode cached (as an installed package has
    it, in a folder of its own), else compiled from source at every start."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.pop("PYTHONPYCACHEPREFIX", None)
    if cached:
        env["PYTHONPYCACHEPREFIX"] = PYCACHE
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"  # the tree's own __pycache__, if any; none written
    return env


def _daemon(args: list[str], ready: str, timeout: float = 60.0) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilmesh", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=_env(cached=True),
        start_new_session=True,
    )
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if ready in line:
            return proc
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise SystemExit(f"bench: `hilmesh {' '.join(args)}` did not get ready")


def _timed(argv: list[str], cached: bool) -> float:
    env = _env(cached)
    started = time.perf_counter()
    res = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60)
    took = time.perf_counter() - started
    if res.returncode != 0:
        raise SystemExit(f"bench: {' '.join(argv)} failed: {res.stderr.strip()[:300]}")
    return took


def _rows(endpoint: str, rig: str) -> dict[str, list[str]]:
    py, hm = sys.executable, [sys.executable, "-m", "hilmesh"]
    return {
        "python -c pass": [py, "-c", "pass"],
        "raw zenoh client open + get": [py, "-c", RAW, endpoint, "hil/benchcli/coordinator/ctl"],
        "hilmesh --version": [*hm, "--version"],
        "hilmesh --help": [*hm, "--help"],
        "hilmesh ctl RIG status": [*hm, "ctl", rig, "status"],
        "hilmesh ctl RIG switch battery model": [*hm, "ctl", rig, "switch", "battery", "model"],
        "hilmesh ctl RIG switch battery hardware (in effect)": [
            *hm,
            "ctl",
            rig,
            "switch",
            "battery",
            "hardware",
        ],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cli", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=7, help="runs per row (7)")
    opts = ap.parse_args(argv)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cpus")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    procs: list[subprocess.Popen[str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        rig = str(Path(tmp) / "benchcli.toml")
        Path(rig).write_text(RIG.format(endpoint=endpoint))
        try:
            procs.append(_daemon(["router", "--listen", endpoint], "listening on"))
            procs.append(_daemon(["station", rig, "cycler"], "ready"))
            procs.append(_daemon(["coordinator", rig], "ready"))
            procs.append(_daemon(["simhost", rig], "ready"))
            rows = _rows(endpoint, rig)
            for cmd in rows.values():
                _timed(cmd, cached=True)  # fills the bytecode cache
            times: dict[tuple[str, bool], list[float]] = {}
            for _ in range(opts.n):
                for name, cmd in rows.items():
                    for cached in (True, False):
                        times.setdefault((name, cached), []).append(_timed(cmd, cached))
        finally:
            for proc in reversed(procs):
                os.killpg(proc.pid, signal.SIGTERM)
            for proc in reversed(procs):
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    width = max(len(name) for name, _ in times)
    print(f"{'':{width}}  bytecode cached     compiled at start")
    print(f"{'':{width}}  median    best      median    best")
    for name in rows:
        cells = []
        for cached in (True, False):
            values = times[(name, cached)]
            cells.append(f"{statistics.median(values):.3f} s {min(values):.3f} s")
        print(f"{name:{width}}  {'   '.join(cells)}")
    import shutil

    shutil.rmtree(PYCACHE, ignore_errors=True)
    load = os.getloadavg()
    print(f"load average after {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
