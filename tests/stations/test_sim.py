"""sim:// driver: exact model semantics with realism off, statistics with it on, injected faults."""

from __future__ import annotations

import math
import random
import statistics
import threading
import time

import pytest

from hilmesh.components import registry
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.stations.drivers import DriverError, driver_for_url, schemes
from hilmesh.stations.drivers.sim import SimDriver

URL = "sim://battery?rating=odyssey-pc680"


def opened(url: str) -> SimDriver:
    drv = driver_for_url(url)
    assert isinstance(drv, SimDriver)
    drv.open()
    return drv


def test_registered_under_sim_scheme() -> None:
    assert "sim" in schemes()
    assert isinstance(driver_for_url(URL), SimDriver)


def test_matches_direct_model_stepping_exactly() -> None:
    """apply(t) advances with the previous setpoint held; measure() is a zero-length step."""
    drv = opened(URL + "&SOC=0.7")
    model = registry.model(registry.rating("odyssey-pc680"))
    state = model.initial(SOC=0.7)
    prev = {"I": 0.0}
    last_t = None
    rng = random.Random(5)
    t = 0.0
    for _ in range(300):
        t += rng.choice([0.001, 0.01, 0.1, 1.0])
        cur = {"I": rng.uniform(-100.0, 200.0)}
        drv.apply(cur, t)
        if last_t is not None:
            state, _ = model.step(state, prev, t - last_t)
        last_t, prev = t, cur
        _, outputs = model.step(state, cur, 0.0)
        got = drv.measure()
        assert got == {"V": outputs["V"], "I": cur["I"]}  # exact: same float operations
    assert drv.info()["state"] == {k: float(v) for k, v in model.observe(state).items()}


def test_measure_does_not_advance() -> None:
    drv = opened(URL)
    drv.apply({"I": 50.0}, 0.0)
    drv.apply({"I": 50.0}, 10.0)
    before = drv.info()["state"]
    first = drv.measure()
    for _ in range(5):
        assert drv.measure() == first
    assert drv.info()["state"] == before
    drv.apply({"I": 50.0}, 10.0)  # same t again: dt = 0, nothing advances either
    assert drv.info()["state"] == before


def test_time_going_back_does_not_advance_or_rewind() -> None:
    drv = opened(URL)
    drv.apply({"I": 100.0}, 5.0)
    drv.apply({"I": 100.0}, 6.0)
    soc = drv.info()["state"]["SOC"]
    drv.apply({"I": 100.0}, 1.0)
    assert drv.info()["state"]["SOC"] == soc
    assert drv.info()["t"] == 6.0


def test_initial_condition_from_query() -> None:
    assert opened(URL + "&SOC=0.25").info()["state"]["SOC"] == 0.25
    with pytest.raises(ConfigError, match="SOCC"):
        driver_for_url(URL + "&SOCC=0.25")


def test_noise_statistics() -> None:
    std = 0.01
    drv = opened(URL + f"&noise_V={std}&seed=3")
    clean = opened(URL).measure()["V"]
    values = [drv.measure()["V"] for _ in range(4000)]
    mean = statistics.fmean(values)
    sd = statistics.stdev(values)
    # 4000 samples: the sample std is within ~3.4 % (3 sigma) and the mean within 3 sigma/sqrt(n).
    assert abs(sd / std - 1) < 0.05, sd
    assert abs(mean - clean) < 3 * std / math.sqrt(len(values)), (mean, clean)
    assert drv.measure()["I"] == 0.0  # noise only where asked


def test_noise_repeats_with_seed() -> None:
    a = opened(URL + "&noise_V=0.05&noise_I=0.1&seed=11")
    b = opened(URL + "&noise_V=0.05&noise_I=0.1&seed=11")
    c = opened(URL + "&noise_V=0.05&noise_I=0.1&seed=12")
    sa = [a.measure() for _ in range(20)]
    assert sa == [b.measure() for _ in range(20)]
    assert sa != [c.measure() for _ in range(20)]
    a.open()  # re-opening restarts the generator
    assert [a.measure() for _ in range(20)] == sa


def test_quantisation_on_adc_grid() -> None:
    q = 0.005
    drv = opened(URL + f"&quant_V={q}&noise_V=0.02&quant_I=0.5")
    drv.apply({"I": 12.3}, 0.0)
    for _ in range(200):
        m = drv.measure()
        assert abs(m["V"] / q - round(m["V"] / q)) < 1e-6
        assert m["I"] == 12.5


def test_first_order_command_response_is_exact() -> None:
    tau = 0.05
    drv = opened(URL + f"&tau_cmd={tau}")
    ref = opened(URL)
    drv.apply({"I": 100.0}, 0.0)
    assert drv.measure()["I"] == 0.0  # the instrument has not moved yet
    soc0 = drv.info()["state"]["SOC"]
    for t in (0.01, 0.05, 0.2):
        drv.apply({"I": 100.0}, t)
        assert drv.measure()["I"] == pytest.approx(100.0 * (1 - math.exp(-t / tau)), rel=1e-12)
    # Charge delivered is the integral of the lag: 100 * (t - tau * (1 - exp(-t/tau))).
    charge = 100.0 * (0.2 - tau * (1 - math.exp(-0.2 / tau)))
    q = registry.rating("odyssey-pc680").values["Q"]
    assert soc0 - drv.info()["state"]["SOC"] == pytest.approx(charge / q, rel=1e-9)
    ref.apply({"I": 100.0}, 0.0)
    ref.apply({"I": 100.0}, 0.2)
    assert drv.info()["state"]["SOC"] > ref.info()["state"]["SOC"]  # the lag delivered less


def test_safe_zeroes_setpoints_and_marker(tmp_path) -> None:
    marker = tmp_path / "marker"
    drv = opened(URL + f"&marker={marker}")
    drv.apply({"I": 80.0}, 0.0)
    assert drv.measure()["I"] == 80.0
    drv.safe()
    assert drv.measure()["I"] == 0.0
    drv.close()
    assert [line.split()[0] for line in marker.read_text().splitlines()] == [
        "apply",
        "safe",
        "safe",
        "close",
    ]
    assert "I=80.0" in marker.read_text().splitlines()[0]


def test_fail_after_raises_on_nth_apply() -> None:
    drv = opened(URL + "&fail_after=3")
    drv.apply({"I": 1.0}, 0.0)
    drv.apply({"I": 1.0}, 0.1)
    with pytest.raises(DriverError, match="apply #3"):
        drv.apply({"I": 1.0}, 0.2)
    drv.apply({"I": 1.0}, 0.3)  # only the N-th


def test_fail_measure_after() -> None:
    drv = opened(URL + "&fail_measure_after=2")
    drv.measure()
    with pytest.raises(DriverError, match="measure #2"):
        drv.measure()


def test_freeze_blocks_until_close() -> None:
    drv = opened(URL + "&freeze_after=1")
    done = threading.Event()

    def worker() -> None:
        drv.apply({"I": 1.0}, 0.0)
        done.set()

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    assert not done.wait(0.2)  # blocked
    drv.close()
    assert done.wait(5.0)
    th.join(5.0)


def test_freeze_for_a_time() -> None:
    drv = opened(URL + "&freeze_after=2&freeze_s=0.15")
    drv.apply({"I": 1.0}, 0.0)
    t0 = time.monotonic()
    drv.apply({"I": 1.0}, 0.1)
    assert time.monotonic() - t0 >= 0.14


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("sim://battery", "rating"),
        ("sim://?rating=odyssey-pc680", "no component"),
        ("sim://battery?rating=no-such-cell", "no-such-cell"),
        ("sim://motor?rating=odyssey-pc680", "expected a 'motor'"),
        ("sim://warpcore?rating=odyssey-pc680", "unknown component kind"),
        (URL + "&noise_X=0.1", "unknown signal 'X'"),
        (URL + "&noise_V=-1", "negative"),
        (URL + "&tau_cmd=abc", "must be a number"),
        (URL + "&tau_cmd=nan", "finite"),
        (URL + "&fail_after=1.5", "whole number"),
    ],
)
def test_bad_urls_fail_clearly(url: str, match: str) -> None:
    with pytest.raises(HilmeshError, match=match):
        driver_for_url(url)


def test_apply_before_open_is_a_driver_error() -> None:
    with pytest.raises(DriverError):
        driver_for_url(URL).apply({"I": 1.0}, 0.0)


def test_info_reports_rating_and_realism() -> None:
    info = driver_for_url(URL + "&noise_V=0.01&quant_V=0.001&tau_cmd=0.005&seed=1").info()
    assert info["rating"] == "odyssey-pc680"
    assert info["noise"] == {"V": 0.01}
    assert info["quant"] == {"V": 0.001}
    assert info["tau_cmd"] == 0.005
    assert info["seed"] == 1
