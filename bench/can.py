"""The CAN driver's per-step overhead against raw python-can send/receive of the same frames,
measured in the same run on python-can's `virtual` bus (one process, no wire).

`python -m bench.can [--n N] [--rounds R]`

Rows:
- raw step: the frames of one motor-inverter step moved with python-can alone: the host sends
  INV_Command and DYNO_Command, the device receives both and sends INV_Status, INV_DcBus and
  DYNO_Status, the host receives them (bytes prepared beforehand; the baseline);
- driver exchange: `CanDriver.exchange()` with `wait=latest` against the simulated inverter
  (setpoints checked and swapped in, the newest measurement collected);
- encode per frame: what the driver's periodic send task adds to each command frame (cantools
  packing, alive counter, CRC8);
- receive per frame: what its Notifier listener adds to each measurement frame (checksum,
  counter, cantools decoding, SI scaling, waking a waiting step).
Per-step driver overhead = exchange + 2 x encode + 3 x receive (the frames of one cycle).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
import uuid
from collections.abc import Callable

import can

from hilmesh.components import registry
from hilmesh.emulators.can.device import CanDevice
from hilmesh.stations.drivers import driver_for_url
from hilmesh.stations.drivers.can.bus import Inbox
from hilmesh.stations.drivers.can.driver import CanDriver
from hilmesh.stations.drivers.can.frames import FrameCodec
from hilmesh.stations.drivers.can.mapping import load_map

MAP = "motor-inverter"


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e6


def raw_step(channel: str) -> tuple[Callable[[], object], Callable[[], object]]:
    canmap = load_map(MAP)
    host = can.Bus(interface="virtual", channel=channel)
    device = can.Bus(interface="virtual", channel=channel)
    out = [FrameCodec(canmap.db, canmap.commands[n]) for n in ("INV_Command", "DYNO_Command")]
    back = [FrameCodec(canmap.db, m) for m in canmap.measurements.values()]
    commands = [c.frame(c.defaults()) for c in out]
    replies = [c.frame(c.defaults()) for c in back]

    def step() -> None:
        for frame in commands:
            host.send(frame)
        for _ in commands:
            device.recv(1.0)
        for frame in replies:
            device.send(frame)
        for _ in replies:
            host.recv(1.0)

    def close() -> None:
        host.shutdown()
        device.shutdown()

    return step, close


def driver_step(channel: str) -> tuple[Callable[[], object], Callable[[], object]]:
    canmap = load_map(MAP)
    bus = can.Bus(interface="virtual", channel=channel)
    device = CanDevice(bus, canmap, registry.model(registry.rating("induction-35kw")))
    device.start()
    driver = driver_for_url(f"can+virtual://{channel}?map={MAP}&wait=latest")
    assert isinstance(driver, CanDriver)
    driver.open()
    driver.exchange({"theta": 0.1, "Omega": 100.0, "V": 300.0}, 0.0)
    counter = iter(range(10**9))

    def step() -> None:
        k = next(counter)
        driver.exchange({"theta": 0.1 + 0.01 * (k % 10), "Omega": 100.0, "V": 300.0}, k * 0.01)

    def close() -> None:
        driver.close()
        device.stop()
        bus.shutdown()

    return step, close


def encode_cost(n: int) -> list[float]:
    canmap = load_map(MAP)
    codec = FrameCodec(canmap.db, canmap.commands["INV_Command"])
    values = {**codec.defaults(), "INV_TorqueRequest": 12.5, "INV_ModeRequest": 2}
    msg = codec.frame(values)
    times = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        msg.data[:] = codec.encode(values)  # what the periodic task's callback does
        times.append(clock() - t0)
    return times


def receive_cost(n: int) -> list[float]:
    canmap = load_map(MAP)
    sender = FrameCodec(canmap.db, canmap.measurements["INV_Status"])
    frames = [sender.frame({**sender.defaults(), "INV_Torque": 10.0}) for _ in range(n)]
    inbox = Inbox(
        [FrameCodec(canmap.db, canmap.measurements["INV_Status"], 2)], 3, threading.Condition()
    )
    times = []
    clock = time.perf_counter
    for frame in frames:
        t0 = clock()
        inbox.on_message_received(frame)
        times.append(clock() - t0)
    assert inbox.counters["frames"] == n and inbox.fault is None
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="steps per client per round")
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    tag = uuid.uuid4().hex[:6]
    clients: dict[str, tuple[Callable[[], object], Callable[[], object]]] = {
        "raw step": raw_step(f"bench-raw-{tag}"),
        "driver exchange": driver_step(f"bench-drv-{tag}"),
    }
    times: dict[str, list[float]] = {name: [] for name in clients}
    clock = time.perf_counter
    try:
        for step, _ in clients.values():  # warm up
            for _ in range(200):
                step()
        for r in range(args.rounds):
            order = list(clients.items())
            if r % 2:
                order.reverse()
            for name, (step, _) in order:
                for _ in range(args.n):
                    t0 = clock()
                    step()
                    times[name].append(clock() - t0)
    finally:
        for _, close in clients.values():
            close()
    times["encode per frame"] = encode_cost(args.n * args.rounds)
    times["receive per frame"] = receive_cost(args.n * args.rounds)
    print(f"CAN step on python-can's virtual bus, {args.rounds} x {args.n} per row")
    print(f"{'row':20s} {'p50 us':>8s} {'p99 us':>8s} {'mean us':>8s}")
    for name, values in times.items():
        mean = statistics.fmean(values) * 1e6
        print(f"{name:20s} {pct(values, 0.5):8.1f} {pct(values, 0.99):8.1f} {mean:8.1f}")
    raw = pct(times["raw step"], 0.5)
    overhead = (
        pct(times["driver exchange"], 0.5)
        + 2 * pct(times["encode per frame"], 0.5)
        + len(load_map(MAP).measurements) * pct(times["receive per frame"], 0.5)
    )
    print(
        f"driver per-step overhead {overhead:.1f} us at p50 (exchange + 2 encodes + 3 receives) "
        f"= {overhead / raw:.2f}x the raw python-can send/receive of the same 5 frames "
        f"({raw:.1f} us)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
