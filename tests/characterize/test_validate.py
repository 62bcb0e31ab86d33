"""`hilmesh validate`: the thesis's chapter 2-4 simulation cases beside the thesis's numbers."""

from __future__ import annotations

import json
from functools import cache

import pytest

from hilmesh.characterize import thesis
from hilmesh.characterize.thesis import CASES, Case, Outcome, run_case
from hilmesh.cli import main

_RUNS: dict[tuple[str, float], Outcome] = {}


def shared_run(case: Case, dt: float | None = None) -> Outcome:
    """`run_case`, each (case, step) run once for the whole module: the command's runs and the
    checks below are the same runs (`dt` None is the case's own step)."""
    key = (case.key, case.request.dt if dt is None else dt)
    if key not in _RUNS:
        _RUNS[key] = run_case(case, dt)
    return _RUNS[key]


@pytest.fixture
def shared(monkeypatch: pytest.MonkeyPatch) -> None:
    """The `validate` command runs its cases through `shared_run`."""
    monkeypatch.setattr(thesis, "run_case", shared_run)


@cache
def outcomes() -> dict[str, dict]:
    return {c.key: shared_run(c).to_dict() for c in CASES}


def test_every_case_runs_and_prints_beside_the_thesis(
    shared: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["validate"]) == 0
    text = capsys.readouterr().out
    with capsys.disabled():
        print("\n" + text)
    for c in CASES:
        assert f"{c.section} {c.key}: " in text
        for f in c.figures:
            if f.thesis is not None:
                assert f"{f.thesis:.4g} " in text, (c.key, f)
    assert text.count("  why: ") == len(CASES)
    assert "none printed" in text  # the fuel cell: the thesis gives groups, no simulation


def test_json_holds_each_figure_thesis_and_ours(
    shared: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["validate", "--json", "--case", "motor", "--case", "engine"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [c["case"] for c in out["cases"]] == ["motor", "engine"]
    motor = out["cases"][0]
    assert [(f["signal"], f["thesis"]) for f in motor["figures"]] == [("T", 17.4), ("I", 8.459)]
    assert motor["gains"]["inputs"]["Omega"] == pytest.approx(2.813, abs=1e-3)
    assert "17.4 N*m" in motor["why"]
    with pytest.raises(SystemExit) as exc:
        main(["validate", "--case", "nope"])  # argparse names the cases
    assert exc.value.code == 2
    assert main(["validate", "--dt", "0"]) == 2
    assert "--dt" in capsys.readouterr().err


def test_the_packaged_pairs_without_characteristic_mismatch_are_exact() -> None:
    """The two NiMH packs (built similar): without a window only rounding is left, so the
    thesis's figures are PSAT's maps, not the method."""
    res = outcomes()
    for key in ("nimh", "nimh-30s"):
        for f in res[key]["figures"]:
            assert abs(f["ours"]) < 1e-9, (key, f)
    # The NiMH pair cannot follow US06 within the 12.5 Ah pack's voltage window.
    assert res["nimh"]["window"]["trip"]["signal"] == "V"
    assert res["nimh"]["figures"][0]["ours_with_window"] is None


def test_motor_and_engine_reproduce_the_thesis_within_three_times() -> None:
    """The machines' own shapes give the thesis's motor and engine errors within 3x, and the
    groups to blame are shape groups."""
    res = outcomes()
    for key in ("motor", "engine"):
        for f in res[key]["figures"]:
            assert f["thesis"] / 3 < f["ours_with_window"] < 3 * f["thesis"], (key, f)
    assert res["motor"]["window"]["clamps"]["Omega"] > 0
    assert "pi7" in res["motor"]["why"] and "pi3" in res["engine"]["why"]


def test_nimh_against_li_ion_blames_its_groups() -> None:
    li = outcomes()["li-ion"]
    ours = {f["stat"]: f["ours"] for f in li["figures"]}
    assert ours["rms_biased"] > ours["rms"] > 0.05 and ours["bias"] > 0.1
    groups = {g["group"]: g for g in li["groups"]}
    assert groups["pi1"]["ratio"] == pytest.approx(0.475, abs=1e-3)
    assert groups["pi6"]["ratio_range"][0] < 0.95  # V_OC/V_nom along SOC
    assert groups["pi1"]["share"] + groups["pi6"]["share"] > 0.9
    assert "pi6" in li["why"] and "pi1" in li["why"]


def test_fuel_cell_time_scaling_leaves_the_two_warm_up_groups() -> None:
    res = outcomes()
    real, scaled = res["fuelcell"], res["fuelcell-ts"]
    assert {g["group"] for g in real["groups"]} == {"pi1", "pi2", "pi3", "pi6"}
    assert {g["group"] for g in scaled["groups"]} == {"pi2", "pi3", "pi6"}
    assert scaled["gains"]["time"] == {"t": pytest.approx(1.2)}
    shares = {g["group"]: g["share"] for g in scaled["groups"]}
    assert shares["pi2"] > shares["pi3"] > shares["pi6"]
    p_real = next(f["ours"] for f in real["figures"] if f["signal"] == "P")
    p_scaled = next(f["ours"] for f in scaled["figures"] if f["signal"] == "P")
    assert 0 < p_scaled < p_real


def test_the_command_lists_exactly_the_thesis_cases() -> None:
    from hilmesh.characterize.thesis import case_keys
    from hilmesh.cli.validate import CASE_KEYS

    assert case_keys() == CASE_KEYS
