"""The thesis's chapter-5 experiment, run end to end on this machine, each run like `hilmesh up`.

A prototype pack of 30 Deka 6TAGM batteries (180 cells) is emulated by one battery on a
battery-cycler station, first an Odyssey PC680 (groups pi1, pi2 unmatched) and then a Deka
6TAGM (matched), while an Insight (charge sustaining) and an EV1 (charge depleting) drive
US06 in lockstep. Each run has its own rig on one shared router; the error is the rescaled
hardware voltage minus the prototype model's voltage under the same current.

`plant="pybamm"` puts PyBaMM's electrochemical lead-acid battery (hilmesh.plants) behind the
instrument in place of the rating's 1-RC model: the hardware is then not the model. It is each
battery's fitted stand-in (hilmesh/plants/standins/: characterised as the thesis did, it gives
that battery's Table 5-2 values). As in the thesis, the station scales with the rating
characterisation gave for that battery (the packaged `<battery>-fitted` ratings), and each
battery starts at the rest voltage its Table 5-2 V_OC(SOC) has at the prototype's SOC.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hilmesh.components import registry
from hilmesh.demo.compare import (
    difference,
    format_run_against_run,
    guess_text,
    predicted,
    run_against_run,
)
from hilmesh.errors import HilmeshError
from hilmesh.launch.children import Launcher
from hilmesh.mesh.codec import CodecError, decode_obj
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.session import open_session
from hilmesh.record.analysis import analyze
from hilmesh.record.plots import plot_comparisons

PROTOTYPE = "deka-6tagm-pack30"
# Initial pack OCV of the thesis's runs (Sec. 5.2): the demo starts each vehicle there.
INITIAL_OCV = {"PAR": 372.5, "EV": 374.0}
VEHICLES = {"PAR": "insight", "EV": "ev1"}
HARDWARE = ("odyssey-pc680", "deka-6tagm")
# Thesis Sec. 5.2, measured on hardware (Odyssey against Deka), US06.
THESIS = {
    ("PAR", "odyssey-pc680"): {"bias_v": 2.21, "rms_v": 1.063, "rms_pct": 0.3},
    ("EV", "odyssey-pc680"): {"bias_v": 1.72, "rms_v": 9.207, "rms_pct": 2.5},
}


@dataclass(frozen=True)
class RunSpec:
    """One of the four runs: which vehicle on which hardware battery."""

    config: str  # "PAR" or "EV"
    hardware: str
    soc: float
    step: float
    cycle: str
    driver: str = "sim"
    plant: str = "1rc"

    @property
    def rig_name(self) -> str:
        return f"demo-{self.config.lower()}-{self.hardware.split('-')[0]}"

    @property
    def rating(self) -> str:
        """The station's rating: what the scaling uses (characterised, for the pybamm plant)."""
        return self.hardware if self.plant == "1rc" else f"{self.hardware}-fitted"

    @property
    def start(self) -> tuple[str, float]:
        """The unit's initial condition: the 1-RC model's SOC, the plant's rest voltage."""
        if self.plant == "1rc":
            return "SOC", self.soc
        model = registry.model(registry.rating(self.hardware))
        return "V_rest", model.n_cells * model.V_OC(self.soc)  # type: ignore[attr-defined]


def soc_for_ocv(rating_name: str, pack_ocv: float) -> float:
    """The SOC at which the rating's rest voltage equals `pack_ocv` (bisection on the model)."""
    model = registry.model(registry.rating(rating_name))

    def rest(soc: float) -> float:
        return model.step(model.initial(SOC=soc), {"I": 0.0}, 0.0)[1]["V"]

    lo, hi = 0.0, 1.0
    if not rest(lo) <= pack_ocv <= rest(hi):
        raise HilmeshError(f"pack OCV {pack_ocv} V is outside {rating_name}'s range")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rest(mid) < pack_ocv else (lo, mid)
    return 0.5 * (lo + hi)


def rig_text(
    run: RunSpec, endpoint: str, driver_url: str, simulator: str = "", out_dir: str = ""
) -> str:
    """The rig file of one run (written next to its outputs, so the run can be repeated with
    `hilmesh up FILE`, which records into `out_dir` when given). `simulator` is the instrument
    simulator line `hilmesh up` starts."""
    record = f'[record]\nout_dir = "{out_dir}"\n\n' if out_dir else ""
    return f"""\
# hilmesh demo: thesis chapter 5, {run.config} on {run.hardware} as hardware
[rig]
name = "{run.rig_name}"
step = "{run.step * 1000:g} ms"
sync = "lockstep"
cycle = "{run.cycle}"
vehicle = "{VEHICLES[run.config]}"

[mesh]
connect = ["{endpoint}"]
mode = "peer"  # one machine, trusted: daemons talk directly, half the hops of a step

[stations.cycler]
component = "battery"
driver = "{driver_url}"
rating = "{run.rating}"
# The EV1's peaks (about 340 A on the pack) pull a single 12 V AGM battery below the Deka's
# 9.6 V end-of-discharge figure for a few seconds; like the Odyssey's manual for high-rate
# pulses, this bench allows 7.2 V, so the matched battery's model can run the whole EV cycle
# (the electrochemical stand-in keeps its rating's 9.6 V cut-off and trips near 270 A, 299 s in).
limits = {{ V = ["7.2 V", "15 V"] }}
miss_limit = 50
{simulator}
[bindings.battery]
component = "battery"
prototype = "{PROTOTYPE}"
station = "cycler"
initial = {{ SOC = {run.soc:.6f} }}

{record}[processes]
# The sim host calls the coordinator's bindings directly; the recorder shares the session.
host = ["simhost", "coordinator", "recorder"]
"""


@contextlib.contextmanager
def _watch(
    session: Any,
    rig: str,
    done: dict[str, dict[str, Any]],
    progress: Callable[[str, int, int], None],
) -> Iterator[None]:
    """Follow a run's sim host through its progress and done events."""

    def on_event(smp: Any) -> None:
        try:
            ev = decode_obj(smp.payload.to_bytes())
        except CodecError:
            return
        if ev.get("kind") == "progress":
            progress(rig, int(ev.get("k") or 0), int(ev.get("n") or 1))
        elif ev.get("kind") == "done":
            done[rig] = ev

    sub = session.declare_subscriber(Keys(rig).event("simhost"), on_event)
    try:
        yield
    finally:
        sub.undeclare()


def _instrument(run: RunSpec) -> tuple[str, str]:
    """The cycler's driver URL and, with the SCPI driver, the simulator `hilmesh up` starts:
    Zenoh -> station -> pyserial -> a simulated SCPI instrument on a pty, the whole real path."""
    name, value = run.start
    plant = "" if run.plant == "1rc" else f"&plant={run.plant}"
    if run.driver != "scpi":
        url = (
            f"sim://battery?rating={run.rating}&{name}={value:.6f}{plant}"
            "&noise_V=0.002&quant_V=0.001&seed=7"
        )
        return url, ""
    start = ["--soc", f"{value:.6f}"] if name == "SOC" else ["--initial", f"{name}={value:.6f}"]
    args = [
        "--model",
        "battery",
        "--rating",
        run.rating,  # the plant takes its capacity, cells and window
        "--pty",
        "--clock",
        "command",
        *start,
        *(["--plant", run.plant] if run.plant != "1rc" else []),
        "--max-current",  # the range of the thesis's ABC-150: 530 A, 125 kW
        "530",
        "--max-power",
        "125000",
    ]
    simulator = "simulator = [" + ", ".join(f'"{a}"' for a in args) + "]\n"
    url = "scpi+serial://{pty}?profile=generic&spacing=0&timeout=1&clock=command&vmin=6&vmax=15"
    return url, simulator


def run_demo(
    out: Path,
    step: float = 0.01,
    cycle: str = "us06",
    parallel: int = 4,
    driver: str = "scpi",
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr),
    plant: str = "pybamm",
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Run the four experiments, each brought up like `hilmesh up`, on one router; return
    {"runs": [...]} with the error statistics. `stop` (set by a signal) brings every rig down
    in order, instruments safe, and raises `Stopped`."""
    out.mkdir(parents=True, exist_ok=True)
    runs: list[RunSpec] = []
    for config in ("PAR", "EV"):
        soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[config])
        for hw in HARDWARE:
            runs.append(RunSpec(config, hw, soc, step, cycle, driver, plant))
    results: list[dict[str, Any]] = []
    shown: dict[str, float] = {}
    lock = threading.Lock()

    def progress(rig: str, k: int, n: int) -> None:
        with lock:
            shown[rig] = k / max(n, 1)
            line = "  ".join(
                f"{r.removeprefix('demo-')} {f * 100:3.0f}%" for r, f in sorted(shown.items())
            )
            log(f"\r{line}" if sys.stderr.isatty() else line)

    t0 = time.monotonic()
    stop = stop if stop is not None else threading.Event()

    def stopped() -> str | None:
        return "stopped by a signal" if stop.is_set() else None

    with Launcher(out / "logs") as launcher:
        router = launcher.hilmesh("router", "router", "--listen", "tcp/127.0.0.1:0")
        endpoint = router.wait_line(r"listening on (\S+)", 60, stopped).group(1)
        conf = session_config("client", connect=[endpoint])
        with open_session(conf) as session:
            for i in range(0, len(runs), parallel):
                batch = runs[i : i + parallel]
                results += _batch(batch, session, endpoint, launcher, out, progress, stop)
    if sys.stderr.isatty():
        log("")
    wall = round(time.monotonic() - t0, 1)
    against = run_against_run(results, HARDWARE[0], HARDWARE[1])
    return {"runs": results, "against": against, "wall_s": wall, "out": str(out), "plant": plant}


def _batch(
    batch: list[RunSpec],
    session: Any,
    endpoint: str,
    launcher: Launcher,
    out: Path,
    progress: Callable[[str, int, int], None],
    stop: threading.Event,
) -> list[dict[str, Any]]:
    """Bring up the rigs of one batch at once, wait for their runs, bring them down; their
    results, or HilmeshError for a run that did not end cleanly (`Stopped` on a signal)."""
    from hilmesh.launch.up import Up
    from hilmesh.rig import check, load_rig

    quiet: Callable[[str], None] = lambda line: None  # noqa: E731 - the demo shows progress only
    done: dict[str, dict[str, Any]] = {}
    ups: dict[RunSpec, Up] = {}
    with contextlib.ExitStack() as stack:
        for r in batch:
            stack.enter_context(_watch(session, r.rig_name, done, progress))
        for r in batch:
            url, simulator = _instrument(r)
            rig_path = out / f"{r.rig_name}.toml"
            text = rig_text(r, endpoint, url, simulator, str(out / r.rig_name))
            rig_path.write_text(text, "utf-8")
            rig = load_rig(rig_path)
            check(rig)
            ups[r] = Up(rig, endpoint, launcher, out / r.rig_name, quiet, stop=stop)
            try:
                ups[r].start()
            except HilmeshError:
                _stop_all(ups.values(), stop)
                if stop.is_set():
                    raise Stopped(out) from None
                raise
        for r in batch:
            ups[r].wait(stop)
        _stop_all(ups.values(), stop)
        if stop.is_set():
            raise Stopped(out)
        for r in batch:
            result = ups[r].result()
            if not ups[r].clean or result.get("steps") is None:
                bad = {n: v for n, v in result["nodes"].items() if v["status"]}
                raise HilmeshError(f"{r.rig_name}: the run did not end cleanly: {bad}")
    return [_result(r, ups[r].result(), done.get(r.rig_name, {}), out) for r in batch]


class Stopped(HilmeshError):
    """The demo was stopped by a signal; every rig is down, its instruments safe."""

    def __init__(self, out: Path) -> None:
        super().__init__(f"stopped by a signal before the runs ended; logs in {out / 'logs'}")


def _stop_all(ups: Iterable[Any], stop: threading.Event) -> None:
    """Each rig down in order (sim host first, stations last), at once after a second signal."""
    for up in ups:
        up.stop(getattr(stop, "urgent", None))


def _result(run: RunSpec, up: dict[str, Any], done: dict[str, Any], out: Path) -> dict[str, Any]:
    """The run's error statistics, computed from its MCAP log by the analysis code."""
    logs = sorted(Path(p) for p in up.get("recordings", []))
    if not logs:
        raise HilmeshError(f"{run.rig_name}: the recorder wrote no log")
    log = logs[-1]
    (result,) = analyze(log, ["battery"], "model", ["V"])
    plot_comparisons([result], out / f"{run.rig_name}.png")
    # Bias (the mean of the difference), RMS with and without it, and how the error develops
    # along the cycle (thesis: it grows in the charge-depleting run): both RMS by thirds.
    stats = difference(log)
    guess = predicted(
        PROTOTYPE, run.rating, VEHICLES[run.config], run.cycle, run.step, run.plant != "1rc"
    )
    return {
        "vehicle": run.config,
        "hardware": run.hardware,
        "rating": run.rating,
        "plant": run.plant,
        **stats,
        "rms_pct": round(100.0 * stats["rms_v"] / INITIAL_OCV[run.config], 3),
        "predicted_rms_v": guess.rms_v,
        "predicted_lower_bound": guess.lower_bound,
        "predicted_form_v": None if guess.form_v is None else round(guess.form_v, 4),
        "predicted_reached_v": guess.reached_v,
        "predicted_reached_s": round(guess.reached_s, 3),
        "prediction": guess,  # the trace, for run against run (not in the JSON)
        "initial_ocv_v": INITIAL_OCV[run.config],
        "steps_per_s": done.get("steps_per_s"),
        "log": str(log),
        "thesis": THESIS.get((run.config, run.hardware)),
    }


def format_table(result: dict[str, Any]) -> str:
    """The result table beside the ratings' prediction and the thesis's measured values.
    Bias is the mean of the difference; RMS includes it; thirds: bias included / removed."""
    lines = [
        f"against the shadow model (pack volts; plant {result.get('plant', '1rc')})",
        "vehicle  hardware        bias (V)  RMS (V)  RMS, bias removed (V)  % of initial OCV  "
        "RMS by thirds, with bias | bias removed (V)                predicted (V) "
        "| thesis: bias    RMS      %",
    ]
    for r in result["runs"]:
        th = r["thesis"]
        ref = (
            f"{th['bias_v']:>6.2f}  {th['rms_v']:>6.3f}  {th['rms_pct']:>4.1f}"
            if th
            else "  (the reference)"
        )
        with_bias = " / ".join(f"{x:.2f}" for x in r["rms_thirds_v"])
        removed = " / ".join(f"{x:.2f}" for x in r["rms_thirds_unbiased_v"])
        lines.append(
            f"{r['vehicle']:<8} {r['hardware']:<15} {r['bias_v']:>8.3f} {r['rms_total_v']:>8.3f}  "
            f"{r['rms_v']:>21.3f}  {r['rms_pct']:>16.3f}  {with_bias:<18} | {removed:<18} "
            f"{guess_text(r):>27} | {ref}"
        )
    if result.get("against"):
        thesis = {v: THESIS[(v, HARDWARE[0])] for v in VEHICLES if (v, HARDWARE[0]) in THESIS}
        lines += ["", format_run_against_run(result["against"], thesis)]
    return "\n".join(lines)


def main_json(result: dict[str, Any]) -> str:
    keep = ("vehicle", "hardware", "rating", "plant", "bias_v", "rms_total_v", "rms_v", "rms_pct")
    more = (
        *("rms_thirds_v", "rms_thirds_unbiased_v", "predicted_rms_v", "predicted_lower_bound"),
        *("predicted_form_v", "predicted_reached_v", "predicted_reached_s", "steps"),
    )
    runs = [{k: r[k] for k in (*keep, *more)} for r in result["runs"]]
    return json.dumps({"runs": runs, "against": result.get("against", [])})
