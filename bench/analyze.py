"""`hilmesh analyze` on an hour-long, 1 kHz, 3-binding log: wall time and peak memory.

The log is what the recorder would write for that run (15 channels: sim in/out/model and station
cmd/meas for a battery, a motor and a fuel cell; an event now and then; zstd chunks of about
1 MiB with message indexes; msgpack step messages byte-identical to the codec's), but it is
built with numpy instead of through mcap's Writer, which would take minutes for 54 million
messages. The file is checked with mcap's own reader, and the numbers `analyze` prints are
checked against ones accumulated while generating. Baseline: mcap's reader on the same file
(messages/s over the first chunks, extrapolated to the whole file).

    python -m bench.analyze [--hours 1] [--rate 1000] [--dir DIR] [--keep]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from hilmesh.mesh.codec import encode_obj, make_event

T0 = 1_800_000_000_000_000_000
CHUNK_BYTES = 1024 * 1024
RIG = "bench"

# binding -> (component, station, inputs, outputs)
BINDINGS: dict[str, tuple[str, str, tuple[str, ...], tuple[str, ...]]] = {
    "battery": ("battery", "cycler", ("I",), ("V",)),
    "motor": ("motor", "dyno", ("V", "Omega", "theta"), ("I", "T")),
    "fuelcell": ("fuelcell", "fcbench", ("P_ref",), ("P", "mdot_c", "mdot_h")),
}
# The motor binding falls back to its model for five minutes in the middle of the hour.
FALLBACK = ("motor", 0.45, 0.53)


@dataclass
class ChannelDef:
    id: int
    topic: str
    kind: str
    binding: str
    signals: tuple[str, ...]
    src: str
    lag_ns: int  # receive time after the step's nominal time


@dataclass
class Expected:
    """Running sums of hardware out - model for one (binding, signal)."""

    n: int = 0
    sum_d: float = 0.0
    sum_d2: float = 0.0
    max_abs: float = 0.0
    initial: float = math.nan

    def add(self, d: np.ndarray, ref: np.ndarray) -> None:
        if len(d) == 0:
            return
        if self.n == 0:
            self.initial = float(ref[0])
        self.n += len(d)
        self.sum_d += float(d.sum())
        self.sum_d2 += float((d * d).sum())
        self.max_abs = max(self.max_abs, float(np.abs(d).max()))


def channels() -> list[ChannelDef]:
    out = []
    lag = 0
    for b, (_comp, station, ins, outs) in BINDINGS.items():
        for kind, topic, sig, src in (
            ("sim_in", f"hil/{RIG}/sim/{b}/in", ins, "simhost"),
            ("cmd", f"hil/{RIG}/station/{station}/cmd", ins, "coordinator"),
            ("meas", f"hil/{RIG}/station/{station}/meas", outs, station),
            ("sim_out", f"hil/{RIG}/sim/{b}/out", outs, "hardware"),
            ("sim_model", f"hil/{RIG}/sim/{b}/model", outs, "model"),
        ):
            lag += 20_000
            out.append(ChannelDef(len(out) + 1, topic, kind, b, sig, src, lag))
    return out


def values(ch: ChannelDef, k: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Smooth traces with some noise; hardware = model + bias + noise."""
    t = k * 1e-3
    base = {
        "I": lambda: 40 * np.sin(t / 7.0),
        "V": lambda: 372.5 - 2e-4 * t + 3 * np.sin(t / 5.0),
        "Omega": lambda: 300 + 50 * np.sin(t / 11.0),
        "theta": lambda: 0.5 * np.sin(t / 3.0),
        "T": lambda: 80 * np.sin(t / 3.0),
        "P_ref": lambda: 2e4 + 5e3 * np.sin(t / 13.0),
        "P": lambda: 2e4 + 5e3 * np.sin(t / 13.0),
        "mdot_c": lambda: 1e-3 * (1 + 0.2 * np.sin(t / 13.0)),
        "mdot_h": lambda: 4e-4 * (1 + 0.2 * np.sin(t / 13.0)),
    }
    out = {}
    for s in ch.signals:
        v = base[s]()
        if ch.kind in ("sim_out", "meas"):
            noise = rng.normal(0.0, 1e-3 * (float(np.abs(v).mean()) + 1e-9), len(k))
            v = v * 1.002 + noise
        out[s] = np.asarray(v, np.float64)
    return out


def _k_field(k0: int) -> tuple[list[tuple[str, Any]], int]:
    if k0 < 128:
        return [("kv", "u1")], 0
    if k0 < 256:
        return [("km", "u1"), ("kv", "u1")], 0xCC
    if k0 < 65536:
        return [("km", "u1"), ("kv", ">u2")], 0xCD
    return [("km", "u1"), ("kv", ">u4")], 0xCE


def record_dtype(ch: ChannelDef, k0: int, src: str) -> tuple[np.dtype, int]:
    kfields, marker = _k_field(k0)
    fields: list[tuple[str, Any]] = [
        ("op", "u1"),
        ("len", "<u8"),
        ("ch", "<u2"),
        ("seq", "<u4"),
        ("lt", "<u8"),
        ("pt", "<u8"),
        ("m", "u1"),
        ("kk", "S2"),
        *kfields,
        ("tk", "S2"),
        ("tm", "u1"),
        ("tv", ">f8"),
        ("sk", "S2"),
        ("sm", "u1"),
    ]
    for i, s in enumerate(ch.signals):
        fields += [(f"n{i}", f"S{len(s) + 1}"), (f"m{i}", "u1"), (f"v{i}", ">f8")]
    fields += [("rk", "S4"), ("rv", f"S{len(src) + 1}")]
    return np.dtype(fields), marker


def build_records(
    ch: ChannelDef, k: np.ndarray, vals: dict[str, np.ndarray], groups: list[tuple[np.ndarray, str]]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rows (bytes) of this channel's messages for steps k, one array per (steps, source)."""
    out = []
    for sel, s in groups:
        if len(sel) == 0:
            continue
        dtype, marker = record_dtype(ch, int(k[0]), s)
        rec = np.zeros(len(sel), dtype)
        kk = k[sel]
        rec["op"] = Opcode.MESSAGE
        rec["len"] = dtype.itemsize - 9
        rec["ch"] = ch.id
        rec["seq"] = kk
        lt = T0 + kk * 1_000_000 + ch.lag_ns
        rec["lt"] = lt
        rec["pt"] = lt - 150_000
        rec["m"] = 0x84
        rec["kk"] = b"\xa1k"
        if marker:
            rec["km"] = marker
        rec["kv"] = kk
        rec["tk"] = b"\xa1t"
        rec["tm"] = 0xCB
        rec["tv"] = kk * 1e-3
        rec["sk"] = b"\xa1s"
        rec["sm"] = 0x80 | len(ch.signals)
        for i, name in enumerate(ch.signals):
            rec[f"n{i}"] = bytes([0xA0 | len(name)]) + name.encode()
            rec[f"m{i}"] = 0xCB
            rec[f"v{i}"] = vals[name][sel]
        rec["rk"] = b"\xa3src"
        rec["rv"] = bytes([0xA0 | len(s)]) + s.encode()
        out.append((sel, rec.view(np.uint8).reshape(len(rec), dtype.itemsize)))
    return out


def _message_index(cid: int, log_times: np.ndarray, offsets: np.ndarray) -> bytes:
    pairs = np.empty(len(offsets), dtype=[("t", "<u8"), ("o", "<u8")])
    pairs["t"] = log_times
    pairs["o"] = offsets
    body = pairs.tobytes()
    head = np.array(
        [(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body))],
        dtype=[("op", "u1"), ("len", "<u8"), ("cid", "<u2"), ("n", "<u4")],
    )
    return head.tobytes() + body


def _scatter(
    blocks: list[tuple[ChannelDef, list[tuple[np.ndarray, np.ndarray]]]], steps: int, nch: int
) -> tuple[np.ndarray, int, list[bytes]]:
    """Interleave rows whose width changes within the chunk (a source switch)."""
    sizes = np.zeros((steps, nch), np.int64)
    for j, (_ch, parts) in enumerate(blocks):
        for idx, rows in parts:
            sizes[idx, j] = rows.shape[1]
    flat = sizes.ravel()
    starts = np.concatenate(([0], np.cumsum(flat)[:-1]))
    total = int(flat.sum())
    buf = np.empty(total, np.uint8)
    for j, (_ch, parts) in enumerate(blocks):
        for idx, rows in parts:
            pos = starts[idx * nch + j]
            buf[pos[:, None] + np.arange(rows.shape[1])] = rows
    return starts, total, [buf.tobytes()]


@dataclass
class Generated:
    path: Path
    messages: int
    chunks: int
    seconds: float
    expected: dict[tuple[str, str], Expected] = field(default_factory=dict)


def generate(path: Path, hours: float, rate: float, seed: int = 7) -> Generated:
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    chans = channels()
    steps = int(hours * 3600 * rate)
    row_guess = sum(60 + 12 * len(c.signals) for c in chans)
    per_chunk = max(1, CHUNK_BYTES // row_guess)
    bounds = sorted({0, 128, 256, 65536, steps} | set(range(0, steps, per_chunk)))
    bounds = [b for b in bounds if b <= steps]
    expected = {(c.binding, s): Expected() for c in chans if c.kind == "sim_out" for s in c.signals}
    fb_binding, fb_lo, fb_hi = FALLBACK
    fb = (int(fb_lo * steps), int(fb_hi * steps))
    # level 1 rather than the Writer's 3: same format, readers decompress it the same way, and the
    # hour is generated in a fraction of the time
    compressor = zstandard.ZstdCompressor(level=1)
    counts: dict[int, int] = dict.fromkeys((c.id for c in chans), 0)
    chunk_indexes: list[ChunkIndex] = []
    n_messages = 0
    start_time = end_time = None
    event_ch = ChannelDef(len(chans) + 1, f"hil/{RIG}/event/coordinator", "event", "", (), "", 0)
    counts[event_ch.id] = 0
    with open(path, "wb") as f:
        f.write(MCAP0_MAGIC)
        rb = RecordBuilder()
        Header(profile="", library="hilmesh bench generator").write(rb)
        meta_indexes = []
        for name, data in _metadata().items():
            before = rb.count
            Metadata(name=name, metadata=data).write(rb)
            meta_indexes.append(
                MetadataIndex(offset=f.tell() + before, length=rb.count - before, name=name)
            )
        f.write(rb.end())
        first_chunk = True
        for lo, hi in itertools.pairwise(bounds):
            k = np.arange(lo, hi, dtype=np.int64)
            every = np.arange(len(k))
            model_vals: dict[str, dict[str, np.ndarray]] = {}
            out_vals: dict[str, dict[str, np.ndarray]] = {}
            out_hw: dict[str, np.ndarray] = {}
            blocks = []
            for ch in chans:
                vals = values(ch, k, rng)
                groups = [(every, ch.src)]
                hw = np.ones(len(k), bool)
                if ch.kind == "sim_model":
                    model_vals[ch.binding] = vals
                if ch.kind == "sim_out":
                    if ch.binding == fb_binding:
                        model_like = values(
                            ChannelDef(0, "", "sim_model", ch.binding, ch.signals, "", 0), k, rng
                        )
                        in_fb = (k >= fb[0]) & (k < fb[1])
                        for s in ch.signals:
                            vals[s] = np.where(in_fb, model_like[s], vals[s])
                        groups = [
                            (np.flatnonzero(~in_fb), "hardware"),
                            (np.flatnonzero(in_fb), "model"),
                        ]
                        hw = ~in_fb
                    out_vals[ch.binding] = vals
                    out_hw[ch.binding] = hw
                blocks.append((ch, build_records(ch, k, vals, groups)))
            # interleave: for each step, the channels in order
            nch = len(chans)
            if all(len(parts) == 1 for _ch, parts in blocks):  # fixed rows: side by side
                widths = np.array([parts[0][1].shape[1] for _ch, parts in blocks])
                table = np.concatenate([parts[0][1] for _ch, parts in blocks], axis=1)
                chunk_parts = [table.tobytes()]
                total = table.size
                col = np.concatenate(([0], np.cumsum(widths)[:-1]))
                starts = (np.arange(len(k))[:, None] * int(widths.sum()) + col).ravel()
            else:
                starts, total, chunk_parts = _scatter(blocks, len(k), nch)
            lts = {ch.id: T0 + k * 1_000_000 + ch.lag_ns for ch in chans}
            offsets = {ch.id: starts[np.arange(len(k)) * nch + j] for j, ch in enumerate(chans)}
            # an event every 10 s of the run, appended to the chunk that holds its step
            ev_k = [x for x in range(lo - lo % 10_000, hi, 10_000) if x >= lo]
            if ev_k:
                ev_off, ev_lt = [], []
                pos = total
                for x in ev_k:
                    payload = encode_obj(
                        make_event("deadline_miss", "coordinator", k=x, binding="motor")
                    )
                    rec = RecordBuilder()
                    lt = T0 + x * 1_000_000 + 999_000
                    Message(
                        channel_id=event_ch.id,
                        log_time=lt,
                        data=payload,
                        publish_time=lt,
                        sequence=x,
                    ).write(rec)
                    raw = rec.end()
                    chunk_parts.append(raw)
                    ev_off.append(pos)
                    ev_lt.append(lt)
                    pos += len(raw)
                lts[event_ch.id] = np.array(ev_lt, np.int64)
                offsets[event_ch.id] = np.array(ev_off, np.int64)
            if first_chunk:
                chan_rb = RecordBuilder()
                for ch in [*chans, event_ch]:
                    _channel(ch).write(chan_rb)
                chunk_parts.insert(0, chan_rb.end())
                shift = len(chunk_parts[0])
                offsets = {cid: off + shift for cid, off in offsets.items()}
                first_chunk = False
            data = b"".join(chunk_parts)
            compressed = compressor.compress(data)
            t_lo = int(min(v.min() for v in lts.values()))
            t_hi = int(max(v.max() for v in lts.values()))
            start_time = t_lo if start_time is None else min(start_time, t_lo)
            end_time = t_hi if end_time is None else max(end_time, t_hi)
            chunk_start = f.tell()
            crb = RecordBuilder()
            Chunk(
                compression="zstd",
                data=compressed,
                message_start_time=t_lo,
                message_end_time=t_hi,
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            ).write(crb)
            chunk_bytes = crb.end()
            f.write(chunk_bytes)
            mi_start = f.tell()
            mi_offsets = {}
            mi_parts = []
            pos = mi_start
            for cid in sorted(offsets):
                raw = _message_index(cid, lts[cid], offsets[cid])
                mi_offsets[cid] = pos
                mi_parts.append(raw)
                pos += len(raw)
                counts[cid] += len(offsets[cid])
                n_messages += len(offsets[cid])
            f.write(b"".join(mi_parts))
            chunk_indexes.append(
                ChunkIndex(
                    message_start_time=t_lo,
                    message_end_time=t_hi,
                    chunk_start_offset=chunk_start,
                    chunk_length=len(chunk_bytes),
                    message_index_offsets=mi_offsets,
                    message_index_length=pos - mi_start,
                    compression="zstd",
                    compressed_size=len(compressed),
                    uncompressed_size=len(data),
                )
            )
            # expected comparison: hardware-sourced out against the model, step by step
            for b, vals in out_vals.items():
                hw = out_hw[b]
                for s in vals:
                    expected[(b, s)].add((vals[s] - model_vals[b][s])[hw], model_vals[b][s][hw])
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        f.write(rb.end())
        summary_start = f.tell()
        sb = RecordBuilder()
        offsets_list = []

        def group(opcode: int, records: list[Any]) -> None:
            begin = sb.count
            for r in records:
                r.write(sb)
            offsets_list.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + begin,
                    group_length=sb.count - begin,
                )
            )

        group(Opcode.CHANNEL, [_channel(c) for c in [*chans, event_ch]])
        group(
            Opcode.STATISTICS,
            [
                Statistics(
                    message_count=n_messages,
                    schema_count=0,
                    channel_count=len(chans) + 1,
                    attachment_count=0,
                    metadata_count=len(meta_indexes),
                    chunk_count=len(chunk_indexes),
                    message_start_time=start_time or 0,
                    message_end_time=end_time or 0,
                    channel_message_counts=counts,
                )
            ],
        )
        group(Opcode.CHUNK_INDEX, chunk_indexes)
        group(Opcode.METADATA_INDEX, meta_indexes)
        summary_offset_start = summary_start + sb.count
        for so in offsets_list:
            so.write(sb)
        f.write(sb.end())
        fb_ = RecordBuilder()
        Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=0
        ).write(fb_)
        f.write(fb_.end())
        f.write(MCAP0_MAGIC)
    return Generated(path, n_messages, len(chunk_indexes), time.perf_counter() - started, expected)


def _channel(ch: ChannelDef) -> Channel:
    comp, station, *_ = BINDINGS.get(ch.binding, ("", "", (), ()))
    meta = {"kind": ch.kind, "rig": RIG}
    if ch.binding:
        meta.update(
            binding=ch.binding,
            component=comp,
            station=station,
            domain="H" if ch.kind in ("cmd", "meas") else "P",
            signals=",".join(ch.signals),
            rate_hz="1000.0",
            step_s="0.001",
        )
    return Channel(id=ch.id, topic=ch.topic, message_encoding="msgpack", schema_id=0, metadata=meta)


def _metadata() -> dict[str, dict[str, str]]:
    return {
        "hilmesh.file": {"index": "0", "previous": ""},
        "hilmesh.rig": {"name": RIG, "step_s": "0.001", "bindings": json.dumps(sorted(BINDINGS))},
    }


def check_file(gen: Generated) -> tuple[float, int]:
    """mcap's reader agrees with the file; returns its msg/s on the first chunks (baseline)."""
    with open(gen.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == gen.messages
        assert len(summary.chunk_indexes) == gen.chunks
    # mcap's seeking reader in file order queues every chunk before yielding anything (the whole
    # file in memory); its streaming reader reads front to back, which is what a baseline needs.
    with open(gen.path, "rb") as f:
        reader = NonSeekingReader(f)
        limit = min(300_000, gen.messages)
        started = time.perf_counter()
        n = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if n < 2000:
                body = msgpack.unpackb(message.data)
                assert body["k"] == message.sequence, (channel.topic, body)
            n += 1
            if n >= limit:
                break
        rate = n / (time.perf_counter() - started)
    return rate, n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--hours", type=float, default=1.0)
    p.add_argument("--rate", type=float, default=1000.0, help="steps per second")
    p.add_argument("--dir", help="where to write the log (default: a temporary directory)")
    p.add_argument("--keep", action="store_true", help="keep the log")
    p.add_argument("--no-plot", action="store_true")
    args = p.parse_args(argv)
    work = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="hilmesh-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    path = work / "bench-1h.mcap"
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    try:
        gen = generate(path, args.hours, args.rate)
        size = path.stat().st_size
        gen_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(
            f"generated {gen.messages:,} messages in {gen.chunks:,} chunks, {size / 1e9:.2f} GB, "
            f"in {gen.seconds:.1f} s ({gen.messages / gen.seconds / 1e6:.2f} M msg/s, "
            f"generator peak RSS {gen_mb:.0f} MB)"
        )
        base_rate, base_n = check_file(gen)
        base_total = gen.messages / base_rate
        print(
            f"baseline: mcap's reader {base_rate / 1e3:.0f} k msg/s over {base_n:,} messages; "
            f"the whole file would take about {base_total:.0f} s"
        )
        png = work / "bench.png"
        cmd = [sys.executable, "-m", "hilmesh", "analyze", str(path), "--json"]
        if not args.no_plot:
            cmd += ["--plot", str(png)]
        started = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - started
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        peak_mb = usage.ru_maxrss / 1024
        cpu = usage.ru_utime + usage.ru_stime
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        rows = json.loads(proc.stdout)
        worst = 0.0
        for row in rows:
            e = gen.expected[(row["binding"], row["signal"])]
            bias = e.sum_d / e.n
            want = {
                "n": e.n,
                "bias": bias,
                "rms": math.sqrt(e.sum_d2 / e.n),
                "rms_unbiased": math.sqrt(max(0.0, e.sum_d2 / e.n - bias * bias)),
                "max_abs": e.max_abs,
                "initial": e.initial,
            }
            assert row["n"] == want["n"], (row, want)
            for key in ("bias", "rms", "rms_unbiased", "max_abs", "initial"):
                scale = max(abs(want[key]), abs(want["rms"]), 1e-12)
                err = abs(row[key] - want[key]) / scale
                worst = max(worst, err)
                assert err < 1e-6, (row["binding"], row["signal"], key, row[key], want[key])
            pct = row["pct_of_initial"]  # null where the initial value is near zero
            of = f"{pct:.3g}% of {row['initial']:.4g}" if pct is not None else "no % of initial"
            print(
                f"  {row['binding']}.{row['signal']}: n={row['n']:,} bias={row['bias']:.4g} "
                f"rms={row['rms']:.4g} rms_unbiased={row['rms_unbiased']:.4g} "
                f"max={row['max_abs']:.4g} ({of})"
            )
        print(f"results match the generator's own sums (worst relative difference {worst:.1e})")
        print(
            f"hilmesh analyze (with --plot): {wall:.1f} s wall, {cpu:.1f} s CPU, "
            f"peak RSS {peak_mb:.0f} MB "
            f"(targets <= 30 s, < 2048 MB); {base_total / wall:.1f}x faster than mcap's reader "
            "would read the file"
        )
        ok = wall <= 30 and peak_mb < 2048
        print("PASS" if ok else "FAIL")
        return 0 if ok else 1
    finally:
        if not args.keep and not args.dir:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
