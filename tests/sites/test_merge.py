"""`hilmesh log merge`: two sites' recordings, one with its clock off, joined on one timeline:
no message lost, each shared message once, in corrected-time order, the offset in the metadata;
`hilmesh analyze`'s reader takes the merged file."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import msgpack
from mcap.writer import CompressionType, Writer

from hilmesh.record.merge import MERGE_METADATA, merge
from hilmesh.record.reader import Log, iter_messages
from tests.sites.rigs import sites_rig

MS = 1_000_000
T0 = 1_700_000_000_000_000_000
OFFSET_MS = 40.0  # the lab's clock runs this far ahead of the office's


def _recording(
    path: Path, site: str, rig_text: str, messages: list[tuple[str, int, int, dict]]
) -> None:
    """An MCAP like a site's recorder writes: (topic, receive time, sender's time, payload)."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        w.add_metadata("hilmesh.site", {"site": site})
        w.add_attachment(T0, T0, "sites.toml", "application/toml", rig_text.encode())
        channels: dict[str, int] = {}
        for seq, (topic, recv, sent, data) in enumerate(sorted(messages, key=lambda m: m[1])):
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "msgpack", 0, {})
            w.add_message(channels[topic], recv, msgpack.packb(data), sent, seq)
        w.finish()


def _two_sites(tmp: Path, steps: int = 500) -> tuple[Path, Path, int]:
    """The office (sim host) and the lab (coordinator, cycler), 25 ms +- 5 ms apart, each
    recorder stamping up to 2 ms late; returns the files and how many distinct messages."""
    rig_text = sites_rig(tmp).read_text()
    rnd = random.Random(7)
    office: list[tuple[str, int, int, dict]] = []
    lab: list[tuple[str, int, int, dict]] = []
    distinct = 0
    p = "hil/sites"
    off = round(OFFSET_MS * MS)

    def link() -> int:
        return round((25 + rnd.uniform(-5, 5)) * MS)

    def late() -> int:
        return round(rnd.uniform(0, 2) * MS)

    for k in range(steps):
        t = T0 + k * 60 * MS  # office clock
        office.append((f"{p}/sim/battery/in", t + late(), t, {"k": k}))
        lab.append((f"{p}/sim/battery/in", t + off + link() + late(), t, {"k": k}))
        back = t + off + 30 * MS  # lab clock
        lab.append((f"{p}/station/cycler/cmd", back - 2 * MS, back - 2 * MS, {"k": k}))  # lab only
        lab.append((f"{p}/sim/battery/out", back + late(), back, {"k": k}))
        office.append((f"{p}/sim/battery/out", back - off + link() + late(), back, {"k": k}))
        distinct += 3
    for site, rec, clock in (("office", office, 0), ("lab", lab, off)):
        rec.append((f"{p}/alive/recorder-{site}", T0 + clock, T0 + clock, {"kind": "alive"}))
        distinct += 1
    a, b = tmp / "office.mcap", tmp / "lab.mcap"
    _recording(a, "office", rig_text, office)
    _recording(b, "lab", rig_text, lab)
    return a, b, distinct


def test_merge_loses_nothing_and_orders_by_corrected_time(tmp_path: Path) -> None:
    office, lab, distinct = _two_sites(tmp_path)
    out = tmp_path / "merged.mcap"
    report = merge([office, lab], out)
    assert report.sites == ["office", "lab"]
    assert abs(report.offsets[1].offset_ns / MS - OFFSET_MS) < 0.5, report.offsets[1]
    messages = list(iter_messages(out, order="file"))
    assert len(messages) == distinct == report.messages
    assert report.duplicates == 2 * 500  # each step's in and out, at both sites
    times = [m.log_time for m in messages]
    assert times == sorted(times)
    # On the office's timeline each step's input precedes the lab's command, then the output.
    order = [m.topic.rsplit("/", 1)[-1] for m in messages if m.topic.endswith(("in", "cmd", "out"))]
    assert order[:3] == ["in", "cmd", "out"] and order == ["in", "cmd", "out"] * 500
    for m in messages:  # each message at its own site's copy: the quickest one
        if m.topic.endswith("/cmd"):
            k = m.data["k"]
            assert abs(m.log_time - (T0 + k * 60 * MS + 28 * MS)) < 1 * MS
    meta = Log(out).metadata_dict()[MERGE_METADATA]
    assert meta["reference"] == "office" and meta["lab.method"] == "exchange"
    assert abs(int(meta["lab.offset_ns"]) / MS - OFFSET_MS) < 0.5
    assert meta["duplicates"] == "1000" and meta["messages"] == str(distinct)


def test_the_cli_merges_and_refuses_writing_over_an_input(tmp_path: Path) -> None:
    office, lab, _ = _two_sites(tmp_path, steps=20)
    out = tmp_path / "m.mcap"
    cmd = [sys.executable, "-m", "hilmesh", "log", "merge", str(office), str(lab), "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "lab +40." in done.stdout and "exchange" in done.stdout, done.stdout
    again = subprocess.run([*cmd[:-1], str(lab)], capture_output=True, text=True, timeout=120)
    assert again.returncode != 0
    (line,) = again.stderr.strip().splitlines()
    assert "is one of the inputs" in line
