"""Raw Zenoh ping-pong between two processes: the baseline every mesh benchmark divides by.

`zenoh_pingpong(n, payload_size, via_router)` starts a pong process (and a `hilmesh router` when
`via_router`), then a ping process that sends one payload at a time and waits for its echo, and
returns round-trip percentiles in microseconds. No codec, no hilmesh logic on the path: only
`put`, a subscriber and a callback that puts the sample back, as in Zenoh's own z_ping/z_pong.

    python -m bench.baseline [--n 2000] [--size 66] [--rate 1000]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hilmesh.mesh.codec import Message, encode
from hilmesh.mesh.config import session_config
from hilmesh.mesh.session import open_session, stop_on_signals

REPO = Path(__file__).resolve().parent.parent
PING_KEY = "bench/baseline/ping"
PONG_KEY = "bench/baseline/pong"
# The size of a typical step message: 3 signals, a step index, a time and a source.
MESSAGE_SIZE = len(encode(Message(123456, 1234.56, {"I": 12.5, "V": 13.2, "SOC": 0.45}, "cycler")))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def percentile(sorted_values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (q in 0..100) of already sorted values."""
    if not sorted_values:
        raise ValueError("no values")
    rank = max(1, min(len(sorted_values), math.ceil(q * len(sorted_values) / 100)))
    return sorted_values[rank - 1]


def summarize(round_trips_us: Sequence[float]) -> dict[str, float]:
    values = sorted(round_trips_us)
    over = sum(1 for v in values if v > 1000.0)
    return {
        "over_1ms": over / len(values),
        "per_s": 1e6 / (sum(values) / len(values)),
        "p50_us": percentile(values, 50),
        "p90_us": percentile(values, 90),
        "p99_us": percentile(values, 99),
        "mean_us": sum(values) / len(values),
        "min_us": values[0],
        "max_us": values[-1],
    }


# -- the two roles (each runs in its own process) -------------------------------------------------
def _config(mode: str, connect: str | None, listen: str | None) -> Any:
    return session_config(
        mode,
        connect=[connect] if connect else (),
        listen=[listen] if listen else (),
        timestamping=False,
    )


def pong(mode: str, connect: str | None, listen: str | None) -> int:
    with stop_on_signals() as stop, open_session(_config(mode, connect, listen)) as session:
        publisher = session.declare_publisher(PONG_KEY)
        session.declare_subscriber(PING_KEY, lambda sample: publisher.put(sample.payload))
        print("ready", flush=True)
        stop.wait()
    return 0


def ping(
    mode: str, connect: str | None, n: int, size: int, warmup: int, rate_hz: float | None
) -> int:
    with open_session(_config(mode, connect, None)) as session:
        subscriber = session.declare_subscriber(PONG_KEY)  # FIFO channel, recv() in this thread
        publisher = session.declare_publisher(PING_KEY)
        deadline = time.monotonic() + 20
        while not getattr(publisher.matching_status, "matching", False):
            if time.monotonic() > deadline:
                raise SystemExit("ping: the pong subscriber never appeared")
            time.sleep(0.002)
        # The pong's publisher matching us shows up a moment later: wait for a first echo.
        probe = b"\xff" * size
        while True:
            publisher.put(probe)
            if subscriber.try_recv() is not None or _recv_within(subscriber, 0.05):
                break
            if time.monotonic() > deadline:
                raise SystemExit("ping: no echo from pong")
        while subscriber.try_recv() is not None:
            pass
        period = 1.0 / rate_hz if rate_hz else 0.0
        filler = bytes(max(0, size - 8))
        round_trips: list[float] = []
        next_at = time.perf_counter()
        for i in range(warmup + n):
            if period:
                next_at += period
                pause = next_at - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
            payload = i.to_bytes(8, "little") + filler
            start = time.perf_counter_ns()
            publisher.put(payload)
            echoed = subscriber.recv().payload.to_bytes()
            took = time.perf_counter_ns() - start
            if echoed[:8] != payload[:8]:
                raise SystemExit(f"ping: echo out of order at {i}")
            if i >= warmup:
                round_trips.append(took / 1000.0)
        print(json.dumps(summarize(round_trips)), flush=True)
    return 0


def _recv_within(subscriber: Any, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if subscriber.try_recv() is not None:
            return True
        time.sleep(0.001)
    return False


# -- orchestration ---------------------------------------------------------------------------------
class _Child:
    """A child whose stdout lines arrive on a queue, so waits have deadlines."""

    def __init__(self, args: list[str]) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
        self.args = args
        self.popen = subprocess.Popen(
            args,
            cwd=REPO,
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

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def _pump_err(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            self.stderr.append(line.rstrip("\n"))

    def line(self, startswith: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                line = ""
                if time.monotonic() >= deadline:
                    raise RuntimeError(self._why(f"no {startswith!r} within {timeout} s")) from None
            if line is None:
                self.popen.wait(5)
                raise RuntimeError(
                    self._why(f"exited {self.popen.returncode} before {startswith!r}")
                )
            if line.startswith(startswith):
                return line

    def _why(self, what: str) -> str:
        tail = "\n".join(self.stderr[-15:])
        return f"{' '.join(self.args[1:])}: {what}\n{tail}"

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(3)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


def zenoh_pingpong(
    n: int = 2000,
    payload_size: int = MESSAGE_SIZE,
    via_router: bool = True,
    *,
    warmup: int = 200,
    rate_hz: float | None = None,
    timeout: float = 120.0,
) -> dict[str, Any]:
    """Round trips of raw Zenoh between two processes, in microseconds.

    `via_router`: both ends are clients of a `hilmesh router` (the mesh's topology); otherwise
    peer to peer over one TCP link. `rate_hz` paces the pings (e.g. 1000 for a 1 kHz loop);
    unpaced runs back to back. Returns p50_us, p90_us, p99_us, mean_us, min_us, max_us plus the
    settings.
    """
    if n <= 0 or payload_size < 8:
        raise ValueError("need n > 0 and payload_size >= 8 (the sequence number)")
    python = sys.executable
    children: list[_Child] = []
    try:
        if via_router:
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            router = _Child([python, "-m", "hilmesh", "router", "--listen", endpoint])
            children.append(router)
            router.line("hilmesh router: listening on", timeout=30)
            pong_args = ["--mode", "client", "--connect", endpoint]
            ping_args = ["--mode", "client", "--connect", endpoint]
        else:
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            pong_args = ["--mode", "peer", "--listen", endpoint]
            ping_args = ["--mode", "peer", "--connect", endpoint]
        pong_proc = _Child([python, "-m", "bench.baseline", "pong", *pong_args])
        children.append(pong_proc)
        pong_proc.line("ready", timeout=30)
        extra = ["--n", str(n), "--size", str(payload_size), "--warmup", str(warmup)]
        if rate_hz:
            extra += ["--rate", str(rate_hz)]
        ping_proc = _Child([python, "-m", "bench.baseline", "ping", *ping_args, *extra])
        children.append(ping_proc)
        result: dict[str, Any] = json.loads(ping_proc.line("{", timeout=timeout))
    finally:
        for child in reversed(children):
            child.stop()
    result.update(
        n=n,
        payload_size=payload_size,
        rate_hz=rate_hz,
        topology="client->router->client" if via_router else "peer-to-peer",
    )
    return result


def format_result(result: dict[str, Any]) -> str:
    pace = f"{result['rate_hz']:g} Hz" if result.get("rate_hz") else "back to back"
    return (
        f"raw zenoh {result['topology']:<24} {result['payload_size']} B, {result['n']} round "
        f"trips, {pace}: p50 {result['p50_us']:.0f} us, p99 {result['p99_us']:.0f} us"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.baseline", description=__doc__)
    sub = parser.add_subparsers(dest="role")
    for role in ("ping", "pong"):
        p = sub.add_parser(role)
        p.add_argument("--mode", choices=("client", "peer"), required=True)
        p.add_argument("--connect")
        p.add_argument("--listen")
        p.add_argument("--n", type=int, default=2000)
        p.add_argument("--size", type=int, default=MESSAGE_SIZE)
        p.add_argument("--warmup", type=int, default=200)
        p.add_argument("--rate", type=float)
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--size", type=int, default=MESSAGE_SIZE)
    parser.add_argument("--rate", type=float, help="pace pings at this rate (Hz)")
    args = parser.parse_args(argv)
    if args.role == "pong":
        return pong(args.mode, args.connect, args.listen)
    if args.role == "ping":
        return ping(args.mode, args.connect, args.n, args.size, args.warmup, args.rate)
    for via_router in (False, True):
        result = zenoh_pingpong(args.n, args.size, via_router, rate_hz=args.rate)
        print(format_result(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
