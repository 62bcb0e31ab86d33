"""`hilmesh characterize --from-csv` and its rating output, in process through the CLI entry."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hilmesh.characterize.measure import ModelUnit, run_profile
from hilmesh.characterize.measurement import write_csv
from hilmesh.characterize.profile import FREEDOMCAR_50WH
from hilmesh.cli import main
from hilmesh.components import registry
from tests.characterize.synth import battery_truth, flat, run


@pytest.fixture(scope="module")
def odyssey_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("char") / "odyssey.csv"
    write_csv(path, run(flat("odyssey-pc680"), 1 / 60, cycles=4, noise=0.005, seed=4).measurement)
    return path


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_json_gives_battery_level_values_and_per_cell(
    odyssey_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _json(capsys, ["characterize", "--from-csv", str(odyssey_csv), "--json", "--cells", "6"])
    truth = battery_truth(flat("odyssey-pc680"))
    for p, v in truth.items():
        assert out[p] == pytest.approx(v, rel=0.02), p
        assert out["ci"][p][0] < out[p] < out["ci"][p][1]
    assert 0.99 < out["r2"] <= 1.0
    assert out["per_cell"]["R_int"] == pytest.approx(out["R_int"] / 6)
    assert out["per_cell"]["tau"] == out["tau"]
    assert out["ci_method"]["tau"].startswith("profile of the residual sum of squares")


def test_text_output_is_a_table_5_2_layout(
    odyssey_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["characterize", "--from-csv", str(odyssey_csv), "--cells", "6"]) == 0
    text = capsys.readouterr().out
    for label in ("V_OC", "R_c", "R_int", "tau", "r^2", "per cell (6)", "95 % interval"):
        assert label in text


def test_out_writes_a_rating_that_hilmesh_scale_reads(
    odyssey_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "ody-fit.toml"
    fit = _json(
        capsys,
        [
            "characterize", "--from-csv", str(odyssey_csv), "--json", "--out", str(toml),
            "--name", "ody-fit", "--like", "odyssey-pc680",
        ],
    )  # fmt: skip
    rating = registry.rating(toml)
    like = registry.rating("odyssey-pc680")
    assert rating.name == "ody-fit"
    for p in ("R_c", "R_int", "V_OC"):
        assert rating.values[p] == pytest.approx(fit[p] / 6, rel=1e-12)
    assert rating.values["tau"] == pytest.approx(fit["tau"], rel=1e-12)
    for p in ("Q", "V_nom", "n_cells"):
        assert rating.values[p] == like.values[p]
    assert rating.limits == like.limits
    # The like unit's V_OC(SOC) shape, through the fitted V_OC where the like unit's passes
    # through its own (SOC 0.5 for the built-in lead-acid ratings).
    shift = rating.values["V_OC"] - like.values["V_OC"]
    assert rating.tables["V_OC"].x == like.tables["V_OC"].x
    assert rating.tables["V_OC"].y == pytest.approx([y + shift for y in like.tables["V_OC"].y])
    assert registry.model(rating).V_OC(0.5) == pytest.approx(rating.values["V_OC"], abs=1e-12)
    scale = _json(
        capsys,
        ["scale", "battery", "--prototype", "deka-6tagm-pack30", "--hardware", str(toml), "--json"],
    )
    pi2 = next(e for e in scale["similarity"] if e["group"] == "pi2")
    assert pi2["hardware"] == pytest.approx(fit["R_c"] / fit["R_int"], rel=1e-9)


def test_ultracapacitor_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rating = registry.rating("maxwell-pc2500")
    model = registry.model(rating)
    unit = ModelUnit(model, model.initial(V_OC=2.0), noise_V=2e-4, seed=5)
    log = tmp_path / "ucap.csv"
    profile = FREEDOMCAR_50WH.scaled(1 / 400)
    write_csv(log, run_profile(unit, profile, 0.1, 2, window=(0.0, 2.5)).measurement)
    toml = tmp_path / "ucap-fit.toml"
    argv = ["characterize", "--from-csv", str(log), "--component", "ultracap", "--hold", "zoh"]
    out = _json(
        capsys, [*argv, "--json", "--out", str(toml), "--name", "ufit", "--like", "maxwell-pc2500"]
    )
    assert out["C"] == pytest.approx(2500.0, rel=0.01)
    assert out["R"] == pytest.approx(rating.values["R"], rel=0.05)
    assert registry.rating(toml).values["C"] == pytest.approx(out["C"])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        ("t,V\n0,12\n", "missing I"),
        ("t,I,V\n0,1,x\n", "V is not a number: 'x'"),
        ("t,I,V\n0,1,nan\n", "V is not finite"),
        ("t,I,V\n" + "".join(f"{i % 3},{i},12\n" for i in range(20)), "time must increase"),
        ("t,I,V\n0,1,12\n1,2,12\n", "at least 10 samples"),
        ("t,I,V\n" + "".join(f"{i},2,12\n" for i in range(20)), "the current never changes"),
        ("t,I,V\n0,1\n", "2 fields, header has 3"),
    ],
)
def test_bad_csv_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert main(["characterize", "--from-csv", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("hilmesh characterize: error: ")
    assert message in err, err


def test_argument_errors_are_one_line(
    odyssey_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = [
        ["characterize"],
        ["characterize", "--from-csv", str(tmp_path / "missing.csv")],
        ["characterize", "--from-csv", str(odyssey_csv), "--out", str(tmp_path / "x.toml")],
        ["characterize", "--from-csv", str(odyssey_csv), "--cells", "0"],
        ["characterize", "--from-csv", str(odyssey_csv), "--like", "no-such-rating"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error:" in err, err
