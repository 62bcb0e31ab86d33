"""The CPU each test costs, beside the wall-clock durations pytest prints: the suite's time on two
cores is bounded by its CPU, and most of that is spent in the processes the tests start.

Each test's CPU is its worker's own (user + system) over setup, call and teardown, plus that of
the children it reaped meanwhile (`RUSAGE_CHILDREN`: the daemons a test starts are reaped at its
teardown, and each reaps its own children, so a rig's every process is counted). A process left
to init is not counted. The worker passes the figure on in the teardown report's user
properties; the end of the run prints the total and the 20 most costly tests.
"""

from __future__ import annotations

import resource
from collections.abc import Generator
from typing import Any

import pytest

KEY = "cpu_s"
SHOWN = 20
_costs: list[tuple[float, float, str]] = []  # (self, children, nodeid), in the controller


def _now() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator[None]:
    """The CPU counters as the test begins (its setup included)."""
    item.stash[_START] = _now()
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> Generator[None]:
    """The test's CPU once its teardown ran, in the item's user properties: the teardown report,
    made next, carries them (and a parallel worker sends it to the controller)."""
    yield
    start = item.stash.get(_START, None)
    if start is not None:
        own, kids = _now()
        item.user_properties.append((KEY, (own - start[0], kids - start[1])))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Gathered where the summary is printed."""
    for key, value in report.user_properties:
        if key == KEY:
            own, kids = value
            _costs.append((float(own), float(kids), report.nodeid))


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """The total, and the costliest tests with their own and their children's share."""
    if not _costs:
        return
    own = sum(c[0] for c in _costs)
    kids = sum(c[1] for c in _costs)
    tr = terminalreporter
    tr.write_sep("=", f"most CPU: {min(SHOWN, len(_costs))} of {len(_costs)} tests")
    tr.write_line(
        f"all tests: {own + kids:.0f} CPU-s ({own:.0f} in the workers, {kids:.0f} in children)"
    )
    for o, k, nodeid in sorted(_costs, key=lambda c: -(c[0] + c[1]))[:SHOWN]:
        tr.write_line(f"{o + k:7.2f}s cpu ({o:6.2f} + {k:6.2f} children) {nodeid}")


_START = pytest.StashKey[tuple[float, float]]()
