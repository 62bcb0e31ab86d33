"""`hilmesh report MCAP [--html OUT]`: a run's report, one self-contained HTML page."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="one self-contained HTML page of a run: verdicts, numbers, plots, events, rig",
        description="Write a run's report: the scenario verdicts kept beside the recording "
        "(RUN.verdicts.json, from `hilmesh test`), the `hilmesh analyze` numbers, the plots "
        "with the spans on the model and in fault shaded and the markers drawn, the events, "
        "markers, rig, ratings, gains, software and instruments. One HTML file, no external "
        "URL (inline CSS, figures as base64 PNG).",
        epilog="examples:\n"
        "  hilmesh report hilmesh-out/battery-....mcap     # writes hilmesh-out/battery-....html\n"
        "  hilmesh report run.mcap --html /tmp/run.html",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="MCAP", help="the recording")
    p.add_argument("--html", metavar="OUT", help="where to write the page (default: RUN.html)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.report.page import write_report

    out = write_report(args.file, args.html)
    print(f"hilmesh report: {out}")
    return 0
