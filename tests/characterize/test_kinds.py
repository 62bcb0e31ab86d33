"""`hilmesh similarity` for every component kind: one error record per output signal, the groups
each kind can differ in, and the real-time time group of a kind whose time scale is a product."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hilmesh.characterize.predict import predict
from hilmesh.characterize.runs import Request, prepare
from hilmesh.characterize.similar import GroupRef, blend, groups
from hilmesh.cli import main
from hilmesh.components import registry
from hilmesh.errors import HilmeshError
from hilmesh.similitude.law import ScalingLaw

# kind -> (prototype, hardware, outputs in report order)
PAIRS = {
    "battery": ("deka-6tagm-pack30", "odyssey-pc680", ["V"]),
    "ultracap": ("maxwell-pc2500-pack120", "maxwell-pc2500-module6", ["V"]),
    "motor": ("prius-pm-30kw", "induction-35kw", ["T", "I"]),
    "engine": ("toyota-1p8l-90kw", "ford-4p0l-120kw", ["T"]),
    "fuelcell": ("anl-pem-50kw", "bench-pem-5kw", ["P", "mdot_c", "mdot_h"]),
}


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def rating_file(tmp: Path, base: str, name: str, **values: str) -> Path:
    """A copy of a packaged rating with some [values] lines replaced (a unit that differs)."""
    text = (Path(registry.rating(base).origin)).read_text()
    text = text.replace(f'name = "{base}"', f'name = "{name}"')
    for key, value in values.items():
        lines = [ln for ln in text.splitlines() if ln.startswith(f"{key} = ")]
        assert lines, key
        text = text.replace(lines[0], f"{key} = {value}")
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("kind", list(PAIRS))
def test_every_kind_reports_each_output_signal(
    kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    proto, hw, outputs = PAIRS[kind]
    out = _json(capsys, ["similarity", proto, hw, "--duration", "120", "--json", "--no-pairs"])
    assert out["component"] == kind
    assert list(out["signals"]) == outputs
    for stats in out["signals"].values():
        assert {"rms", "bias", "max", "drift", "rms_biased", "scale", "unit"} <= set(stats)
        assert all(math.isfinite(stats[k]) for k in ("rms", "bias", "max", "drift"))
        assert stats["max"] >= stats["rms"] - 1e-12 and stats["rms_biased"] >= stats["rms"]
    assert out["signal"] == outputs[0] and out["rms"] == out["signals"][outputs[0]]["rms"]
    law = ScalingLaw(
        registry.spec(kind), registry.rating(proto), registry.rating(hw), time_scaling=False
    )
    assert [g["group"] for g in out["groups"]] == [g.name for g in groups(law)]
    storage_keys = {"rms_v", "bias_v", "max_v", "drift_v", "rms_pct", "similar_rms_v"}
    if kind in ("battery", "ultracap"):
        assert storage_keys <= set(out)
    else:
        assert not storage_keys & set(out)


def test_a_matched_pair_of_each_kind_predicts_no_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Engine and motor with the prototype's shape (one machine at two sizes; the motor's map
    and window widened to the scaled top speed), ultracap (same cell, real time): similar by
    construction, so the error is rounding; the fuel-cell bench's time constants differ, so its
    error is not."""
    ford = rating_file(tmp_path, "ford-4p0l-120kw", "ford-1zz-curve", P1="0.4605", P2="1.5714")
    im = rating_file(
        tmp_path, "induction-35kw", "im-pm-shape", chi="1.25", k_bd="50.0", k_cu="0.05",
        k_fe="0.015",
    )  # fmt: skip
    im.write_text(im.read_text().replace('"-10000 rpm", "10000 rpm"', '"-20000 rpm", "20000 rpm"'))
    for proto, hw, extra in (
        ("toyota-1p8l-90kw", str(ford), []),
        ("maxwell-pc2500-pack120", "maxwell-pc2500-module6", []),
        ("prius-pm-30kw", str(im), []),
    ):
        out = _json(capsys, ["similarity", proto, hw, "--duration", "200", "--json", *extra])
        for s, e in out["signals"].items():
            assert e["rms_biased"] < 1e-9 * e["scale"], (proto, s)
        assert out["all_matched"]
    fc = _json(capsys, ["similarity", "anl-pem-50kw", "bench-pem-5kw", "--json", "--no-pairs"])
    assert fc["signals"]["P"]["rms"] > 1e-3 * fc["signals"]["P"]["scale"]
    assert not fc["all_matched"]
    by = {g["group"]: g for g in fc["groups"]}
    assert by["pi6"]["matched"] and not by["pi2"]["matched"]
    assert fc["dominant"] == "pi1"  # real time: t/tau differs (tau 1.2 s against 1 s)
    ts = _json(
        capsys,
        ["similarity", "anl-pem-50kw", "bench-pem-5kw", "--json", "--no-pairs", "--time-scaling"],
    )
    assert "pi1" not in {g["group"] for g in ts["groups"]}
    assert ts["dominant"] == "pi2" and ts["signals"]["P"]["rms"] < fc["signals"]["P"]["rms"]


def test_ultracap_real_time_holds_rc_through_c(tmp_path: Path) -> None:
    """The ultracapacitor's time group t/(R*C) has two repeating parameters; C is in no other
    gain, so a real-time run holds the group by moving C alone and the unit keeps its gains."""
    hw = registry.rating(rating_file(tmp_path, "maxwell-pc2500-module6", "uc-r05", R='"0.5 mohm"'))
    proto = registry.rating("maxwell-pc2500-pack120")
    law = ScalingLaw(registry.spec("ultracap"), proto, hw, time_scaling=False)
    (ref,) = groups(law)
    assert ref.time and ref.variable == "C"
    assert ref.ratio == pytest.approx(0.5 / 0.35)
    similar = blend(law, {ref.name: "P"})
    assert similar.values["C"] * similar.values["R"] == pytest.approx(
        proto.values["C"] * proto.values["R"]
    )
    assert similar.values["R"] == hw.values["R"]
    again = ScalingLaw(law.spec, proto, similar)
    assert again.input_gains == pytest.approx(law.input_gains)
    assert again.output_gains == pytest.approx(law.output_gains)
    prep = prepare(Request("maxwell-pc2500-pack120", str(hw.origin), duration=300.0))
    pred = predict(prep.setup, prep.prototype, prep.hardware, pairs=False)
    assert pred.similar.rms_unbiased < 1e-9 * 243
    assert pred.error.rms_unbiased > 0.1 and pred.dominant() == "pi1"


def test_a_time_group_no_single_parameter_can_hold_points_to_time_scaling(tmp_path: Path) -> None:
    """If every factor of the time scale is in another gain (here a charge output ties C to a
    gain too), real time cannot be held by one parameter: the refusal names --time-scaling."""
    text = Path(registry.spec("ultracap").origin).read_text()
    text += 'q = { unit = "A*s", role = "output", description = "charge delivered" }\n'
    spec_path = tmp_path / "ultracap-q.toml"
    spec_path.write_text(text)
    spec = registry.spec(spec_path)
    law = ScalingLaw(
        spec,
        registry.rating("maxwell-pc2500-pack120"),
        registry.rating("maxwell-pc2500-module6"),
        time_scaling=False,
    )
    with pytest.raises(HilmeshError, match="--time-scaling"):
        groups(law)
    assert groups(ScalingLaw(spec, law.prototype, law.hardware, time_scaling=True)) == ()


def test_groups_are_compared_along_their_curves(tmp_path: Path) -> None:
    """pi6 = V_OC/V_nom: a unit whose scalar V_OC (its characterisation point) differs but whose
    V_OC(SOC) table is the same matches along the table, which is what the model reads; NiMH and
    Li-ion agree at that point (both V_OC = V_nom) yet differ along SOC, and that difference has
    an error of its own."""

    def pi6(proto: str, hw: str | Path) -> GroupRef:
        p, h = registry.rating(proto), registry.rating(hw)
        law = ScalingLaw(registry.spec("battery"), p, h, time_scaling=False)
        return next(g for g in groups(law) if g.name == "pi6")

    other_point = rating_file(tmp_path, "odyssey-pc680", "ody-point", V_OC='"2.2 V"')
    lead = pi6("odyssey-pc680", other_point)
    assert lead.ratio == pytest.approx(2.2 / registry.rating("odyssey-pc680").values["V_OC"])
    assert lead.mismatch < 1e-12
    li = pi6("nimh-6ah-120", "saft-li-14ah-96")
    assert li.ratio == pytest.approx(1.0, abs=1e-9)
    lo, hi = li.spread
    assert lo < 0.95 and hi > 1.03
    prep = prepare(Request("nimh-6ah-120", "saft-li-14ah-96", duration=30.0, soc=0.6))
    pred = predict(prep.setup, prep.prototype, prep.hardware, pairs=False)
    effect = next(e for e in pred.effects if e.groups == ("pi6",))
    assert effect.rms > 0.01 and effect.half > 0  # the half-way blend spans both tables' points
    assert pred.allowed(effect) is not None
