"""The rules of a station's command stream: k advances, t follows k x dt_H, time is granted
by steps advanced, never by a t from the wire."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilmesh.stations.daemon.stream import MAX_GAP, Admitted, CommandStream, Refused

STEP = 0.01


def test_first_command_sets_the_baseline_and_gets_one_step() -> None:
    s = CommandStream(STEP)
    first = s.admit(500, 123.456)  # any k and t may start a stream
    assert first == Admitted(STEP, 123.456)
    second = s.admit(501, 123.466)
    assert isinstance(second, Admitted)
    assert second.elapsed == pytest.approx(STEP) and second.t == pytest.approx(123.466)


def test_k_must_advance() -> None:
    s = CommandStream(STEP)
    s.admit(10, 0.10)
    for k in (10, 9, 0):
        verdict = s.admit(k, k * STEP)
        assert isinstance(verdict, Refused) and verdict.what == "k"
        assert "does not advance" in verdict.reason
    assert isinstance(s.admit(11, 0.11), Admitted)  # refusals do not move the stream


def test_a_skip_is_granted_its_steps_up_to_max_gap() -> None:
    s = CommandStream(STEP, max_gap=5)
    s.admit(0, 0.0)
    verdict = s.admit(5, 0.05)
    assert isinstance(verdict, Admitted) and verdict.elapsed == pytest.approx(5 * STEP)
    far = s.admit(11, 0.11)
    assert isinstance(far, Refused) and far.what == "k" and "skips 6 steps" in far.reason


def test_after_a_pause_a_skip_is_allowed_but_granted_one_step() -> None:
    s = CommandStream(STEP, max_gap=5)
    s.admit(0, 0.0)
    s.pause()
    verdict = s.admit(300, 3.0)
    assert isinstance(verdict, Admitted)
    assert verdict.elapsed == STEP and verdict.t == pytest.approx(3.0)
    assert isinstance(s.admit(400, 4.0), Refused)  # flowing again: the gap rule is back


@pytest.mark.parametrize("t", [1e9, -1e9, 0.02 + 0.0051, 0.02 - 0.0051, 0.0])
def test_t_off_the_grid_is_refused(t: float) -> None:
    s = CommandStream(STEP)
    s.admit(1, 0.01)
    verdict = s.admit(2, t)
    assert isinstance(verdict, Refused) and verdict.what == "t"
    assert isinstance(s.admit(2, 0.02), Admitted)


def test_t_within_half_a_step_runs_on_the_station_grid() -> None:
    s = CommandStream(STEP)
    s.admit(0, 1.0)
    verdict = s.admit(1, 1.0 + STEP + 0.004)  # jitter: accepted, but the driver gets the grid
    assert isinstance(verdict, Admitted) and verdict.t == pytest.approx(1.0 + STEP)


def test_restart_takes_a_new_baseline() -> None:
    s = CommandStream(STEP)
    s.admit(100, 1.0)
    s.restart()
    assert not s.started and s.last_k is None
    assert s.admit(0, 0.0) == Admitted(STEP, 0.0)  # a new run from k = 0 after re-arming


def test_bad_construction() -> None:
    for step in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            CommandStream(step)
    with pytest.raises(ValueError):
        CommandStream(STEP, max_gap=0)


steps = st.integers(min_value=0, max_value=2**64 - 1)
times = st.floats(allow_nan=False, allow_infinity=False)


@given(
    st.floats(min_value=1e-5, max_value=10.0),
    st.lists(st.tuples(steps, times, st.booleans()), min_size=1, max_size=40),
)
def test_time_granted_is_bounded_by_the_station_clock(
    step: float, commands: list[tuple[int, float, bool]]
) -> None:
    """Whatever k and t arrive, an admitted command is granted at most MAX_GAP steps, k only
    goes up, and t stays within half a step of the grid."""
    s = CommandStream(step)
    last = None
    for k, t, pause in commands:
        if pause:
            s.pause()
        verdict = s.admit(k, t)
        if isinstance(verdict, Refused):
            assert verdict.what in ("k", "t")
            continue
        assert 0 < verdict.elapsed <= MAX_GAP * step * (1 + 1e-12)
        assert abs(verdict.t - t) <= 0.5 * step * (1 + 1e-9) or last is None
        assert last is None or k > last
        last = k
