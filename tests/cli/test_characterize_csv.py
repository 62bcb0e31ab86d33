"""`characterize --from-csv` with units in the headers and a `--columns` mapping: the same fit
as the SI file it was converted from."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hilmesh.characterize.measurement import write_csv
from hilmesh.cli import main
from hilmesh.cli.csv_units import parse_columns, read_measurement, split_header
from hilmesh.errors import ConfigError
from tests.characterize.synth import flat, run


@pytest.fixture(scope="module")
def si_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("csvu") / "si.csv"
    write_csv(path, run(flat("odyssey-pc680"), 1 / 60, cycles=3, noise=0.004, seed=2).measurement)
    return path


def _rewrite(src: Path, dst: Path, header: list[str], scale: tuple[float, float, float]) -> Path:
    """The SI file with other headers and values in other units (columns in another order)."""
    with open(src, newline="") as f:
        rows = list(csv.reader(f))[1:]
    with open(dst, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for t, i, v in rows:
            w.writerow(
                [
                    repr(float(v) * scale[2]),
                    "x",
                    repr(float(t) * scale[0]),
                    repr(float(i) * scale[1]),
                ]
            )
    return dst


def test_headers_with_units_are_converted(si_csv: Path, tmp_path: Path) -> None:
    ref = read_measurement(si_csv)  # the SI file as written
    path = _rewrite(
        si_csv, tmp_path / "u.csv", ["V [mV]", "note", "t (ms)", "I (mA)"], (1e3, 1e3, 1e3)
    )
    m = read_measurement(path)
    assert (
        m.t == pytest.approx(ref.t) and m.I == pytest.approx(ref.I) and m.V == pytest.approx(ref.V)
    )
    mapped = _rewrite(
        si_csv, tmp_path / "m.csv", ["Voltage", "note", "Time", "Current"], (1, 1e3, 1)
    )
    m2 = read_measurement(mapped, parse_columns("t=Time (s),I=Current (mA),V=Voltage"))
    assert m2.I == pytest.approx(ref.I)


def test_the_fit_is_the_same(
    si_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["characterize", "--from-csv", str(si_csv), "--json"]) == 0
    ref = json.loads(capsys.readouterr().out)
    path = _rewrite(
        si_csv, tmp_path / "c.csv", ["Voltage (V)", "n", "Time (s)", "Current (mA)"], (1, 1e3, 1)
    )
    argv = ["characterize", "--from-csv", str(path), "--columns", "t=Time,I=Current,V=Voltage"]
    assert main([*argv, "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    for p in ("V_OC", "R_c", "R_int", "tau"):
        assert got[p] == pytest.approx(ref[p], rel=1e-9), p


@pytest.mark.parametrize(
    ("header", "columns", "words"),
    [
        (["V (V)", "n", "t (s)", "I (V)"], None, "unit 'V' is not in A"),
        (["V (V)", "n", "t (degC)", "I (A)"], None, "not in s"),
        (["Volt", "n", "Time", "Amp"], None, "missing t; columns: Volt, n, Time, Amp; map yours"),
        (["V", "n", "t", "I"], "t=Time", "missing t (column 'Time')"),
    ],
)
def test_bad_units_or_columns_are_one_line(
    si_csv: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    header: list[str],
    columns: str | None,
    words: str,
) -> None:
    path = _rewrite(si_csv, tmp_path / "bad.csv", header, (1, 1, 1))
    argv = ["characterize", "--from-csv", str(path)] + (["--columns", columns] if columns else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err, err


def test_small_parsers() -> None:
    assert split_header("I (mA)") == ("I", "mA")
    assert split_header("V [V]") == ("V", "V")
    assert split_header("t") == ("t", "")
    assert parse_columns("t=Time,I=Current (mA)") == {"t": "Time", "I": "Current (mA)"}
    with pytest.raises(ConfigError, match="t=COLUMN"):
        parse_columns("x=Time")
