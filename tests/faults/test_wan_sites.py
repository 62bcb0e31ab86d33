"""Two sites across a WAN that misbehaves: 25 +- 5 ms each way, lost segments, a 3 s cut, then a
link flapping every second; each site in its own network namespace (tests/faults/wan.py).

During the cut each site runs on: the lab's coordinator answers from its shadow model with its
station made safe, the office's sim host answers from its local model; each records the outage
with its start and end. When the link is back the routers link again by themselves, the run
goes on without a restart and the binding returns to the hardware bumplessly. Both recordings
merge into one timeline. Needs root and iproute2; skipped otherwise.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from tests.conftest import Spawner
from tests.faults.wan import Namespaces, Wan, cut, events, make_namespaces, restore, wan_rig

pytestmark = [pytest.mark.xdist_group("netns"), pytest.mark.alone, pytest.mark.slow]
WAN = ("--delay-ms", "25", "--jitter-ms", "5", "--loss", "0.5 %", "--seed", "11")


@pytest.fixture
def ns() -> Iterator[Namespaces]:
    yield from make_namespaces()


def _series(recording: str, topic: str) -> dict[int, tuple[float, str]]:
    out: dict[int, tuple[float, str]] = {}
    for m in iter_messages(recording, topics=[topic]):
        out[m.data["k"]] = (m.data["s"]["V"], m.data.get("src", ""))
    return out


def _gaps(recording: str, topics: list[str]) -> dict[str, int]:
    """Per topic, the messages missing between the first and last sequence number recorded."""
    seqs: dict[str, list[int]] = {t: [] for t in topics}
    for m in iter_messages(recording, topics=topics, decode=False):
        seqs[m.topic].append(m.sequence)
    return {t: (max(s) - min(s) + 1 - len(set(s))) if s else -1 for t, s in seqs.items()}


def _start(wan: Wan, *relay_faults: str) -> tuple[Any, Any, Any]:
    relay = wan.relay(*WAN, *relay_faults)
    lab = wan.site("lab")
    lab.wait_line(r"site lab ready", timeout=150, stream="stderr")
    office = wan.site("office", "--json")
    office.wait_line(r"site office ready", timeout=150, stream="stderr")
    lab.wait_line(r"rig \w+: simhost joined", timeout=60, stream="stderr")
    return relay, lab, office


def _finish(wan: Wan, lab: Any, office: Any) -> dict[str, Any]:
    assert office.wait(timeout=150) == 0, office.stderr_text()
    lab.signal(signal.SIGTERM)
    assert lab.wait(timeout=60) == 0, lab.stderr_text()
    for proc in (lab, office):
        assert "Traceback" not in proc.stderr_text(), proc.stderr_text()
    return json.loads(office.lines()[-1])


def _of(evs: list[dict[str, Any]], kind: str, source: str | None = None) -> list[dict[str, Any]]:
    return [e for e in evs if e["kind"] == kind and (source is None or e["source"] == source)]


def _steady_and_jump(out: dict[int, tuple[float, str]], k_on: int) -> tuple[float, float]:
    """The step change of V where the new run's rest step (`k_on`, the model) hands over to
    the hardware, and the largest step change over the 10 hardware steps after it. (The second
    before the switch was answered by the sim host's local model, which nobody publishes.)"""
    dv = {k: abs(out[k][0] - out[k - 1][0]) for k in out if k - 1 in out}
    assert out[k_on][1] == "model" and out[k_on + 1][1] == "hardware", (out[k_on], out[k_on + 1])
    return max(dv[k] for k in range(k_on + 2, k_on + 12)), dv[k_on + 1]


def _merged(spawn: Spawner, tmp: Path, files: list[str]) -> dict[str, int]:
    out = tmp / "merged.mcap"
    proc = spawn.hilmesh("log", "merge", *files, "-o", str(out))
    assert proc.wait(timeout=120) == 0, proc.stderr_text()
    counts: dict[str, int] = {}
    for m in iter_messages(str(out), topics=None):
        key = m.topic if "/event/" not in m.topic else f"{m.topic}:{m.data['kind']}"
        counts[key] = counts.get(key, 0) + 1
    return counts


@pytest.mark.timeout(300)
def test_a_three_second_cut_each_site_runs_on_and_they_rejoin(
    spawn: Spawner, ns: Namespaces, tmp_path: Path
) -> None:
    # 50 ms steps, shorter than the WAN's round trip (about 60 ms here): in the outage the sim
    # host waits as long as the answers took before it, so the mesh can be back.
    rig = wan_rig(tmp_path, "wan", duration=14.0, step="50 ms")
    n_steps = 280
    wan = Wan(spawn, ns, rig, tmp_path)
    relay, lab, office = _start(wan, "--hold")  # a silent cut: Zenoh's 1 s lease finds it
    time.sleep(2.0)  # steady on the hardware, across the WAN
    t_cut = cut(relay)
    lab.wait_line(r"site office lost", timeout=15, stream="stderr")
    office.wait_line(r"site lab lost", timeout=15, stream="stderr")
    time.sleep(max(0.0, t_cut + 3.0 - time.time()))
    t_back = restore(relay)
    start = len(lab.lines("stderr"))
    lab.wait_line(r"site office back", timeout=30, stream="stderr", start=start)
    rejoined = time.time() - t_back
    result = _finish(wan, lab, office)
    at_office, at_lab = wan.recording("office"), wan.recording("lab")
    ev_office, ev_lab = events(at_office), events(at_lab)
    k = Keys("wan")

    # Each site logged the outage, start and end, in its own recording.
    (lost_o,), (back_o,) = (
        _of(ev_office, kind, "site-office") for kind in ("site_lost", "site_back")
    )
    lost_l, (back_l,) = (
        _of(ev_lab, "site_lost", "site-lab")[0],
        _of(ev_lab, "site_back", "site-lab"),
    )
    for lost, back in ((lost_o, back_o), (lost_l, back_l)):
        assert t_cut < lost["from"] < t_back < back["to"], (t_cut, lost, back, t_back)
    (mesh_lost,), (mesh_back,) = _of(ev_office, "mesh_lost"), _of(ev_office, "mesh_back")
    assert t_cut < mesh_lost["wall"] < t_back < mesh_back["wall"]
    assert not any(g.get("open") for g in result["gaps"]) and result["outages"] == 1
    # The lab ran on its own: the run ended (the station made safe), then began again.
    (end,) = [e for e in _of(ev_lab, "run_end") if e["wall"] < t_back]
    assert t_cut < end["wall"]
    safe = [e for e in ev_lab if e["source"] == "cycler" and e.get("why") == "end of run"]
    assert any(t_cut < e["wall"] < t_back for e in safe), safe
    online = [e for e in _of(ev_lab, "online") if e["wall"] > t_back]
    assert online, "the binding back on the hardware after the link"
    # ... bumplessly.
    out = _series(at_lab, k.sim_out("battery"))
    k_on = online[0]["k"]
    steady, jump = _steady_and_jump(out, k_on)
    assert jump <= 1.5 * steady, (jump, steady)
    assert result["steps"] == n_steps and result["bindings"]["battery"]["hardware"] > 80
    # No message lost: every step's inputs at the office; every output the lab sent while the
    # link was up at the office too; the recorders dropped nothing.
    assert _gaps(at_office, [k.sim_in("battery")]) == {k.sim_in("battery"): 0}
    office_out = _series(at_office, k.sim_out("battery"))
    outs = iter_messages(at_lab, [k.sim_out("battery")])
    lab_times = {m.data["k"]: m.log_time / 1e9 for m in outs}
    linked = {n for n, t in lab_times.items() if not t_cut - 0.5 < t < back_l["to"] + 0.5}
    assert linked <= set(office_out), sorted(linked - set(office_out))
    for evs in (ev_office, ev_lab):
        assert all(e["dropped"] == 0 for e in _of(evs, "recorder_stats"))
    counts = _merged(spawn, tmp_path, [at_office, at_lab])
    assert counts[k.sim_in("battery")] == n_steps
    assert counts[f"{k.event('site-lab')}:site_back"] == 1
    assert counts[f"{k.event('site-office')}:site_back"] == 1
    print(
        f"\ncut {t_back - t_cut:.2f} s (relay); the lab saw the office lost "
        f"{lost_l['from'] - t_cut:.2f} s after the cut, back {back_l['to'] - t_back:.2f} s after "
        f"the link (the sites linked again {rejoined:.2f} s after); the sim host's outage "
        f"k={mesh_lost['k']}..{mesh_back['k']} ({mesh_back['gap_s']} s); on the hardware again "
        f"at k={k_on}: jump {jump:.4f} V against a steady step of {steady:.4f} V"
    )


@pytest.mark.timeout(300)
def test_a_link_flapping_every_second_is_survived_and_every_outage_logged(
    spawn: Spawner, ns: Namespaces, tmp_path: Path
) -> None:
    rig = wan_rig(tmp_path, "flap", duration=14.0, step="100 ms")
    wan = Wan(spawn, ns, rig, tmp_path)
    relay, lab, office = _start(wan)  # cuts drop the connections (each flap a reset)
    time.sleep(1.5)
    flaps = []
    for _ in range(5):  # down half a second, up half a second
        t0 = cut(relay)
        time.sleep(max(0.0, t0 + 0.5 - time.time()))
        t1 = restore(relay)
        flaps.append((t0, t1))
        time.sleep(max(0.0, t1 + 0.5 - time.time()))
    result = _finish(wan, lab, office)
    ev_office, ev_lab = events(wan.recording("office")), events(wan.recording("lab"))
    assert result["steps"] == 140, result
    for evs, here in ((ev_office, "site-office"), (ev_lab, "site-lab")):
        lost = [e for e in _of(evs, "site_lost", here) if e["wall"] < flaps[-1][1] + 2]
        back = _of(evs, "site_back", here)
        assert 1 <= len(lost) <= 5 and len(back) == len(lost), (here, lost, back)
        # each outage the site saw lies in one of the relay's cuts
        for e in back:
            assert any(t0 - 0.1 < e["from"] < t1 + 1.5 for t0, t1 in flaps), (e, flaps)
    mesh_lost, mesh_back = _of(ev_office, "mesh_lost"), _of(ev_office, "mesh_back")
    assert len(mesh_back) == len(mesh_lost) >= 1
    assert relay.alive() and "Traceback" not in relay.stderr_text()
    print(
        f"\nflapping 5 x 0.5 s: the office saw {len(_of(ev_office, 'site_back', 'site-office'))} "
        f"outages, the lab {len(_of(ev_lab, 'site_back', 'site-lab'))}, the sim host "
        f"{len(mesh_back)}; "
        f"{result['bindings']['battery']}"
    )
