"""The thesis's motor and engine cases from the machines' own shapes: within 3x of its figures,
with the shape mismatch named as the cause, and a map that does not cover the run refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hilmesh.cli import main
from hilmesh.cli.rig import check_file

REPO = Path(__file__).resolve().parents[2]


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main([*argv, "--json", "--no-pairs"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def within_3x(ours: float, thesis: float) -> bool:
    return thesis / 3 < ours < 3 * thesis


def test_prius_pm_by_induction_on_us06(capsys: pytest.CaptureFixture[str]) -> None:
    """Thesis Sec. 2.3: 17.4 N*m torque RMS and 8.459 A current RMS."""
    argv = ["similarity", "prius-pm-30kw", "induction-35kw", "--vehicle", "prius", "--cycle",
            "us06"]  # fmt: skip
    out = _json(capsys, argv)
    t, i = out["signals"]["T"]["rms_biased"], out["signals"]["I"]["rms_biased"]
    print(f"motor: T RMS {t:.3f} N*m (thesis 17.4), I RMS {i:.3f} A (thesis 8.459)")
    assert within_3x(t, 17.4) and within_3x(i, 8.459)
    shape = out["shape"]
    assert {g["parameter"] for g in shape["groups"]} == {"chi", "k_bd", "k_cu", "k_fe"}
    assert shape["share"] > 0.9  # the shape is the cause; the window's clipping is the rest
    assert out["dominant"] in {g["group"] for g in shape["groups"]}
    assert within_3x(shape["signals"]["T"]["rms_biased"], 17.4)


def test_toyota_by_ford_on_the_series_hybrid(capsys: pytest.CaptureFixture[str]) -> None:
    """Thesis Sec. 4.3: 2.51 N*m torque RMS over the first 60 s."""
    out = _json(capsys, ["similarity", "toyota-1p8l-90kw", "ford-4p0l-120kw", "--duration", "60"])
    t = out["signals"]["T"]["rms_biased"]
    print(f"engine: T RMS {t:.3f} N*m (thesis 2.51)")
    assert within_3x(t, 2.51)
    assert {g["parameter"] for g in out["shape"]["groups"]} == {"P1", "P2"}
    assert out["shape"]["share"] == pytest.approx(1.0, abs=1e-9)
    assert out["dominant"] == "pi3"


def test_the_text_report_names_the_shape(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["similarity", "toyota-1p8l-90kw", "ford-4p0l-120kw", "--duration", "20", "--no-pairs"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.startswith("shape: "))
    assert "dimensionless curves differ" in line and "pi3 P1 0.4605 -> 0.6738" in line


def test_rig_check_refuses_a_station_window_beyond_the_hardware_map(tmp_path: Path) -> None:
    rig = (REPO / "deploy" / "rigs" / "motor.toml").read_text()
    rig = rig.replace(
        "miss_limit = 25\n", 'miss_limit = 25\nlimits = { Omega = ["-20000 rpm", "20000 rpm"] }\n'
    )
    path = tmp_path / "wide.toml"
    path.write_text(rig)
    problems = check_file(path)
    assert len(problems) == 1, problems
    line = problems[0]
    for words in ("bindings.motor", "induction-35kw", "Omega", "-16877..16877 rpm",
                  "-20000..20000 rpm", "beyond its map's range", "-10000..10000 rpm"):  # fmt: skip
        assert words in line, (words, line)
    assert check_file(REPO / "deploy" / "rigs" / "motor.toml") == []


def test_similarity_refuses_a_map_short_of_the_run(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The thesis's simulations had no window: then the whole scaled range is asked."""
    argv = ["similarity", "prius-pm-30kw", "induction-35kw", "--no-window", "--duration", "5"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "with no window" in err[0] and "induction-35kw" in err[0], err
