"""A run's first steps: how many of the first 100 are late, over repeated short runs.

Two rigs, each run `--runs` times from cold (every process started anew, as a lab starts one):
- `loop`: bench.loop's 1 kHz composed rig (sim host and coordinator in one process, a battery
  station in another, peer mode), one second;
- `sites`: a battery rig at two sites at 100 Hz, the cycler and coordinator at `lab`, the sim
  host at `office`, each site's `hilmesh up --site` with its own router, three seconds.

Lateness is read from the step trace (HILMESH_STEP_TRACE), so any tree can be measured the same
way (`late_first`): a step is late when its `simhost.answered` mark is past its deadline or
missing. Per run the late steps among the first
100, their k, and the run's summary line (its late steps after the grace, where it says).

    HILMESH_RT_PRIORITY_MAX=10 python -m bench.sites_first [--runs 10] [--rig loop|sites|both]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.baseline import REPO, _free_port
from hilmesh.realtime import steptrace
from hilmesh.simhost import node as simhost_node

FIRST = 100
PRIMED = getattr(simhost_node, "PRIMING_STEPS", 0)
"""The steps this tree's sim host runs unpaced before its clock starts (none in older trees)."""
TOLERANCE_NS = 20_000
PACED_FROM = 20
"""The clock is read off the steps from this one on: a tree's first steps may be unpaced."""

TWO_SITES = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "realtime"
cycle = "us06"
vehicle = "ev1"
duration = "{seconds} s"

[mesh]
lease = "1 s"

[record]
enabled = false

[realtime]
enabled = true

[sites.lab]
router = "tcp/127.0.0.1:{lab}"
nodes = ["station:cycler", "coordinator"]
links = ["tcp/127.0.0.1:{office}"]

[sites.office]
router = "tcp/127.0.0.1:{office}"
nodes = ["simhost"]
links = []

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.6"
rating = "deka-6tagm"
miss_limit = 25

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.6 }}
"""


def late_first(
    points: Mapping[str, Mapping[int, int]], dt: float, n: int = FIRST, primed: int = 0
) -> list[int]:
    """The steps among the first `n` of a traced run whose answer came past their deadline (or
    never). The sim host's clock is read off the trace, so a tree that starts it at the first
    step and one that starts it after its first (priming) steps are measured alike: a paced
    step starts no earlier than the slot of the one before, so the clock's start is the least
    of start(k) - (k - k0) x dt over the steps from PACED_FROM on; step k's deadline is that start
    plus (k - k0 + 1) x dt. The first `primed` steps have no deadline (late only when never
    answered). TOLERANCE_NS covers the mark taken just after the sim host's time."""
    starts, answered = points.get("simhost.start", {}), points.get("simhost.answered", {})
    if len(starts) < 2:
        return []
    k0, step = min(starts), round(dt * 1e9)
    later = sorted(starts)[PACED_FROM : 4 * n]
    t0 = min(starts[k] - (k - k0) * step for k in later)
    out = []
    for k in range(k0, k0 + n):
        if k not in starts:
            break
        done = answered.get(k)
        if done is None or (k - k0 >= primed and done > t0 + (k - k0 + 1) * step + TOLERANCE_NS):
            out.append(k - k0)
    return out


def _env(trace: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env.setdefault("HILMESH_RT_PRIORITY_MAX", "10")
    env[steptrace.ENV] = str(trace)
    return env


def _result(proc: subprocess.CompletedProcess[str], what: str) -> dict[str, Any]:
    lines = [x for x in proc.stdout.splitlines() if x.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = "\n".join(proc.stderr.splitlines()[-8:])
        raise SystemExit(f"bench.sites_first: {what}: exit {proc.returncode}\n{tail}")
    found: dict[str, Any] = json.loads(lines[-1])
    found["said"] = [x for x in proc.stderr.splitlines() if " steps; " in x][-1:]
    return found


def run_loop(work: Path, i: int) -> tuple[dict[str, Any], Path, float]:
    """One cold run of the 1 kHz composed rig."""
    from bench.loop import RT_ON, rig_text

    rig = work / f"loop{i}.toml"
    rig.write_text(rig_text(f"first{i}", "realtime", 0.001, 1.0, rt=RT_ON))
    trace = work / f"loop{i}-trace"
    args = [sys.executable, "-m", "hilmesh", "up", str(rig), "--router", "tcp/127.0.0.1:0"]
    args += ["--out", str(work / f"loop{i}"), "--json"]
    proc = subprocess.run(
        args, capture_output=True, text=True, timeout=300, env=_env(trace), cwd=REPO
    )
    return _result(proc, f"loop run {i}"), trace, 0.001


def run_sites(work: Path, i: int) -> tuple[dict[str, Any], Path, float]:
    """One cold run of the two-site 100 Hz rig: the lab's site first, then the office's."""
    rig = work / f"sites{i}.toml"
    ports = {"lab": _free_port(), "office": _free_port()}
    rig.write_text(TWO_SITES.format(name=f"two{i}", seconds=3, **ports))
    trace = work / f"sites{i}-trace"
    up = [sys.executable, "-m", "hilmesh", "up", str(rig), "--site"]
    err = (work / f"sites{i}-lab.err").open("w")
    lab = subprocess.Popen(
        [*up, "lab", "--out", str(work / f"lab{i}")],
        stdout=subprocess.DEVNULL, stderr=err, env=_env(trace), cwd=REPO, text=True,
    )  # fmt: skip
    try:
        office = subprocess.run(
            [*up, "office", "--out", str(work / f"office{i}"), "--json"],
            capture_output=True, text=True, timeout=300, env=_env(trace), cwd=REPO,
        )  # fmt: skip
    finally:
        lab.terminate()
        try:
            lab.wait(60)
        except subprocess.TimeoutExpired:
            lab.kill()
            lab.wait()
        err.close()
    return _result(office, f"sites run {i}"), trace, 0.01


def measure(kind: str, runs: int, work: Path) -> dict[str, Any]:
    go = run_loop if kind == "loop" else run_sites
    per_run = []
    for i in range(runs):
        result, trace, dt = go(work, i)
        late = late_first(steptrace.load(trace), dt, primed=PRIMED)
        per_run.append({"late_first": late, "late": result.get("late"), "said": result["said"]})
        print(
            f"{kind} run {i}: {len(late)} of the first {FIRST} late (k = {late[:12]}); "
            f"{result.get('late')} of {result.get('steps')} in the run; "
            f"{(result['said'] or ['-'])[0]}",
            flush=True,
        )
    total = sum(len(r["late_first"]) for r in per_run)
    print(f"{kind}: {total} late of the first {FIRST} steps over {runs} runs", flush=True)
    return {"runs": per_run, "late_first_total": total}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sites_first", description=__doc__)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--rig", choices=("loop", "sites", "both"), default="both")
    p.add_argument("--json", metavar="FILE", help="write the whole report here")
    args = p.parse_args(argv)
    kinds = ("loop", "sites") if args.rig == "both" else (args.rig,)
    print(
        f"bench.sites_first: load {os.getloadavg()[0]:.1f}, tree {REPO}, {PRIMED} priming steps",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="hilmesh-first-") as d:
        report = {kind: measure(kind, args.runs, Path(d)) for kind in kinds}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
