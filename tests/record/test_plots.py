"""Figures checked through matplotlib's objects (no screenshots): titles naming the run, words in
legends, quantities and units on axes, statistics with units, rounding drawn as zero, formats."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import Message, decode, encode, encode_obj, make_event
from hilmesh.record.analysis import analyze
from hilmesh.record.meta import channel_metadata, rig_metadata
from hilmesh.record.plots import comparison_figure, plot_comparisons
from hilmesh.rig import rig_from_dict
from tests.record.synth import STEP_NS, T0, battery_run, step_payload, write_log

RIG = rig_from_dict(
    {
        "rig": {"name": "demo-par", "step": "10 ms", "vehicle": "insight", "cycle": "us06"},
        "stations": {
            "cycler": {
                "component": "battery",
                "driver": "sim://battery?rating=odyssey-pc680",
                "rating": "odyssey-pc680",
            }
        },
        "bindings": {
            "battery": {
                "component": "battery",
                "prototype": "deka-6tagm-pack30",
                "station": "cycler",
            }
        },
    },
    "demo-par.toml",
)


def _log(tmp_path: Path, offset: float, rounding: float = 0.0) -> Path:
    msgs = battery_run(600, rig="demo-par", offset=offset)
    if rounding:  # the hardware equal to the model but for float rounding
        fixed = []
        for topic, payload, lt, pt in msgs:
            if topic.endswith("/out"):
                m = decode(payload)
                v = 372.5 - 0.01 * m.k + (rounding if m.k % 3 else 0.0)
                payload = encode(Message(m.k, m.t, {"V": v}, "hardware"))
            fixed.append((topic, payload, lt, pt))
        msgs = fixed
    return write_log(
        tmp_path,
        msgs,
        prefix="demo-par",
        metadata=rig_metadata(RIG),
        describe=lambda topic: channel_metadata(RIG, topic),
    )


def _texts(ax) -> list[str]:  # type: ignore[no-untyped-def]
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


def test_figure_names_the_run_and_speaks_in_words(tmp_path: Path) -> None:
    results = analyze(_log(tmp_path, offset=0.5), ["battery"], "model", ["V"])
    fig = comparison_figure(results)
    title = fig._suptitle.get_text()  # type: ignore[union-attr]
    for words in ("demo-par", "Honda Insight", "US06", "odyssey-pc680", "deka-6tagm-pack30"):
        assert words in title, title
    load, response, difference = fig.axes
    assert load.get_ylabel() == "pack current (A)"
    assert "applied" in load.get_title()
    assert response.get_ylabel() == "pack terminal voltage (V)"
    assert _texts(response) == ["prototype model", "hardware, rescaled"]
    assert difference.get_ylabel() == "difference (V)"
    assert difference.get_xlabel() == "time (s)"
    stats = difference.get_title()
    assert "bias 0.5 V" in stats and "RMS, bias removed 0.1 V" in stats
    assert "% of the initial 372.5 V" in stats and "600 steps" in stats
    assert any("hardware, rescaled − prototype model" in t for t in _texts(difference))
    # No key expressions anywhere a reader looks.
    seen = [title, *(ax.get_title() for ax in fig.axes)]
    seen += [t for ax in fig.axes for t in _texts(ax)]
    assert not any("hil/" in text or "[src=" in text for text in seen)


def test_overlapping_traces_stay_visible(tmp_path: Path) -> None:
    results = analyze(_log(tmp_path, offset=0.0), ["battery"], "model", ["V"])
    response = comparison_figure(results).axes[1]
    ref, test = response.get_lines()
    assert ref.get_linewidth() > 2 * test.get_linewidth()  # the wide one underneath
    assert ref.get_zorder() < test.get_zorder()
    assert ref.get_color() != test.get_color()


def test_rounding_is_drawn_as_zero(tmp_path: Path) -> None:
    results = analyze(_log(tmp_path, 0.0, rounding=1e-13), ["battery"], "model", ["V"])
    assert 0 < results[0].comparison.max_abs < 1e-12  # the data does differ, at rounding level
    difference = comparison_figure(results).axes[2]
    line = difference.get_lines()[0]
    assert np.all(np.asarray(line.get_ydata()) == 0.0)
    lo, hi = difference.get_ylim()
    assert hi - lo > 0.1  # not an autoscaled zoom onto 1e-13
    assert "max |difference| 0 V" in difference.get_title()


def test_formats_by_extension_and_150_dpi(tmp_path: Path) -> None:
    results = analyze(_log(tmp_path, offset=0.5), ["battery"], "model", ["V"])
    png = plot_comparisons(results, tmp_path / "fig.png")
    height, width = matplotlib.image.imread(png).shape[:2]
    fig = comparison_figure(results)
    w_in, h_in = fig.get_size_inches()
    assert (width, height) == (round(w_in * 150), round(h_in * 150))
    assert plot_comparisons(results, tmp_path / "fig.pdf").read_bytes()[:5] == b"%PDF-"
    assert b"<svg" in plot_comparisons(results, tmp_path / "fig.svg").read_bytes()[:500]
    with pytest.raises(HilmeshError, match=r"\.png, \.pdf or \.svg"):
        plot_comparisons(results, tmp_path / "fig.bmpx")
    with pytest.raises(HilmeshError, match="cannot write"):
        plot_comparisons(results, tmp_path / "no" / "such" / "fig.png")


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hilmesh", "analyze", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_analyze_command_errors_are_one_line(tmp_path: Path) -> None:
    path = _log(tmp_path, offset=0.5)
    ok = _analyze(str(path), "--plot", str(tmp_path / "a.svg"))
    assert ok.returncode == 0, ok.stderr
    assert "bias 0.5 V" in ok.stdout and "(pack terminal voltage, V)" in ok.stdout
    for args, words in (
        ((str(path), "--signal", "X"), "signals: V"),
        ((str(path), "--binding", "batery"), "did you mean 'battery'"),
        ((str(path), "--plot", str(tmp_path / "nodir" / "a.png")), "no such directory"),
        ((str(path), "--plot", str(tmp_path / "a.jpg2")), ".png, .pdf or .svg"),
        ((str(tmp_path / "missing.mcap"),), "no such file"),
    ):
        res = _analyze(*args)
        err = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(err) == 1 and words in err[0], (args, res.stderr)


# -- several outputs, spans on the model and in fault, outputs from the model ----------------------
def _rig(component: str, prototype: str, rating: str, **binding: object):  # type: ignore[no-untyped-def]
    return rig_from_dict(
        {
            "rig": {"name": "bench", "step": "10 ms", "vehicle": "prius", "cycle": "us06"},
            "stations": {
                "st": {"component": component, "driver": f"sim://{component}", "rating": rating}
            },
            "bindings": {
                component: {
                    "component": component,
                    "prototype": prototype,
                    "station": "st",
                    **binding,
                }
            },
        },
        "bench.toml",
    )


def _run_log(
    tmp_path: Path,
    rig,  # type: ignore[no-untyped-def]
    inputs: dict[str, float],
    outputs: dict[str, float],
    on_model: range,
    fault_at: int,
    n: int = 400,
) -> Path:
    """A binding on its hardware but for the steps of `on_model` (an operator's switch) and
    from `fault_at` on (a fault: the model answers to the end)."""
    (name,) = rig.bindings
    msgs = []
    for k in range(n):
        t = T0 + k * STEP_NS
        hardware = k not in on_model and k < fault_at
        model = {s: v * (1 + 0.001 * k) for s, v in outputs.items()}
        out = {s: v + (0.01 * v if hardware else 0.0) for s, v in model.items()}
        for kind, signals, src in (
            ("in", {s: v + 0.1 * k for s, v in inputs.items()}, "simhost"),
            ("out", out, "hardware" if hardware else "model"),
            ("model", model, "model"),
        ):
            msgs.append((f"hil/bench/sim/{name}/{kind}", step_payload(k, signals, src), t, t))
        if k == fault_at:
            ev = encode_obj(make_event("fault", "coordinator", k=k, binding=name, reason="stale"))
            msgs.append(("hil/bench/event/coordinator", ev, t + 1, t + 1))
    return write_log(
        tmp_path,
        msgs,
        prefix="bench",
        metadata=rig_metadata(rig),
        describe=lambda topic: channel_metadata(rig, topic),
    )


def _motor_figure(tmp_path: Path):  # type: ignore[no-untyped-def]
    rig = _rig("motor", "prius-pm-30kw", "induction-35kw")
    path = _run_log(
        tmp_path,
        rig,
        {"V": 280.0, "Omega": 10.0, "theta": 0.1},
        {"I": 20.0, "T": 50.0},
        on_model=range(100, 150),
        fault_at=300,
    )
    return comparison_figure(analyze(path))


def test_each_input_once_and_every_panel_names_its_signal(tmp_path: Path) -> None:
    fig = _motor_figure(tmp_path)
    titles = [ax.get_title() for ax in fig.axes]
    # 3 inputs once, then response and difference of each of the 2 outputs
    assert len(fig.axes) == 3 + 2 * 2, titles
    assert len(set(titles)) == len(titles), titles
    assert sum("input" in t and "applied" in t for t in titles) == 3
    assert "motor input V: DC bus voltage (V), applied" in titles
    assert "motor input Omega: shaft speed (rad/s), applied" in titles[1]
    assert "motor output I: DC current drawn (A)" in titles[3]
    assert titles[4].startswith("motor output I: DC current drawn (A): difference")
    assert "motor output T: shaft torque (N*m)" in titles[5]
    assert fig.get_layout_engine() is not None  # constrained: the title cannot overlap a panel


def test_the_title_does_not_overlap_the_first_panel(tmp_path: Path) -> None:
    fig = _motor_figure(tmp_path)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    title = fig._suptitle.get_window_extent(renderer)  # type: ignore[union-attr]
    first = fig.axes[0]
    panel_title = first.title.get_window_extent(renderer)
    assert title.y0 >= panel_title.y1 - 0.5  # the figure's title above the panel's title
    assert title.y0 >= first.get_window_extent(renderer).y1


def _spans(ax) -> list[tuple[str, float, float]]:  # type: ignore[no-untyped-def]
    out = []
    for p in ax.patches:
        gid = p.get_gid() or ""
        if gid.startswith("span:"):
            if hasattr(p, "get_width"):  # a Rectangle (matplotlib >= 3.9)
                xs = [p.get_x(), p.get_x() + p.get_width()]
            else:  # a Polygon
                xs = [float(x) for x, _y in p.get_xy()]
            out.append((gid[5:], round(min(xs), 6), round(max(xs), 6)))
    return sorted(set(out))


def test_model_and_fault_spans_are_shaded_and_break_the_hardware_trace(tmp_path: Path) -> None:
    fig = _motor_figure(tmp_path)
    expected = [("fault", 3.0, 4.0), ("model", 1.0, 1.5)]
    for ax in fig.axes:  # every panel, inputs too
        assert _spans(ax) == expected, ax.get_title()
    response = fig.axes[3]
    assert {"on the model", "fault (on the model)"} <= set(_texts(response))
    (test,) = [line for line in response.get_lines() if line.get_gid() == "test"]
    x, y = np.asarray(test.get_xdata()), np.asarray(test.get_ydata())
    assert np.isnan(y[(x >= 1.0) & (x < 1.5)]).all()  # no line across the model's span
    assert np.isnan(y[x >= 3.0]).all()
    assert np.isfinite(y[x < 1.0]).all() and np.isfinite(y[(x >= 1.5) & (x < 3.0)]).all()
    (ref,) = [line for line in response.get_lines() if line.get_gid() == "reference"]
    assert np.isfinite(np.asarray(ref.get_ydata())).all()  # the model runs throughout
    (diff,) = [line for line in fig.axes[4].get_lines() if line.get_gid() == "difference"]
    assert np.isnan(np.asarray(diff.get_ydata())[(x >= 1.0) & (x < 1.5)]).all()


def test_outputs_from_the_model_are_labelled_so(tmp_path: Path) -> None:
    rig = _rig("fuelcell", "anl-pem-50kw", "bench-pem-5kw", from_model=["mdot_c", "mdot_h"])
    path = _run_log(
        tmp_path,
        rig,
        {"P_ref": 600.0},
        {"P": 500.0, "mdot_c": 1e-5, "mdot_h": 1.2e-5},
        on_model=range(0),
        fault_at=10_000,
    )
    fig = comparison_figure(analyze(path))
    titles = [ax.get_title() for ax in fig.axes]
    assert len(fig.axes) == 1 + 3 * 2 and len(set(titles)) == len(titles), titles
    assert "hydrogen flow, cold map (kg/s)" in titles[3] and "hot map" in titles[5]
    assert "hardware does not measure it" in titles[3]
    assert "hardware does not measure it" not in titles[1]
    assert "hardware, rescaled" in _texts(fig.axes[1])
    for i in (3, 5):
        legend = _texts(fig.axes[i])
        assert "hardware, rescaled" not in legend and any("shadow model" in t for t in legend)
        assert not any("hardware, rescaled" in t for t in _texts(fig.axes[i + 1]))


def test_from_model_read_from_the_attached_rig_of_an_older_log(tmp_path: Path) -> None:
    """A log whose binding metadata predates `from_model` still has the rig file attached."""
    from hilmesh.record.common import Attachment
    from hilmesh.record.runinfo import from_model_outputs

    text = b'[rig]\nname = "fc"\n[bindings.fuelcell]\nfrom_model = ["mdot_c", "mdot_h"]\n'
    path = write_log(
        tmp_path,
        [("hil/fc/sim/fuelcell/out", step_payload(0, {"P": 1.0}, "hardware"), T0, T0)],
        metadata={"hilmesh.binding.fuelcell": {"component": "fuelcell"}},
        attachments=[Attachment("fc.toml", text, "application/toml")],
    )
    assert from_model_outputs(path, "fuelcell") == {"mdot_c", "mdot_h"}
    assert from_model_outputs(path, "battery") == frozenset()
