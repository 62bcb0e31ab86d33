"""The recorder against a live mesh, in separate processes: router, publisher, `hilmesh record`.

Includes the crash-safety measurement: SIGKILL the recorder mid-run, recover the file, and count
what had been published before the kill but is not in the file.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hilmesh.mesh.codec import decode_obj
from hilmesh.record.reader import Log, iter_messages
from hilmesh.record.recover import recover
from tests.conftest import Inbox, Proc, Spawner, client_session, free_port, wait_until

RIG = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "lockstep"
[mesh]
connect = ["{endpoint}"]
[stations.cycler]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680"
rating = "odyssey-pc680"
limits = {{ I = ["-150 A", "150 A"], V = ["7.2 V", "14.7 V"] }}
[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.45 }}
"""


def _rig(tmp_path: Path, endpoint: str, name: str = "live") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(RIG.format(name=name, endpoint=endpoint))
    return path


def _recorder(spawn: Spawner, rig: Path, out: Path, *extra: str) -> tuple[Proc, Path]:
    proc = spawn.hilmesh("record", "--rig", str(rig), "-o", str(out), *extra)
    line = proc.wait_line(r"^hilmesh record: ready, writing ", timeout=30)
    return proc, Path(line.split("writing ", 1)[1].split(" (")[0])


def _publisher(spawn: Spawner, endpoint: str, rate: int, count: int, sent: Path) -> Proc:
    proc = spawn.python(
        "-m", "tests.record.child", "publish", endpoint, "live", str(rate), str(count), str(sent)
    )
    proc.wait_line("^ready$", timeout=30)
    return proc


def _sent(path: Path) -> list[tuple[int, int]]:
    return [(int(a), int(b)) for a, b in (line.split() for line in path.read_text().splitlines())]


@pytest.mark.timeout(90)
def test_record_a_live_mesh_and_stop_cleanly(spawn: Spawner, router: str, tmp_path: Path) -> None:
    rig = _rig(tmp_path, router)
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig))  # answers `info`
    station.wait_line(r"^hilmesh station cycler: ready", timeout=30)
    recorder, path = _recorder(spawn, rig, tmp_path / "out", "--flush", "0.2")
    with client_session(router) as session:
        stats = Inbox()
        session.declare_subscriber("hil/live/event/recorder", stats)
        pub = _publisher(spawn, router, 500, 400, tmp_path / "sent.txt")
        pub.wait_line("^done 400$", timeout=30)
        assert pub.wait(10) == 0

        def written() -> int:
            counts = [decode_obj(p) for p in stats.payloads()]
            return max(
                (c.get("written", 0) for c in counts if c["kind"] == "recorder_stats"), default=0
            )

        # 400 + 400 steps and 2 ticks from the publisher, the recorder's own "recording" event
        wait_until(lambda: written() >= 803, 15, message="the recorder's counters to reach 803")
    station.terminate()  # its liveliness token goes: recorded as `gone`
    assert station.wait(15) == 0, station.stderr_text()
    wait_until(lambda: written() >= 805, 15, message="the station's departure to be recorded")
    recorder.signal(signal.SIGTERM)
    assert recorder.wait(15) == 0, recorder.stderr_text()
    summary_line = recorder.wait_line(r"^hilmesh record: received ", timeout=5)
    assert "dropped 0" in summary_line

    log = Log(path)
    assert log.indexed and not log.damaged
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.chunk_indexes
    by_topic: dict[str, list] = {}
    for m in iter_messages(path):
        by_topic.setdefault(m.topic, []).append(m)
    out = by_topic["hil/live/sim/battery/out"]
    meas = by_topic["hil/live/station/cycler/meas"]
    assert [m.sequence for m in out] == list(range(400)) == [m.data["k"] for m in out]
    assert [m.sequence for m in meas] == list(range(400))
    # log_time: receive time here; publish_time: the sender's Zenoh timestamp, a little earlier
    assert all(m.publish_time <= m.log_time for m in out)
    assert all(m.log_time - m.publish_time < 1e9 for m in out)
    assert len({m.publish_time for m in out}) == 400
    events = [decode_obj(m.payload) for m in by_topic["hil/live/event/recorder"]]
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "recording" and "recorder_stats" in kinds
    assert [m.sequence for m in by_topic["hil/live/event/sim"]] == [0, 250]

    channels = {c.topic: c.metadata for c in log.channels().values()}
    assert channels["hil/live/sim/battery/out"] == {
        "kind": "sim_out",
        "rig": "live",
        "name": "battery",
        "domain": "P",
        "component": "battery",
        "station": "cycler",
        "binding": "battery",
        "signals": "V",
        "units": "V",
        "rate_hz": "100.0",
        "step_s": "0.01",
    }
    assert channels["hil/live/station/cycler/meas"]["domain"] == "H"
    meta = log.metadata_dict()
    assert meta["hilmesh.rig"]["name"] == "live"
    law = meta["hilmesh.binding.battery"]
    assert json.loads(law["law.outputs"]) == {"V": 30.0}
    assert json.loads(law["law.inputs"])["I"] == pytest.approx(0.3589, abs=1e-4)
    assert meta["hilmesh.station.cycler"]["driver"] == "sim://battery?rating=odyssey-pc680"
    assert "rating.values" in meta["hilmesh.station.cycler"]
    assert meta["hilmesh.software"]["python"] == sys.version.split()[0]
    assert {"zenoh", "mcap", "hilmesh"} <= set(meta["hilmesh.software"])
    assert "wall_clock" in meta["hilmesh.host"]
    rec = meta["hilmesh.recorder"]
    assert rec["dropped"] == "0" and rec["received"] == rec["written"]
    assert int(rec["written"]) == sum(len(v) for v in by_topic.values())
    info = meta["hilmesh.station.cycler.info"]  # asked of the live station at start
    assert "odyssey-pc680" in info["rating"] and info["driver"].startswith("sim://battery")
    alive = [decode_obj(m.payload)["kind"] for m in by_topic["hil/live/alive/cycler"]]
    assert alive == ["alive", "gone"]
    assert decode_obj(by_topic["hil/live/alive/recorder"][0].payload)["kind"] == "alive"
    [att] = log.attachments()
    assert att.name == "live.toml" and att.data == rig.read_bytes()


@pytest.mark.timeout(90)
def test_sigkill_loses_at_most_one_flush_period(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rate, flush = 1000, 0.25
    rig = _rig(tmp_path, router)
    recorder, path = _recorder(spawn, rig, tmp_path / "out", "--flush", str(flush))
    sent_file = tmp_path / "sent.txt"
    pub = _publisher(spawn, router, rate, 0, sent_file)
    pub.wait_line("^published 2000$", timeout=30)  # about 2 s of recording
    kill_ns = time.time_ns()
    recorder.kill()
    assert recorder.wait(10) == -signal.SIGKILL
    pub.wait_line("^published 2500$", timeout=30)  # keep publishing past the kill
    pub.terminate()
    pub.wait_line("^done ", timeout=10)
    pub.wait(10)

    assert not Log(path).indexed  # the killed recorder left no summary
    report = recover(path)
    assert Log(report.output).indexed
    got = {m.sequence for m in iter_messages(report.output, ["hil/live/sim/battery/out"])}
    sent = _sent(sent_file)
    before = [k for k, t in sent if t < kill_ns]
    missing = sorted(set(before) - got)
    window = [k for k, t in sent if kill_ns - 1.5 * flush * 1e9 <= t < kill_ns]
    slack = 50
    print(
        f"\nSIGKILL after {len(before)} messages at {rate}/s, flush {flush} s: "
        f"recovered {len(got & set(before))}, missing {len(missing)} "
        f"(bound {rate * flush * 1.5:.0f} + {slack}; published in the last 1.5 flush periods "
        f"before the kill: {len(window)})"
    )
    assert len(before) >= 1900
    assert len(missing) <= rate * flush * 1.5 + slack
    assert len(missing) <= len(window) + slack
    # what is lost is the tail, not holes in the middle
    assert all(k >= before[-1] - len(window) - slack for k in missing)
    assert not got - {k for k, _ in sent}  # nothing invented


@pytest.mark.timeout(60)
def test_record_without_a_router_is_one_clear_line(spawn: Spawner, tmp_path: Path) -> None:
    rig = _rig(tmp_path, f"tcp/127.0.0.1:{free_port()}")
    proc = spawn.hilmesh("record", "--rig", str(rig), "-o", str(tmp_path / "out"))
    assert proc.wait(40) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and err[0].startswith(
        "hilmesh record: error: cannot reach the Zenoh router"
    )
    bad = spawn.hilmesh("record", "--rig", str(rig), "--flush", "0")
    assert bad.wait(20) == 2 and "--flush" in bad.stderr_text()
