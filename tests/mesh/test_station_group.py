"""Stations of one process take a step's commands as one batch and answer as one.

A real rig through `hilmesh up`: the series vehicle's three stations in one process, the sim host
and the coordinator composed in another, lockstep. Every step is answered by the hardware through
the batch path, and the recording holds each station's own command and measurement for every
step, as if they had travelled alone.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from bench.loop import rig_text
from hilmesh.mesh.batch import decode_batch, encode_batch, split
from hilmesh.mesh.codec import CodecError, Message, encode
from hilmesh.record.reader import iter_messages
from tests.conftest import Spawner

STEPS = 200
STATIONS = ("cycler", "dyno", "motordyno")


def test_a_batch_round_trips_and_splits_into_station_keys() -> None:
    parts = {s: encode(Message(3, 0.3, {"I": 1.0}, "coordinator")) for s in STATIONS}
    payload = encode_batch(parts)
    assert decode_batch(payload) == parts
    pairs = dict(split("hil/r/group/lab/cmd", payload))
    assert pairs == {f"hil/r/station/{s}/cmd": parts[s] for s in STATIONS}
    assert set(dict(split("hil/r/group/lab/meas", payload))) == {
        f"hil/r/station/{s}/meas" for s in STATIONS
    }


@pytest.mark.parametrize(
    "payload, says",
    [
        (b"", "empty"),
        (b"\xc1", "not a batch"),
        (encode_batch({"a": b"x"})[:-1], "not a batch"),
        (b"\x90", "non-empty map"),  # an empty array
        (b"\x80", "non-empty map"),  # an empty map
        (b"\x81\xa3a/b\xc4\x01x", "not a station name"),
        (b"\x81\xa1a\x01", "must be bytes"),
        (b"\x81\x01\xc4\x01x", "not a batch"),  # an integer key
    ],
)
def test_a_malformed_batch_is_refused_whole(payload: bytes, says: str) -> None:
    with pytest.raises(CodecError, match=says):
        decode_batch(payload)


def test_only_a_process_of_two_or_more_stations_is_a_group(tmp_path: Path) -> None:
    from hilmesh.rig import load_rig

    lab = '\nlab = ["station:cycler", "station:dyno", "station:motordyno"]\n'
    path = tmp_path / "g.toml"
    path.write_text(rig_text("g", "lockstep", 0.01, three=True) + lab)
    assert load_rig(path).station_groups() == {"lab": STATIONS}
    path.write_text(rig_text("g", "lockstep", 0.01, three=True))
    assert load_rig(path).station_groups() == {}


@pytest.mark.timeout(180)
def test_three_stations_of_one_process_step_by_batch_and_record_as_alone(
    spawn: Spawner, tmp_path: Path
) -> None:
    lab = '\nlab = ["station:cycler", "station:dyno", "station:motordyno"]\n'
    rig = tmp_path / "grp.toml"
    text = rig_text("grp", "lockstep", 0.01, three=True, record=True) + lab
    rig.write_text(text.replace("enabled = false", "enabled = true", 1))
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(tmp_path / "out"),
        "--json", "--steps", str(STEPS),
    )  # fmt: skip
    assert proc.wait(timeout=150) == 0, proc.stderr_text()
    result = json.loads(proc.lines()[-1])
    assert result["steps"] == STEPS, result
    (recording,) = result["recordings"]
    topics: Counter[str] = Counter()
    sources: Counter[str] = Counter()
    for m in iter_messages(recording):
        topics[m.topic.split("/", 2)[-1]] += 1
        if m.topic.endswith("/out"):
            sources[m.data.get("src")] += 1
    assert not [t for t in topics if t.startswith("group/")], topics
    for s in STATIONS:
        assert topics[f"station/{s}/cmd"] == STEPS, topics
        assert topics[f"station/{s}/meas"] == STEPS, topics
    # step 0 of each binding is its model's, while the on-line sequence runs (as for any rig)
    assert sources["hardware"] >= 3 * (STEPS - 1) and sum(sources.values()) == 3 * STEPS, sources
    group = result["nodes"]["station:cycler"]
    assert group["process"] == "lab", group
    # the first steps may go station by station, before the group's token reaches the coordinator
    assert STEPS - 10 <= group["group"]["batches"] <= STEPS, group
    assert group["group"]["malformed"] == 0, group
