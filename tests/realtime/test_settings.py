"""The [realtime] settings and what the OS grants of them (only the syscalls are replaced)."""

from __future__ import annotations

import os

import pytest

from hilmesh.errors import ConfigError
from hilmesh.realtime import grant
from hilmesh.realtime.config import RealtimeConfig, realtime_entry
from hilmesh.realtime.stepstats import StepStats
from hilmesh.realtime.watchdog import spinning


class FakeOS(grant.Syscalls):
    """Records what was asked; refuses what it is told to."""

    def __init__(self, refuse: set[str] | None = None, cpus: set[int] | None = None) -> None:
        super().__init__()
        self.refuse = refuse or set()
        self.cpus = cpus if cpus is not None else {0, 1}
        self.calls: list[tuple[str, object]] = []

    def set_fifo(self, priority: int) -> None:
        if "fifo" in self.refuse:
            raise PermissionError(1, "Operation not permitted")
        self.calls.append(("fifo", priority))

    def set_other(self, tid: int = 0) -> None:
        self.calls.append(("other", tid))

    def policy(self, tid: int = 0) -> int:
        return os.SCHED_FIFO

    def switch_interval(self, seconds: float) -> None:
        self.calls.append(("switch", seconds))

    def set_affinity(self, cpus: set[int]) -> None:
        self.calls.append(("affinity", sorted(cpus)))

    def available_cpus(self) -> set[int]:
        return set(self.cpus)

    def mlockall(self) -> None:
        if "mlock" in self.refuse:
            raise OSError(12, "Cannot allocate memory")
        self.calls.append(("mlockall", None))

    def timer_slack(self, ns: int) -> None:
        self.calls.append(("slack", ns))

    def rtprio_limit(self) -> int:
        return 0

    def memlock_limit(self) -> int:
        return 8 << 20

    def throttle(self) -> str:
        return "RT throttling on (950000 of 1000000 us a second for real-time threads)"


WHERE = "rig.toml"


@pytest.fixture(autouse=True)
def _no_machine_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests read the rig's own priority; the suite's cap is tested on its own below."""
    monkeypatch.delenv(grant.CAP_ENV, raising=False)


def test_the_machine_cap_lowers_the_priority_never_raises_it() -> None:
    rt = RealtimeConfig(enabled=True, priority=50)
    assert grant.priority(rt, {}) == 50
    assert grant.priority(rt, {grant.CAP_ENV: "10"}) == 10
    assert grant.priority(rt, {grant.CAP_ENV: "80"}) == 50
    assert grant.priority(rt, {grant.CAP_ENV: "x"}) == 50
    fake = FakeOS()
    os.environ[grant.CAP_ENV] = "7"
    try:
        assert grant.apply(rt, "host", fake).priority == 7
    finally:
        del os.environ[grant.CAP_ENV]


def test_the_gil_switch_interval_is_set_only_when_asked() -> None:
    fake = FakeOS()
    g = grant.apply(RealtimeConfig(enabled=True, switch_interval_s=2e-4), "host", fake)
    assert ("switch", 2e-4) in fake.calls and "GIL switch interval 200 us" in g.lines[0]
    fake = FakeOS()
    grant.apply(RealtimeConfig(enabled=True), "host", fake)
    assert not [c for c in fake.calls if c[0] == "switch"]


def test_defaults_ask_nothing_of_the_os() -> None:
    rt = realtime_entry({}, WHERE)
    assert rt == RealtimeConfig() and not rt.enabled
    fake = FakeOS()
    g = grant.apply(rt, "host", fake)
    assert fake.calls == [] and not g.fifo and g.lines == []


def test_a_full_table_is_read_in_si() -> None:
    rt = realtime_entry(
        {
            "enabled": True,
            "priority": 70,
            "timer_slack": "10 us",
            "spin": "200 us",
            "max_overruns": 5,
            "grace": "500 ms",
            "cpus": {"host": [1]},
            "switch_interval": "200 us",
        },
        WHERE,
    )
    assert rt.switch_interval_s == pytest.approx(200e-6)
    assert realtime_entry({}, WHERE).switch_interval_s is None
    assert rt.priority == 70 and rt.max_overruns == 5 and rt.cpus == {"host": (1,)}
    assert rt.timer_slack_s == pytest.approx(10e-6) and rt.spin_s == pytest.approx(200e-6)
    assert rt.grace_s == pytest.approx(0.5)
    assert rt.with_enabled(False).enabled is False and rt.with_enabled(None) is rt


@pytest.mark.parametrize(
    ("table", "says"),
    [
        ({"priority": 99}, "realtime.priority: must be a whole number from 1 to 98"),
        ({"priority": True}, "realtime.priority"),
        ({"gc": "off"}, "realtime.gc: must be 'freeze' or 'normal'"),
        ({"spin": "1 A"}, "realtime.spin"),
        ({"spin": "1 s"}, "realtime.spin: must be between 0 and 0.01 s"),
        ({"max_overruns": 0}, "realtime.max_overruns: must be a positive whole number"),
        ({"cpus": {"host": []}}, "realtime.cpus.host: must be a non-empty list"),
        ({"cpus": {"host": [-1]}}, "realtime.cpus.host"),
        ({"prio": 5}, "prio"),
        ({"switch_interval": "1 us"}, "realtime.switch_interval: must be between 10 us and 0.1 s"),
        ({"switch_interval": "5 V"}, "realtime.switch_interval"),
    ],
)
def test_a_bad_entry_is_one_line_naming_it(table: dict[str, object], says: str) -> None:
    with pytest.raises(ConfigError) as err:
        realtime_entry(table, WHERE)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_granted_settings_are_asked_in_order_and_said() -> None:
    fake = FakeOS()
    rt = RealtimeConfig(enabled=True, priority=60, cpus={"host": (1,)})
    g = grant.apply(rt, "host", fake)
    assert fake.calls == [("affinity", [1]), ("fifo", 60), ("mlockall", None), ("slack", 50000)]
    assert g.fifo and g.locked and g.cpus == (1,) and not g.refused
    (line,) = g.lines
    assert "SCHED_FIFO 60" in line and "cpus [1]" in line and "RT throttling on" in line


def test_a_refusal_is_one_line_with_how_to_grant_it_then_normal_priority() -> None:
    fake = FakeOS(refuse={"fifo", "mlock"}, cpus={0})
    rt = RealtimeConfig(enabled=True, cpus={"host": (1,)})
    g = grant.apply(rt, "host", fake)
    assert not g.fifo and not g.locked and g.cpus == ()
    text = "\n".join(g.lines)
    assert "normal priority" in g.lines[0]
    assert "LimitRTPRIO=50" in text and "LimitMEMLOCK=infinity" in text
    assert "this machine offers [0]" in text and text.count("going on without it") == 3


def test_required_real_time_refuses_to_start() -> None:
    rt = RealtimeConfig(enabled=True, required=True)
    with pytest.raises(grant.RealtimeRefused, match="SCHED_FIFO priority 50 refused"):
        grant.apply(rt, "host", FakeOS(refuse={"fifo"}))


def test_background_threads_go_back_to_normal_priority() -> None:
    fake = FakeOS()
    grant.background(fake)
    assert fake.calls == [("other", 0)]


def test_step_stats_count_late_steps_and_consecutive_overruns() -> None:
    st = StepStats(["battery", "motor"], realtime=True, max_overruns=3, grace_steps=2)
    assert st.step(0, 100_000, 0, ()) == []
    assert st.step(1, 900_000, 0, ["battery"]) == []
    assert st.step(2, 900_000, 0, ["battery"]) == []
    assert st.step(3, 900_000, 2_000_000, ["battery"]) == ["battery"]  # third in a row
    assert st.step(4, 900_000, 0, ["battery", "motor"]) == []  # counted once only
    assert st.step(5, 1_200_000, 200_000, ()) == []  # in time, but its work overran
    st.answered_late(3_500_000)
    c = st.summary()
    assert c["steps"] == 6 and c["late"] == 5
    assert c["late_by_binding"] == {"battery": 4, "motor": 1}
    assert c["late_max_ms"] == 3.5 and c["tet_max_us"] == 1200.0


def test_overruns_in_the_grace_are_counted_but_not_acted_on() -> None:
    st = StepStats(["b"], realtime=True, max_overruns=2, grace_steps=10)
    assert [st.step(k, 1, 0, ["b"]) for k in range(4)] == [[], [], [], []]
    assert st.late == 4


def test_stats_go_out_in_blocks_and_the_rest_at_the_end() -> None:
    st = StepStats(["b"], realtime=True)
    for k in range(250):
        st.step(100 + k, 1000, 0, ())
    first = st.block()
    assert first is not None and first["k0"] == 100 and len(first["tet_us"]) == 200
    assert st.block() is None
    last = st.block(final=True)
    assert last is not None and last["k0"] == 300 and len(last["late_us"]) == 50
    assert st.block(final=True) is None


def test_a_thread_that_ran_its_whole_window_is_spinning() -> None:
    before = {1: (0, 10.0), 2: (0, 10.0), 3: (0, 10.0)}
    now = {1: (99_000_000, 10.1), 2: (20_000_000, 10.1), 3: (10**9, 10.05), 4: (5, 10.1)}
    assert spinning(before, now, limit=0.1) == [1]  # 3's window was too short, 4 is new
