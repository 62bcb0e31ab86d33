"""The WAN crossings of each step of a rig with sites, counted from its step trace.

Every process of a traced run (HILMESH_STEP_TRACE) marks the points of each step it passes;
the rig places each node, so each point has a site. All processes of one machine mark on one
CLOCK_MONOTONIC: a step's points from every process, in time order, are its path, and each
change of site along it is one crossing. With the coordinator at its hardware's site a step
crosses twice: the sim host's inputs out, the outputs back.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from itertools import pairwise
from pathlib import Path
from typing import Any

from hilmesh.realtime import steptrace


def node_of_point(point: str) -> str | None:
    """The node that marks a step-trace point: `simhost.sent` -> simhost,
    `coordinator.battery.cmd` -> coordinator, `station.cycler.driver` -> station:cycler."""
    head, _, rest = point.partition(".")
    if head in ("simhost", "coordinator"):
        return head
    if head == "station" and "." in rest:
        return f"station:{rest.rsplit('.', 1)[0]}"
    return None


def step_crossings(
    points: Mapping[str, Mapping[int, int]], site_of: Mapping[str, str]
) -> dict[int, tuple[tuple[str, str], ...]]:
    """Per step, the site changes along its points in time order (each a (from, to) pair).

    `points` is `steptrace.load()`'s (point -> {k: ns}); `site_of` maps a node to its site. All
    processes of one machine mark on one CLOCK_MONOTONIC, so a step's points from every process
    order into its path; a step that goes to another site and back shows two pairs."""
    marks: dict[int, list[tuple[int, str]]] = {}
    for point, at in points.items():
        node = node_of_point(point)
        site = site_of.get(node) if node else None
        if site is None:
            continue
        for k, ns in at.items():
            marks.setdefault(k, []).append((ns, site))
    out: dict[int, tuple[tuple[str, str], ...]] = {}
    for k, seq in marks.items():
        seq.sort()
        out[k] = tuple((a, b) for (_, a), (_, b) in pairwise(seq) if a != b)
    return out


def crossing_summary(
    crossings: Mapping[int, tuple[tuple[str, str], ...]], complete: set[int] | None = None
) -> dict[str, Any]:
    """How many steps crossed how: `{"steps", "once_each_way", "patterns": {pattern: n}}`,
    over the steps in `complete` (default all)."""
    ks = sorted(k for k in crossings if complete is None or k in complete)
    patterns = Counter(" ".join(f"{a}->{b}" for a, b in crossings[k]) or "-" for k in ks)
    once = sum(1 for k in ks if len(crossings[k]) == 2 and crossings[k][0] == crossings[k][1][::-1])
    return {"steps": len(ks), "once_each_way": once, "patterns": dict(patterns.most_common(5))}


def rig_sites(rig: Any) -> dict[str, str]:
    """Node -> its site (the first that places it), for every node of a rig with [sites]."""
    from hilmesh.rig.sites import sites_of

    return {n: found[0] for n in rig.nodes() if (found := sites_of(rig, n))}


def trace_crossings(directory: Path, rig: Any) -> dict[str, Any]:
    """The crossings of every answered step of a traced run (steps the sim host answered)."""
    points = steptrace.load(directory)
    answered = set(points.get("simhost.answered", {}))
    out = crossing_summary(step_crossings(points, rig_sites(rig)), answered)
    out["unanswered"] = runs(sorted(set(points.get("simhost.start", {})) - answered))
    return out


def runs(ks: list[int]) -> list[tuple[int, int]]:
    """Consecutive step numbers as (first, last) runs: where in a run its late steps were."""
    out: list[tuple[int, int]] = []
    for k in ks:
        if out and k == out[-1][1] + 1:
            out[-1] = (out[-1][0], k)
        else:
            out.append((k, k))
    return out
