"""A run's results said out loud: one line per binding, one for the run, and what was not met.

Read from the sim host's summary (the `simhost` entry of each `hilmesh node --json` report):
`steps`, `late` (late steps; `deadline_misses` before it had that name), `late_max_ms`,
`rt_p99_us`, `tet_p99_us`, `late_in_grace` and `grace_steps` (the late steps in the `[realtime]`
start-up grace, said apart from the rest, so a lab reads "0 after it") and
`bindings: {name: {hardware, model, local, refused}}`; every field is optional, so an older or
newer sim host still gives a summary. The rig's expectations
(`[rig] max_late`, `[rig] require_hardware`) decide the exit status of `hilmesh up`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hilmesh.mesh.vocab import Source
from hilmesh.rig import Rig


def late_steps(result: Mapping[str, Any]) -> int | None:
    late = result.get("late", result.get("deadline_misses"))
    return int(late) if late is not None else None


def _pct(part: float, whole: float) -> str:
    return f"{100.0 * part / whole:.1f} %" if whole else "-"


def _ms(us: Any) -> str:
    return f"{float(us) / 1000:.2f} ms"


def binding_line(name: str, counts: Mapping[str, Any], steps: int, faults: int) -> str:
    hw = int(counts.get(Source.HARDWARE, 0))
    return (
        f"{name}: {hw} of {steps} steps on the hardware ({_pct(hw, steps)}), "
        f"{counts.get('model', 0)} on the model, {counts.get('local', 0)} on the sim host's "
        f"local model, {counts.get('refused', 0)} refused; "
        f"{faults} fault{'' if faults == 1 else 's'}"
    )


def _grace(rig: Rig, result: Mapping[str, Any], late: int) -> str:
    """How many of the late steps fell in the start-up grace, and how many after it."""
    in_grace, steps = result.get("late_in_grace"), result.get("grace_steps")
    if in_grace is None or not steps or result.get("sync", rig.sync) != "realtime":
        return ""
    return f": {in_grace} in the {steps * rig.step:g} s start-up grace, {late - in_grace} after it"


def run_line(rig: Rig, result: Mapping[str, Any], faults: int) -> str:
    steps = result.get("steps")
    if steps is None:
        return f"{rig.name}: the sim host reported no summary (it did not end its run)"
    parts = [f"{rig.name}: {steps} steps"]
    late = late_steps(result)
    if late is not None:
        worst = result.get("late_max_ms")
        more = f", worst {float(worst):.2f} ms" if worst is not None and late else ""
        parts.append(f"{late} late ({_pct(late, steps)}{more}){_grace(rig, result, late)}")
    times = [
        f"{what} p99 {_ms(result[key])}"
        for what, key in (("round trip", "rt_p99_us"), ("step time", "tet_p99_us"))
        if result.get(key) is not None
    ]
    if times:
        parts.append(", ".join(times))
    parts.append(f"{faults} fault{'' if faults == 1 else 's'}")
    recordings = list(result.get("recordings") or [])
    parts.append(f"recorded {', '.join(recordings)}" if recordings else "no recording")
    return "; ".join(parts)


def summary_lines(rig: Rig, result: Mapping[str, Any], faults: Mapping[str, int]) -> list[str]:
    """One line per binding (in the rig's order), then one for the run."""
    steps = int(result.get("steps") or 0)
    bindings = result.get("bindings") or {}
    lines = [
        binding_line(name, bindings[name], steps, faults.get(name, 0))
        for name in rig.bindings
        if name in bindings
    ]
    return [*lines, run_line(rig, result, sum(faults.values()))]


def unmet(rig: Rig, result: Mapping[str, Any], online: Mapping[str, int]) -> list[str]:
    """The rig's expectations the run did not meet, one line each (none: it met them).

    `online` is the step at which each binding first went on the hardware: the steps before it
    are the model's by design, and do not count against `require_hardware`."""
    if rig.max_late is None and not rig.require_hardware:
        return []
    steps = result.get("steps")
    if not steps:
        return ["the rig's expectations cannot be checked: the sim host reported no steps"]
    out = []
    late = late_steps(result)
    if rig.max_late is not None and late is not None and late / steps > rig.max_late:
        out.append(
            f"max_late not met: {late} of {steps} steps late ({_pct(late, steps)}; the rig "
            f"allows {100 * rig.max_late:g} %)"
        )
    if rig.require_hardware:
        first = round(rig.start / rig.step)
        counts = result.get("bindings") or {}
        for name, b in rig.bindings.items():
            if b.station is None:
                continue
            if name not in online:
                out.append(f"require_hardware not met: {name} never went on the hardware")
                continue
            before = max(0, online[name] - first + 1)
            off = steps - int(counts.get(name, {}).get(Source.HARDWARE, 0)) - before
            if off > 0:
                out.append(
                    f"require_hardware not met: {name}: {off} of {steps} steps not answered by "
                    f"the hardware after it went on line at k={online[name]}"
                )
    return out
