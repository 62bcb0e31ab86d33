"""McapLog without Zenoh: what it writes, how it counts, rotates, and finishes files."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

from hilmesh.record.mcaplog import Attachment, McapLog, RecordError, step_of
from hilmesh.record.reader import Log, iter_messages
from tests.conftest import wait_until
from tests.record.synth import STEP_NS, T0, battery_run, step_payload, write_log


def test_messages_channels_metadata_and_attachment(tmp_path: Path) -> None:
    msgs = battery_run(50)
    path = write_log(
        tmp_path,
        msgs,
        metadata={"hilmesh.rig": {"name": "demo", "step_s": 0.01}},
        attachments=[Attachment("demo.toml", b'[rig]\nname = "demo"\n', "application/toml")],
        describe=lambda topic: {"topic_len": len(topic), "domain": "P"},
    )
    log = Log(path)
    assert log.indexed and not log.damaged
    got = list(log.iter_messages(order="file"))
    assert [(m.topic, m.payload, m.log_time, m.publish_time) for m in got] == msgs
    # sequence carries the step k; events (k is the third key) too
    assert [m.sequence for m in got] == [msgpack.unpackb(p)["k"] for _, p, _, _ in msgs]
    channels = {c.topic: c for c in log.channels().values()}
    assert set(channels) == {t for t, *_ in msgs}
    for c in channels.values():
        assert c.encoding == "msgpack"
        assert c.metadata == {"topic_len": str(len(c.topic)), "domain": "P"}
    meta = log.metadata_dict()
    assert meta["hilmesh.rig"] == {"name": "demo", "step_s": "0.01"}  # values become strings
    assert meta["hilmesh.file"]["index"] == "0"
    assert meta["hilmesh.recorder"]["written"] == str(len(msgs))
    assert meta["hilmesh.recorder"]["dropped"] == "0"
    [att] = log.attachments()
    assert (att.name, att.media_type, att.data) == ("demo.toml", "application/toml", att.data)
    assert att.data.startswith(b"[rig]")


def test_file_has_summary_statistics_and_indexes(tmp_path: Path) -> None:
    """Requirement: any conforming reader finds summary, statistics, chunk and message indexes."""
    msgs = battery_run(300)
    path = write_log(tmp_path, msgs, chunk_size=4096)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(msgs)
    assert summary.statistics.channel_count == 5
    assert len(summary.chunk_indexes) > 3
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    assert sum(summary.statistics.channel_message_counts.values()) == len(msgs)
    assert summary.metadata_indexes and summary.attachment_indexes == []


def test_step_of_reads_k_without_unpacking_and_falls_back() -> None:
    for k in (0, 5, 127, 128, 255, 256, 65535, 65536, 2**32 - 1):
        assert step_of(step_payload(k, {"V": 1.0})) == k
    assert step_of(msgpack.packb({"kind": "x", "k": 7})) == 7  # not first: full unpack
    assert step_of(msgpack.packb({"kind": "x", "k": None})) == 0
    assert step_of(msgpack.packb([1, 2])) == 0
    assert step_of(msgpack.packb({"k": -3})) == 0
    assert step_of(msgpack.packb({"k": 2**40})) == 2**40 & 0xFFFFFFFF
    assert step_of(b"\xc1\xc1") is None
    assert step_of(b"") is None


def test_unreadable_payloads_are_recorded_and_counted(tmp_path: Path) -> None:
    log = McapLog(tmp_path, "bad")
    path = log.start()
    log.put("hil/demo/station/x/meas", b"\xc1 not msgpack", T0, T0)
    log.put("hil/demo/station/x/meas", step_payload(3, {"V": 1.0}), T0 + 1, T0 + 1)
    stats = log.close()
    assert (stats.received, stats.written, stats.unreadable, stats.dropped) == (2, 2, 1, 0)
    got = list(iter_messages(path))
    assert got[0].payload == b"\xc1 not msgpack" and got[0].data is None
    assert got[1].data["k"] == 3 and got[1].sequence == 3


def test_rotation_by_size_keeps_every_message_in_order(tmp_path: Path) -> None:
    log = McapLog(tmp_path, "rot", flush_s=0.02, rotate_bytes=20_000, chunk_size=4096)
    log.start()
    msgs = battery_run(2000)
    for i, (topic, payload, lt, pt) in enumerate(msgs):
        log.put(topic, payload, lt, pt)
        if i % 500 == 0:  # let some flushes (and so rotation checks) happen mid-stream
            time.sleep(0.05)
    stats = log.close()
    assert len(stats.files) >= 2, stats.files
    names = [Path(f).name for f in stats.files]
    assert names == sorted(names) and all(n.startswith("rot-") for n in names)
    assert [n.rsplit("-", 1)[1] for n in names] == [f"{i:03d}.mcap" for i in range(len(names))]
    got = []
    for i, f in enumerate(stats.files):
        log_i = Log(f)
        assert log_i.indexed and not log_i.damaged
        meta = log_i.metadata_dict()
        assert meta["hilmesh.file"]["index"] == str(i)
        assert meta["hilmesh.file"]["previous"] == (names[i - 1] if i else "")
        got += [(m.topic, m.payload, m.log_time, m.publish_time) for m in log_i.iter_messages()]
    assert got == msgs
    assert stats.written == len(msgs) == stats.received


def test_rotation_by_duration(tmp_path: Path) -> None:
    log = McapLog(tmp_path, "age", flush_s=0.05, rotate_s=0.2)
    log.start()
    deadline = time.monotonic() + 10
    k = 0
    while len(log.stats.files) < 3 and time.monotonic() < deadline:
        log.put("hil/demo/sim/battery/out", step_payload(k, {"V": 1.0}), T0 + k * STEP_NS)
        k += 1
        time.sleep(0.002)
    stats = log.close()
    assert len(stats.files) >= 3
    counts = [sum(1 for _ in iter_messages(f)) for f in stats.files]
    # the last file may have just been opened when the loop stopped
    assert sum(counts) == k and all(c > 0 for c in counts[:-1])


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    release = threading.Event()
    entered = threading.Event()

    def slow_describe(topic: str) -> dict[str, str]:
        entered.set()
        release.wait(10)
        return {}

    log = McapLog(tmp_path, "drop", describe=slow_describe, max_queue=10)
    path = log.start()
    log.put("hil/demo/a", step_payload(0, {}))
    wait_until(entered.is_set, 5, message="writer thread to pick up the first message")
    for k in range(1, 101):
        log.put("hil/demo/a", step_payload(k, {}))
    mid = log.counters()
    # the message in the writer's hands is counted when its batch ends
    assert mid["dropped"] == 90 and mid["queued"] == 10 and mid["received"] >= 100
    release.set()
    stats = log.close()
    assert (stats.received, stats.written, stats.dropped) == (101, 11, 90)
    assert [m.sequence for m in iter_messages(path)] == list(range(11))
    assert Log(path).metadata_dict()["hilmesh.recorder"]["dropped"] == "90"


def test_put_after_close_is_dropped_not_lost(tmp_path: Path) -> None:
    log = McapLog(tmp_path, "late")
    log.start()
    log.put("hil/demo/a", step_payload(0, {}))
    stats = log.close()
    log.put("hil/demo/a", step_payload(1, {}))
    assert log.counters()["dropped"] == 1
    assert stats.written == 1


def test_metadata_added_while_recording_goes_to_every_later_file(tmp_path: Path) -> None:
    log = McapLog(tmp_path, "meta", flush_s=0.02, rotate_s=0.05)
    log.start()
    log.add_metadata("hilmesh.station.cycler.info", {"state": "idle", "n": 3})
    k = 0
    deadline = time.monotonic() + 10
    while len(log.stats.files) < 2 and time.monotonic() < deadline:
        log.put("hil/demo/a", step_payload(k, {}))
        k += 1
        time.sleep(0.002)
    stats = log.close()
    for f in stats.files:
        assert Log(f).metadata_dict()["hilmesh.station.cycler.info"] == {"state": "idle", "n": "3"}


def test_describe_errors_do_not_stop_recording(tmp_path: Path) -> None:
    def broken(topic: str) -> dict[str, str]:
        raise KeyError(topic)

    path = write_log(tmp_path, battery_run(3), describe=broken)
    channels = Log(path).channels().values()
    assert all("describe_error" in c.metadata for c in channels)
    assert sum(1 for _ in iter_messages(path)) == len(battery_run(3))


def test_bad_arguments_and_unwritable_directory(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="flush period"):
        McapLog(tmp_path, flush_s=0)
    with pytest.raises(RecordError, match="rotation size"):
        McapLog(tmp_path, rotate_bytes=0)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordError, match="cannot create"):
        McapLog(blocker / "sub").start()
