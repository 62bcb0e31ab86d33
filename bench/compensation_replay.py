"""The delay compensation's answers without the machine's load: a run's current replayed in one
process through a compensated Binding and the demo's unmatched battery (the sim:// Odyssey with
its instrument's noise), each measurement delivered D steps late (with a step of jitter and a
retransmission for a share of them, in order, as the relay does).

A real-time run on a busy machine scores its deadline misses as much as the prediction; this
scores the prediction alone, each step's answer against the hardware's true (noise-free) answer
and against its measurement, beside the zero-delay loop's (the measurement itself, one step on).
The current is a run's own (`bench.compensation` writes it, the `I` column of each
`*-steps.csv`), so the vehicle does not react to the answers here: open loop.

    python -m bench.compensation_replay PAR STEPS.csv [--delays 0,20,50,100]
"""

from __future__ import annotations

import argparse
import csv
import random
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.components import registry
from hilmesh.coordinator.binding import Binding
from hilmesh.coordinator.results import Hardware
from hilmesh.demo.chapter5 import INITIAL_OCV, PROTOTYPE, soc_for_ocv
from hilmesh.rig import BindingConfig
from hilmesh.similitude.law import ScalingLaw
from hilmesh.stations.drivers.sim import SimDriver

HARDWARE = "odyssey-pc680"
DT = 0.01
NOISE = {"noise_V": "0.002", "quant_V": "0.001", "seed": "7"}


def currents(path: Path) -> list[float]:
    """The prototype current of each step of a `bench.compensation` steps file (A)."""
    with path.open() as fh:
        return [float(r["I"]) for r in csv.DictReader(fh) if r.get("I")]


def replay(case: str, current: Sequence[float], delay: int, seed: int = 1) -> dict[str, Any]:
    """Answers of a compensated binding with measurements `delay` steps late (round trip)."""
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[case])
    spec, proto = registry.spec("battery"), registry.rating(PROTOTYPE)
    hw = registry.rating(HARDWARE)
    law = ScalingLaw(spec, proto, hw)
    gain = float(law.output_gains["V"])
    config = BindingConfig(
        name="battery", component="battery", prototype=PROTOTYPE, station="cycler",
        initial={"SOC": soc}, T_b=0.0, compensate=True,
    )  # fmt: skip
    binding = Binding(config, spec, proto, registry.model(proto), DT)
    binding.attach(Hardware("cycler", hw, {}), law)
    binding.begin_online()
    query = {"rating": HARDWARE, "SOC": f"{soc:.6f}"}
    unit, truth = SimDriver("sim://battery", {**query, **NOISE}), SimDriver("sim://battery", query)
    unit.open()
    truth.open()
    rnd = random.Random(seed)
    due: dict[int, list[tuple[int, dict[str, float]]]] = {}
    answers, measured, true = {}, {}, {}
    last = 0
    for k, i in enumerate(current):
        for j, m in due.pop(k, []):
            binding.on_measurement(j, m, now=k * DT)
        r = binding.on_input(k, k * DT, {"I": i}, now=k * DT)
        answers.update({o.k: o.signals["V"] for o in r.outputs if o.source == "predicted"})
        if r.command is not None:
            m = unit.exchange(r.command, r.t_hw)
            measured[k], true[k] = m["V"] * gain, truth.exchange(r.command, r.t_hw)["V"] * gain
            at = k + delay + rnd.randint(0, 1) + (2 * delay + 20 if rnd.random() < 0.01 else 0)
            last = max(at, last)  # in order, as TCP delivers
            due.setdefault(last, []).append((k, m))
    ks = [k for k in answers if k in true]
    return {
        "case": case,
        "delay_steps": delay,
        "answer_true_rms_v": float(np.std([answers[k] - true[k] for k in ks])),
        "answer_rms_v": float(np.std([answers[k] - measured[k] for k in ks])),
        "zero_delay_true_rms_v": float(np.std([measured[k] - true[k] for k in ks])),
        "held_true_rms_v": float(
            np.std([measured[k - delay] - true[k] for k in ks if k - delay in measured])
        ),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.compensation_replay", description=__doc__)
    p.add_argument("case", choices=("PAR", "EV"))
    p.add_argument("steps", type=Path, help="a *-steps.csv of bench.compensation")
    p.add_argument("--delays", default="0,20,50,100", help="one-way delays, ms")
    args = p.parse_args(argv)
    current = currents(args.steps)
    for ms in (int(d) for d in args.delays.split(",")):
        r = replay(args.case, current, max(1, round(2 * ms / 1000 / DT)))
        print(
            f"{args.case:>3} one-way {ms:>3} ms: answers against the true answer "
            f"{r['answer_true_rms_v']:.4f} V, against the measurement {r['answer_rms_v']:.4f} V; "
            f"zero-delay loop (the measurement) {r['zero_delay_true_rms_v']:.4f} V; the last "
            f"measurement held {r['held_true_rms_v']:.4f} V",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
