"""Bumpless transfer in separate processes (router, station, coordinator, sim host).

The station's voltage reads 5 % high (a calibration error of the simulated instrument), so the
hardware and the model differ by about 18 V on a 370 V pack. At a switch in either direction no
output step may exceed 1.5x the largest step of the second before; with T_b = 0 the same run shows
the jump, so the test can fail.
"""

from __future__ import annotations

import pytest

from hilmesh.mesh.codec import decode, decode_obj, encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, client_session, wait_until
from tests.coordinator.rigs import battery_rig, start_pair

STEP = 0.01


def _ctl(session, rig: str, **req: object) -> dict:  # type: ignore[no-untyped-def]
    """Ask the coordinator directly (what `hilmesh ctl` does), so the switch lands on time."""
    for reply in session.get(Keys(rig).ctl(), payload=encode_obj(req), timeout=5.0):
        answer = decode_obj(reply.ok.payload.to_bytes())
        assert answer.get("ok"), answer
        return answer
    raise AssertionError(f"no answer to {req}")


def _event_k(events: Inbox, kind: str, **match: str) -> int | None:
    for _, payload, _ in list(events.samples):
        ev = decode_obj(payload)
        if ev.get("kind") == kind and all(ev.get(k) == v for k, v in match.items()):
            return ev.get("k")
    return None


def _jump_ratio(outs: Inbox, source: str) -> tuple[float, float]:
    """(the output's change across the transfer, the largest change in the second before).

    The transfer is the step where the output first comes from `source`; the change across it is
    the one the mixer must keep small."""
    msgs = sorted((decode(p) for _, p, _ in list(outs.samples)), key=lambda m: m.k)
    v = {m.k: m.signals["V"] for m in msgs}
    prev = {m.k: m.source for m in msgs}
    k_join = next(m.k for m in msgs if m.source == source and prev.get(m.k - 1, source) != source)
    window = round(1.0 / STEP)
    before = max(abs(v[k] - v[k - 1]) for k in range(k_join - window, k_join) if k - 1 in v)
    return abs(v[k_join] - v[k_join - 1]), before


def _run(spawn, router, tmp_path, t_b: float) -> dict[str, tuple[float, float]]:  # type: ignore[no-untyped-def]
    # US06 from 26 s: a cruise near 17 m/s, where the cycle's own step changes are small.
    rig = battery_rig(
        tmp_path,
        router,
        sync="realtime",
        start=26.0,
        duration=8.0,
        vehicle="ev1",
        hardware="deka-6tagm",
        driver_extra="&gain_V=1.05",
        t_b=t_b,
        online=False,
        name=f"tb{int(t_b * 10)}",
    )
    keys = Keys(rig.stem)
    result: dict[str, tuple[float, float]] = {}
    with client_session(router) as s:
        outs, events = Inbox(), Inbox()
        s.declare_subscriber(keys.sim_out("battery"), outs)
        s.declare_subscriber(keys.event("coordinator"), events)
        start_pair(spawn, rig)
        host = spawn.hilmesh("simhost", "--rig", str(rig))
        # Model -> hardware at about t = 27 s. A direct switch, not the on-line sequence: its rest
        # alignment would absorb the calibration error.
        wait_until(lambda: len(outs.samples) > 100, 30, message="1 s of the run")
        _ctl(s, rig.stem, op="switch", binding="battery", to="hardware", rest=False)
        n = len(outs.samples)
        wait_until(lambda: len(outs.samples) > n + 50, 10, message="steps after the switch")
        result["to hardware"] = _jump_ratio(outs, "hardware")
        # Hardware -> model 1.5 s later.
        n = len(outs.samples)
        wait_until(lambda: len(outs.samples) > n + 100, 20, message="1.5 s on hardware")
        _ctl(s, rig.stem, op="switch", binding="battery", to="model")
        n = len(outs.samples)
        wait_until(lambda: len(outs.samples) > n + 50, 10, message="steps after the switch")
        assert _event_k(events, "transfer", to="model") is not None
        result["to model"] = _jump_ratio(outs, "model")
        host.terminate()
        host.wait(10)
    return result


@pytest.mark.alone  # the steps of a real-time rig around a switch, against the second before
@pytest.mark.timeout(120)
def test_transfers_are_bumpless_and_the_hard_switch_is_not(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    mixed = _run(spawn, router, tmp_path, t_b=2.0)
    hard = _run(spawn, router, tmp_path, t_b=0.0)
    for direction in ("to hardware", "to model"):
        at, before = mixed[direction]
        h_at, h_before = hard[direction]
        print(
            f"\n{direction}: T_b 2 s: step across the switch {at:.3f} V, largest in the second "
            f"before {before:.3f} V (x{at / before:.2f}); T_b 0: {h_at:.3f} V vs "
            f"{h_before:.3f} V (x{h_at / h_before:.2f})"
        )
        assert at <= 1.5 * before
        assert h_at > 1.5 * h_before
