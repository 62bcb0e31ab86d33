"""What `hilmesh up` says: readable event lines, the end-of-run summary, the rig's expectations.

The formatters and the expectation checks are pure functions, tested on maps shaped like the sim
host's summary (before and after it named late steps `late`); the process tests run real rigs
and read what `up` printed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.launch.lines import Watch, format_event
from hilmesh.launch.summary import summary_lines, unmet
from hilmesh.rig import rig_from_dict
from tests.mesh.test_up import COMPOSED, write_rig


def _rig(**head: object):  # type: ignore[no-untyped-def]
    return rig_from_dict(
        {
            "rig": {"name": "r", **head},
            "stations": {"cycler": {"component": "battery", "driver": "sim://battery"}},
            "bindings": {
                "battery": {
                    "component": "battery",
                    "prototype": "deka-6tagm-pack30",
                    "station": "cycler",
                }
            },
        },
        "r.toml",
    )


def test_an_online_event_is_one_readable_line() -> None:
    ev = {
        "kind": "online",
        "source": "coordinator",
        "k": 0,
        "wall": 1.0,
        "binding": "battery",
        "station": "cycler",
        "shadow": {"SOC": 0.4749999999999992, "V_c": 0.0, "SOC_clamped": 0.0},
        "offset": {"V": 0.1234567},
    }
    line = format_event(ev)
    assert (
        line == "battery: online at k=0 (station cycler), shadow SOC 0.475, V_c 0, offset V +0.123"
    )


def test_an_unknown_event_falls_back_to_key_value_pairs() -> None:
    ev = {"kind": "new_thing", "source": "simhost", "k": 7, "wall": 1.0, "ratio": 1 / 3, "on": True}
    assert format_event(ev) == "simhost: new thing at k=7 ratio=0.3333 on=true"
    assert "{" not in format_event({"kind": "x", "source": "s", "detail": {"a": 1.0}})


def test_watch_counts_faults_and_keeps_the_first_online_step() -> None:
    said: list[str] = []
    watch = Watch("r", said.append)
    watch.event({"kind": "station_seen", "station": "cycler", "binding": "battery"}, 0.0)
    watch.event({"kind": "online", "binding": "battery", "k": 3, "station": "cycler"}, 0.0)
    watch.event({"kind": "fault", "binding": "battery", "k": 9, "reason": "tripped"}, 0.0)
    watch.event({"kind": "online", "binding": "battery", "k": 40, "station": "cycler"}, 0.0)
    watch.ending = True
    watch.event({"kind": "online", "binding": "battery", "k": 50, "station": "cycler"}, 0.0)
    assert watch.online == {"battery": 3} and watch.faults == {"battery": 1}
    assert len(said) == 3, said  # not the start's station_seen, nothing but faults once ending
    assert said[1] == "hilmesh up: r: battery: fault at k=9: tripped"


@pytest.mark.parametrize("late_key", ["late", "deadline_misses"])
def test_the_summary_reads_the_sim_host_before_and_after_late(late_key: str) -> None:
    result = {
        "steps": 1000,
        late_key: 665,
        "rt_p99_us": 9139.2,
        "bindings": {"battery": {"hardware": 990, "model": 10, "local": 0, "refused": 0}},
        "recordings": ["/x/r.mcap"],
    }
    if late_key == "late":
        result.update(late_max_ms=12.5, tet_p99_us=800.0)
    lines = summary_lines(_rig(), result, {"battery": 2})
    assert lines[0].startswith("battery: 990 of 1000 steps on the hardware (99.0 %), 10 on")
    assert lines[0].endswith("2 faults")
    assert lines[1].startswith("r: 1000 steps; 665 late (66.5 %")
    assert "round trip p99 9.14 ms" in lines[1] and lines[1].endswith("recorded /x/r.mcap")
    if late_key == "late":
        assert "worst 12.50 ms" in lines[1] and "step time p99 0.80 ms" in lines[1]


def test_expectations_name_what_was_not_met() -> None:
    result = {
        "steps": 1000,
        "late": 2,
        "bindings": {"battery": {"hardware": 990, "model": 10, "local": 0, "refused": 0}},
    }
    assert unmet(_rig(), result, {}) == []  # no expectation: nothing to miss
    assert unmet(_rig(max_late="0.5 %", require_hardware=True), result, {"battery": 9}) == []
    (line,) = unmet(_rig(max_late=0.001), result, {"battery": 9})
    assert line.startswith("max_late not met: 2 of 1000 steps late (0.2 %")
    (line,) = unmet(_rig(require_hardware=True), result, {"battery": 0})
    assert line.startswith("require_hardware not met: battery: 9 of 1000 steps")
    (line,) = unmet(_rig(require_hardware=True), result, {})
    assert "never went on the hardware" in line


@pytest.mark.parametrize(
    ("entry", "value", "says"),
    [
        ("max_late", "1 ms", "rig.max_late: cannot read '1 ms'"),
        ("max_late", 2, "rig.max_late: must be a share"),
        ("require_hardware", "yes", "rig.require_hardware: must be true or false"),
    ],
)
def test_bad_expectations_are_one_line(entry: str, value: object, says: str) -> None:
    with pytest.raises(ConfigError) as info:
        _rig(**{entry: value})
    assert says in str(info.value) and "\n" not in str(info.value)


@pytest.mark.timeout(90)
def test_up_says_its_results_and_records_where_the_rig_says(spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    record = '\n[record]\nout_dir = "rec"\n'
    rig = write_rig(tmp_path, "up-say", COMPOSED + record, duration=2.0)
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--steps", "900", cwd=tmp_path
    )
    assert proc.wait(timeout=60) == 0, proc.stderr_text()
    out, err = proc.lines(), proc.stderr_text()
    assert len(out) == 2, out  # one line per binding, one for the run: on stdout
    assert out[0].startswith("battery: 199 of 200 steps on the hardware (99.5 %)"), out
    assert out[1].startswith("up-say: 200 steps; 0 late"), out
    assert "--steps 900 above the rig's duration: running 200" in err
    (recording,) = (tmp_path / "rec").glob("*.mcap")
    assert recording.name in out[1]
    assert "battery: online at k=0 (station cycler), shadow SOC 0.6" in err
    assert "{'" not in err, err  # no dict reprs
    assert "[station-cycler] hilmesh station cycler: ready" in err  # each child's lines, named
    assert "[host] hilmesh simhost: stopped cleanly" in err


@pytest.mark.timeout(90)
def test_a_run_off_the_hardware_fails_a_rig_that_requires_it(spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    rig = write_rig(tmp_path, "up-req", COMPOSED, duration=2.0, driver_extra="&fail_after=50")
    rig.write_text(
        rig.read_text().replace('duration = "2.0 s"', 'duration = "2.0 s"\nrequire_hardware = true')
    )
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(tmp_path / "o"), "--json"
    )
    assert proc.wait(timeout=60) == 1, proc.stderr_text()
    err = proc.stderr_text()
    assert "require_hardware not met: battery:" in err, err
    result = json.loads(proc.lines()[-1])
    assert result["unmet"] and all(n["status"] == 0 for n in result["nodes"].values())
