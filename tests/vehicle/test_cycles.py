"""Drive cycles: the published checks, interpolation, resampling and one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hilmesh.errors import ConfigError
from hilmesh.vehicle.cycles import (
    MILE,
    MPH,
    Cycle,
    cycle_names,
    load_cycle,
    verify_published,
)

# The table of data/cycles/README.md, restated here so a change to either is caught.
PUBLISHED = {"us06": (600, 8.01, 80.3), "udds": (1369, 7.45, 56.7), "hwfet": (765, 10.26, 59.9)}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_packaged_cycle_reproduces_published_distance_and_top_speed(name: str) -> None:
    duration, miles, mph = PUBLISHED[name]
    c = load_cycle(name)
    assert c.name == name
    assert c.duration == duration
    assert round(c.distance / MILE, 2) == miles
    assert round(c.top_speed / MPH, 1) == mph
    print(f"{name}: {c.duration:.0f} s, {c.distance / MILE:.4f} mi, {c.top_speed / MPH:.2f} mph")


def test_names_and_case() -> None:
    assert cycle_names() == ("hwfet", "udds", "us06")
    assert load_cycle("US06").distance == load_cycle("us06").distance


def test_damaged_packaged_cycle_fails_its_check() -> None:
    c = load_cycle("us06")
    verify_published(c)
    faster = Cycle("us06", c.t, c.speed * 1.01, c.grade)
    with pytest.raises(ConfigError, match="damaged"):
        verify_published(faster)


def test_at_interpolates_and_gives_segment_slope() -> None:
    c = load_cycle("hwfet")
    v3, v4 = float(c.speed[3]), float(c.speed[4])
    speed, accel, grade = c.at(3.25)
    assert speed == pytest.approx(v3 + 0.25 * (v4 - v3))
    assert accel == pytest.approx(v4 - v3)
    assert grade == 0.0
    assert c.at(-1.0)[0] == float(c.speed[0])
    assert c.at(1e6) == (float(c.speed[-1]), 0.0, float(c.grade[-1]))


@pytest.mark.parametrize("dt", [0.01, 0.1, 1.0])
def test_resample_keeps_distance_and_integrates_to_the_trace(dt: float) -> None:
    c = load_cycle("udds")
    v, a, grade = c.resample(dt)
    n = c.n_steps(dt)
    assert v.shape == a.shape == grade.shape == (n,)
    assert float(np.sum(v) * dt) == pytest.approx(c.distance, rel=1e-12)
    # The acceleration integrates back to the speed at every step edge.
    edges = np.concatenate([[0.0], np.cumsum(a) * dt])
    expect = np.interp(np.arange(n + 1) * dt, c.t, c.speed)
    assert np.max(np.abs(edges - expect)) < 1e-9
    # A step's mean speed is the mean of its edge speeds.
    assert np.allclose(v, 0.5 * (expect[:-1] + expect[1:]))
    assert v.min() >= 0


def _csv(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "mine.csv"
    p.write_text(text)
    return p


def test_user_csv_loads_without_grade_column(tmp_path: Path) -> None:
    c = load_cycle(_csv(tmp_path, "cycSecs,cycMps\n0,0\n10,10\n20,0\n"))
    assert c.name == "mine"
    assert c.distance == pytest.approx(100.0)
    assert np.all(c.grade == 0)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("cycSecs,cycMps\n0,0\n2,1\n1,2\n", "line 4: time not strictly increasing"),
        ("cycSecs,cycMps\n0,0\n1,1\n1,2\n", "line 4: time not strictly increasing"),
        ("cycSecs,cycMps\n0,0\n1,nan\n", "line 3: not finite"),
        ("cycSecs,cycMps\n0,0\n1,-2\n", "line 3: negative speed"),
        ("cycSecs,speed\n0,0\n1,2\n", "cycMps: missing column"),
        ("time,cycMps\n0,0\n1,2\n", "cycSecs: missing column"),
        ("cycSecs,cycMps\n0,0\n1,fast\n", "line 3: not a number"),
        ("cycSecs,cycMps\n0,0\n1\n", "line 3: missing value"),
        ("cycSecs,cycMps\n5,0\n6,1\n", "must start at 0"),
        ("cycSecs,cycMps\n0,0\n", "at least two rows"),
        ("cycSecs,cycMps,cycGrade\n0,0,0\n1,1,0.9\n", "is not a road"),
        ("", "empty"),
    ],
)
def test_bad_user_csv_is_one_clear_config_error(tmp_path: Path, text: str, needle: str) -> None:
    path = _csv(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_cycle(path)
    msg = str(err.value)
    assert needle in msg
    assert str(path) in msg
    assert "\n" not in msg


def test_unknown_cycle_name() -> None:
    with pytest.raises(ConfigError, match="no packaged cycle of that name"):
        load_cycle("nedc")
