"""Delay compensation across sites: fidelity with and without it at 0, 20 and 50 ms one way.

The battery station reaches the router through `hilmesh relay`, which holds every byte the given
time in each direction; the rig runs in real time at 100 Hz with a matched battery (so any error is
the link's). Fidelity is the bias-removed RMS of the pack voltage the vehicle used at each step
against the prototype model's voltage of the step before (what a zero-delay loop would have fed
back). With `compensate`, the coordinator answers each step at once from the shadow model plus the
last observed hardware - model offset. The baseline printed first is the relay's own added delay.

    python -m bench.compensation [--seconds 20] [--delays 0,20,50]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.launch import Launcher
from hilmesh.mesh.codec import decode
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.session import open_session

RIG = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "realtime"
cycle = "us06"
vehicle = "ev1"
start = "20 s"
duration = "{seconds} s"

[mesh]
connect = ["{endpoint}"]

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.6"
miss_limit = 30

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.6 }}
compensate = {compensate}
"""


def one_run(delay_ms: int, compensate: bool, seconds: float, work: Path) -> dict[str, Any]:
    name = f"d{delay_ms}{'c' if compensate else 'n'}"
    with Launcher(work / f"logs-{name}") as launcher:
        router = launcher.hilmesh("router", "router", "--listen", "tcp/127.0.0.1:0")
        endpoint = router.wait_line(r"listening on (\S+)", 60).group(1)
        rig = work / f"{name}.toml"
        rig.write_text(
            RIG.format(
                name=name,
                seconds=seconds,
                endpoint=endpoint,
                compensate="true" if compensate else "false",
            )
        )
        station_endpoint = endpoint
        if delay_ms:
            relay = launcher.hilmesh(
                "relay",
                "relay",
                "--to",
                endpoint.split("/", 1)[1],
                "--listen",
                "127.0.0.1:0",
                "--delay-ms",
                str(delay_ms),
            )
            station_endpoint = "tcp/" + relay.wait_line(r"(127\.0\.0\.1:\d+)", 60).group(1)
        models: dict[int, float] = {}
        lock = threading.Lock()

        def on_model(smp: Any) -> None:
            m = decode(smp.payload.to_bytes())
            with lock:
                models[m.k] = m.signals["V"]

        conf = session_config("client", connect=[endpoint])
        with open_session(conf) as session:
            sub = session.declare_subscriber(Keys(name).sim_model("battery"), on_model)
            station = launcher.hilmesh(
                "station", "station", "cycler", "--rig", str(rig), "--connect", station_endpoint
            )
            coord = launcher.hilmesh("coordinator", "coordinator", "--rig", str(rig))
            station.wait_line("ready", 60)
            coord.wait_line("ready", 60)
            trace = work / f"{name}.csv"
            host = launcher.hilmesh("simhost", "simhost", "--rig", str(rig), "--trace", str(trace))
            host.wait()
            summary = json.loads(host.wait_line(r"^\{", 10).string)
            sub.undeclare()
    with trace.open() as fh:
        rows = list(csv.DictReader(fh))
    used = {int(r["k"]): float(r["battery.V"]) for r in rows}
    ks = [k for k in sorted(used) if k - 1 in models]
    diff = np.array([used[k] - models[k - 1] for k in ks[1:]])
    centred = diff - diff.mean()
    return {
        "delay_ms": delay_ms,
        "compensate": compensate,
        "steps": summary["steps"],
        "late": summary["late"],
        "rms_v": float(np.sqrt(np.mean(centred * centred))),
        "bias_v": float(diff.mean()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.compensation", description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0, help="length of each run (default 20)")
    p.add_argument("--delays", default="0,20,50", help="one-way delays in ms (default 0,20,50)")
    args = p.parse_args(argv)
    delays = [int(d) for d in args.delays.split(",")]
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-comp-"))

    from bench.delay import main as delay_main

    for d in (x for x in delays if x):
        delay_main(["--delay-ms", str(d), "--n", "300"])  # the relay's own delay (baseline)
    results = []
    for d in delays:
        for compensate in (False, True):
            r = one_run(d, compensate, args.seconds, work)
            results.append(r)
            print(
                f"one-way delay {d:>3} ms, compensation {'on ' if compensate else 'off'}: "
                f"bias-removed RMS {r['rms_v']:.3f} V (bias {r['bias_v']:+.3f} V), "
                f"{r['late']} deadline misses in {r['steps']} steps",
                flush=True,
            )
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
