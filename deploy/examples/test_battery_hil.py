"""HIL tests as pytest tests, with hilmesh's plugin (`pytest -p hilmesh.testing.plugin`, or
loaded by its entry point where hilmesh is installed):

    pytest deploy/examples/test_battery_hil.py

The first brings the battery scenario rig up for 4 s of US06, switches the battery to its model
once the run is 1 s in and asserts on the recording: it passes. The second fails on purpose, to
show what a failing HIL assertion says (the verdict's measured value and bound) and that the rig
still comes down; each test's report carries the run's recording and its HTML report.
"""

from __future__ import annotations

from pathlib import Path

import pytest

RIG = Path(__file__).resolve().parents[1] / "scenarios" / "battery-slow.toml"

pytestmark = [pytest.mark.hil, pytest.mark.timeout(300)]


def test_switch_to_the_model_is_bumpless(hil_rig) -> None:
    rig = hil_rig(RIG, duration="4 s")
    rig.wait_for('sim/battery/out.V > "300 V"', timeout=30)
    rig.wait_for("t >= 1.5", timeout=30)
    rig.ctl("mark to the model")
    rig.ctl("switch battery model")
    run = rig.finish()
    run.assert_check("event transfer battery within 200 ms", after="to the model")
    run.assert_check("bumpless battery V <= 1.5x")
    run.assert_check("no fault")
    assert run.events("online", binding="battery"), "the battery never came on line"


def test_pack_voltage_below_300_V_fails_on_purpose(hil_rig) -> None:
    rig = hil_rig(RIG, duration="2 s")
    run = rig.finish()
    run.assert_check('sim/battery/out.V < "300 V"')  # a pack of 30 modules sits near 375 V
