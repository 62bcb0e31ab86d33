"""Delay compensation on a real rig across a delaying link: `hilmesh relay` holds the station's
every byte 50 ms each way, the coordinator predicts. Real processes, real Zenoh on loopback."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.compensation import one_run


@pytest.mark.timeout(300)
def test_a_compensated_rig_answers_every_step_and_errs_less_than_without(tmp_path: Path) -> None:
    relay = ["--delay-ms", "50"]
    off = one_run("PAR", 50, False, 4.0, tmp_path, relay)
    on = one_run("PAR", 50, True, 4.0, tmp_path, relay)
    assert on["steps"] == off["steps"] == 400
    assert on["unanswered"] == 0, on
    # Without, every answer comes a round trip late; with, the step's own answer is there.
    assert on["late"] < off["late"], (on, off)
    assert on["rms_v"] < off["rms_v"], (on, off)
