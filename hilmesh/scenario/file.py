"""A scenario file: a HIL test in the rig's language, checked against the rig before it runs.

    name = "bumpless switch to the model and back"   # optional; default: the file's stem
    rig = "../rigs/battery.toml"     # relative to this file (`hilmesh test --rig` overrides)
    expect = "pass"                  # or "fail": the scenario shows a failing verdict on purpose
    duration = "8 s"                 # optional: the scenario's length in sim time (the run stops
                                     # there, or the next scenario on a shared rig starts)
    fresh = true                     # false: run on the rig the scenario before it left up
    check = ["no fault", "late <= 1 %"]          # checks over the whole run

    [[step]]
    at = "4 s"                       # sim time; or a condition (with its own timeout):
    # when = "sim/battery/state.SOC < 0.4"
    # timeout = "30 s"               # of a `when`, from the step before (default 60 s)
    do = "switch battery model"      # a `ctl` verb: switch B hardware|model, online B,
                                     # offline B, reset B, inject S FAULT P=V.. [for=D],
                                     # clear S [FAULT], set B.NAME VALUE (see actions);
                                     # `kill STATION` (the runner kills the station's process,
                                     # as a crash would), `start STATION` (it starts it again,
                                     # as `hilmesh up --only station:S`); or none (only marks)
    mark = "to the model"            # optional; every step is marked ("step N: ...") anyway
    check = ["event transfer battery within 100 ms", "bumpless battery <= 1.5x"]

Checks (each a string; `D` a duration, `B` a binding, `X` a number), over the step's window,
from its marker to the next step's (or the run's end), or over the whole run at the top level:

- `EXPR [for D]` -- a condition (see `hilmesh.scenario.expr`) true at every step of the window,
  or of its first D: `abs(sim/battery/error.V) < "2 V" for "5 s"`.
- `event KIND [B] within D` -- an event of that kind (of binding B) at most D after the marker.
- `no fault`, `no event KIND [B]` -- none in the window.
- `every step on the hardware [B]`, `hardware B >= X %` -- the share of steps B's hardware
  answered (every binding with a station when B is left out); `every step on the model [B]`:
  none of them.
- `late <= X %` -- the run's share of late steps (the sim host's end-of-run count).
- `bumpless B [SIGNAL] <= Xx` -- at each transfer of B in the window, the output's jump from
  one step to the next at most X times the steady step (the larger 95th percentile of the
  step-to-step change over the second before it and the second after).

- `rms B [SIGNAL] <= Q`, `bias B [SIGNAL] <= Q` -- over the window's steps the hardware
  answered, the RMS of `out - model` with its mean removed (the thesis's figure, as `hilmesh
  analyze` gives it), or the absolute mean: `rms battery V <= "1.063 V"`.

Several scenarios on one rig: `hilmesh test A.toml B.toml` runs B on the rig A brought up when B
says `fresh = false` and names the same rig file; B starts when A's `duration` has passed (every
scenario of such a group but the last needs one), its `at` times count from its own start, and
each is marked in the recording (`scenario NAME`, its steps `NAME: step N: ...`), so it is judged
on its own part of the one recording, live or with `--replay`. The group's run lasts the sum of
their durations when each has one (the rig's duration otherwise).

Every name (binding, station, key, signal, verb, event-free words) is checked against the rig
first; an unknown one is one line listing the known ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.configfile.check import choice, flag, only, quantity, string, strings, text
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.scenario.expr import ExprError, Node, is_condition, parse

VERBS = ("switch", "online", "offline", "reset", "inject", "clear", "set", "kill", "start")
RUNNER_VERBS = ("kill", "start")
"""Verbs the test runner carries out itself, on the processes it launched (no `ctl` op)."""
WHEN_TIMEOUT_S = 60.0


class ScenarioError(HilmeshError):
    """A scenario file that cannot run; one line saying where and why."""


@dataclass(frozen=True)
class Step:
    """One step: when it happens, what it does, what it expects of its window."""

    index: int
    at: float | None = None
    when: Node | None = None
    when_text: str = ""
    timeout: float = WHEN_TIMEOUT_S
    do: tuple[str, ...] = ()
    mark: str = ""
    checks: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """The marker text of the step, found again in the recording."""
        what = " ".join(self.do) or "mark"
        return f"step {self.index}: {what}" + (f" ({self.mark})" if self.mark else "")


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    rig: Path | None
    expect_fail: bool = False
    checks: tuple[str, ...] = ()
    steps: tuple[Step, ...] = field(default_factory=tuple)
    duration: float | None = None  # s of sim time, from the scenario's start
    fresh: bool = True  # False: on the rig the scenario before it left up (same rig file)


def _strings(value: Any, where: str, at: str) -> tuple[str, ...]:
    return strings(value, where, at, "strings (a string or a list of them)", one=True)


def _step(i: int, data: Any, where: str) -> Step:
    at = f"{where}: step {i}"
    if not isinstance(data, dict):
        raise ScenarioError(f"{at}: must be a table ([[step]])")
    only(data, {"at", "when", "timeout", "do", "mark", "check"}, where, f"step {i}")
    if ("at" in data) == ("when" in data):
        raise ScenarioError(f"{at}: needs exactly one of at (a sim time) or when (a condition)")
    try:
        t = quantity(data["at"], "s", where, f"step {i}.at") if "at" in data else None
        timeout = quantity(data.get("timeout", WHEN_TIMEOUT_S), "s", where, f"step {i}.timeout")
        when = parse(data["when"]) if isinstance(data.get("when"), str) else None
    except (ExprError, HilmeshError) as exc:
        raise ScenarioError(f"{at}: {exc}") from None
    if "when" in data and (when is None or not is_condition(when)):
        raise ScenarioError(f"{at}: when must be a condition, e.g. 'sim/B/state.SOC < 0.4'")
    do = text(data.get("do", ""), where, f"step {i}.do")
    mark = text(data.get("mark", ""), where, f"step {i}.mark")
    return Step(
        index=i,
        at=t,
        when=when,
        when_text=data.get("when", ""),
        timeout=timeout,
        do=tuple(_words(do, at)),
        mark=mark,
        checks=_strings(data.get("check", []), where, f"step {i}.check"),
    )


def _words(do: str, at: str) -> list[str]:
    """A `do` split as a shell does, so a quoted value with units stays one word."""
    import shlex

    try:
        return shlex.split(do)
    except ValueError as exc:
        raise ScenarioError(f"{at}: do: {exc}") from None


def _duration(data: dict[str, Any], where: str) -> float | None:
    if "duration" not in data:
        return None
    d = quantity(data["duration"], "s", where, "duration")
    if d <= 0:
        raise ScenarioError(f"{where}: duration must be > 0 s")
    return d


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file (not yet checked against a rig: see `hilmesh.scenario.names`)."""
    try:
        return _scenario(Path(path))
    except ConfigError as exc:  # the shared checks' one line, as the scenario's own error
        raise ScenarioError(str(exc)) from None


def _scenario(p: Path) -> Scenario:
    where = str(p)
    data = read_toml(p, "scenario")
    only(data, {"name", "rig", "expect", "check", "step", "duration", "fresh"}, where)
    expect = choice(data.get("expect", "pass"), ("pass", "fail"), where, "expect")
    rig = data.get("rig")
    if rig is not None:
        rig = string(rig, where, "rig (a path relative to the scenario file)")
    fresh = flag(data.get("fresh", True), where, "fresh")
    duration = _duration(data, where)
    steps = data.get("step", [])
    if not isinstance(steps, list):
        raise ScenarioError(f"{where}: step must be an array of tables ([[step]])")
    return Scenario(
        name=string(data.get("name", p.stem), where, "name"),
        path=p,
        rig=(p.parent / rig) if rig else None,
        expect_fail=expect == "fail",
        checks=_strings(data.get("check", []), where, "check"),
        steps=tuple(_step(i + 1, s, where) for i, s in enumerate(steps)),
        duration=duration,
        fresh=fresh,
    )
