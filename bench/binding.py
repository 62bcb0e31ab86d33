"""The coordinator's Python per binding per step, beyond the puts, against plain msgpack.

One CoordinatorNode of the series vehicle's three bindings (battery, engine, motor), attached to
its stations' ratings and on line, with every publisher a no-op: what is timed is the step path's
own Python (inputs checked, the shadow model stepped, scaled and limited, the command encoded, the
measurement decoded, checked, rescaled and mixed, the output encoded), not Zenoh. The shadow
model's own step is timed apart and named, since it is physics, not overhead. The baseline, in
the same run: plain msgpack packing and unpacking the same messages (one command, one
measurement and one output a binding). Times are this thread's CPU time (`time.thread_time`),
so a busy machine's preemptions do not count, only its caches do.

Each measure is the least of `--repeat` runs (a shared machine's other work only ever adds).
`--pieces` also says where the step path's microseconds go: the binding's own step (checks,
scaling, limits, the shadow's bookkeeping, the measurement taken by places), the codec's three
packs and one read (the station's layout), the node's rest (the lanes, calls, the puts, the
staleness look when one is due).

    python -m bench.binding [--steps 20000] [--repeat 5] [--pieces]
"""

from __future__ import annotations

import argparse
import gc
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import msgpack

from bench.loop import rig_text
from hilmesh.components import registry
from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.coordinator.results import Hardware
from hilmesh.mesh.codec import Layout, Message, encode
from hilmesh.rig import load_rig
from hilmesh.similitude.envelope import rating_windows
from hilmesh.similitude.law import ScalingLaw

BOUND_US = 10.0
"""The step path's Python per binding per step the design allows, beyond the puts."""


class _Null:
    """A publisher that sends nothing (its put costs a call)."""

    def put(self, payload: Any) -> None:
        pass


def bound_node() -> tuple[CoordinatorNode, dict[str, dict[str, float]]]:
    """The series vehicle's coordinator, every binding attached and on line, its publishers
    no-ops (and no listener); with an input per binding, 5 % of its prototype's range."""
    work = Path(tempfile.mkdtemp())
    path = work / "bind.toml"
    path.write_text(rig_text("bind", "lockstep", 0.01, three=True))
    rig = load_rig(path)
    node = CoordinatorNode(rig)
    inputs: dict[str, dict[str, float]] = {}
    for name, b in node.bindings.items():
        st = rig.stations[b.config.station or ""]
        rating = registry.rating(st.rating or "", b.spec.name) if st.rating else None
        if rating is None:
            rating = registry.rating(_rating_of(st.driver), b.spec.name)
        hw = Hardware(st.name, rating, rating_windows(rating.limits))
        b.attach(hw, ScalingLaw(b.spec, b.prototype, rating))
        b.new_run()
        b.switch("hardware", 0.0)
        null = _Null()
        node._wire(name, null, null, null)
        windows = rating_windows(b.prototype.limits)
        inputs[name] = {n: 0.05 * windows[n][1] if n in windows else 0.0 for n in b.spec.inputs}
    node._state_pubs = {}
    return node, inputs


def _rating_of(driver: str) -> str:
    return driver.split("rating=", 1)[1].split("&", 1)[0]


def meas_for(
    node: CoordinatorNode, inputs: dict[str, dict[str, float]]
) -> dict[str, dict[str, float]]:
    """A plausible measurement per binding: its model's output in the hardware domain."""
    out: dict[str, dict[str, float]] = {}
    for name, b in node.bindings.items():
        law = b.law
        _, model_out = b.model.step(b.shadow, inputs[name], b.dt)
        out[name] = {n: float(model_out[n]) / float(law.output_gains[n]) for n in b.spec.outputs}
    return out


def run(steps: int, repeat: int = 1) -> dict[str, float]:
    """The step path's measures, each the least of `repeat` runs."""
    runs = [_run(steps) for _ in range(repeat)]
    best = {key: min(r[key] for r in runs) for key in runs[0]}
    best["overhead_us"] = min(r["overhead_us"] for r in runs)
    return best


def pieces(steps: int, repeat: int = 5) -> dict[str, float]:
    """us a binding a step of the binding's step, the codec's packs and read (the least of
    `repeat` runs of each, alone, on the same messages as `run`)."""
    node, inputs = bound_node()
    meas = meas_for(node, inputs)
    n = len(node.bindings)
    payloads = {
        name: encode(Message(0, 0.0, meas[name], b.config.station or ""))
        for name, b in node.bindings.items()
    }
    layouts = {}
    for name, b in node.bindings.items():  # the node learns each station's layout
        layouts[name] = Layout(tuple(meas[name]), b.config.station or "")
        b.read_as(layouts[name].names)

    def binding(k0: int) -> None:
        for k in range(k0, k0 + steps):
            for name, b in node.bindings.items():
                b.take_input(k, k * 0.01, inputs[name], 0.0)
                b.take_read((k, k * 0.01, *meas[name].values()))

    def physics(k0: int) -> None:
        for _ in range(steps):
            for b in node.bindings.values():
                b.model.step(b.shadow, inputs[b.name], b.dt)

    def codec(k0: int) -> None:
        for k in range(k0, k0 + steps):
            for name, b in node.bindings.items():
                cmd, model, hardware = node._layouts[name]
                cmd.pack(k, 0.01, b.cmd_values)
                model.pack_map(k, 0.01, b.model_out)
                hardware.pack_map(k, 0.01, b.out)
                layouts[name].unpack(payloads[name])

    def least(f: Any) -> float:
        best = math.inf
        for _ in range(repeat):
            k0 = next(iter(node.bindings.values())).last_k + 1  # the steps go on in order
            t0 = time.thread_time()
            f(k0)
            best = min(best, time.thread_time() - t0)
        return best * 1e6 / (steps * n)

    gc.collect()
    gc.disable()
    try:
        return {"binding_us": least(binding) - least(physics), "codec_us": least(codec)}
    finally:
        gc.enable()


def _run(steps: int) -> dict[str, float]:
    node, inputs = bound_node()
    node.listen(lambda name, k, t, signals, source: None)
    meas = meas_for(node, inputs)
    stations = {name: b.config.station or "" for name, b in node.bindings.items()}
    n = len(node.bindings)
    gc.collect()
    gc.disable()
    try:
        t0 = time.thread_time()
        for k in range(steps):
            t = k * 0.01
            node.step(k, t, inputs)
            for name, station in stations.items():
                payload = encode(Message(k, t, meas[name], station))
                node._meas(station, payload, None, 0)
        total = time.thread_time() - t0
        # the station's encode of its measurement is not the coordinator's: taken out below
        t0 = time.thread_time()
        for k in range(steps):
            for name, station in stations.items():
                encode(Message(k, k * 0.01, meas[name], station))
        station_side = time.thread_time() - t0
        t0 = time.thread_time()
        for _ in range(steps):
            for b in node.bindings.values():
                b.model.step(b.shadow, inputs[b.name], b.dt)
        physics = time.thread_time() - t0
        pack, unpack = msgpack.packb, msgpack.unpackb
        t0 = time.thread_time()
        for k in range(steps):
            for name in stations:
                for signals in (inputs[name], meas[name], meas[name]):
                    unpack(pack({"k": k, "t": k * 0.01, "s": signals}))
        raw = time.thread_time() - t0
    finally:
        gc.enable()
    hardware = sum(b.counters.hardware_steps for b in node.bindings.values())
    per = 1e6 / (steps * n)
    return {
        "bindings": n,
        "hardware_share": hardware / (steps * n),
        "step_path_us": (total - station_side) * per,
        "physics_us": physics * per,
        "overhead_us": (total - station_side - physics) * per,
        "raw_msgpack_us": raw * per,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.binding", description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--pieces", action="store_true")
    args = p.parse_args(argv)
    r = run(args.steps, args.repeat)
    verdict = "within" if r["overhead_us"] <= BOUND_US else "over"
    print(
        f"coordinator step path, {r['bindings']} bindings on the hardware "
        f"({100 * r['hardware_share']:.1f} % of steps): {r['step_path_us']:.1f} us a binding a "
        f"step, of which the shadow model's physics {r['physics_us']:.1f} us; the rest "
        f"{r['overhead_us']:.1f} us ({verdict} the {BOUND_US:g} us bound); plain msgpack of the "
        f"same three messages {r['raw_msgpack_us']:.1f} us "
        f"(x{r['overhead_us'] / r['raw_msgpack_us']:.1f})"
    )
    if args.pieces:
        q = pieces(args.steps // 4, args.repeat)
        rest = r["overhead_us"] - q["binding_us"] - q["codec_us"]
        print(
            f"of the rest: the binding's step {q['binding_us']:.1f} us, the codec's three packs "
            f"and one read {q['codec_us']:.1f} us, the node's calls, lookups and no-op puts "
            f"{rest:.1f} us"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
