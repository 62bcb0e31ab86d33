"""`hilmesh ctl events` reads what the recorder wrote: in the rig's out_dir, in --out DIR, or a
recording named by path without its rig file; no recording is an error naming where it looked.
Real MCAP files written by the recorder's writer, read back by a real `hilmesh` process."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilmesh.mesh.codec import encode_obj, make_event
from tests.conftest import Proc, Spawner, client_session, matching, wait_until
from tests.coordinator.rigs import battery_rig
from tests.record.synth import battery_run, write_log


def _done(proc: Proc, timeout: float = 60.0) -> tuple[int, list[str], list[str]]:
    code = proc.wait(timeout)
    return code, proc.lines(), proc.lines("stderr")


def _rig_file(folder: Path, name: str, out_dir: str | None = None) -> Path:
    record = f'\n[record]\nout_dir = "{out_dir}"\n' if out_dir else ""
    path = folder / f"{name}.toml"
    path.write_text(f'[rig]\nname = "{name}"\n\n[mesh]\nconnect = ["tcp/127.0.0.1:9"]\n{record}')
    return path


def _recording(folder: Path, rig: str) -> Path:
    """A recording of rig `rig` with three coordinator events and one of a station."""
    msgs = battery_run(201, rig=rig)  # coordinator events at k 0, 100 and 200
    t = msgs[-1][2] + 1
    fault = encode_obj(make_event("fault", "cycler", reason="over-voltage"))
    msgs.append((f"hil/{rig}/event/cycler", fault, t, t))
    meta = {"hilmesh.rig": {"name": rig, "connect": '["tcp/127.0.0.1:9"]'}}
    return write_log(folder, msgs, prefix=rig, metadata=meta)


def test_events_of_a_recording_without_its_rig_file(spawn: Spawner, tmp_path: Path) -> None:
    path = _recording(tmp_path / "runs", "gone")
    code, out, err = _done(spawn.hilmesh("ctl", "events", str(path)))
    assert code == 0, err
    assert out[0] == f"(last 4 of 4 events in {path})", out
    assert "coordinator: transfer at k=0" in out[1] and "coordinator: transfer at k=200" in out[3]
    assert "ERROR cycler: fault" in out[4] and "over-voltage" in out[4], out
    # A folder of recordings: its newest; --kind filters.
    code, out, err = _done(spawn.hilmesh("ctl", "events", str(path.parent), "--kind", "fault"))
    assert code == 0 and len(out) == 2 and "cycler: fault" in out[1], (out, err)


def test_events_look_in_the_rigs_out_dir_and_in_out(spawn: Spawner, tmp_path: Path) -> None:
    rig = _rig_file(tmp_path, "lab", out_dir="lab-runs")
    _recording(tmp_path / "lab-runs", "other")  # another rig's recording is not this rig's
    code, _out, err = _done(spawn.hilmesh("ctl", str(rig), "events", cwd=str(tmp_path)))
    where = tmp_path / "lab-runs"
    assert code == 1, err
    assert err == [
        f"hilmesh ctl: error: no recording of rig lab in {where} (the rig's [record] out_dir; "
        "a recording is lab-*.mcap)"
    ], err

    path = _recording(tmp_path / "lab-runs", "lab")
    code, out, err = _done(spawn.hilmesh("ctl", str(rig), "events", "-n", "1", cwd=str(tmp_path)))
    assert code == 0, err
    assert out[0] == f"(last 1 of 4 events in {path.relative_to(tmp_path)})", out

    # --out DIR, and the default out_dir (hilmesh-out) when the rig names none.
    plain = _rig_file(tmp_path, "plain")
    code, _out, err = _done(spawn.hilmesh("ctl", "events", "--rig", str(plain), cwd=str(tmp_path)))
    assert code == 1 and f"in {tmp_path / 'hilmesh-out'} (the rig's [record] out_dir" in err[0]
    _recording(tmp_path / "elsewhere", "plain")
    out_dir = str(tmp_path / "elsewhere")
    code, out, err = _done(spawn.hilmesh("ctl", str(plain), "events", "--out", out_dir))
    assert code == 0 and out[0].startswith("(last 4 of 4 events in "), (out, err)
    code, _out, err = _done(spawn.hilmesh("ctl", str(plain), "events", "--out", str(tmp_path)))
    assert code == 1 and err[0].endswith(f"in {tmp_path} (--out; a recording is plain-*.mcap)")


@pytest.mark.timeout(120)
def test_follow_prints_an_event_put_just_before_it_started(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    """An event the recorder holds but has not flushed, put before the follow subscribed: it is
    neither in the file yet nor live; the follow waits for the recorder's flushes and prints it."""
    rig = battery_rig(tmp_path, router, name="flush")
    rec_dir = tmp_path / "rec"
    recorder = spawn.hilmesh("record", "--rig", str(rig), "-o", str(rec_dir), "--flush", "2")
    recorder.wait_line(r"^hilmesh record: (ready, )?writing ", timeout=30)
    with client_session(router) as session:
        event = encode_obj(make_event("fault", "cycler", reason="unflushed over-voltage"))
        wait_until(lambda: matching(session.declare_publisher("hil/flush/event/cycler")), 10)
        session.put("hil/flush/event/cycler", event)
        follow = ("events", "-o", str(rec_dir), "--follow", "--for", "0.5")
        code, out, err = _done(spawn.hilmesh("ctl", "--rig", str(rig), *follow))
    assert code == 0, err
    assert sum("unflushed over-voltage" in line for line in out) == 1, out
