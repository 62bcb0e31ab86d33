"""A station's configuration is checked before anything opens: every mistake is one ConfigError."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.rig import load_rig
from hilmesh.stations.daemon import plan
from hilmesh.stations.drivers import driver_for_url

URL = "sim://battery?rating=odyssey-pc680"


def rig_with(tmp_path: Path, station: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(f'[rig]\nname = "demo"\n[stations.cycler]\ncomponent = "battery"\n{station}\n')
    return path


def test_plan_merges_rig_and_rating_windows(tmp_path: Path) -> None:
    rig = load_rig(
        rig_with(
            tmp_path,
            f'driver = "{URL}"\nlimits = {{ I = ["-5 A", "5 A"] }}\n'
            'rate_limits = { I = "100 A/s" }',
        )
    )
    p = plan(rig, "cycler")
    assert p.rating.name == "odyssey-pc680"
    assert dict(p.envelope.limits) == {"I": (-5.0, 5.0), "V": (7.2, 14.7)}
    assert dict(p.envelope.rate_limits) == {"I": 100.0}
    assert p.driver_url == URL
    assert plan(rig, "cycler", URL + "&SOC=0.3").driver_url.endswith("SOC=0.3")


@pytest.mark.parametrize(
    ("station", "match"),
    [
        (f'driver = "{URL}"\nlimits = {{ X = [0, 1] }}', r"limits: unknown signal\(s\) X"),
        (f'driver = "{URL}"\nrate_limits = {{ V = 1 }}', "rate_limits: not an input: V"),
        (f'driver = "{URL}"\nrating = "deka-6tagm"', "disagrees with the driver's"),
        (f'driver = "{URL}"\ncmd_timeout = "0 s"', "cmd_timeout: must be positive"),
        ('driver = "sim://motor?rating=odyssey-pc680"', "expected a 'motor'"),
        ('driver = "tcp://10.0.0.5:5025"', "unknown scheme 'tcp'"),
    ],
)
def test_plan_refuses(tmp_path: Path, station: str, match: str) -> None:
    rig = load_rig(rig_with(tmp_path, station))
    with pytest.raises(HilmeshError, match=match):
        plan(rig, "cycler")


def test_unknown_station(tmp_path: Path) -> None:
    rig = load_rig(rig_with(tmp_path, f'driver = "{URL}"'))
    with pytest.raises(ConfigError, match=r"stations\.dyno: no such station \(stations: cycler\)"):
        plan(rig, "dyno")


def test_hardware_step_follows_the_binding_time_factor(tmp_path: Path) -> None:
    from hilmesh.components import registry
    from hilmesh.similitude.law import ScalingLaw

    binding = (
        '\n[bindings.battery]\ncomponent = "battery"\nprototype = "deka-6tagm-pack30"\n'
        'station = "cycler"\n'
    )
    path = rig_with(tmp_path, f'driver = "{URL}"' + binding)
    text = path.read_text().replace('name = "demo"', 'name = "demo"\nstep = "20 ms"')
    path.write_text(text)
    assert plan(load_rig(path), "cycler").step == pytest.approx(0.02)  # real time: factor 1
    path.write_text(text.replace('step = "20 ms"', 'step = "20 ms"\ntime_scaling = true'))
    p = plan(load_rig(path), "cycler")
    spec = registry.spec("battery")
    law = ScalingLaw(spec, registry.rating("deka-6tagm-pack30"), registry.rating("odyssey-pc680"))
    assert law.time_factor != 1.0
    assert p.time_factor == pytest.approx(law.time_factor)
    assert p.step == pytest.approx(0.02 * law.time_factor)


def engine_rig(tmp_path: Path, driver: str, step: str) -> Path:
    path = tmp_path / "engine.toml"
    path.write_text(
        f'[rig]\nname = "demo"\nstep = "{step}"\n[stations.dyno]\ncomponent = "engine"\n'
        f'rating = "toyota-1p8l-90kw"\ndriver = "{driver}"\n'
    )
    return path


def test_a_driver_too_slow_for_the_step_is_refused_naming_its_rate(tmp_path: Path) -> None:
    slow = "ak+tcp://127.0.0.1:9?component=engine"  # spacing 10 ms x 7 frames
    need = driver_for_url(slow).min_step()
    assert need is not None and need > 0.01
    with pytest.raises(ConfigError, match=r"rig\.step") as err:
        plan(load_rig(engine_rig(tmp_path, slow, "10 ms")), "dyno")
    assert f"the highest rate it can keep is {1 / need:.4g} Hz" in str(err.value)
    assert plan(load_rig(engine_rig(tmp_path, slow, "100 ms")), "dyno").step == 0.1
    fast = slow + "&spacing=0"
    assert plan(load_rig(engine_rig(tmp_path, fast, "10 ms")), "dyno").driver_url == fast


def test_the_driver_takes_its_limits_from_the_station(tmp_path: Path) -> None:
    """A generic SCPI profile without vmax charges up to the rating's V limit, known at start."""
    url = "scpi+tcp://127.0.0.1:9?profile=generic&spacing=0"
    p = plan(load_rig(rig_with(tmp_path, f'driver = "{url}"\nrating = "odyssey-pc680"')), "cycler")
    assert p.driver.vmax == pytest.approx(14.7)  # type: ignore[attr-defined]


def test_a_driver_that_still_lacks_a_limit_refuses_at_start(tmp_path: Path) -> None:
    url = "scpi+tcp://127.0.0.1:9?profile=generic&spacing=0"
    station = f'driver = "{url}"\nrating = "odyssey-pc680"\nlimits = {{ V = ["-1 V", "0 V"] }}'
    with pytest.raises(ConfigError, match="charge voltage limit"):
        plan(load_rig(rig_with(tmp_path, station)), "cycler")
