"""The HIL step path, end to end through `hilmesh up`, against raw Zenoh ping-pong of the same run.

Prints, each with its baseline and the ratio:
- raw Zenoh round trips between two processes, peer to peer and through a `hilmesh router`
  (client mode), back to back and paced;
- lockstep, one battery station, the coordinator composed into the sim host (peer mode):
  steps per second against the raw peer round-trip rate;
- the same with the rig distributed (every node its own process, client mode);
- real time at `--rate` (default 1 kHz) for `--seconds`, composed: deadline misses against the
  raw paced peer ping-pong's share of round trips over 1 ms;
- real time at `--scpi-rate` (default 500 Hz) through SCPI on a pty (pyserial, simulated
  instrument), composed;
- three bindings at once (engine dyno, motor dyno, cycler; series vehicle), lockstep: step time
  against the one-binding step time of the same run;
- the distributed layout (client mode) in real time at 100 Hz;
- where the microseconds of one step go (encode, put, binding, station core and driver,
  decode, thread hand-off; the rest is the network and the wake-ups).
Every run must be answered by the hardware: a run whose sim host fell back is reported failed.

Real-time runs use the rig's `[realtime]` (SCHED_FIFO 50, memory locked; `--no-rt` for normal
priority), and print the machine's floor under the same settings first (`hilmesh rt check`: the
wake-up latency at the rate and a raw paced Zenoh round trip between two processes). `--hog`
puts a CPU hog at normal priority on every core for the whole run, to see what real time holds
on a busy machine; the real-time runs are then repeated pinned (each process on its own core).

    python -m bench.loop [--steps 5000] [--seconds 60] [--rate 1000] [--scpi-rate 500] [--quick]
                         [--no-rt] [--hog]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.baseline import format_result, zenoh_pingpong
from hilmesh.realtime import steptrace
from hilmesh.realtime.floor import cpu_times, steal_between

HEAD = """\
[rig]
name = "{name}"
step = "{step} s"
sync = "{sync}"
cycle = "{cycle}"
vehicle = "{vehicle}"
{duration}
[mesh]
connect = ["tcp/127.0.0.1:7447"]
mode = "{mode}"

[record]
enabled = {record}
"""

BATTERY = """
[stations.cycler]
component = "battery"
driver = "{driver}"
rating = "{hardware}"
miss_limit = {miss_limit}
{simulator}
[bindings.battery]
component = "battery"
prototype = "{prototype}"
station = "cycler"
initial = {{ SOC = 0.6 }}
"""

DYNOS = """
[stations.dyno]
component = "engine"
driver = "sim://engine?rating=ford-4p0l-120kw"
miss_limit = {miss_limit}

[bindings.engine]
component = "engine"
prototype = "toyota-1p8l-90kw"
station = "dyno"

[stations.motordyno]
component = "motor"
driver = "sim://motor?rating=induction-35kw"
miss_limit = {miss_limit}

[bindings.motor]
component = "motor"
prototype = "prius-pm-30kw"
station = "motordyno"
"""

SIM = "sim://battery?rating={hardware}&SOC=0.6"
SCPI = "scpi+serial://{{pty}}?profile=generic&spacing=0&vmin=6&vmax=15"
SCPI_SIM = 'simulator = ["--model", "battery", "--rating", "{hardware}", "--pty", "--soc", "0.6"]\n'
MISS_S = 0.1
"""Staleness bound of every station (miss_limit x step): a busy 2-core machine stalls a process
for tens of ms now and then, which is a deadline miss, not a lost station."""


def rig_text(
    name: str,
    sync: str,
    step: float,
    seconds: float | None = None,
    mode: str = "peer",
    composed: bool = True,
    scpi: bool = False,
    three: bool = False,
    record: bool = False,
    rt: str = "",
) -> str:
    text = HEAD.format(
        name=name,
        step=step,
        sync=sync,
        cycle="udds" if three else "us06",
        vehicle="series" if three else "ev1",
        duration=f'duration = "{seconds} s"\n' if seconds else "",
        mode=mode,
        record="true" if record else "false",
    )
    # The series vehicle's motor bus is 350 V: its battery is the NiMH pack, not the lead-acid one.
    hardware = "nimh-6ah-120" if three else "deka-6tagm"
    prototype = "nimh-12p5ah-120" if three else "deka-6tagm-pack30"
    miss_limit = max(5, round(MISS_S / step))
    text += BATTERY.format(
        driver=(SCPI if scpi else SIM).format(hardware=hardware),
        simulator=SCPI_SIM.format(hardware=hardware) if scpi else "",
        hardware=hardware,
        prototype=prototype,
        miss_limit=miss_limit,
    )
    if three:
        text += DYNOS.format(miss_limit=miss_limit)
    if composed:
        host = '["simhost", "coordinator"' + (', "recorder"]' if record else "]")
        text += f"\n[processes]\nhost = {host}\n"
    if rt:
        text += f"\n[realtime]\n{rt}\n"
    return text


RT_ON = "enabled = true"
PINNED = "enabled = true\n[realtime.cpus]\nhost = [1]\nstation-cycler = [0]"


def floor(rate: float, seconds: float, rt: bool) -> dict[str, Any]:
    """`hilmesh rt check` at `rate`: the machine's floor under the same real-time settings."""
    args = [sys.executable, "-m", "hilmesh", "rt", "check", "--rate", f"{rate:g}"]
    args += ["--seconds", f"{seconds:g}", "--json", "--rt" if rt else "--no-rt"]
    before = cpu_times()
    proc = subprocess.run(args, capture_output=True, text=True, timeout=seconds * 3 + 60)
    steal = steal_between(before, cpu_times())
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if not lines:
        raise SystemExit(f"bench.loop: rt check failed: {proc.stderr.strip()[-400:]}")
    report: dict[str, Any] = json.loads(lines[-1])
    report["steal"] = steal
    for f in report["floors"]:
        over = f["over_budget"] or 0.0
        print(
            f"floor at {rate:g} Hz ({'SCHED_FIFO' if rt else 'normal priority'}): {f['what']}: "
            f"p50 {f['p50_us']} us p99 {f['p99_us']} us p99.9 {f['p999_us']} us max "
            f"{f['max_us']} us, {100 * over:.3f} % over the {report['budget_us']:g} us budget"
            + steal_note(steal)
        )
    return report


def steal_note(steal: float | None) -> str:
    """`  [steal x %]`, the hypervisor's share of the CPU while a figure was measured."""
    return f"  [steal {100 * steal:.1f} %]" if steal is not None else ""


def _stolen(run: Any) -> dict[str, Any]:
    """`run()`'s result dict with the steal of its minutes."""
    before = cpu_times()
    result: dict[str, Any] = run()
    result["steal"] = steal_between(before, cpu_times())
    return result


def raw_late_share(report: dict[str, Any]) -> float:
    """The raw paced Zenoh round trip's share over budget, from a `floor` report."""
    for f in report["floors"]:
        if "Zenoh" in f["what"]:
            return float(f["over_budget"] or 0.0)
    return 0.0


class Hogs:
    """A busy loop at normal priority on every core, for as long as the bench runs."""

    def __init__(self, n: int) -> None:
        hog = "import os, signal, ctypes; ctypes.CDLL(None).prctl(1, signal.SIGKILL)\nwhile 1: pass"
        self.procs = [subprocess.Popen([sys.executable, "-c", hog]) for _ in range(n)]

    def close(self) -> None:
        for p in self.procs:
            p.kill()
            p.wait()


def up(
    work: Path, name: str, text: str, steps: int | None = None, trace: bool = False
) -> dict[str, Any]:
    """`hilmesh up` of one rig on its own router; the run's JSON summary. `trace`: every
    process marks each step's points (`hilmesh.realtime.steptrace`), read back as
    `result["trace"]`."""
    rig = work / f"{name}.toml"
    rig.write_text(text)
    args = [sys.executable, "-m", "hilmesh", "up", str(rig), "--router", "tcp/127.0.0.1:0"]
    args += ["--out", str(work / name), "--json"]
    if steps:
        args += ["--steps", str(steps)]
    env = dict(os.environ)
    env.pop(steptrace.ENV, None)
    if trace:
        env[steptrace.ENV] = str(work / f"{name}-trace")
    before = cpu_times()
    proc = subprocess.run(args, capture_output=True, text=True, timeout=900, env=env)
    steal = steal_between(before, cpu_times())
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = "\n".join(proc.stderr.splitlines()[-8:])
        raise SystemExit(f"bench.loop: {name}: hilmesh up exited {proc.returncode}\n{tail}")
    result: dict[str, Any] = json.loads(lines[-1])
    result["steal"] = steal
    result["hardware_only"] = not result.get("fell_back") and all(
        c.get("local", 0) == 0 and c.get("model", 0) <= 1
        for c in result.get("bindings", {}).values()
    )
    if trace:
        points = steptrace.load(work / f"{name}-trace")
        result["trace"] = steptrace.segments(points, TRACE_PATH)
    return result


TRACE_PATH = steptrace.step_path("battery", "cycler")

TRACE_NAMES = (
    "sim host: vehicle step and local model",
    "coordinator: binding, shadow step, encode",
    "command: put, network, station wake-up",
    "station: decode, k/t checks, limits",
    "station: driver exchange, encode",
    "measurement: put, network, sim host polls",
    "coordinator: decode, binding, publish",
    "sim host: takes the output",
    "the whole step (start to answered)",
)


def print_trace(title: str, result: dict[str, Any]) -> None:
    print(f"{title}, traced in every process (us; p50 / p90 / p99):")
    for name, (_, q) in zip(TRACE_NAMES, result["trace"], strict=True):
        print(f"  {name:<44} {q['p50']:6.0f} {q['p90']:6.0f} {q['p99']:6.0f}")


def verdict(result: dict[str, Any]) -> str:
    """The run's steal (the hypervisor's share of the CPU meanwhile: a run with much of it says
    more of the neighbours than of the rig), and FAILED if the model answered any of it."""
    text = steal_note(result.get("steal"))
    failed = "" if result["hardware_only"] else "  FAILED: the model answered part of the run"
    return text + failed


def step_breakdown(n: int = 20000) -> dict[str, float]:
    """Microseconds of the in-process pieces of one step, measured on the real code."""
    import queue
    import threading

    from hilmesh.components import registry
    from hilmesh.coordinator.binding import Binding, Hardware
    from hilmesh.mesh.codec import Message, decode, encode
    from hilmesh.mesh.vocab import Source
    from hilmesh.rig import BindingConfig
    from hilmesh.similitude.law import ScalingLaw
    from hilmesh.stations.drivers import driver_for_url

    spec = registry.spec("battery")
    proto, hw = registry.rating("deka-6tagm-pack30"), registry.rating("deka-6tagm")
    cfg = BindingConfig("battery", "battery", proto.name, "cycler", {"SOC": 0.6})
    b = Binding(cfg, spec, proto, registry.model(proto), 0.01)
    b.attach(Hardware("cycler", hw, {"I": (-500.0, 500.0)}), ScalingLaw(spec, proto, hw))
    b.switch(Source.HARDWARE, 0.0)
    msg = Message(123456, 1234.56, {"I": 12.5}, "simhost")
    payload = encode(msg)
    driver = driver_for_url(SIM.format(hardware="deka-6tagm"))
    driver.open()

    def per(fn: Any) -> float:
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        return (time.perf_counter() - t0) / n * 1e6

    out: dict[str, float] = {}
    out["encode"] = per(lambda i: encode(msg))
    out["decode"] = per(lambda i: decode(payload))

    def binding_step(i: int) -> None:
        r = b.on_input(i, i * 0.01, {"I": 10.0}, 0.0)
        b.on_measurement(i, {"V": 12.4, "I": r.command["I"] if r.command else 0.0})

    out["binding (input + measurement)"] = per(binding_step)
    out["driver (sim://, apply + measure)"] = per(
        lambda i: (driver.apply({"I": 1.0}, i * 0.01), driver.measure())
    )
    from hilmesh.mesh.events import EventStream
    from hilmesh.stations.daemon.core import StationCore
    from hilmesh.stations.daemon.limits import Envelope

    core = StationCore(
        "cycler",
        "battery",
        hw,
        spec.inputs,
        spec.outputs,
        driver,
        Envelope({"I": (-500.0, 500.0)}),
        2.0,
        lambda b: None,
        EventStream("cycler"),  # never started: events queue, nothing is put
        step=0.01,
    )
    core.arm()
    commands = [encode(Message(i, i * 0.01, {"I": 1.0}, "coordinator")) for i in range(n)]
    out["station core (decode, checks, driver, encode)"] = per(lambda i: core.on_cmd(commands[i]))
    import zenoh

    from hilmesh.mesh.config import session_config

    with zenoh.open(session_config("peer", timestamping=True)) as session:
        pub = session.declare_publisher("bench/put")
        out["put (local cost, no subscriber)"] = per(lambda i: pub.put(payload))
    q: queue.SimpleQueue[Any] = queue.SimpleQueue()
    back: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def echo() -> None:
        while (item := q.get()) is not None:
            back.put(item)

    t = threading.Thread(target=echo, daemon=True)
    t.start()

    def hand_off(i: int) -> None:
        q.put(i)
        back.get()

    out["thread hand-off, there and back (not on the path)"] = per(hand_off)
    q.put(None)
    driver.close()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.loop", description=__doc__)
    p.add_argument("--steps", type=int, default=5000, help="lockstep steps (default 5000)")
    p.add_argument("--seconds", type=float, default=60.0, help="real-time runs (default 60 s)")
    p.add_argument("--rate", type=float, default=1000.0, help="real-time rate (default 1 kHz)")
    p.add_argument("--scpi-rate", type=float, default=500.0, help="SCPI real-time rate")
    p.add_argument("--quick", action="store_true", help="10 s real-time runs, 2000 steps")
    p.add_argument("--no-rt", dest="rt", action="store_false", help="real time off")
    p.add_argument("--hog", action="store_true", help="a CPU hog on every core meanwhile")
    args = p.parse_args(argv)
    if args.quick:
        args.seconds, args.steps = 10.0, 2000
    hogs = Hogs(os.cpu_count() or 1) if args.hog else None
    try:
        return run(args)
    finally:
        if hogs is not None:
            hogs.close()


def run(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-loop-"))
    report: dict[str, Any] = {"rt": args.rt, "hog": args.hog}
    print(f"load {os.getloadavg()[0]:.1f}, {'with' if args.hog else 'no'} CPU hogs")
    rt_table = RT_ON if args.rt else ""
    fl = floor(args.rate, min(args.seconds, 10.0), args.rt)
    fl_scpi = floor(args.scpi_rate, min(args.seconds, 10.0), args.rt)
    report.update(floor=fl, floor_scpi=fl_scpi)

    peer = _stolen(lambda: zenoh_pingpong(3000, via_router=False))
    peer_paced = _stolen(
        lambda: zenoh_pingpong(
            round(args.rate * min(args.seconds, 20)), via_router=False, rate_hz=args.rate
        )
    )
    client = _stolen(lambda: zenoh_pingpong(3000, via_router=True))
    for r in (peer, peer_paced, client):
        print(
            format_result(r)
            + f"  ({r['per_s']:.0f}/s, {100 * r['over_1ms']:.2f} % over 1 ms)"
            + steal_note(r["steal"])
        )
    report.update(peer=peer, peer_paced=peer_paced, client=client)

    one = up(work, "lock1", rig_text("lock1", "lockstep", 0.01), args.steps)
    ratio = one["steps_per_s"] / peer["per_s"]
    print(
        f"lockstep, composed, 1 binding: {one['steps_per_s']:.0f} steps/s, step p50 "
        f"{one['rt_p50_us']:.0f} us p99 {one['rt_p99_us']:.0f} us; x{ratio:.2f} the raw peer "
        f"round-trip rate ({peer['per_s']:.0f}/s){verdict(one)}"
    )
    rec = up(work, "lock1r", rig_text("lock1r", "lockstep", 0.01, record=True), args.steps)
    print(
        f"lockstep, composed with the recorder: {rec['steps_per_s']:.0f} steps/s "
        f"(x{rec['steps_per_s'] / one['steps_per_s']:.2f} without){verdict(rec)}"
    )
    dist = up(
        work,
        "lockd",
        rig_text("lockd", "lockstep", 0.01, mode="client", composed=False),
        args.steps,
    )
    print(
        f"lockstep, distributed (client mode, every node a process): {dist['steps_per_s']:.0f} "
        f"steps/s, step p50 {dist['rt_p50_us']:.0f} us (raw client round trip p50 "
        f"{client['p50_us']:.0f} us){verdict(dist)}"
    )
    three = up(work, "lock3", rig_text("lock3", "lockstep", 0.01, three=True), args.steps)
    one_s = 1e6 / one["steps_per_s"]
    three_s = 1e6 / three["steps_per_s"]
    print(
        "lockstep, 3 bindings (cycler, engine and motor dynos; series vehicle), each station its "
        f"own process: {three['steps_per_s']:.0f} steps/s, {three_s:.0f} us a step = "
        f"x{three_s / one_s:.2f} the one-binding step ({one_s:.0f} us){verdict(three)}"
    )
    lab = '\nlab = ["station:cycler", "station:dyno", "station:motordyno"]\n'
    three1 = up(work, "lock3l", rig_text("lock3l", "lockstep", 0.01, three=True) + lab, args.steps)
    three1_s = 1e6 / three1["steps_per_s"]
    print(
        f"lockstep, 3 bindings, the three stations in one process: {three1['steps_per_s']:.0f} "
        f"steps/s, {three1_s:.0f} us a step = x{three1_s / one_s:.2f} the one-binding step"
        f"{verdict(three1)}"
    )
    report["three_one_station_process"] = three1
    report.update(lockstep=one, lockstep_recorded=rec, lockstep_distributed=dist, three=three)

    raw = raw_late_share(fl)
    allowed = max(0.001, raw)
    for name, table in (("rt", rt_table), ("rtpin", PINNED if args.rt else "")):
        if name == "rtpin" and not args.rt:
            continue
        rt = up(work, name, rig_text(name, "realtime", 1.0 / args.rate, args.seconds, rt=table))
        share = rt["late"] / max(1, rt["steps"])
        print(
            f"real time {args.rate:g} Hz for {args.seconds:g} s, composed, sim://"
            f"{', pinned' if name == 'rtpin' else ''}: {rt['steps']} steps, {rt['late']} late "
            f"({100 * share:.3f} %; allowed {100 * allowed:.3f} %: the raw paced round trip "
            f"had {100 * raw:.3f} % over budget), worst {rt['late_max_ms']} ms late, TET p50 "
            f"{rt['tet_p50_us']} us p99 {rt['tet_p99_us']} us; x{share / max(raw, 1e-9):.2f} "
            f"the raw share{verdict(rt)}"
        )
        report["realtime" if name == "rt" else "realtime_pinned"] = rt
    raw_scpi = raw_late_share(fl_scpi)
    scpi = up(
        work,
        "rtscpi",
        rig_text("rtscpi", "realtime", 1.0 / args.scpi_rate, args.seconds, scpi=True, rt=rt_table),
    )
    share = scpi["late"] / max(1, scpi["steps"])
    print(
        f"real time {args.scpi_rate:g} Hz for {args.seconds:g} s through SCPI on a pty: "
        f"{scpi['steps']} steps, {scpi['late']} late ({100 * share:.3f} %; the raw paced Zenoh "
        f"round trip at that rate: {100 * raw_scpi:.3f} %), TET p50 {scpi['tet_p50_us']} us "
        f"p99 {scpi['tet_p99_us']} us{verdict(scpi)}"
    )
    one5 = up(
        work, "rt1", rig_text("rt1", "realtime", 1.0 / args.scpi_rate, args.seconds, rt=rt_table)
    )
    three5 = up(
        work,
        "rt3",
        rig_text("rt3", "realtime", 1.0 / args.scpi_rate, args.seconds, three=True, rt=rt_table),
    )
    print(
        f"real time {args.scpi_rate:g} Hz, 3 bindings: TET p50 {three5['tet_p50_us']} us, "
        f"{three5['late']} late = x{three5['tet_p50_us'] / one5['tet_p50_us']:.2f} the "
        f"one-binding step's TET p50 ({one5['tet_p50_us']} us, {one5['late']} late)"
        f"{verdict(three5)}"
    )
    report.update(realtime_one_500=one5, realtime_three_500=three5)
    dist_rt = up(
        work,
        "rtd",
        rig_text("rtd", "realtime", 0.01, args.seconds, mode="client", composed=False, rt=rt_table),
    )
    print(
        f"real time 100 Hz for {args.seconds:g} s, distributed, client mode: {dist_rt['steps']} "
        f"steps, {dist_rt['late']} deadline misses, step p50 "
        f"{dist_rt['rt_p50_us']:.0f} us{verdict(dist_rt)}"
    )
    report.update(realtime_scpi=scpi, realtime_distributed=dist_rt)

    parts = step_breakdown()
    # On the critical path of one composed step: an encode and a put of the command on the
    # host, the station core (decode, checks, driver, encode of the measurement), its put, the
    # coordinator's decode and the binding, all on the sim host's thread once the measurement
    # is in (no hand-off: it takes it off the channel itself); the rest is the network and
    # Zenoh's threads.
    critical = (
        2 * parts["encode"]
        + 2 * parts["put (local cost, no subscriber)"]
        + parts["binding (input + measurement)"]
        + parts["station core (decode, checks, driver, encode)"]
        + parts["decode"]
    )
    print(f"one composed lockstep step, p50 {one['rt_p50_us']:.0f} us; its pieces (us):")
    for what, us in parts.items():
        print(f"  {what:<46} {us:7.1f}")
    print(
        f"  {'critical path in Python, summed':<46} {critical:7.1f}\n"
        f"  {'network, callbacks and wake-ups (the rest)':<46} "
        f"{one['rt_p50_us'] - critical:7.1f}   (raw peer round trip p50 {peer['p50_us']:.0f} us)"
    )
    report["breakdown_us"] = parts
    # The same pieces as they happen, in runs of their own (the marks cost a little): on a warm
    # CPU in lockstep, and on CPUs that sleep between the steps of the real-time run.
    traced_lock = up(work, "lock1t", rig_text("lock1t", "lockstep", 0.01), 2000, trace=True)
    print_trace("one composed lockstep step", traced_lock)
    traced_rt = up(
        work,
        "rtt",
        rig_text("rtt", "realtime", 1.0 / args.rate, min(args.seconds, 10.0)),
        trace=True,
    )
    print_trace(f"one composed real-time step at {args.rate:g} Hz", traced_rt)
    report.update(trace_lockstep=traced_lock["trace"], trace_realtime=traced_rt["trace"])
    print(json.dumps(report, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
