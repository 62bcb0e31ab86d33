"""Recorder throughput: McapLog beside mcap's raw Writer on the same messages, in the same run.

1. burst: every message put as fast as the producer can, then `close()`; messages/s from the
   first put to the finished file (queue, writer thread, step parsing, flush+fsync, summary).
   Baseline: mcap's Writer adding the same messages in a plain loop (no thread, no queue).
2. sustained: a producer paced at `--rate` messages/s (default 100 k) for `--seconds`, in the
   way Zenoh callbacks arrive (a burst every millisecond); passes if the rate was offered,
   nothing is dropped and the queue stays under one second of messages, i.e. the writer keeps
   up. PASS also needs the burst ratio >= 0.5.

Payloads are pre-encoded step messages of 15 channels (a 3-binding rig), so both sides write
byte-identical data and encoding is not measured.

    python -m bench.record [--messages 400000] [--rate 100000] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from hilmesh.mesh.codec import Message, encode
from hilmesh.record.mcaplog import McapLog
from hilmesh.record.reader import Log

T0 = 1_800_000_000_000_000_000
TOPICS = [
    f"hil/bench/{kind}"
    for b, s in (("battery", "cycler"), ("motor", "dyno"), ("fuelcell", "fcbench"))
    for kind in (
        f"sim/{b}/in",
        f"station/{s}/cmd",
        f"station/{s}/meas",
        f"sim/{b}/out",
        f"sim/{b}/model",
    )
]


def messages(n: int) -> list[tuple[str, bytes, int, int]]:
    out = []
    for i in range(n):
        k = i // len(TOPICS)
        topic = TOPICS[i % len(TOPICS)]
        signals = {"V": 370.0 + (i % 97) * 0.01, "I": 12.5 - (i % 13) * 0.1}
        payload = encode(Message(k, k * 1e-3, signals, "hardware"))
        lt = T0 + k * 1_000_000 + (i % len(TOPICS)) * 10_000
        out.append((topic, payload, lt, lt - 100_000))
    return out


def raw_writer(path: Path, msgs: list[tuple[str, bytes, int, int]]) -> float:
    started = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start()
        ids: dict[str, int] = {}
        for topic, payload, lt, pt in msgs:
            cid = ids.get(topic)
            if cid is None:
                cid = ids[topic] = writer.register_channel(topic, "msgpack", 0)
            writer.add_message(cid, lt, payload, pt, 0)
        writer.finish()
    return len(msgs) / (time.perf_counter() - started)


def burst(out_dir: Path, msgs: list[tuple[str, bytes, int, int]]) -> tuple[float, McapLog]:
    log = McapLog(out_dir, "burst")
    started = time.perf_counter()
    log.start()
    put = log.put
    for topic, payload, lt, pt in msgs:
        put(topic, payload, lt, pt)
    log.close()
    return len(msgs) / (time.perf_counter() - started), log


def sustained(
    out_dir: Path, msgs: list[tuple[str, bytes, int, int]], rate: float, seconds: float
) -> dict[str, float]:
    log = McapLog(out_dir, "sustained")
    log.start()
    put = log.put
    per_ms = max(1, int(rate / 1000))
    total = int(rate * seconds)
    depth = [0]
    done = threading.Event()

    def watch() -> None:
        while not done.wait(0.05):
            depth[0] = max(depth[0], log.counters()["queued"])

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    started = time.perf_counter()
    sent = 0
    n = len(msgs)
    while sent < total:
        due = started + sent / rate
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        for i in range(sent, min(sent + per_ms, total)):
            topic, payload, lt, pt = msgs[i % n]
            put(topic, payload, lt, pt)
        sent = min(sent + per_ms, total)
    producing = time.perf_counter() - started
    backlog = log.counters()["queued"]
    stats = log.close()
    elapsed = time.perf_counter() - started
    done.set()
    watcher.join()
    return {
        "offered_rate": total / producing,
        "written_rate": stats.written / elapsed,
        "drain_s": elapsed - producing,
        "max_queue": float(depth[0]),
        "backlog_at_end": float(backlog),
        "dropped": float(stats.dropped),
        "written": float(stats.written),
        "total": float(total),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--messages", type=int, default=400_000)
    p.add_argument("--rate", type=float, default=100_000.0)
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-record-"))
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    try:
        msgs = messages(args.messages)
        # interleave the two so that machine load drifts hit both alike; best of two each
        raw_rates, log_rates = [], []
        for i in range(2):
            raw_rates.append(raw_writer(work / f"raw{i}.mcap", msgs))
            rate, log = burst(work / f"burst{i}", msgs)
            log_rates.append(rate)
            assert log.stats.dropped == 0 and log.stats.written == len(msgs)
            got = sum(1 for _ in Log(log.stats.files[0]).iter_messages(decode=False))
            assert got == len(msgs), (got, len(msgs))
        raw, ours = max(raw_rates), max(log_rates)
        print(
            f"burst, {len(msgs):,} messages of {len(msgs[0][1])} bytes on {len(TOPICS)} channels:"
        )
        print(f"  baseline mcap Writer (plain loop): {raw / 1e3:7.0f} k msg/s")
        print(
            f"  McapLog (queue + writer thread):   {ours / 1e3:7.0f} k msg/s, dropped 0  "
            f"ratio {ours / raw:.2f} (target >= 0.5)"
        )
        s = sustained(work / "sustained", msgs, args.rate, args.seconds)
        print(f"sustained, {args.rate / 1e3:.0f} k msg/s offered for {args.seconds:g} s:")
        print(
            f"  offered {s['offered_rate'] / 1e3:.0f} k msg/s, written {s['written']:,.0f} of "
            f"{s['total']:,.0f} at {s['written_rate'] / 1e3:.0f} k msg/s, "
            f"dropped {s['dropped']:.0f}, max queue {s['max_queue']:,.0f}, "
            f"drain after the last put {s['drain_s'] * 1e3:.0f} ms"
        )
        ok = (
            ours / raw >= 0.5
            and s["dropped"] == 0
            and s["written"] == s["total"]
            and s["offered_rate"] >= 0.95 * args.rate
            and s["max_queue"] < args.rate  # never more than a second behind
        )
        print("PASS" if ok else "FAIL")
        return 0 if ok else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
