"""Delay compensation across sites: the fed-back error against one-way delay, with and without it,
for the demo's two vehicles, beside the zero-delay loop of the same run.

The demo's PAR (Insight) and EV (EV1) drive US06 in real time at 100 Hz on the prototype pack of 30
Deka 6TAGM, emulated by the demo's unmatched battery (an Odyssey PC680 on a simulated cycler,
with its measurement noise and resolution): the hardware is not the model, so the hardware -
shadow residual moves with the current and a prediction has something to get right. The station
reaches the router through `hilmesh relay`, which holds every byte the given time each way.

The error is what the vehicle was fed back at step k+1 less the hardware's own (rescaled) answer
to step k, which is what a zero-delay loop feeds back: bias-removed RMS of the pack voltage over
the whole run, the on-line sequence included. The transfer is a hard switch (T_b = 0), so every
run is scored on the link alone, not on a bumpless blend they would all share. With `compensate`
the coordinator answers each step at once from the shadow plus the residual predicted by
`hilmesh.coordinator.predict`; without, the vehicle uses the last answer it has.

    python -m bench.compensation [--seconds 20] [--delays 0,20,50,100] [--cases PAR,EV]
        [--plot FILE] [--jitter-ms MS --loss FRACTION, where the relay has them]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.compensation_plot import plot
from hilmesh.components import registry
from hilmesh.demo.chapter5 import INITIAL_OCV, PROTOTYPE, VEHICLES, soc_for_ocv
from hilmesh.launch.children import Launcher
from hilmesh.mesh.codec import decode
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.session import open_session
from hilmesh.plants import plant_model
from hilmesh.similitude.law import ScalingLaw

HARDWARE = "odyssey-pc680"
NOISE = "&noise_V=0.002&quant_V=0.001&seed=7"
"""The demo's instrument: 2 mV noise and 1 mV resolution on the 12 V battery, 0.06 V RMS on the
pack: the floor of any prediction, which the zero-delay loop passes on as the truth."""
NOISE_V = (0.002**2 + 0.001**2 / 12) ** 0.5
"""That noise's RMS on the unit (V): gaussian plus the resolution's uniform error."""

RIG = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "realtime"
cycle = "us06"
vehicle = "{vehicle}"
start = "20 s"
duration = "{seconds} s"

[mesh]
connect = ["{endpoint}"]

[stations.cycler]
component = "battery"
driver = "sim://battery?rating={hardware}&SOC={soc:.6f}{noise}"
limits = {{ V = ["7.2 V", "15 V"] }}
miss_limit = 50

[bindings.battery]
component = "battery"
prototype = "{prototype}"
station = "cycler"
initial = {{ SOC = {soc:.6f} }}
transfer = {{ method = "offset", T_b = "0 s" }}
compensate = {compensate}
"""


def relay_args(delay_ms: int, jitter_ms: float, loss: float) -> list[str]:
    """The relay's options; jitter and loss only if asked (and only where the relay has them)."""
    args = ["--delay-ms", str(delay_ms)]
    if jitter_ms or loss:
        usage = subprocess.run(
            [sys.executable, "-m", "hilmesh", "relay", "--help"], capture_output=True, text=True
        ).stdout
        if "--jitter-ms" not in usage or "--loss" not in usage:
            raise SystemExit("bench.compensation: this hilmesh relay has no --jitter-ms / --loss")
        args += ["--jitter-ms", f"{jitter_ms:g}", "--loss", f"{loss:g}"]
    return args


def one_run(
    case: str,
    delay_ms: int,
    compensate: bool,
    seconds: float,
    work: Path,
    relay: list[str],
    noise: bool = True,
) -> dict[str, Any]:
    name = f"{case.lower()}-d{delay_ms}{'c' if compensate else 'n'}"
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[case])
    spec, proto = registry.spec("battery"), registry.rating(PROTOTYPE)
    law = ScalingLaw(spec, proto, registry.rating(HARDWARE))
    gain, i_gain = float(law.output_gains["V"]), float(law.input_gains["I"])
    with Launcher(work / f"logs-{name}") as launcher:
        router = launcher.hilmesh("router", "router", "--listen", "tcp/127.0.0.1:0")
        endpoint = router.wait_line(r"listening on (\S+)", 60).group(1)
        rig = work / f"{name}.toml"
        rig.write_text(
            RIG.format(
                name=name,
                vehicle=VEHICLES[case],
                seconds=seconds,
                endpoint=endpoint,
                hardware=HARDWARE,
                prototype=PROTOTYPE,
                soc=soc,
                compensate="true" if compensate else "false",
                noise=NOISE if noise else "",
            )
        )
        station_endpoint = endpoint
        if delay_ms:
            proc = launcher.hilmesh(
                "relay", "relay", "--to", endpoint.split("/", 1)[1], "--listen", "127.0.0.1:0",
                *relay,
            )  # fmt: skip
            station_endpoint = "tcp/" + proc.wait_line(r"(127\.0\.0\.1:\d+)", 60).group(1)
        hardware: dict[int, float] = {}
        applied: dict[int, tuple[float, float]] = {}  # k -> (t, I) as the instrument had them
        answers: dict[int, float] = {}
        sources: dict[int, str] = {}
        lock = threading.Lock()

        def on_meas(smp: Any) -> None:
            m = decode(smp.payload.to_bytes())
            with lock:
                hardware[m.k] = m.signals["V"] * gain
                applied[m.k] = (m.t, m.signals["I"])

        def on_out(smp: Any) -> None:
            m = decode(smp.payload.to_bytes())
            with lock:
                answers[m.k] = m.signals["V"]
                sources[m.k] = m.source

        conf = session_config("client", connect=[endpoint])
        with open_session(conf) as session:
            sub = session.declare_subscriber(Keys(name).meas("cycler"), on_meas)
            sub_out = session.declare_subscriber(Keys(name).sim_out("battery"), on_out)
            station = launcher.hilmesh(
                "station", "station", "cycler", "--rig", str(rig), "--connect", station_endpoint
            )
            coord = launcher.hilmesh("coordinator", "coordinator", "--rig", str(rig))
            station.wait_line("ready", 60)
            coord.wait_line("ready", 60)
            trace = work / f"{name}.csv"
            host = launcher.hilmesh("simhost", "simhost", "--rig", str(rig), "--trace", str(trace))
            host.wait()
            summary = json.loads(host.wait_line(r"^\{", 10).string)
            sub.undeclare()
            sub_out.undeclare()
    with trace.open() as fh:
        rows = list(csv.DictReader(fh))
    used = {int(r["k"]): float(r["battery.V"]) for r in rows}
    true = {k: v * gain for k, v in replay(applied, soc).items()}
    # From the first step the hardware answers for (the on-line sequence's rest steps before it
    # are the model's, and the hardware's answer to them is at rest, not to the vehicle's input).
    first = min((k for k, s in sources.items() if s != "model"), default=min(used))
    ks = [k for k in sorted(used) if k > first and k - 1 in hardware]
    with (work / f"{name}-steps.csv").open("w") as fh:
        fh.write("k,used,answer,hardware,true,I\n")
        for k in sorted(used):
            j = k - 1
            fh.write(
                f"{k},{used[k]},{answers.get(j, '')},{hardware.get(j, '')},{true.get(j, '')},"
                f"{applied[j][1] / i_gain if j in applied else ''}\n"
            )
    # The coordinator's answers against the hardware's, the misses of the vehicle aside.
    both = [k for k in sorted(answers) if k in hardware and sources[k] != "model"]
    fed, fed_bias = rms([used[k] - hardware[k - 1] for k in ks])
    return {
        "case": case,
        "delay_ms": delay_ms,
        "compensate": compensate,
        "steps": summary["steps"],
        "scored": len(ks),
        "late": summary["late"],
        "rms_v": fed,
        "bias_v": fed_bias,
        "true_rms_v": rms([used[k] - true[k - 1] for k in ks])[0],
        "answer_rms_v": rms([answers[k] - hardware[k] for k in both])[0],
        "answer_true_rms_v": rms([answers[k] - true[k] for k in both])[0],
        "noise_v": rms([hardware[k] - true[k] for k in hardware])[0],
        "unanswered": sum(1 for k in range(min(used), max(used) + 1) if k not in answers),
    }


def rms(diff: Sequence[float]) -> tuple[float, float]:
    """Bias-removed RMS and the bias of a run's differences (nan when there are none)."""
    if not diff:
        return math.nan, math.nan
    d = np.asarray(diff)
    return float(np.std(d)), float(d.mean())


def replay(applied: dict[int, tuple[float, float]], soc: float) -> dict[int, float]:
    """The hardware's own answers without its instrument's noise (hardware domain): its model
    stepped as the sim:// driver steps it, on the (t, I) the instrument measured at each k.

    What a zero-delay loop passes on is the measurement, noise and all, while a prediction
    cannot know the noise: scored against the measurement, the zero-delay loop gets its
    instrument's noise free and any prediction pays it. Against this replay, both are scored
    against the same thing, the hardware's true answer."""
    model = plant_model(registry.rating(HARDWARE), "1rc")
    state = model.initial(SOC=soc)
    out: dict[int, float] = {}
    last: tuple[float, float] | None = None
    for k in sorted(applied):
        t, current = applied[k]
        if last is not None and t > last[0]:
            state = model.step(state, {"I": last[1]}, t - last[0])[0]
        out[k] = model.step(state, {"I": current}, 0.0)[1]["V"]
        last = (t, current)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.compensation", description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0, help="length of each run (default 20)")
    p.add_argument("--delays", default="0,20,50,100", help="one-way delays, ms (0,20,50,100)")
    p.add_argument("--cases", default="PAR,EV", help="the demo's vehicles (default PAR,EV)")
    p.add_argument("--plot", type=Path, help="write the error against delay to this PNG")
    p.add_argument("--replot", type=Path, help="only plot the results (JSON) of an earlier run")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="relay jitter (if it has it)")
    p.add_argument("--loss", type=float, default=0.0, help="relay loss fraction (if it has it)")
    p.add_argument("--clean", action="store_true", help="an instrument without noise")
    p.add_argument("--baseline", action="store_true", help="first measure the relay's own delay")
    args = p.parse_args(argv)
    if args.replot:
        plot(json.loads(args.replot.read_text().strip().splitlines()[-1]), args.plot)
        return 0
    delays = sorted({int(d) for d in args.delays.split(",")} | {0})
    cases = [c.strip().upper() for c in args.cases.split(",")]
    relay = relay_args(0, args.jitter_ms, args.loss)[2:]
    work = Path(tempfile.mkdtemp(prefix="hilmesh-bench-comp-"))
    print(f"runs in {work}", flush=True)
    if args.baseline:
        from bench.delay import main as delay_main

        for d in (x for x in delays if x):
            delay_main(["--delay-ms", str(d), "--n", "300"])  # the relay's own added delay
    results = []
    for case in cases:
        base = true_base = None
        for d in delays:
            for compensate in (False, True):
                r = one_run(
                    case, d, compensate, args.seconds, work, ["--delay-ms", str(d), *relay],
                    noise=not args.clean,
                )  # fmt: skip
                results.append(r)
                if d == 0 and not compensate:
                    base, true_base = r["rms_v"], r["true_rms_v"]
                ratio = f"{r['rms_v'] / base:5.2f} x zero-delay" if base else ""
                true_ratio = f" {r['true_rms_v'] / true_base:.2f} x" if base else ""
                print(
                    f"{case:>3} one-way {d:>3} ms, compensation {'on ' if compensate else 'off'}: "
                    f"bias-removed RMS {r['rms_v']:.3f} V (bias {r['bias_v']:+.3f} V) {ratio}, "
                    f"{r['late']} deadline misses in {r['steps']} steps "
                    f"(answers alone {r['answer_rms_v']:.3f} V); against the hardware's true "
                    f"answer {r['true_rms_v']:.3f} V{true_ratio} (answers "
                    f"{r['answer_true_rms_v']:.3f} V, instrument noise {r['noise_v']:.3f} V)",
                    flush=True,
                )
    if args.plot:
        plot(results, args.plot)
        print(f"plot: {args.plot}")
    (work / "results.json").write_text(json.dumps(results) + "\n")
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
