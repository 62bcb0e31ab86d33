"""Query round trip over a real pty: the SCPI driver beside raw os.read/os.write, same run; then
a whole step (setpoint, read-back, error queue, V and I) as one compound line or command by
command, and both paced at a real-time rate.

`python -m bench.pty [--n N] [--rounds R] [--rate HZ] [--seconds S]`

Rows:
- raw -> fixed: os.write/os.read on the pty to a child that answers from a fixed table
  (the baseline: kernel pty + one Python process on each side, nothing else);
- driver -> fixed: `ScpiDriver.read_number("measure_voltage")` to the same child (pyserial,
  spacing 0, strict reply parsing): the difference is what the driver adds;
- raw -> sim and driver -> sim: the same two clients against `hilmesh instrument-sim` (SCPI
  parser and battery model behind the port, no wire-time emulation).
Rounds alternate the clients so load from other processes on the machine hits all rows alike.

Step rows (a current that changes every step, so every step writes and reads back):
- raw step: the compound line written with os.write to its own instrument-sim, the reply read
  with os.read (one round trip: the floor for a one-line step);
- exchange, one line: `ScpiDriver.exchange()` with the generic profile (compound);
- exchange, by command: the same with `compound=false` (today's path: 5 lines per step).
Then each driver path paced at `--rate` for `--seconds` with absolute deadlines: a step that
ends after the next step's start is a deadline miss.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import tty
from collections.abc import Callable

from hilmesh.stations.drivers import driver_for_url
from hilmesh.stations.drivers.scpi import ScpiDriver

QUERY = b"MEAS:VOLT?\n"

# A fixed-reply instrument: enough of the protocol for the driver to connect, then one number.
FIXED = r"""
import os, sys, tty
fd, slave = os.openpty()  # the slave stays open here so the master never reads EIO
tty.setraw(slave)
print(os.ttyname(slave), flush=True)
table = {b"*IDN?": b"bench,fixed,0,0", b"SYST:ERR?": b'0,"No error"', b"OUTP?": b"0",
         b"MEAS:VOLT?": b"+1.28379600E+01"}
buf = b""
while True:
    try:
        data = os.read(fd, 4096)
    except OSError:
        break
    if not data:
        break
    buf += data
    while b"\n" in buf:
        line, buf = buf.split(b"\n", 1)
        line = line.strip()
        if line.endswith(b"?"):
            os.write(fd, table.get(line, b"0") + b"\n")
"""


def raw_client(path: str) -> tuple[Callable[[], object], Callable[[], object]]:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)

    def query() -> None:
        os.write(fd, QUERY)
        reply = os.read(fd, 256)
        while not reply.endswith(b"\n"):
            reply += os.read(fd, 256)

    return query, lambda: os.close(fd)


def driver_client(path: str) -> tuple[Callable[[], object], Callable[[], object]]:
    driver = driver_for_url(f"scpi+serial://{path}?spacing=0&timeout=1")
    assert isinstance(driver, ScpiDriver)
    driver.open()
    return (lambda: driver.read_number("measure_voltage")), driver.close


Client = Callable[[str], tuple[Callable[[], object], Callable[[], object]]]
STEP_LINE = "SINK:CURR {:g};:SINK:CURR?;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?\n"
SIM = [sys.executable, "-m", "hilmesh", "instrument-sim", "--model", "battery"]
SIM += ["--rating", "odyssey-pc680", "--pty"]


def current(k: int) -> float:
    return 5.0 + (k % 7) * 0.25  # changes every step, never reverses


def raw_step_client(path: str) -> tuple[Callable[[], object], Callable[[], object]]:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    os.write(fd, b"OUTP ON\n")
    counter = iter(range(10**9))

    def step() -> None:
        os.write(fd, STEP_LINE.format(current(next(counter))).encode())
        reply = os.read(fd, 512)
        while not reply.endswith(b"\n"):
            reply += os.read(fd, 512)

    return step, lambda: os.close(fd)


def exchange_client(compound: bool) -> Client:
    def make(path: str) -> tuple[Callable[[], object], Callable[[], object]]:
        flag = "true" if compound else "false"
        driver = driver_for_url(f"scpi+serial://{path}?spacing=0&timeout=1&compound={flag}")
        driver.open()
        driver.exchange({"I": current(0)}, 0.0)
        counter = iter(range(1, 10**9))

        def step() -> None:
            k = next(counter)
            driver.exchange({"I": current(k)}, k * 0.002)

        return step, driver.close

    return make


def paced(step: Callable[[], object], rate: float, seconds: float) -> tuple[list[float], int]:
    """Steps at absolute deadlines t0 + k / rate; the step times and the deadline misses."""
    dt = 1.0 / rate
    n = int(seconds * rate)
    clock = time.perf_counter
    times: list[float] = []
    misses = 0
    t0 = clock() + 0.05
    for k in range(n):
        start = t0 + k * dt
        while (now := clock()) < start:
            if start - now > 5e-4:
                time.sleep(start - now - 4e-4)
        step()
        end = clock()
        times.append(end - now)
        if end > start + dt:
            misses += 1
    return times, misses


def start(argv: list[str]) -> tuple[subprocess.Popen[bytes], str]:
    """A child that prints the pty path it serves as the last word of its first line."""
    child = subprocess.Popen(argv, stdout=subprocess.PIPE)
    assert child.stdout is not None
    line = child.stdout.readline().decode()
    if "/dev/" not in line:
        child.kill()
        raise SystemExit(f"{argv[1:3]} did not start: {line!r}")
    return child, line.split()[-1]


def measure(
    clients: dict[str, Callable[[], object]], n: int, rounds: int
) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {name: [] for name in clients}
    for query in clients.values():  # warm up
        for _ in range(100):
            query()
    clock = time.perf_counter
    for r in range(rounds):
        order = list(clients.items())
        if r % 2:
            order.reverse()
        for name, query in order:
            out = times[name]
            for _ in range(n):
                t0 = clock()
                query()
                out.append(clock() - t0)
    return times


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="queries per client per round")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--rate", type=float, default=500.0, help="paced step rate (Hz)")
    parser.add_argument("--seconds", type=float, default=10.0, help="paced run per path (s)")
    args = parser.parse_args()
    children: list[subprocess.Popen[bytes]] = []
    closers: list[Callable[[], object]] = []
    try:
        fixed, fixed_path = start([sys.executable, "-c", FIXED])
        sim, sim_path = start(
            [
                sys.executable,
                "-m",
                "hilmesh",
                "instrument-sim",
                "--model",
                "battery",
                "--rating",
                "odyssey-pc680",
                "--pty",
            ]
        )
        children += [fixed, sim]
        clients: dict[str, Callable[[], object]] = {}
        for name, path, make in (
            ("raw -> fixed", fixed_path, raw_client),
            ("driver -> fixed", fixed_path, driver_client),
            ("raw -> sim", sim_path, raw_client),
            ("driver -> sim", sim_path, driver_client),
        ):
            query, close = make(path)
            clients[name] = query
            closers.append(close)
        times = measure(clients, args.n, args.rounds)
        steps: dict[str, Callable[[], object]] = {}
        makers: dict[str, Client] = {
            "raw step": raw_step_client,
            "exchange, one line": exchange_client(True),
            "exchange, by command": exchange_client(False),
        }
        for name, make_step in makers.items():
            child, path = start(SIM)
            children.append(child)
            step, close = make_step(path)
            steps[name] = step
            closers.append(close)
        step_times = measure(steps, args.n, args.rounds)
        realtime = {
            name: paced(steps[name], args.rate, args.seconds)
            for name in ("exchange, one line", "exchange, by command")
        }
    finally:
        for close in closers:
            close()
        for child in children:
            child.kill()
            child.wait()
    print(
        f"MEAS:VOLT? round trip over a pty, {args.rounds} x {args.n} queries per row "
        "(no wire-time emulation)"
    )
    print(f"{'client':18s} {'p50 us':>8s} {'p99 us':>8s} {'mean us':>8s}")
    for name, values in times.items():
        mean = statistics.fmean(values) * 1e6
        print(f"{name:18s} {pct(values, 0.5):8.1f} {pct(values, 0.99):8.1f} {mean:8.1f}")
    base, drv = pct(times["raw -> fixed"], 0.5), pct(times["driver -> fixed"], 0.5)
    sim_raw, sim_drv = pct(times["raw -> sim"], 0.5), pct(times["driver -> sim"], 0.5)
    print(
        f"driver / raw (fixed peer): {drv / base:.2f}x, added {drv - base:.1f} us at p50 "
        "(target < 50 us)"
    )
    print(
        f"driver / raw (simulator):  {sim_drv / sim_raw:.2f}x, added {sim_drv - sim_raw:.1f} us "
        f"at p50; simulator itself adds {sim_raw - base:.1f} us over the fixed peer"
    )
    print()
    print("one step (setpoint + read-back + error queue + V, I), each on its own instrument-sim")
    print(f"{'client':22s} {'p50 us':>8s} {'p99 us':>8s} {'mean us':>8s}")
    for name, values in step_times.items():
        mean = statistics.fmean(values) * 1e6
        print(f"{name:22s} {pct(values, 0.5):8.1f} {pct(values, 0.99):8.1f} {mean:8.1f}")
    raw = pct(step_times["raw step"], 0.5)
    one = pct(step_times["exchange, one line"], 0.5)
    several = pct(step_times["exchange, by command"], 0.5)
    print(
        f"one line / raw step: {one / raw:.2f}x (+{one - raw:.1f} us); "
        f"by command / one line: {several / one:.2f}x"
    )
    print(
        f"paced at {args.rate:g} Hz for {args.seconds:g} s ({int(args.rate * args.seconds)} steps)"
    )
    for name, (values, misses) in realtime.items():
        print(
            f"  {name:22s} p50 {pct(values, 0.5):7.1f} us  p99 {pct(values, 0.99):7.1f} us  "
            f"max {max(values) * 1e6:8.1f} us  deadline misses {misses}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
