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
from hilmesh.mesh.codec import Message, decode, encode
from hilmesh.record.analysis import analyze
from hilmesh.record.meta import channel_metadata, rig_metadata
from hilmesh.record.plots import comparison_figure, plot_comparisons
from hilmesh.rig import rig_from_dict
from tests.record.synth import battery_run, write_log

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
