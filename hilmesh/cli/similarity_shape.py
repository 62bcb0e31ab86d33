"""The shape line of `hilmesh similarity`: the part of the error that comes from the prototype's
and the hardware's dimensionless curves differing.

A shape group is a characteristic group made of one dimensionless parameter: a motor's chi,
k_bd, k_cu, k_fe (its envelope and losses), an engine's P1, P2 (its full-load curve). Two units
whose shape groups match have one normalised curve: they are one machine at two sizes, and the
scaling makes them agree to rounding. The shape's part is the run with every shape group from the
hardware and every other group from the prototype, without the window.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hilmesh.characterize.predict import Prediction
    from hilmesh.characterize.runs import Prepared
    from hilmesh.similitude.law import ScalingLaw

MATCHED = 1e-6  # |ln(H/P)| below this: the group matches


def shape_groups(law: ScalingLaw) -> list[tuple[str, str]]:
    """(group, parameter) of every characteristic group that is one dimensionless parameter."""
    out = []
    for g in law.groups:
        if not g.characteristic or len(g.composite) != 1:
            continue
        (name,) = g.composite
        v = law.spec.variable(name)
        if v.role == "parameter" and v.dimensionless:
            out.append((g.name, name))
    return out


def shape_part(prep: Prepared, pred: Prediction) -> dict[str, Any] | None:
    """The shape's part of the error (None: the kind has no shape group, or they all match)."""
    import math

    from hilmesh.characterize.similar import blend, groups
    from hilmesh.characterize.simulate import Predictor

    p = Predictor(prep.setup, prep.prototype)
    law = p.law(prep.hardware)
    shape = dict(shape_groups(law))
    refs = [g for g in groups(law) if g.name in shape]
    differ = [g for g in refs if g.mismatch >= MATCHED]
    if not differ:
        return None
    choice = {g.name: ("H" if g.name in shape else "P") for g in groups(law)}
    tr = p.simulate(blend(law, choice), window=False)  # type: ignore[arg-type]
    sig = tr.signal_errors(p.spec, p.scales())
    total = sum(e.normalised() ** 2 for e in pred.signals.values())
    mine = sum(e.normalised() ** 2 for e in sig.values())
    return {
        "groups": [
            {"group": g.name, "parameter": shape[g.name], "prototype": g.prototype,
             "hardware": g.hardware}
            for g in differ
        ],
        "signals": {s: e.to_dict() for s, e in sig.items()},
        "share": mine / total if total > 1e-18 else math.nan,
    }  # fmt: skip


def shape_line(part: dict[str, Any]) -> str:
    """One paragraph naming the shape mismatch as a cause, with its error per signal."""
    names = ", ".join(
        f"{g['group']} {g['parameter']} {g['prototype']:.4g} -> {g['hardware']:.4g}"
        for g in part["groups"]
    )
    errs = ", ".join(
        f"{s} RMS {e['rms_biased']:.4g} {e['unit']} (bias removed {e['rms']:.4g})"
        for s, e in part["signals"].items()
    )
    share = part["share"]
    of = f"; {100 * share:.1f} % of the predicted error (pi-group units)" if share == share else ""
    return (
        f"shape: the prototype's and the hardware's dimensionless curves differ ({names}): "
        f"the shape alone (those groups from the hardware, no window) gives {errs}{of}"
    )
