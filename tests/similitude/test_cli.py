"""`hilmesh scale`, `hilmesh groups`, `hilmesh components`, and one-line errors for every
mistake in a spec or rating file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hilmesh.cli import main

from .conftest import DATA

BATTERY_SPEC = (Path(__file__).parents[2] / "hilmesh/components/specs/battery.toml").read_text()
DEKA = (DATA / "deka.toml").read_text()


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def scale_rows(out: str) -> dict[str, str]:
    """Equivalency rows keyed by the signal of their HIL column."""
    rows = {}
    for line in out.splitlines():
        if line.count("|") == 2:
            hil = line.split("|")[0].split()[0]
            rows[hil.split("_H")[0]] = line
    return rows


def test_scale_thesis_experiment_builtin_ratings(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(
        capsys,
        "scale",
        "battery",
        "--prototype",
        "deka-6tagm-pack30",
        "--hardware",
        "odyssey-pc680",
    )
    assert rc == 0
    rows = scale_rows(out)
    assert "R_int,P*V_nom,H/(R_int,H*V_nom,P)" in rows["I"] and "0.359" in rows["I"]
    assert "V_nom,P*n_cells,P/(V_nom,H*n_cells,H)" in rows["V"] and " 30.0 " in rows["V"]
    assert "0.820" in rows["t"]
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert [w.split()[1] for w in warnings] == ["pi1", "pi2"]  # pi6 matches within 0.02
    assert len(err.splitlines()) == 2


def test_scale_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(
        capsys,
        "scale",
        "battery",
        "--prototype",
        str(DATA / "deka-pack30.toml"),
        "--hardware",
        str(DATA / "odyssey.toml"),
        "--json",
    )
    assert rc == 0
    d = json.loads(out)
    assert d["inputs"]["I"] == pytest.approx(0.00145 / 0.00404, rel=1e-12)
    assert d["outputs"]["V"] == pytest.approx(30.0, rel=1e-12)
    assert d["time"] == pytest.approx(14.1 / 17.2, rel=1e-12)
    assert [s["group"] for s in d["similarity"] if not s["matched"]] == ["pi1", "pi2"]


def test_scale_tolerance_and_repeating(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["scale", "battery", "--prototype", str(DATA / "deka-pack30.toml")]
    args += ["--hardware", str(DATA / "odyssey.toml"), "--json"]
    rc, out, err = run(capsys, *args, "--tolerance", "0.5")
    assert rc == 0 and [w.split()[1] for w in err.splitlines()] == ["pi1"]
    rc, out, _ = run(capsys, *args, "--repeating", "Q,R_int,V_nom")
    assert rc == 0 and json.loads(out)["repeating"] == ["Q", "R_int", "V_nom"]
    # with Q repeating the time group is t*V_nom/(Q*R_int): the time factor changes
    assert json.loads(out)["time"] == pytest.approx((48960 * 0.00404) / (432000 * 0.00145))


def test_scale_real_time_adds_time_group(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(
        capsys,
        "scale",
        "battery",
        "--prototype",
        str(DATA / "deka-pack30.toml"),
        "--hardware",
        str(DATA / "odyssey.toml"),
        "--real-time",
    )
    assert rc == 0
    assert "erratum 18" in out
    assert [w.split()[1] for w in err.splitlines()] == ["pi1", "pi2", "pi7"]


def test_scale_spec_never_seen(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(
        capsys,
        "scale",
        str(DATA / "pump.toml"),
        "--prototype",
        str(DATA / "pump-big.toml"),
        "--hardware",
        str(DATA / "pump-small.toml"),
        "--json",
    )
    assert rc == 0, err
    d = json.loads(out)
    assert d["component"] == "pump" and d["repeating"] == ["D", "omega_max", "P_rated"]
    assert d["inputs"]["omega"] == pytest.approx(4500 / 3000, rel=1e-12)


def test_groups(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "groups", "battery")
    assert rc == 0
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("pi")}
    assert lines["pi1"].split()[1] == "Q*tau^-1*R_int*V_nom^-1"
    assert lines["pi5"].split()[1] == "I*R_int*V_nom^-1"
    assert lines["pi6"].split()[1] == "V_OC*V_nom^-1"
    assert "composite V*V_nom^-1*n_cells^-1" in lines["pi3"]
    rc, out, _ = run(capsys, "groups", "engine")
    assert "T*P_max^-1*omega_Pmax" in out
    rc, out, _ = run(capsys, "groups", "battery", "--repeating", "Q,R_int,V_nom")
    assert rc == 0 and "t*Q^-1*R_int^-1*V_nom" in out


def test_components(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "components")
    assert rc == 0
    for kind in ("battery", "ultracap", "motor", "engine", "fuelcell"):
        assert f"{kind}:" in out
    assert "odyssey-pc680" in out and "deka-6tagm-pack30" in out


# ---------------------------------------------------------------- one-line errors


def _spec_with(tmp_path: Path, old: str, new: str) -> Path:
    assert old in BATTERY_SPEC
    path = tmp_path / "spec.toml"
    path.write_text(BATTERY_SPEC.replace(old, new, 1))
    return path


def _rating_with(tmp_path: Path, old: str, new: str, name: str = "rating.toml") -> Path:
    assert old in DEKA
    path = tmp_path / name
    path.write_text(DEKA.replace(old, new, 1))
    return path


def _scale(
    spec: Path | str, prototype: Path | str, hardware: Path | str | None = None
) -> list[str]:
    hw = str(hardware if hardware is not None else DATA / "odyssey.toml")
    return ["scale", str(spec), "--prototype", str(prototype), "--hardware", hw]


SPEC_MISTAKES = [
    # (old, new, variable, problem)
    ('I = { unit = "A"', 'I = { unit = "ampz"', "I", "unknown unit 'ampz'"),
    ('I = { unit = "A"', 'I = { unit = "amps"', "I", "ambiguous unit 'amps'"),
    ('role = "input"', 'role = "inptu"', "I", "unknown role 'inptu'"),
    (
        'repeating = ["tau", "R_int", "V_nom"]',
        'repeating = ["tau", "R_int"]',
        "repeating",
        "needs 3",
    ),
    (
        'repeating = ["tau", "R_int", "V_nom"]',
        'repeating = ["tau", "R_int", "R_c"]',
        "repeating",
        "not dimensionally independent",
    ),
    (
        't = { unit = "s", role = "time" }',
        't = { unit = "s", role = "time" }\nI = { unit = "A", role = "input" }',
        "I",
        "declared twice",
    ),
    ('per = "n_cells"', 'per = "n_cell"', "V", "per 'n_cell' is not a variable"),
    ('per = "n_cells"', 'per = "SOC"', "V", "must be a dimensionless parameter"),
    ('I = { unit = "A"', 'I = { unti = "A", unit = "A"', "I.unti", "unknown entry (allowed:"),
    (
        't = { unit = "s", role = "time" }',
        't = { unit = "s", role = "time" }\nt2 = { unit = "s", role = "time" }',
        "t2",
        "only one time variable",
    ),
    ('name = "battery"', 'name = "battery', "line 6, column 16", "not valid TOML"),
]


@pytest.mark.parametrize(("old", "new", "variable", "problem"), SPEC_MISTAKES)
def test_spec_mistakes(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    old: str,
    new: str,
    variable: str | None,
    problem: str,
) -> None:
    path = _spec_with(tmp_path, old, new)
    for argv in (_scale(path, DATA / "deka.toml"), ["groups", str(path)]):
        rc, _, err = run(capsys, *argv)
        assert rc == 2
        assert len(err.strip().splitlines()) == 1, err
        assert "spec.toml" in err and problem in err, err
        if variable:
            assert f": {variable}: " in err, err


RATING_MISTAKES = [
    ('tau = "17.2 s"\n', "", "tau", "missing value"),
    ('R_int = "0.00145 ohm"', 'R_int = "-0.00145 ohm"', "R_int", "must be > 0"),
    ('tau = "17.2 s"', 'tau = "0 s"', "tau", "must be > 0"),
    ("n_cells = 6", "n_cells = 0", "n_cells", "must be > 0"),
    ('R_int = "0.00145 ohm"', 'R_int = "1.45 mV"', "R_int", "expected ohm"),
    ('R_int = "0.00145 ohm"', 'R_int = "1.45 mohmz"', "R_int", "unknown unit"),
    ('R_int = "0.00145 ohm"', 'R_int = "0.00404"', "R_int", "needs a unit"),
    ('R_int = "0.00145 ohm"', "R_int = 0.00404", "R_int", "needs a unit"),
    ('tau = "17.2 s"', 'tau = "1e999 s"', "tau", "not a finite number"),
    ('tau = "17.2 s"', 'tau = "17.2 s"\nVx = 3', "Vx", "not a parameter of battery"),
    ('tau = "17.2 s"', 'tau = "17.2 s"\ntau = 3', "tau", "declared twice"),
    ('component = "battery"', 'component = "motor"', "component", "rating is for component"),
    ('name = "deka-test"', 'name = "deka-test', None, "not valid TOML"),
    ("[values]", '[limits]\nI = ["10 A", "-10 A"]\n[values]', "I", "lo < hi"),
    ("[values]", '[limits]\nI = ["10 V", "20 V"]\n[values]', "I", "expected A"),
    ("[values]", '[limits]\nI_rate = "5 A"\n[values]', "I_rate", "rate limit must be in"),
    ("[values]", '[limits]\nQ = ["1 A*s", "2 A*s"]\n[values]', "Q", "not a signal"),
    (
        "[values]",
        '[tables.tau]\nof = "SOC"\nx = [0.5, 0.1]\ny = [1, 2]\n[values]',
        "tau",
        "strictly increasing",
    ),
    (
        "[values]",
        '[tables.tau]\nof = "SOC"\nx = [0.1, 0.5]\ny = [1]\n[values]',
        "tau",
        "same non-zero length",
    ),
    ("[values]", '[tables.tau]\nof = "SOX"\nx = [0.1]\ny = [1]\n[values]', "tau", "'of' must"),
    ("[values]", '[tables.tau]\nof = "SOC"\nx = [0.1]\ny = [-1]\n[values]', "tau", "must be > 0"),
    ("[values]", "[extra]\n[values]", "extra", "unknown entry (allowed: limits, maps"),
]


@pytest.mark.parametrize(("old", "new", "variable", "problem"), RATING_MISTAKES)
def test_rating_mistakes(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    old: str,
    new: str,
    variable: str | None,
    problem: str,
) -> None:
    path = _rating_with(tmp_path, old, new)
    for argv in (_scale("battery", path), _scale("battery", DATA / "deka.toml", path)):
        rc, _, err = run(capsys, *argv)
        assert rc == 2
        assert len(err.strip().splitlines()) == 1, err
        assert "rating.toml" in err and problem in err, err
        if variable:
            assert f": {variable}: " in err, err


@pytest.mark.parametrize(
    ("extra", "problem"),
    [
        (["--repeating", "tau,R_int"], "needs 3 repeating parameters"),
        (["--repeating", "tau,R_int,R_c"], "not dimensionally independent"),
        (["--repeating", "tau,,V_nom"], "expected names separated by commas"),
        (["--repeating", "tau,R_int,SOC"], "role state"),
        (["--tolerance", "-1"], "tolerance must be"),
        (["--tolerance", "nan"], "tolerance must be"),
    ],
)
def test_option_mistakes(
    capsys: pytest.CaptureFixture[str], extra: list[str], problem: str
) -> None:
    rc, _, err = run(capsys, *_scale("battery", DATA / "deka.toml"), *extra)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and problem in err, err


def test_unknown_names_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = [
        (_scale("batery", DATA / "deka.toml"), "unknown component kind"),
        (_scale("battery", "no-such-rating"), "no built-in rating"),
        (_scale("battery", "prius-pm-30kw"), "rating is for component 'motor'"),
        (_scale("battery", tmp_path / "missing.toml"), "missing.toml"),
        (_scale(tmp_path / "missing-spec.toml", DATA / "deka.toml"), "missing-spec.toml"),
        (["groups", str(tmp_path / "nope.toml")], "nope.toml"),
    ]
    for argv, problem in cases:
        rc, _, err = run(capsys, *argv)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and problem in err, (argv, err)


@pytest.mark.timeout(30)
def test_errors_in_a_real_process_have_no_traceback(tmp_path: Path) -> None:
    spec = _spec_with(tmp_path, 'I = { unit = "A"', 'I = { unit = "amps"')
    rating = _rating_with(tmp_path, 'tau = "17.2 s"', 'tau = "-1 s"', "bad.toml")
    for argv in (_scale(spec, DATA / "deka.toml"), _scale("battery", rating)):
        proc = subprocess.run(
            [sys.executable, "-m", "hilmesh", *argv], capture_output=True, text=True, timeout=25
        )
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_automatic_choice_cannot_reach_full_rank(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "heater.toml"
    path.write_text(
        '[component]\nname = "heater"\n[variables]\n'
        'P = { unit = "W", role = "input" }\n'
        'T = { unit = "K", role = "output" }\n'
        'R_th = { unit = "s", role = "parameter" }\n'
        'P_max = { unit = "W", role = "parameter" }\n'
    )
    rc, _, err = run(capsys, "groups", str(path))
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "heater.toml: repeating: " in err and "no parameter carries [temperature] (in T)" in err
