"""What watching a rig in Foxglove costs its step path: lockstep steps/s with and without a view.

In the same run, alternated and best of two each (load drifts hit every variant alike):
1. baseline: `hilmesh up` of a lockstep battery rig, sim host and coordinator composed;
2. the same rig with `hilmesh view` in its own process and a Foxglove client (a plain
   WebSocket client) subscribed to every channel;
3. the same rig with the view composed into the rig's process (`[processes] host = [...,
   "view"]`), the client subscribed likewise.
Prints steps/s, the ratio to the baseline, and what the view showed, decimated and dropped;
then the deadline misses of a 100 Hz real-time run in each of the three layouts.

    python -m bench.view [--steps 4000] [--rate 30]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.loop import rig_text

try:
    from tests.view.foxclient import FoxClient
except ImportError:  # the bench runs from the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.view.foxclient import FoxClient


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_line(proc: subprocess.Popen[str], words: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    assert proc.stderr is not None and proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if words in line:
            return line
        if not line and proc.poll() is not None:
            raise SystemExit(f"bench.view: {proc.args} exited {proc.returncode}")
    raise SystemExit(f"bench.view: no {words!r} within {timeout} s")


def _client(port: int) -> FoxClient:
    """A client subscribed to every channel the view advertises."""
    fox = FoxClient(f"ws://127.0.0.1:{port}")
    fox.wait(lambda: len(fox.channels) >= 6, 20, "the view's channels")
    fox.subscribe(*fox.channels)
    return fox


def run(
    work: Path, name: str, router: str, steps: int, view: str, rate: float, sync: str = "lockstep"
) -> dict[str, Any]:
    """One `hilmesh up` run; `view` is "", "process" or "composed"."""
    text = rig_text(name, sync, 0.01, composed=True).replace(
        'connect = ["tcp/127.0.0.1:7447"]', f'connect = ["{router}"]'
    )
    if view == "composed":
        text = text.replace(
            'host = ["simhost", "coordinator"]', 'host = ["simhost", "coordinator", "view"]'
        )
    rig = work / f"{name}.toml"
    rig.write_text(text)
    port = _free_port()
    env = {**os.environ, "HILMESH_VIEW_PORT": str(port), "PYTHONUNBUFFERED": "1"}
    viewer = None
    fox = None
    if view == "process":
        viewer = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hilmesh",
                "view",
                str(rig),
                "--port",
                str(port),
                "--rate",
                str(rate),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        _wait_line(viewer, "ready on ws://", 60)
        fox = _client(port)
    args = [sys.executable, "-m", "hilmesh", "up", str(rig), "--no-router", "--steps", str(steps)]
    args += ["--out", str(work / name), "--json"]
    up = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    if view == "composed":
        assert up.stderr is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = up.stderr.readline()
            if "hilmesh view: ready" in line:
                break
        fox = _client(port)
    out, err = up.communicate(timeout=900)
    lines = [line for line in out.splitlines() if line.startswith("{")]
    if up.returncode != 0 or not lines:
        raise SystemExit(f"bench.view: {name}: hilmesh up exited {up.returncode}\n{err[-800:]}")
    result: dict[str, Any] = json.loads(lines[-1])
    if fox is not None:
        result["client_frames"] = sum(len(v) for v in fox.messages.values())
        fox.close()
    if viewer is not None:
        viewer.terminate()
        vout, _ = viewer.communicate(timeout=30)
        result["view_line"] = next((x for x in vout.splitlines() if "stopped (" in x), "")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--rate", type=float, default=30.0)
    p.add_argument(
        "--realtime", type=int, default=2000, metavar="N", help="then N real-time steps at 100 Hz"
    )
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-view-"))
    port = _free_port()
    router = subprocess.Popen(
        [sys.executable, "-m", "hilmesh", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_line(router, "listening on", 60)
        endpoint = f"tcp/127.0.0.1:{port}"
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        best: dict[str, dict[str, Any]] = {}
        for i in range(2):
            for view in ("", "process", "composed"):
                r = run(work, f"bv{i}{view[:1] or 'n'}", endpoint, args.steps, view, args.rate)
                key = view or "none"
                if key not in best or r["steps_per_s"] > best[key]["steps_per_s"]:
                    best[key] = r
        base = best["none"]["steps_per_s"]
        print(f"lockstep, {args.steps} steps, composed sim host + coordinator (peer mode):")
        for key, text in (
            ("none", "baseline, no view"),
            ("process", "hilmesh view in its own process + client"),
            ("composed", "view composed into the rig's process + client"),
        ):
            r = best[key]
            extra = f", client got {r['client_frames']} frames" if "client_frames" in r else ""
            print(
                f"  {text:<48} {r['steps_per_s']:7.0f} steps/s  ratio {r['steps_per_s'] / base:.2f}"
                f"{extra}"
            )
        if best["process"].get("view_line"):
            print(f"  {best['process']['view_line']}")
        if args.realtime:
            print(f"real time, 100 Hz, {args.realtime} steps: deadline misses")
            for view, text in (
                ("", "no view"),
                ("process", "view in its own process + client"),
                ("composed", "view composed + client"),
            ):
                r = run(
                    work,
                    f"rt{view[:1] or 'n'}",
                    endpoint,
                    args.realtime,
                    view,
                    args.rate,
                    "realtime",
                )
                print(f"  {text:<48} {r['late']} of {r['steps']} steps")
        return 0
    finally:
        router.terminate()
        router.wait(10)


if __name__ == "__main__":
    sys.exit(main())
