"""What `hilmesh ctl` makes of a coordinator's replies (pure functions, no network)."""

from __future__ import annotations

import pytest

from hilmesh.cli.ctl import outcome, shown_counters

HW = {"op": "switch", "binding": "battery", "to": "hardware"}


@pytest.mark.parametrize(
    ("reply", "waited", "done", "text"),
    [
        ({"state": "online", "joining": False, "run": True}, True, True, "on the hardware"),
        ({"state": "standby", "joining": True, "run": True}, False, True, "on-line sequence st"),
        ({"state": "standby", "joining": True, "run": False}, True, True, "armed; joins the har"),
        ({"state": "preconditioning", "joining": True}, True, False, "not on the hardware yet"),
        ({"state": "fault", "fault": "stale", "joining": False}, True, False, "did not go on li"),
        ({"state": "standby", "joining": False, "run": True}, True, False, "did not go on line:"),
        # a coordinator without `joining` is read from want_online and the state
        ({"state": "standby", "want_online": True}, True, False, "not on the hardware yet"),
        ({"state": "online", "want_online": False}, True, True, "on the hardware"),
    ],
)
def test_to_the_hardware(reply: dict, waited: bool, done: bool, text: str) -> None:
    got_done, got_text = outcome(HW, reply, waited)
    assert got_done is done and got_text.startswith(text), got_text


def test_to_the_model_and_the_other_verbs() -> None:
    model = {**HW, "to": "model"}
    assert outcome(model, {"state": "standby", "station": "cycler"}, True) == (
        True,
        "on the model, station commanded safe",
    )
    assert outcome(model, {"state": "model-only", "station": None}, True)[1] == (
        "on the model (no station)"
    )
    assert "latched fault" in outcome({"op": "offline"}, {"state": "fault"}, True)[1]
    assert outcome({"op": "arm"}, {"state": "standby"}, True) == (True, "station armed")
    assert outcome({"op": "reset"}, {"note": "no latched fault"}, True)[1] == "no latched fault"


def test_late_measurements_are_not_shown_as_late_steps() -> None:
    # an older coordinator's `late` counted stray measurements: never shown as late steps
    assert shown_counters({"steps": 5, "late": 300}) == {"steps": 5, "unmatched_meas": 300}
    # today's: the late steps beside the counters, stray measurements as unmatched_meas
    now = {"steps": 5, "unmatched_meas": 300}
    assert shown_counters(now, 2) == {"steps": 5, "unmatched_meas": 300, "late": 2}
