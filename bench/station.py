"""A station's cmd -> meas turnaround against raw Zenoh ping-pong, measured in the same run.

Targets, each its own process behind the same router and pinged from one session the same way
(one message in flight, the answer received on this thread):
- raw: bench.baseline's pong (a callback that puts the sample back), the floor;
- station: `hilmesh station` of this tree (the step path runs in the subscriber callback);
- with `--compare TREE`, the same station from another checkout of hilmesh (e.g. the version
  whose callback enqueued each command for a main loop), to see what a change bought.

The targets are pinged in alternating rounds, so a machine that gets busier meanwhile affects
them alike. Prints p50/p99 per target, back to back and paced, and the ratio to raw.

    python -m bench.station [--n 3000] [--mode peer|client] [--rate 1000] [--compare DIR]
"""

from __future__ import annotations

import argparse
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench.baseline import MESSAGE_SIZE, PING_KEY, PONG_KEY, _Child, percentile
from hilmesh.mesh.codec import Message, encode
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.session import open_session

STEP = 0.001
RIG = """\
[rig]
name = "bench"
step = "{step} s"
[mesh]
connect = ["{router}"]
mode = "{mode}"
[stations.{name}]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680"
limits = {{ I = ["-150 A", "150 A"] }}
cmd_timeout = "30 s"
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class _Tree(_Child):
    """A child run from a given checkout: its `hilmesh` package first on the path."""

    def __init__(self, args: list[str], tree: Path) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(tree)
        self.args = args
        self.popen = subprocess.Popen(
            args,
            cwd=tree,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        threading.Thread(target=self._pump_err, daemon=True).start()


def _ping(
    session: Any,
    out_key: str,
    in_key: str,
    payload: Callable[[int], bytes],
    n: int,
    start: int,
    rate_hz: float | None,
) -> list[float]:
    sub = session.declare_subscriber(in_key)
    pub = session.declare_publisher(out_key)
    try:
        deadline = time.monotonic() + 20
        while not getattr(pub.matching_status, "matching", False):
            if time.monotonic() > deadline:
                raise SystemExit(f"no subscriber on {out_key}")
            time.sleep(0.005)
        time.sleep(0.2)  # the answer's route settles
        period = 1.0 / rate_hz if rate_hz else 0.0
        out: list[float] = []
        next_at = time.perf_counter()
        for i in range(start, start + n):
            if period:
                next_at += period
                pause = next_at - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
            t0 = time.perf_counter_ns()
            pub.put(payload(i))
            sample = sub.recv()
            out.append((time.perf_counter_ns() - t0) / 1000.0)
            del sample
        return out
    finally:
        sub.undeclare()
        pub.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.station", description=__doc__)
    parser.add_argument("--n", type=int, default=3000, help="round trips per target and pace")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--mode", choices=("peer", "client"), default="peer")
    parser.add_argument("--rate", type=float, default=1000.0, help="paced run (Hz); 0: none")
    parser.add_argument("--compare", type=Path, help="another checkout whose station to compare")
    args = parser.parse_args(argv)
    python = sys.executable
    here = Path(__file__).resolve().parent.parent
    children: list[_Child] = []
    work = Path(tempfile.mkdtemp(prefix="bench-station-"))
    router = f"tcp/127.0.0.1:{_free_port()}"
    keys = Keys("bench")
    try:
        r = _Child([python, "-m", "hilmesh", "router", "--listen", router])
        children.append(r)
        r.line("hilmesh router: listening on", timeout=30)
        peer = ["--listen", f"tcp/127.0.0.1:{_free_port()}"] if args.mode == "peer" else []
        pong = _Child([python, "-m", "bench.baseline", "pong", "--mode", args.mode,
                       "--connect", router, *peer])  # fmt: skip
        children.append(pong)
        pong.line("ready", timeout=30)
        targets: dict[str, tuple[str, str]] = {"raw": (PING_KEY, PONG_KEY)}
        trees = {"station": here}
        if args.compare:
            trees["compare"] = args.compare.resolve()
        for label, tree in trees.items():
            name = f"st_{label}"
            rig = work / f"{label}.toml"
            rig.write_text(RIG.format(step=STEP, router=router, mode=args.mode, name=name))
            cmd = [python, "-m", "hilmesh", "station", name, "--rig", str(rig), "--arm"]
            station: _Child = _Tree(cmd, tree)
            children.append(station)
            station.line(f"hilmesh station {name}: ready", timeout=60)
            targets[label] = (keys.cmd(name), keys.meas(name))
        conf = session_config(
            args.mode,
            connect=[router],
            listen=[f"tcp/127.0.0.1:{_free_port()}"] if args.mode == "peer" else (),
        )
        filler = bytes(MESSAGE_SIZE - 8)
        results: dict[tuple[str, str], list[float]] = {}
        paces: list[tuple[str, float | None]] = [("back to back", None)]
        if args.rate:
            paces.append((f"paced {args.rate:g} Hz", args.rate))
        with open_session(conf) as session:
            k = {label: 0 for label in targets}
            per_round = max(1, args.n // args.rounds)
            for pace, rate in paces:
                for _ in range(args.rounds):
                    for label, (out_key, in_key) in targets.items():
                        if label == "raw":
                            payload = lambda i: i.to_bytes(8, "little") + filler  # noqa: E731
                        else:
                            payload = lambda i: encode(Message(i, i * STEP, {"I": 10.0}))  # noqa: E731
                        warm = 100
                        _ping(session, out_key, in_key, payload, warm, k[label], rate)
                        k[label] += warm
                        times = _ping(session, out_key, in_key, payload, per_round, k[label], rate)
                        k[label] += per_round
                        results.setdefault((pace, label), []).extend(times)
        print(f"mode {args.mode}, {per_round * args.rounds} round trips per target and pace")
        for pace, _ in paces:
            raw = sorted(results[(pace, "raw")])
            for label in targets:
                v = sorted(results[(pace, label)])
                p50, p99 = percentile(v, 50), percentile(v, 99)
                over = sum(1 for x in v if x > 1000.0) / len(v)
                ratio = p50 / percentile(raw, 50)
                print(
                    f"{pace:<16} {label:<8} p50 {p50:7.0f} us  p99 {p99:7.0f} us  "
                    f">1 ms {100 * over:5.2f} %  p50/raw {ratio:5.2f}",
                    flush=True,
                )
    finally:
        for child in reversed(children):
            child.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
