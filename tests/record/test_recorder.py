"""The recorder on a real session: what this process published before close is in the file."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from hilmesh.mesh.codec import Message, encode
from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from hilmesh.record.recorder import Recorder, make_log
from hilmesh.rig import load_rig
from tests.conftest import client_session
from tests.coordinator.rigs import battery_rig

N = 3000


def _spin(stop: threading.Event) -> None:
    while not stop.is_set():
        pass


@pytest.mark.timeout(60)
def test_close_right_after_a_burst_keeps_every_sample(router: str, tmp_path: Path) -> None:
    """A burst published on the recorder's own session (a composed sim host) and close at once:
    the callback thread is still behind, and close waits for it instead of cutting it off."""
    rig = load_rig(battery_rig(tmp_path, router))
    key = Keys(rig.name).sim_out("battery")
    with client_session(router) as session:
        log = make_log(rig, tmp_path / "out", flush_s=0.5)
        recorder = Recorder(rig, session, log, info_timeout=0.1)
        log.start()
        assert recorder.start()
        publisher = session.declare_publisher(key)
        stop = threading.Event()
        spinner = threading.Thread(target=_spin, args=(stop,))  # a sim host waiting awake
        spinner.start()
        try:
            for k in range(N):
                publisher.put(encode(Message(k, k * 0.01, {"V": 370.0}, "hardware")))
            stats = recorder.close()
        finally:
            stop.set()
            spinner.join()
        publisher.undeclare()
    (path,) = stats.files
    ks = [m.data["k"] for m in iter_messages(path, topics=[key])]
    assert ks == list(range(N)), (len(ks), ks[-3:], stats)
    assert stats.dropped == 0, stats
    events = [m.data["kind"] for m in iter_messages(path) if m.topic.endswith("event/recorder")]
    assert events[0] == "recording" and events[-1] == "recording_end", events
