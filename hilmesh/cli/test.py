"""`hilmesh test SCENARIO...`: run HIL scenarios on fresh rigs (or several on one: `fresh =
false`) and judge them on the recording; `--replay MCAP` judges them from a recording alone.

The verdicts are written beside each recording (`RUN.verdicts.json`) and, unless `--no-report`,
the run's HTML report (`RUN.html`, `hilmesh report`), which the JUnit XML links to."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from hilmesh.errors import HilmeshError

if TYPE_CHECKING:
    from hilmesh.rig import Rig
    from hilmesh.scenario.checks import Check
    from hilmesh.scenario.file import Scenario
    from hilmesh.scenario.verdicts import Outcome

EPILOG = """\
examples:
  hilmesh test deploy/scenarios/battery-bumpless.toml
  hilmesh test deploy/scenarios/*.toml --junit report.xml
  hilmesh test --replay hilmesh-out/battery-....mcap deploy/scenarios/battery-bumpless.toml
  hilmesh test deploy/scenarios/battery-chapter5.toml deploy/scenarios/battery-station-loss.toml
      (the second says fresh = false: it runs on the rig the first brought up)

One line per check (PASS/FAIL, what was measured, its bound). Exit 0 when every scenario ended
as it expects (a scenario with expect = "fail" must fail), 1 otherwise, 2 on a bad file. Beside
each recording: RUN.verdicts.json and the report RUN.html (not with --replay, which leaves the
run's own beside it)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "test",
        help="run HIL scenarios (steps, verbs, checks) on a rig and judge them on the recording",
        description="Run each scenario on a fresh rig (its own router on a free port), then "
        "judge its checks on the run's recording.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario TOML file(s)")
    p.add_argument("--rig", metavar="FILE", help="the rig (default: the scenario's `rig`)")
    p.add_argument("--replay", metavar="MCAP", help="judge from this recording; run nothing")
    p.add_argument("--junit", metavar="FILE", help="write JUnit XML")
    p.add_argument("--out", metavar="DIR", help="recordings and logs (default: the rig's)")
    p.add_argument(
        "--no-report", action="store_true", help="write no HTML report beside the recording"
    )
    p.set_defaults(func=run)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from hilmesh.rig import check, load_rig
    from hilmesh.scenario.file import ScenarioError, load_scenario
    from hilmesh.scenario.names import checked

    plans = []
    for path in args.scenarios:
        sc = load_scenario(path)
        rig_file = args.rig or sc.rig
        if rig_file is None:
            raise ScenarioError(f"{path}: names no rig (rig = ...), and no --rig given")
        rig = load_rig(rig_file)
        check(rig)
        plans.append((sc, rig, checked(sc, rig)))  # every file checked before anything starts
    outcomes: list[Outcome] = []
    for group in _groups(plans, bool(args.replay)):
        outcomes += _group(args, group)
    _keep(args, outcomes)
    if args.junit:
        from hilmesh.scenario.verdicts import junit

        junit(outcomes, Path(args.junit))
    return 0 if all(o.as_expected for o in outcomes) else 1


Plan = tuple["Scenario", "Rig", dict[str, list["Check"]]]


def _groups(plans: list[Plan], replay: bool) -> list[list[Plan]]:
    """Consecutive scenarios on one rig: each `fresh = false` one joins the group before it when
    both name the same rig file; the groups' durations are checked before anything starts."""
    from hilmesh.scenario.file import ScenarioError

    groups: list[list[Plan]] = []
    for plan in plans:
        sc, rig, _ = plan
        prev = groups[-1][-1] if groups else None
        same = prev is not None and Path(prev[1].path).resolve() == Path(rig.path).resolve()
        if not sc.fresh and same and not replay:
            groups[-1].append(plan)
        else:
            groups.append([plan])
    for g in groups:
        for sc, _, _ in g[:-1]:
            if sc.duration is None:
                raise ScenarioError(
                    f"{sc.path}: a scenario followed by another on the same rig needs a "
                    "duration (when the next one starts)"
                )
    return groups


def _group(args: argparse.Namespace, group: list[Plan]) -> list[Outcome]:
    from hilmesh.scenario.runner import run_live
    from hilmesh.scenario.verdicts import Outcome

    outcomes = [Outcome(sc) for sc, _, _ in group]
    rig = group[0][1]
    if args.replay:
        for o in outcomes:
            o.recording = Path(args.replay)
    else:
        out = Path(args.out or rig.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        names = ", ".join(sc.name for sc, _, _ in group)
        _say(f"hilmesh test: {names}: bringing up rig {rig.name}")
        recording, said = run_live([sc for sc, _, _ in group], rig, out, _say)
        for o in outcomes:
            o.recording, o.verdicts = recording, said.get(o.scenario.name, [])
    for o, (_sc, rig, checks) in zip(outcomes, group, strict=True):
        _judge(o, rig, checks)
    return outcomes


def _judge(outcome: Outcome, rig: Rig, checks: dict[str, list[Check]]) -> None:
    from hilmesh.scenario.recording import load_recording
    from hilmesh.scenario.verdicts import judge_all

    sc = outcome.scenario
    if outcome.recording is None or not outcome.recording.exists():
        from hilmesh.scenario.checks import Verdict

        outcome.verdicts.append(Verdict("recording", False, "no recording of the run", "-"))
    else:
        rec = load_recording(outcome.recording)
        bound = [b for b, cfg in rig.bindings.items() if cfg.station]
        outcome.verdicts += judge_all(sc, checks, rec, bound)
    print(f"scenario {sc.name} ({sc.path}):")
    for v in outcome.verdicts:
        print(f"  {v.line()}")
    n_bad = sum(not v.passed for v in outcome.verdicts)
    expected = " (expected: this scenario must fail)" if sc.expect_fail else ""
    verdict = "FAILED" if outcome.failed else "PASSED"
    print(f"{sc.name}: {verdict}, {n_bad} of {len(outcome.verdicts)} checks failed{expected}")
    if outcome.recording is not None:
        print(f"{sc.name}: recording {outcome.recording}")
    sys.stdout.flush()


def _keep(args: argparse.Namespace, outcomes: list[Outcome]) -> None:
    """The verdicts beside each recording, then its report (unless --no-report)."""
    from hilmesh.scenario.verdicts import save_verdicts

    if args.replay:
        return  # a judgement from the recording alone leaves the run's own verdicts beside it
    save_verdicts(outcomes)
    if args.no_report:
        return
    from hilmesh.report.page import write_report

    done: dict[Path, Path | None] = {}
    for o in outcomes:
        if o.recording is None or not o.recording.exists():
            continue
        if o.recording not in done:
            try:
                done[o.recording] = write_report(o.recording)
            except HilmeshError as exc:
                _say(f"hilmesh test: no report of {o.recording}: {exc}")
                done[o.recording] = None
        o.report = done[o.recording]
        if o.report is not None:
            print(f"{o.scenario.name}: report {o.report}")
    sys.stdout.flush()
