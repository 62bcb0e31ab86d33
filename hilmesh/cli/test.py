"""`hilmesh test SCENARIO...`: run HIL scenarios on fresh rigs and judge them on the recording;
`--replay MCAP` judges one from a recording alone."""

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

One line per check (PASS/FAIL, what was measured, its bound). Exit 0 when every scenario ended
as it expects (a scenario with expect = "fail" must fail), 1 otherwise, 2 on a bad file."""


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
    p.set_defaults(func=run)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from hilmesh.rig import check, load_rig
    from hilmesh.scenario.file import ScenarioError, load_scenario
    from hilmesh.scenario.names import checked

    if args.replay and len(args.scenarios) != 1:
        raise HilmeshError("--replay judges one scenario")
    plans = []
    for path in args.scenarios:
        sc = load_scenario(path)
        rig_file = args.rig or sc.rig
        if rig_file is None:
            raise ScenarioError(f"{path}: names no rig (rig = ...), and no --rig given")
        rig = load_rig(rig_file)
        check(rig)
        plans.append((sc, rig, checked(sc, rig)))  # every file checked before anything starts
    outcomes = [_one(args, sc, rig, checks) for sc, rig, checks in plans]
    if args.junit:
        from hilmesh.scenario.verdicts import junit

        junit(outcomes, Path(args.junit))
    return 0 if all(o.as_expected for o in outcomes) else 1


def _one(
    args: argparse.Namespace, sc: Scenario, rig: Rig, checks: dict[str, list[Check]]
) -> Outcome:
    from hilmesh.scenario.recording import load_recording
    from hilmesh.scenario.runner import run_live
    from hilmesh.scenario.verdicts import Outcome, judge_all

    outcome = Outcome(sc)
    if args.replay:
        outcome.recording = Path(args.replay)
    else:
        out = Path(args.out or rig.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        _say(f"hilmesh test: {sc.name}: bringing up rig {rig.name}")
        outcome.recording, outcome.verdicts = run_live(sc, rig, out, _say)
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
    return outcome
