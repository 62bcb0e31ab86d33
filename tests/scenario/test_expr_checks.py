"""The expression grammar and the checks' windows, on synthetic columns (no rig)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hilmesh.mesh.vocab import Source
from hilmesh.record.columns import Column
from hilmesh.scenario.checks import CheckError, Form, judge, parse_check
from hilmesh.scenario.expr import ExprError, check_units, parse
from hilmesh.scenario.recording import Recording, Window


def _col(topic: str, k: np.ndarray, src: list[str] | None = None, **signals: np.ndarray) -> Column:
    n = len(k)
    sources = sorted(set(src)) if src else []
    codes = np.array([sources.index(s) for s in src], np.int16) if src else np.zeros(n, np.int16)
    return Column(
        topic, np.zeros(n), np.zeros(n), np.zeros(n), k, k * 0.01, dict(signals), codes, sources
    )


def _rec(events: list[dict] | None = None) -> Recording:
    k = np.arange(100)
    out = 10.0 + 0.01 * k
    out[60] += 5.0  # one bad step
    src = ["hardware"] * 50 + ["model"] * 50
    cols = {
        "sim/b/out": _col("out", k, src, V=out),
        "sim/b/model": _col("model", k, V=10.0 + 0.01 * k),
        "sim/b/state": _col("state", k[::5], SOC=np.linspace(0.5, 0.3, 20)),
    }
    return Recording(Path("x.mcap"), "r", cols, events or [], 0.01, 99)


def test_expression_evaluates_element_wise_with_quantities() -> None:
    node = parse('abs(sim/b/error.V) < "2 V" and sim/b/state.SOC >= 0.1')
    assert node.refs() == [("sim/b/error", "V"), ("sim/b/state", "SOC")]
    env = {
        ("sim/b/error", "V"): np.array([1.0, -3.0]),
        ("sim/b/state", "SOC"): np.array([0.5, 0.5]),
    }
    assert node.eval(lambda key, name: env[(key, name)]).tolist() == [True, False]
    assert parse('sim/b/in.I * 2 > "150 mA"').eval(lambda *_: 0.1) is np.True_


def test_units_must_fit_and_bad_text_is_one_line() -> None:
    units = {("sim/b/out", "V"): "V", ("sim/b/state", "SOC"): "1"}
    assert check_units(parse('sim/b/out.V < "2 kV"'), units.__getitem__) == ""
    with pytest.raises(ExprError, match="different units"):
        check_units(parse('sim/b/state.SOC < "2 V"'), units.__getitem__)
    for bad in ("sim/b/out.V <", "a ? b", '"2 parsecs per fortnight bananas"'):
        with pytest.raises(ExprError):
            parse(bad)


def test_window_for_a_duration_sees_only_its_steps() -> None:
    rec = _rec()
    whole = Window(0, 99, 0.0, 1.0)
    bad = judge(parse_check('abs(sim/b/error.V) < "1 V"'), rec, whole, ["b"])
    assert not bad.passed and "false at 1 of 100 steps" in bad.measured and "max 5" in bad.measured
    early = judge(parse_check('abs(sim/b/error.V) < "1 V" for "0.5 s"'), rec, whole, ["b"])
    assert early.passed, early
    # A slower signal holds its value between messages (zero-order hold on the step grid).
    soc = judge(parse_check("sim/b/state.SOC > 0.29 and sim/b/out.V > 0"), rec, whole, ["b"])
    assert soc.passed and "at all 100 steps" in soc.measured


def test_hardware_share_and_missing_signal_fails() -> None:
    rec = _rec()
    v = judge(parse_check("every step on the hardware"), rec, Window(0, 49, 0, 1), ["b"])
    assert v.passed, v
    v = judge(parse_check("hardware b >= 60 %"), rec, Window(0, 99, 0, 1), ["b"])
    assert not v.passed and "50 of 100" in v.measured
    v = judge(parse_check("sim/b/state.V_c < 1"), rec, Window(0, 99, 0, 1), ["b"])
    assert not v.passed and "no samples" in v.measured


def test_events_in_their_window() -> None:
    evs = [
        {"kind": "transfer", "binding": "b", "k": 49, "wall": 10.015},
        {"kind": "fault", "binding": "b", "k": 80, "wall": 10.3},
    ]
    rec = _rec(evs)
    win = Window(49, 70, 10.0, 10.2)
    assert judge(parse_check("event transfer b within 20 ms"), rec, win, ["b"]).passed
    late = judge(parse_check("event transfer b within 10 ms"), rec, win, ["b"])
    assert not late.passed and "15.0 ms" in late.measured
    assert judge(parse_check("no fault"), rec, win, ["b"]).passed
    assert not judge(parse_check("no fault"), rec, Window(0, 99, 0, 11), ["b"]).passed
    jump = judge(parse_check("bumpless b V <= 1.5x"), rec, Window(0, 99, 0, 11), ["b"])
    assert jump.passed, jump


def test_bad_checks_are_refused() -> None:
    for bad in ("sim/b/out.V", "late <= lots", "sim/b/out.V < 1 for ever"):
        with pytest.raises((CheckError, ExprError)):
            parse_check(bad)


def test_each_check_text_is_one_form_of_a_closed_set() -> None:
    forms = {
        "sim/b/out.V < 15": Form.EXPR,
        "event transfer b within 2 s": Form.EVENT,
        "no fault b": Form.NONE,
        "hardware b >= 90 %": Form.SHARE,
        "every step on the model b": Form.SHARE,
        "late <= 5 %": Form.LATE,
        "bumpless b V <= 3 x": Form.BUMPLESS,
        "rms b V <= '50 mV'": Form.RMS,
        "bias b <= '0.1 V'": Form.BIAS,
    }
    for text, form in forms.items():
        assert parse_check(text).kind is form, text
    assert parse_check("every step on the model b").signal is Source.MODEL
    assert parse_check("every step on the hardware").signal == "hardware"


def test_rms_and_bias_of_the_error_over_the_hardware_steps_only() -> None:
    k = np.arange(100)
    model = 10.0 + 0.01 * k
    out = model + 0.5 + np.where(k % 2, 0.1, -0.1)  # a 0.5 V bias, a 0.1 V ripple
    out[70] += 50.0  # on the model's steps: not the hardware's error
    src = ["hardware"] * 60 + ["model"] * 40
    cols = {"sim/b/out": _col("out", k, src, V=out), "sim/b/model": _col("model", k, V=model)}
    rec = Recording(Path("x.mcap"), "r", cols, [], 0.01, 99)
    whole = Window(0, 99, 0.0, 1.0)
    rms = judge(parse_check('rms b V <= "101 mV"'), rec, whole, ["b"])
    assert rms.passed and rms.measured == "RMS, bias removed, 100 mV over 60 hardware steps", rms
    assert rms.bound == "<= 101 mV"
    bias = judge(parse_check('bias b <= "0.4 V"'), rec, whole, ["b"])  # its first output
    assert not bias.passed and "|bias| 0.5 V" in bias.measured, bias
    late = judge(parse_check('rms b V <= "1 V"'), rec, Window(60, 99, 0.0, 1.0), ["b"])
    assert not late.passed and "no hardware steps of b" in late.measured
    model_only = judge(parse_check("every step on the model b"), rec, Window(60, 99, 0, 1), ["b"])
    assert model_only.passed and "40 of 40 steps off the hardware" in model_only.measured
    not_yet = judge(parse_check("every step on the model"), rec, whole, ["b"])
    assert not not_yet.passed
