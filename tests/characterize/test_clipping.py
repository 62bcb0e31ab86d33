"""Honest attribution: what the hardware's window clips is its own cause, never spread over
groups that match; and every refusal names the option that resolves it."""

from __future__ import annotations

import json

import pytest

from hilmesh.cli import main

NIMH = ["similarity", "nimh-6ah-120", "nimh-12p5ah-120", "--soc", "0.7"]
# A window chosen to clip: the 12.5 Ah pack's current held at 120 A (its rating allows 200 A),
# its voltage window widened so that the run is followed to the end.
CLIP = ["--limit", "I=-60 A,120 A", "--limit", "V=100 V,200 V"]


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def test_a_matched_pair_blames_the_window_not_the_groups(
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = _json(capsys, [*NIMH, *CLIP, "--no-pairs"])
    w = out["window"]
    print(f"\nwindow: {w['held']} held, RMS {w['rms']:.4f} V, share {w['share']}")
    assert w["held"] > 100 and w["clamps"]["I"] == w["held"]
    assert w["rms"] > 0.1 and w["share"] > 0.999
    assert out["rms"] == pytest.approx(w["rms"], rel=1e-9)  # the whole error is the clipping
    for g in out["groups"]:
        assert g["matched"] and g["rms"] < 1e-9, g
    assert out["all_matched"] and out["dominant"] == "window"
    assert main([*NIMH, *CLIP, "--no-pairs"]) == 0
    text = capsys.readouterr().out
    assert "window: " in text and "commands held at a limit" in text
    assert "every group matches: the remaining error is the window's clipping" in text
    # Without the window the same pair has nothing left to blame.
    free = _json(capsys, [*NIMH, "--no-window", "--no-pairs"])
    assert free["window"] is None and free["rms"] < 1e-9


def test_group_effects_do_not_change_with_the_window(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["similarity", "deka-6tagm-pack30", "odyssey-pc680", "--vehicle", "ev1", "--no-pairs"]
    wide = _json(capsys, [*base, "--duration", "300"])
    tight = _json(capsys, [*base, "--duration", "300", "--limit", "I=-40 A,60 A"])
    assert wide["window"] is None and tight["window"]["held"] > 0
    for a, b in zip(wide["groups"], tight["groups"], strict=True):
        assert a["group"] == b["group"] and a["rms"] == pytest.approx(b["rms"], rel=1e-12)
    shares = [g["share"] for g in tight["groups"]] + [tight["window"]["share"]]
    assert sum(shares) + tight["form"]["share"] == pytest.approx(1.0)  # every part's share
    assert tight["window"]["share"] > 0.1 * (1.0 - tight["form"]["share"])  # of the pi part
    assert tight["rms"] > wide["rms"]


def test_a_motor_held_at_its_speed_window_and_a_window_beyond_its_map(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The induction motor's 10,000 rpm window is below the scaled top speed of the Prius motor
    (x2.81): those speed commands are held, which is the window's part of the error beside the
    shape's. A window wider than the induction motor's map (its 10,000 rpm top speed) would ask
    its curves for speeds they do not cover: refused before the run, in one line."""
    out = _json(capsys, ["similarity", "prius-pm-30kw", "induction-35kw", "--duration", "300"])
    w = out["window"]
    assert w["clamps"]["Omega"] > 0 and w["clamps"]["V"] == 0
    assert w["signals"]["T"]["rms"] > 0.1
    assert {g["group"] for g in out["groups"]} == {"pi6", "pi7", "pi8", "pi9"}
    assert not out["all_matched"] and out["shape"]["signals"]["T"]["rms"] > 1.0
    argv = [
        "similarity", "prius-pm-30kw", "induction-35kw", "--duration", "300",
        "--limit", "Omega=-20000 rpm,20000 rpm",
    ]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for words in ("induction-35kw", "Omega", "-16877..16877 rpm", "-20000..20000 rpm",
                  "beyond its map's range", "-10000..10000 rpm"):  # fmt: skip
        assert words in err[0], (words, err[0])


@pytest.mark.parametrize(
    ("argv", "wanted"),
    [
        (NIMH, ["leaves its window", "--duration 12", "--limit 'V=LO,HI'", "--no-window"]),
        (["similarity", "deka-6tagm-pack30", "maxwell-pc2500"], ["expected a 'battery' one"]),
        (["similarity", "prius-pm-30kw", "maxwell-pc2500"], ["give a motor HARDWARE"]),
        (["similarity", "anl-pem-50kw", "bench-pem-5kw", "--vehicle", "prius"],
         ["has no fuelcell", "--vehicle", "fcev"]),
        (["similarity", "maxwell-pc2500-pack120", "maxwell-pc2500-module6", "--vehicle", "ev1"],
         ["stores energy in a battery", "--vehicle", "insight-uc"]),
        (["similarity", "prius-pm-30kw", "induction-35kw", "--soc", "0.5"], ["--initial"]),
        (["similarity", "anl-pem-50kw", "bench-pem-5kw", "--initial", "P=1"], ["states: T"]),
        (["similarity", "nimh-6ah-120", "nimh-12p5ah-120", "--ocv", "300"],
         ["outside", "--ocv", "--soc"]),
        (["similarity", "prius-pm-30kw", "induction-35kw", "--limit", "Omega=1 V,2 V"],
         ["--limit Omega", "dimension"]),
        (["similarity", "prius-pm-30kw", "induction-35kw", "--limit", "X=1,2"],
         ["signals: V, Omega, theta, I, T"]),
    ],
)  # fmt: skip
def test_refusals_are_one_line_naming_the_fix(
    capsys: pytest.CaptureFixture[str], argv: list[str], wanted: list[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("hilmesh similarity: error: "), err
    for w in wanted:
        assert w in err, (w, err)


def test_the_suggested_duration_is_followed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(NIMH) == 2
    err = capsys.readouterr().err
    duration = err.split("--duration ")[1].split(",")[0]
    out = _json(capsys, [*NIMH, "--duration", duration, "--no-pairs"])
    assert out["trip"] is None and out["duration"] == pytest.approx(float(duration))
