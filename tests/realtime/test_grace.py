"""The start-up of a real-time run: its priming step, and the late steps of the grace said apart.

StepStats and the summary line are pure and tested on their own; the sim host's steps run in
process against a link that answers late or never; one process test runs a real rig through
`hilmesh up` and reads what it printed and recorded.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import pytest

from hilmesh.launch.summary import summary_lines
from hilmesh.realtime.stepstats import StepStats
from hilmesh.rig import rig_from_dict
from hilmesh.simhost.link import Answer
from hilmesh.simhost.node import PRIMING_STEPS, SimHostNode
from tests.realtime.test_rt_rig import answered_steps, run_rig, stats_blocks


def _rig(sync: str = "realtime"):  # type: ignore[no-untyped-def]
    return rig_from_dict(
        {
            "rig": {"name": "r", "step": "10 ms", "sync": sync},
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


def test_late_steps_in_the_grace_are_counted_apart() -> None:
    st = StepStats(["b"], realtime=True, grace_steps=3)
    for k, late in enumerate((0, 5, 0, 7, 0, 9)):
        st.step(k, 1, late, ())
    c = st.summary()
    assert c["late"] == 3 and c["late_in_grace"] == 1 and c["grace_steps"] == 3, c


def test_the_run_line_says_the_late_steps_in_the_grace_and_after_it() -> None:
    result = {"steps": 1000, "late": 4, "late_in_grace": 4, "grace_steps": 200, "late_max_ms": 3}
    line = summary_lines(_rig(), {**result, "sync": "realtime"}, {})[-1]
    assert "4 late (0.4 %, worst 3.00 ms): 4 in the 2 s start-up grace, 0 after it;" in line
    after = summary_lines(_rig(), {**result, "late": 6, "sync": "realtime"}, {})[-1]
    assert ": 4 in the 2 s start-up grace, 2 after it;" in after


@pytest.mark.parametrize("result", [{"late": 0}, {"late": 0, "late_in_grace": 0}])
def test_a_lockstep_or_older_summary_says_no_grace(result: dict[str, int]) -> None:
    line = summary_lines(_rig("lockstep"), {"steps": 10, **result, "grace_steps": 200}, {})[-1]
    assert "grace" not in line and "0 late (0.0 %);" in line


@pytest.mark.timeout(200)
def test_a_real_time_run_primes_its_first_step_and_says_its_grace(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The priming steps are answered before the clock starts (the first by the on-line
    sequence's rest step), and every step is recorded once, as in any run."""
    result, recording, err = run_rig(spawn, tmp_path, "prime", "10 ms", "enabled = false", 150)
    assert result["steps"] == 150 and result["priming_ms"] > 0, result
    assert result["grace_steps"] == 200 and result["late_in_grace"] == result["late"], result
    assert answered_steps(recording) == list(range(150))
    assert sum(len(b["tet_us"]) for b in stats_blocks(recording)) == 150
    (line,) = [x for x in err.splitlines() if x.startswith("prime: 150 steps; ")]
    assert f"{result['late']} in the 2 s start-up grace, 0 after it" in line, line


class _Answering:
    """A step link whose answers come `delay(k)` s after step k is sent (None: never)."""

    via = "in the test"

    def __init__(self, answers: Any, delay: Callable[[int], float | None]) -> None:
        self.answers, self.delay = answers, delay

    def open(self, decls: Any, keys: Any, answers: Any) -> None:
        pass

    def send(self, k: int, t: float, inputs: Mapping[str, Any], source: str) -> dict[str, str]:
        d = self.delay(k)
        for name in inputs if d is not None else ():
            answer = Answer(name, k, {"V": 372.0}, "hardware")
            if d == 0:
                self.answers.put(answer)  # in before the step waits: never late
            else:
                threading.Timer(d, self.answers.put, (answer,)).start()
        return {}

    def publish(self, k: int, t: float, inputs: Mapping[str, Any], source: str) -> dict[str, str]:
        return {}


def _run(delay: Callable[[int], float | None]) -> dict[str, Any]:
    """30 real-time steps of 10 ms of a sim host whose coordinator answers as `delay` says."""
    rig = _rig()
    rig = replace(rig, duration=0.3)
    host = SimHostNode(rig)
    host.use_link(_Answering(host._answers, delay))
    host._stats_pub = SimpleNamespace(put=lambda payload: None)
    host.events.start(lambda payload: None)
    host._coord_alive.set()
    try:
        return host._steps(threading.Event())
    finally:
        host.events.close()


@pytest.mark.alone  # the paced steps are in time unless the machine stalls the test 10 ms
def test_the_priming_steps_wait_for_their_answers_and_none_is_late() -> None:
    result = _run(lambda k: 0.025 if k < PRIMING_STEPS else 0.0)  # 2.5 steps each, then at once
    assert result["steps"] == 30 and result["late"] == 0, result
    assert result["priming_ms"] >= PRIMING_STEPS * 25, result


@pytest.mark.alone
def test_an_unanswered_priming_step_ends_the_priming() -> None:
    """Step 2 never answered (it waits the patience, 1 s): from step 3 the steps are paced, so
    the next five, answered 2.5 steps late, are late too."""
    result = _run(lambda k: None if k == 2 else 0.025 if k < PRIMING_STEPS else 0.0)
    assert result["late"] == 1 + (PRIMING_STEPS - 3), result
    assert result["late_in_grace"] == result["late"] and result["steps"] == 30, result
