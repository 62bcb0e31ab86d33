"""Sites at scale: three sites, five stations at 100 Hz in real time, against a raw Zenoh round
trip across the same linked routers, and the WAN crossings of every step counted.

    office (router)  sim host of rig scale-a, sim host of rig scale-b
      |  \\
      |   lab (router)    rig scale-a's cycler, engine and motor dynos, its coordinator
      |   /
    bench (router)        rig scale-b's cycler and motor dyno, its coordinator

Each site's router is a process of its own (`site_router_config`, as `hilmesh up --site` builds
it), linked router to router, every site to every other; with `--delay-ms` the office's links to
the two labs go through a `hilmesh relay` each (that delay each way). Two rigs share the sites
because a vehicle has at most three components (one binding each): five stations need two
vehicle models. Each site's nodes run under `hilmesh up RIG --site NAME --no-router`.

First the baseline: a raw paced Zenoh round trip at the step rate, a client of the office's
router to a client of the lab's (the path a step takes), at the rig's real-time priority. Then
both rigs for `--seconds`; each prints steps, late steps, the worst lateness, the share on the
hardware, and the crossings between sites per step from the step trace (HILMESH_STEP_TRACE):
each step should leave the sim host's site once and come back once.

    HILMESH_RT_PRIORITY_MAX=10 python -m bench.sites [--seconds 600] [--delay-ms 0]
                                                     [--baseline-seconds 60] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.baseline import REPO, _free_port
from bench.sites_trace import trace_crossings
from hilmesh.realtime import steptrace

RATE = 100.0
SITES = ("office", "lab", "bench")

HEAD = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "realtime"
cycle = "udds"
vehicle = "series"
duration = "{seconds} s"

[mesh]
lease = "1 s"

[record]
enabled = false

[realtime]
enabled = true

[sites.office]
router = "tcp/127.0.0.1:{office}"
nodes = [{office_nodes}]
links = [{office_links}]

[sites.lab]
router = "tcp/127.0.0.1:{lab}"
nodes = [{lab_nodes}]
links = ["tcp/127.0.0.1:{bench}"]

[sites.bench]
router = "tcp/127.0.0.1:{bench}"
nodes = [{bench_nodes}]
links = []
"""

# A station silent for 250 ms (miss_limit x step) takes its binding to the model: without
# auto_return (not set here, so the shares on the hardware stay comparable with earlier runs) for
# the rest of the run; 250 ms, as a busy shared host stalls a process for 100 ms now and then.
STATION = """
[stations.{station}]
component = "{component}"
driver = "sim://{component}?rating={rating}{extra}"
miss_limit = 25

[bindings.{component}]
component = "{component}"
prototype = "{prototype}"
station = "{station}"
"""

# (station, component, hardware rating, driver extra, prototype): the series vehicle's parts.
PARTS = {
    "cycler": ("battery", "nimh-6ah-120", "&SOC=0.6", "nimh-12p5ah-120"),
    "dyno": ("engine", "ford-4p0l-120kw", "", "toyota-1p8l-90kw"),
    "motordyno": ("motor", "induction-35kw", "", "prius-pm-30kw"),
}
RIGS = {
    "scale-a": ("lab", ("cycler", "dyno", "motordyno")),
    "scale-b": ("bench", ("cycler", "motordyno")),
}


def _names(nodes: Sequence[str]) -> str:
    return ", ".join(f'"{n}"' for n in nodes)


def rig_text(
    name: str, seconds: float, ports: Mapping[str, int], office_links: Sequence[int]
) -> str:
    """One of the two rigs: its stations and coordinator at its lab, its sim host at the office."""
    lab, stations = RIGS[name]
    here = [*(f"station:{s}" for s in stations), "coordinator"]
    nodes = {site: here if site == lab else [] for site in ("lab", "bench")}
    text = HEAD.format(
        name=name,
        seconds=f"{seconds:g}",
        office_nodes=_names(["simhost"]),
        office_links=_names([f"tcp/127.0.0.1:{p}" for p in office_links]),
        lab_nodes=_names(nodes["lab"]),
        bench_nodes=_names(nodes["bench"]),
        **ports,
    )
    for s in stations:
        component, rating, extra, prototype = PARTS[s]
        text += STATION.format(
            station=s, component=component, rating=rating, extra=extra, prototype=prototype
        )
    return text


# -- orchestration ---------------------------------------------------------------------------------
class Child:
    """A child process writing to log files in the work folder, waited on by its lines."""

    def __init__(self, work: Path, label: str, args: list[str], env: dict[str, str] | None = None):
        self.label, self.out, self.err = label, work / f"{label}.out", work / f"{label}.err"
        full = dict(
            os.environ,
            PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
        )
        full.update(env or {})
        with self.out.open("w") as out, self.err.open("w") as err:
            self.popen = subprocess.Popen(
                [sys.executable, *args], cwd=REPO, env=full, stdin=subprocess.DEVNULL,
                stdout=out, stderr=err, start_new_session=True,
            )  # fmt: skip

    def wait_for(self, text: str, timeout: float, stderr: bool = False) -> None:
        path, end = (self.err if stderr else self.out), time.monotonic() + timeout
        while text not in path.read_text(errors="replace"):
            if self.popen.poll() is not None or time.monotonic() > end:
                tail = self.err.read_text(errors="replace").splitlines()[-10:]
                raise SystemExit(f"bench.sites: {self.label}: no {text!r}\n" + "\n".join(tail))
            time.sleep(0.1)

    def result(self, timeout: float) -> dict[str, Any]:
        """The last JSON line of its stdout, once it has exited."""
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
        lines = [x for x in self.out.read_text().splitlines() if x.startswith("{")]
        if not lines:
            tail = self.err.read_text(errors="replace").splitlines()[-10:]
            raise SystemExit(f"bench.sites: {self.label}: no result\n" + "\n".join(tail))
        found: dict[str, Any] = json.loads(lines[-1])
        return found

    def stop(self, timeout: float = 40.0) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()


def _mesh(work: Path, delay_ms: float, seconds: float, kids: list[Child]) -> dict[str, Path]:
    """The three site routers (and the relays of the office's links), up; the rig files."""
    ports = {s: _free_port() for s in SITES}
    office_links = [ports["lab"], ports["bench"]]
    if delay_ms > 0:
        office_links = [_free_port(), _free_port()]
        for site, port in zip(("lab", "bench"), office_links, strict=True):
            relay = ["-m", "hilmesh", "relay", "--listen", f"127.0.0.1:{port}"]
            relay += ["--to", f"127.0.0.1:{ports[site]}", "--delay-ms", f"{delay_ms:g}"]
            kids.append(Child(work, f"relay-{site}", relay))
            kids[-1].wait_for("hilmesh relay: listening on", 60)
    rigs = {}
    for name in RIGS:
        rigs[name] = work / f"{name}.toml"
        rigs[name].write_text(rig_text(name, seconds, ports, office_links))
    for site in SITES:
        kids.append(
            Child(
                work, f"router-{site}", ["-m", "bench.sites", "router", str(rigs["scale-a"]), site]
            )
        )
    for kid in kids[-len(SITES) :]:
        kid.wait_for("ready", 60)
    return rigs


def baseline(work: Path, rig: Path, seconds: float, kids: list[Child]) -> dict[str, Any]:
    """The raw paced round trip office -> lab -> office across the linked routers."""
    from hilmesh.rig import load_rig

    sites = load_rig(rig).sites
    lab, office = sites["lab"].router, sites["office"].router
    assert lab and office
    kids.append(Child(work, "pong", ["-m", "bench.sites", "pong", lab]))
    kids[-1].wait_for("ready", 60)
    args = ["-m", "bench.sites", "ping", office, "--seconds", f"{seconds:g}"]
    got = Child(work, "ping", args).result(seconds * 2 + 120)
    kids[-1].stop()
    return got


def rigs_run(
    work: Path, rigs: Mapping[str, Path], seconds: float, kids: list[Child]
) -> dict[str, Any]:
    """Both rigs at once: each lab's site first, then the office's; their summaries and traces."""
    from hilmesh.rig import load_rig

    labs, offices = {}, {}
    for name, path in rigs.items():
        env = {steptrace.ENV: str(work / f"trace-{name}")}
        lab = RIGS[name][0]
        up = ["-m", "hilmesh", "up", str(path), "--no-router", "--site"]
        labs[name] = Child(work, f"{name}-{lab}", [*up, lab, "--out", str(work / name)], env)
        kids.append(labs[name])
    for name, kid in labs.items():
        kid.wait_for(f"site {RIGS[name][0]} ready", 180, stderr=True)
    for name, path in rigs.items():
        env = {steptrace.ENV: str(work / f"trace-{name}")}
        up = ["-m", "hilmesh", "up", str(path), "--no-router", "--site", "office", "--json"]
        offices[name] = Child(work, f"{name}-office", [*up, "--out", str(work / name)], env)
    out: dict[str, Any] = {}
    for name, kid in offices.items():
        out[name] = kid.result(seconds * 2 + 300)
    for kid in labs.values():
        kid.stop()
    for name in rigs:
        out[name]["crossings"] = trace_crossings(work / f"trace-{name}", load_rig(rigs[name]))
    return out


def _rig_line(name: str, r: Mapping[str, Any]) -> str:
    steps = int(r.get("steps") or 0)
    hw = {b: int(c.get("hardware", 0)) for b, c in (r.get("bindings") or {}).items()}
    share = sum(hw.values()) / max(1, steps * len(hw))
    x = r["crossings"]
    pattern = next(iter(x["patterns"]), "-")
    where = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in x["unanswered"][:6])
    more = " ..." if len(x["unanswered"]) > 6 else ""
    return (
        f"{name} ({len(hw)} stations): {steps} steps, {r.get('late')} late, worst "
        f"{r.get('late_max_ms')} ms late, round trip p99 {r.get('rt_p99_us', 0) / 1000:.2f} ms; "
        f"{100 * share:.2f} % of binding-steps on the hardware; WAN crossings: "
        f"{x['once_each_way']} of {x['steps']} answered steps once each way ({pattern}); "
        f"late at k = {where or '-'}{more}"
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-sites-"))
    cap = os.environ.get("HILMESH_RT_PRIORITY_MAX", "none")
    links = f"through relays, {args.delay_ms:g} ms each way" if args.delay_ms else "direct"
    print(
        f"bench.sites: 3 sites, 5 stations at {RATE:g} Hz real time for {args.seconds:g} s, "
        f"links {links}; "
        f"load {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs, RT priority cap {cap}; work {work}",
        flush=True,
    )
    kids: list[Child] = []
    report: dict[str, Any] = {"seconds": args.seconds, "delay_ms": args.delay_ms}
    try:
        rigs = _mesh(work, args.delay_ms, args.seconds, kids)
        b = baseline(work, rigs["scale-a"], args.baseline_seconds, kids)
        report["baseline"] = b
        print(
            f"baseline, raw Zenoh office -> lab -> office across the routers, paced {RATE:g} Hz, "
            f"{b['n']} round trips (SCHED_FIFO {b['priority']}): p50 {b['p50_us']:.0f} us, p99 "
            f"{b['p99_us']:.0f} us, p99.9 {b['p999_us']:.0f} us, max {b['max_us'] / 1000:.2f} ms; "
            f"{b['late']} over the 10 ms step, worst {b['late_max_ms']} ms over",
            flush=True,
        )
        report["rigs"] = rigs_run(work, rigs, args.seconds, kids)
    finally:
        for kid in reversed(kids):
            kid.stop()
    for name, r in report["rigs"].items():
        print(_rig_line(name, r), flush=True)
    print(f"load after {os.getloadavg()[0]:.1f}")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sites", description=__doc__)
    sub = p.add_subparsers(dest="role")
    r = sub.add_parser("router")
    r.add_argument("rig")
    r.add_argument("site")
    sub.add_parser("pong").add_argument("endpoint")
    q = sub.add_parser("ping")
    q.add_argument("endpoint")
    q.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--seconds", type=float, default=600.0, help="each rig's run (default 600)")
    p.add_argument("--baseline-seconds", type=float, default=60.0, help="the raw round trips'")
    p.add_argument("--delay-ms", type=float, default=0.0, help="each way on the office's links")
    p.add_argument("--json", metavar="FILE", help="write the whole report here")
    args = p.parse_args(argv)
    from bench.sites_net import ping, pong, router

    if args.role == "router":
        return router(args.rig, args.site)
    if args.role == "pong":
        return pong(args.endpoint)
    if args.role == "ping":
        return ping(args.endpoint, args.seconds, RATE)
    report = run(args)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    late = sum(int(r.get("late") or 0) for r in report["rigs"].values())
    return 0 if late == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
