"""Spans of a run on the model and in fault, from which steps the model answered."""

from __future__ import annotations

import numpy as np
import pytest

from hilmesh.record.modes import runs, spans


def test_runs_of_true() -> None:
    assert runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 2), (4, 4)]
    assert runs(np.zeros(0, bool)) == []


def test_spans_on_the_model_and_after_a_fault() -> None:
    k = np.arange(10)
    t = 0.1 * k
    on_model = np.array([1, 0, 0, 1, 1, 0, 0, 1, 1, 1], bool)
    out = spans(k, t, on_model, faults=[8])
    assert [(s.mode, s.k0, s.k1) for s in out] == [
        ("model", 0, 0),
        ("model", 3, 4),
        ("model", 7, 7),
        ("fault", 8, 9),
    ]
    assert out[1].t0 == t[3] and out[1].t1 == t[5]  # to the start of the next step
    assert out[-1].t1 == t[9] + 0.1  # the last step's end


def test_a_fault_on_a_hardware_step_starts_the_model_run_after_it() -> None:
    """A bad measurement trips the binding on the step it answered: the model takes over next."""
    k = np.arange(6)
    on_model = np.array([0, 0, 0, 1, 1, 1], bool)
    (span,) = spans(k, 0.01 * k, on_model, faults=[2])
    assert (span.mode, span.k0, span.k1, span.t0) == ("fault", 3, 5, 0.03)
    assert span.t1 == pytest.approx(0.06)
