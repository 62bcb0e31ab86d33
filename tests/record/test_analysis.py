"""Bias, RMS and bias-removed RMS against hand-computed values, on arrays and on logs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hilmesh.record.analysis import (
    AnalysisError,
    TraceSpec,
    align,
    analyze,
    bindings_in,
    compare,
    load_trace,
)
from hilmesh.record.scales import Scale, signal_scale
from tests.record.synth import battery_run, write_log


def test_compare_hand_computed() -> None:
    # aligned on k = 1, 2, 3: differences 1, 2, 4
    c = compare([0, 1, 2, 3], [1.0, 2.0, 3.0, 5.0], [1, 2, 3, 4], [1.0, 1.0, 1.0, 1.0])
    assert c.n == 3
    assert c.bias == pytest.approx(7 / 3)
    assert c.rms == pytest.approx(math.sqrt(21 / 3))
    # (1-7/3)^2 + (2-7/3)^2 + (4-7/3)^2 = 16/9 + 1/9 + 25/9 = 42/9, mean 14/9
    assert c.rms_unbiased == pytest.approx(math.sqrt(14 / 9))
    assert c.max_abs == pytest.approx(4.0)
    assert c.initial == 1.0
    assert c.pct_of_initial == pytest.approx(100 * math.sqrt(14 / 9))


def test_compare_thesis_shaped_numbers() -> None:
    """A constant bias plus a +-1.063 V square wave: bias-removed RMS is exactly 1.063 V, which
    is 0.285 % (the thesis's '0.3 %') of an initial 372.5 V (thesis 5.2, PAR)."""
    k = np.arange(10_000)
    ref = 372.5 - 1e-3 * k
    test = ref + 2.21 + np.where(k % 2 == 0, 1.063, -1.063)
    c = compare(k, test, k, ref)
    assert c.bias == pytest.approx(2.21)
    assert c.rms_unbiased == pytest.approx(1.063)
    assert c.rms == pytest.approx(math.hypot(2.21, 1.063))
    assert c.pct_of_initial == pytest.approx(100 * 1.063 / 372.5)
    assert round(c.pct_of_initial, 1) == 0.3
    assert c.max_abs == pytest.approx(2.21 + 1.063)


def test_align_drops_nan_and_negative_steps_and_keeps_first_duplicate() -> None:
    k, yt, yr = align(
        [3, 1, 2, 2, -1, 5], [30.0, 10.0, 20.0, 99.0, 7.0, np.nan], [5, 2, 3, 1], [0, 2, 3, 1]
    )
    assert k.tolist() == [1, 2, 3]
    assert yt.tolist() == [10.0, 20.0, 30.0]
    assert yr.tolist() == [1.0, 2.0, 3.0]


def test_compare_errors() -> None:
    with pytest.raises(AnalysisError, match="no step k in common"):
        compare([0, 1], [1.0, 2.0], [5, 6], [1.0, 2.0])
    with pytest.raises(AnalysisError, match="equal length"):
        compare([0, 1], [1.0], [0], [1.0])
    with pytest.raises(AnalysisError, match="integers"):
        compare([0.5], [1.0], [0], [1.0])
    c = compare([0], [1.0], [0], [0.0])
    assert math.isnan(c.pct_of_initial)


def _expected(n: int, hardware_until: int, offset: float) -> tuple[float, float, float, float]:
    k = np.arange(hardware_until)
    model_v = 372.5 - 0.01 * k
    diff = np.where(k % 2 == 1, 0.1, -0.1) + offset
    bias = float(diff.mean())
    return (
        bias,
        float(np.sqrt(np.mean(diff**2))),
        float(np.sqrt(np.mean((diff - bias) ** 2))),
        float(model_v[0]),
    )


def test_analyze_log_against_the_shadow_model(tmp_path: Path) -> None:
    path = write_log(tmp_path, battery_run(1001, hardware_until=700, offset=2.21))
    assert bindings_in(path) == ["battery"]
    [r] = analyze(path)
    bias, rms, rms_u, initial = _expected(1001, 700, 2.21)
    c = r.comparison
    assert (r.binding, r.signal, c.n) == ("battery", "V", 700)  # only the hardware-fed steps
    assert c.bias == pytest.approx(bias)
    assert c.rms == pytest.approx(rms)
    assert c.rms_unbiased == pytest.approx(rms_u)
    assert c.initial == pytest.approx(initial)
    assert c.pct_of_initial == pytest.approx(100 * rms_u / initial)
    assert "sim/battery/model" in r.reference.label and "src=hardware" in r.test.label


def test_analyze_against_another_log(tmp_path: Path) -> None:
    test_log = write_log(tmp_path / "a", battery_run(400, offset=0.5))
    ref_log = write_log(tmp_path / "b", battery_run(300, rig="deka", offset=0.0))
    [r] = analyze(test_log, ["battery"], reference=ref_log)
    # both runs have the same ripple, so the difference is exactly the 0.5 V offset
    assert r.comparison.n == 300
    assert r.comparison.bias == pytest.approx(0.5)
    assert r.comparison.rms_unbiased == pytest.approx(0.0, abs=1e-9)


def test_pluggable_trace_selection(tmp_path: Path) -> None:
    path = write_log(tmp_path, battery_run(50))
    meas = load_trace(path, TraceSpec("hil/*/station/cycler/meas", "V"))
    assert meas.k.tolist() == list(range(50))
    with pytest.raises(AnalysisError, match="no channel matches"):
        load_trace(path, TraceSpec("hil/demo/sim/nothing/out", "V"))
    with pytest.raises(AnalysisError, match="several channels"):
        load_trace(path, TraceSpec("hil/demo/sim/battery/*", "V"))
    with pytest.raises(AnalysisError, match="no signal 'Q'"):
        load_trace(path, TraceSpec("hil/demo/sim/battery/out", "Q"))
    with pytest.raises(AnalysisError, match="src='dyno'"):
        load_trace(path, TraceSpec("hil/demo/sim/battery/out", "V", "dyno"))
    with pytest.raises(AnalysisError, match="no binding 'motor'"):
        analyze(path, ["motor"])


def test_analyze_command_json_and_plot(tmp_path: Path) -> None:
    path = write_log(tmp_path, battery_run(800, hardware_until=600, offset=1.0))
    png = tmp_path / "fig.png"
    proc = subprocess.run(
        [sys.executable, "-m", "hilmesh", "analyze", str(path), "--json", "--plot", str(png)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    [row] = json.loads(proc.stdout)
    bias, rms, rms_u, initial = _expected(800, 600, 1.0)
    assert row["n"] == 600 and row["bias"] == pytest.approx(bias)
    assert row["rms_unbiased"] == pytest.approx(rms_u) and row["rms"] == pytest.approx(rms)
    assert row["initial"] == pytest.approx(initial)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    bad = subprocess.run(
        [sys.executable, "-m", "hilmesh", "analyze", str(path), "--binding", "nope"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "no binding 'nope'" in bad.stderr


# -- what a percentage is of -----------------------------------------------------------------------
def test_no_percentage_of_an_initial_value_near_zero() -> None:
    k = np.arange(100)
    ref = 0.5 + 10.0 * k  # starts near zero: a motor's current at rest, a fuel cell at idle
    test = ref + np.where(k % 2 == 0, 1.0, -1.0)
    c = compare(k, test, k, ref, Scale(260.0, "the range -130..130 A of the prototype x"))
    assert math.isnan(c.pct_of_initial)
    assert c.pct_of_scale == pytest.approx(100 * 1.0 / 260.0)
    assert c.scale == 260.0 and "range -130..130 A" in c.scale_of
    assert math.isnan(compare(k, test, k, ref).pct_of_initial)  # against its own largest value
    assert c.to_dict()["pct_of_initial"] is None  # JSON has no NaN
    # Far from zero against its scale, the initial value stays a reference (thesis 5.2).
    far = compare(k, test + 372.5, k, ref + 372.5, Scale(154.5, "w"))
    assert far.pct_of_initial == pytest.approx(100 / 373.0)


def test_signal_scales_from_the_prototype_rating() -> None:
    from hilmesh.components import registry

    def of(kind: str, rating: str, signal: str) -> Scale | None:
        r = registry.rating(rating, kind)
        return signal_scale(kind, r.values, r.limits, signal, rating)

    motor = of("motor", "prius-pm-30kw", "I")
    assert motor is not None and motor.value == 260.0
    assert motor.words == "the range -130..130 A of prius-pm-30kw"
    flow = of("fuelcell", "anl-pem-50kw", "mdot_c")  # no window: its pi-group's nominal value
    assert flow is not None and flow.value == pytest.approx(0.000821)
    assert flow.words == "the nominal mdot_max = 0.000821 kg/s of anl-pem-50kw"
    assert signal_scale("nosuchkind", {}, {}, "x") is None


def _motor_at_rest(tmp_path: Path) -> Path:
    from hilmesh.record.meta import channel_metadata, rig_metadata
    from hilmesh.rig import rig_from_dict
    from tests.record.synth import STEP_NS, T0, step_payload

    rig = rig_from_dict(
        {
            "rig": {"name": "motor", "step": "10 ms"},
            "stations": {"dyno": {"component": "motor", "driver": "sim://motor"}},
            "bindings": {
                "motor": {"component": "motor", "prototype": "prius-pm-30kw", "station": "dyno"}
            },
        },
        "motor.toml",
    )
    msgs = []
    for k in range(300):
        t = T0 + k * STEP_NS
        model = {"I": 0.0 if k < 100 else 0.1 * (k - 100), "T": 0.0 if k < 100 else 0.3 * k}
        out = {s: v + (0.05 if k % 2 else -0.05) for s, v in model.items()}
        msgs.append(("hil/motor/sim/motor/out", step_payload(k, out, "hardware"), t, t))
        msgs.append(("hil/motor/sim/motor/model", step_payload(k, model, "model"), t, t))
    return write_log(
        tmp_path,
        msgs,
        prefix="motor",
        metadata=rig_metadata(rig),
        describe=lambda topic: channel_metadata(rig, topic),
    )


def test_analyze_command_says_what_the_percentage_is_of(tmp_path: Path) -> None:
    path = _motor_at_rest(tmp_path)
    run = [sys.executable, "-m", "hilmesh", "analyze", str(path)]
    proc = subprocess.run(run, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "nan" not in proc.stdout.lower() and "of the initial" not in proc.stdout
    lines = [line for line in proc.stdout.splitlines() if line.startswith("motor.")]
    assert len(lines) == 2, proc.stdout
    assert "(0.0192 % of the range -130..130 A of the prototype prius-pm-30kw)" in lines[0]
    assert "% of the range -305..305 N*m of the prototype prius-pm-30kw)" in lines[1]
    js = subprocess.run([*run, "--json"], capture_output=True, text=True, timeout=60)
    assert "NaN" not in js.stdout
    rows = json.loads(js.stdout)
    assert rows[0]["pct_of_initial"] is None and rows[0]["scale"] == 260.0
    assert rows[0]["pct_of_scale"] == pytest.approx(100 * 0.05 / 260)
