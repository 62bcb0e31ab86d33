"""A station killed (SIGKILL) at a step where the pack current steps, in a running rig.

Lockstep, so the run is the same every time: the simulated cycler freezes in the command of a
step at a whole second of the cycle (the cycle's acceleration, and with it the pack current,
steps there), the test kills the station while that step is in flight, and the binding falls
back to the model at exactly that step. The recording read back must show the vehicle's
output following the model's step response there, its error against the model no larger than
what it was between hardware and model before (1.5x), not the whole response held back.
"""

from __future__ import annotations

import signal

import pytest

from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from tests.conftest import wait_until
from tests.coordinator.rigs import battery_rig

K_FREEZE = 300  # step 0 is the rest step of the on-line sequence; step k is apply k + 1


def _series(log, topic: str) -> dict[int, tuple[float, str]]:  # type: ignore[no-untyped-def]
    """Step -> (the one signal, its source); a step recorded twice fails."""
    out: dict[int, tuple[float, str]] = {}
    for m in iter_messages(log, topics=[topic]):
        k, s = m.data["k"], m.data["s"]
        assert k not in out, f"step {k} twice on {topic}"
        out[k] = (next(iter(s.values())), m.data.get("src", ""))
    return out


@pytest.mark.timeout(120)
def test_station_killed_on_a_current_step_falls_back_with_the_steps_response(
    spawn, router, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "driver.log"
    rig = battery_rig(
        tmp_path,
        router,
        sync="lockstep",
        start=60.0,  # US06 accelerating: the current steps at each whole second
        vehicle="ev1",
        miss_limit=1000,  # the frozen step is not stale before the kill: the kill trips it
        driver_extra=f"&gain_V=1.001&freeze_after={K_FREEZE + 1}&marker={marker}",
    )
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig))
    coord = spawn.hilmesh("coordinator", "--rig", str(rig))
    recorder = spawn.hilmesh("record", "--rig", str(rig), "-o", str(tmp_path / "rec"))
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    recorder.wait_line("writing", timeout=30)
    host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", str(K_FREEZE + 400))
    wait_until(lambda: marker.exists() and "freeze" in marker.read_text(), 60, message="the freeze")
    station.signal(signal.SIGKILL)
    assert host.wait(timeout=60) == 0, host.stderr_text()
    recorder.terminate()
    assert recorder.wait(30) == 0, recorder.stderr_text()
    (log,) = (tmp_path / "rec").glob("*.mcap")
    keys = Keys("t")
    out = _series(log, keys.sim_out("battery"))
    model = _series(log, keys.sim_model("battery"))
    current = _series(log, keys.sim_in("battery"))
    events = [m.data for m in iter_messages(log) if "/event/" in m.topic]
    k0 = min(out)  # the run's first step: its start over the step
    assert sorted(out) == list(range(k0, k0 + K_FREEZE + 400)), "every step answered"
    k_s = next(k for k in sorted(out) if k > k0 + 1 and out[k][1] == "model")
    assert all(out[k][1] == "hardware" for k in range(k0 + 1, k_s))
    assert k_s == k0 + K_FREEZE, "the fall-back at the frozen step"
    aligned = next(e for e in events if e.get("kind") == "shadow_aligned")
    assert aligned["old"]["SOC"] == pytest.approx(0.5, abs=1e-4), aligned
    assert aligned["rest"]["V"] > 300.0, aligned
    assert aligned["units"] == {"SOC": "1", "V_c": "V"} and "rest" in aligned["why"]
    fault = next(e for e in events if e.get("kind") == "fault")
    assert "liveliness" in fault["reason"], fault
    d_i = current[k_s][0] - current[k_s - 1][0]
    d_model = model[k_s][0] - model[k_s - 1][0]
    err = {k: out[k][0] - model[k][0] for k in out}
    steady = max(abs(err[k]) for k in range(k_s - 100, k_s))
    at = max(abs(err[k]) for k in range(k_s, k_s + 100))
    print(
        f"\nkilled at step {k_s}: current {current[k_s - 1][0]:.2f} -> {current[k_s][0]:.2f} A, "
        f"model moved {d_model:+.3f} V; error against the model {at:.4f} V at and after the "
        f"switch, {steady:.4f} V before"
    )
    assert abs(d_model) > 20 * steady, "the switch falls on a current step"
    assert abs(d_i) > 1.0
    assert at <= 1.5 * steady, (at, steady)
