"""What a model publishes as its state (`observe`, on sim/<binding>/state and in events): the
Spec's state variables, in the unit the Spec gives them, and nothing else but `*_clamped` flags.

An output put there (the fuel cell's P) reads as a state it is not; a value in another unit than
its Spec's (a cell voltage labelled as a pack's, a temperature ratio as a temperature) misleads
whoever plots it beside the hardware's.
"""

from __future__ import annotations

import math

import pytest

from hilmesh.components import registry


def _driven(kind: str) -> tuple[object, object]:
    """A rating's model after a few steps of a typical input, and its state."""
    rating = registry.rating(registry.ratings(kind)[0])
    model = registry.model(rating)
    state = model.initial()
    inputs = {n: 0.3 * hi for n, (_, hi) in _windows(rating, model.spec.inputs).items()}
    for _ in range(200):
        state, _ = model.step(state, inputs, 0.01)
    return model, state


def _windows(rating, names):  # type: ignore[no-untyped-def]
    from hilmesh.similitude.envelope import rating_windows

    w = rating_windows(rating.limits)
    return {n: w.get(n, (0.0, 1.0)) for n in names}


@pytest.mark.parametrize("kind", registry.kinds())
def test_observe_gives_the_specs_states_only(kind: str) -> None:
    model, state = _driven(kind)
    got = model.observe(state)  # type: ignore[attr-defined]
    spec = registry.spec(kind)
    states = {n for n in got if not n.endswith("_clamped")}
    assert states == set(spec.names("state")), (kind, sorted(got))
    for name, v in got.items():
        assert math.isfinite(v), (name, v)
        if name.endswith("_clamped"):
            assert v in (0.0, 1.0)
        elif spec.variable(name).unit == "1":
            assert 0.0 <= v <= 1.0, (name, v)


def test_the_fuel_cells_state_is_its_temperature_ratio() -> None:
    """T is the Spec's dimensionless ratio (0 at ambient, 1 hot): a cold stack idling 2 s
    reads about 1.5e-4, not a temperature; the delivered power is an output, not a state."""
    model = registry.model(registry.rating("anl-pem-50kw"))
    state = model.initial()
    for _ in range(200):
        state, out = model.step(state, {"P_ref": 0.0}, 0.01)
    assert registry.spec("fuelcell").variable("T").unit == "1"
    assert model.observe(state) == {"T": pytest.approx(2.0 * 0.015 / 0.821 / 240.0, rel=0.01)}
    assert "P" in out
