"""Could the recorder write Foxglove-readable MCAP (JSON + jsonschema) directly?

Foxglove does not decode msgpack, so a recording that opens in Foxglove as it is needs every
payload re-encoded as JSON on the way in. Measured here, on the step messages of bench.record
(15 channels, pre-encoded msgpack as they arrive from Zenoh), in the same run:

1. baseline: mcap's Writer adding the msgpack payloads in a plain loop;
2. the Writer adding the same messages transcoded msgpack -> JSON in the loop;
3. the recorder (McapLog: queue + writer thread) as it is, msgpack;
4. the recorder fed JSON transcoded before `put`, as a Zenoh callback would have to, with
   json.dumps and with the step message written by hand.

The issue's bar: >= 100 k msg/s and >= 0.5 x the raw writer.

    python -m bench.record_json [--messages 300000]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import msgpack
from mcap.writer import CompressionType, Writer

from bench.record import messages, raw_writer
from hilmesh.record.mcaplog import McapLog


def _json(payload: bytes) -> bytes:
    return json.dumps(msgpack.unpackb(payload), separators=(",", ":")).encode()


def _json_fast(payload: bytes) -> bytes:
    """The step message shape written by hand (an optimistic bound: no escaping, no fallback for
    the odd payload a recorder must keep as it came)."""
    d = msgpack.unpackb(payload)
    inner = ",".join(f'"{n}":{v!r}' for n, v in d["s"].items())
    return f'{{"k":{d["k"]},"t":{d["t"]!r},"s":{{{inner}}},"src":"{d.get("src", "")}"}}'.encode()


def json_writer(path: Path, msgs: list[tuple[str, bytes, int, int]]) -> float:
    started = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start()
        ids: dict[str, int] = {}
        for topic, payload, lt, pt in msgs:
            cid = ids.get(topic)
            if cid is None:
                sid = writer.register_schema(topic, "jsonschema", b'{"type":"object"}')
                cid = ids[topic] = writer.register_channel(topic, "json", sid)
            writer.add_message(cid, lt, _json(payload), pt, 0)
        writer.finish()
    return len(msgs) / (time.perf_counter() - started)


def recorder(out: Path, msgs: list[tuple[str, bytes, int, int]], transcode: Any = None) -> float:
    log = McapLog(out, "json" if transcode else "msgpack")
    started = time.perf_counter()
    log.start()
    put = log.put
    if transcode is not None:
        for topic, payload, lt, pt in msgs:
            put(topic, transcode(payload), lt, pt)
    else:
        for topic, payload, lt, pt in msgs:
            put(topic, payload, lt, pt)
    stats = log.close()
    assert stats.dropped == 0 and stats.written == len(msgs), (stats.dropped, stats.written)
    return len(msgs) / (time.perf_counter() - started)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--messages", type=int, default=300_000)
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-json-"))
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    try:
        msgs = messages(args.messages)
        sample = msgs[0][1]
        print(
            f"{len(msgs):,} step messages, msgpack {len(sample)} bytes, JSON {len(_json(sample))}"
        )
        runs: dict[str, list[float]] = {k: [] for k in ("raw", "raw_json", "rec", "json", "fast")}
        for i in range(2):  # interleaved, best of two: load drifts hit every variant alike
            runs["raw"].append(raw_writer(work / f"raw{i}.mcap", msgs))
            runs["raw_json"].append(json_writer(work / f"json{i}.mcap", msgs))
            runs["rec"].append(recorder(work / f"rec{i}", msgs))
            runs["json"].append(recorder(work / f"json{i}", msgs, _json))
            runs["fast"].append(recorder(work / f"fast{i}", msgs, _json_fast))
        best = {k: max(v) for k, v in runs.items()}
        raw = best["raw"]
        for key, text in (
            ("raw", "baseline: mcap Writer, msgpack"),
            ("raw_json", "mcap Writer, transcoded to JSON"),
            ("rec", "recorder (McapLog), msgpack"),
            ("json", "recorder fed JSON (json.dumps per put)"),
            ("fast", "recorder fed JSON (hand-written, per put)"),
        ):
            print(f"  {text:<42} {best[key] / 1e3:7.0f} k msg/s  ratio {best[key] / raw:.2f}")
        top = max(best["json"], best["fast"])
        ok = top >= 100_000 and top / raw >= 0.5
        print(
            "JSON recording meets the bar (>= 100 k msg/s and >= 0.5 x raw)"
            if ok
            else "JSON recording misses the bar (>= 100 k msg/s and >= 0.5 x raw): keep the export"
        )
        return 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
