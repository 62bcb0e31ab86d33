"""`hilmesh report`: the page of a recording (written through the recorder's own McapLog, with a
rig's metadata, markers, a fault and kept verdicts), read back as HTML and rendered by a real
headless Chromium where one is installed."""

from __future__ import annotations

import base64
import os
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

from hilmesh.mesh.codec import encode_obj, make_event
from hilmesh.record.meta import rig_metadata, software_versions
from hilmesh.rig import load_rig
from hilmesh.scenario.checks import Verdict
from hilmesh.scenario.file import load_scenario
from hilmesh.scenario.verdicts import Outcome, save_verdicts
from tests.record.synth import STEP_NS, T0, battery_run, write_log

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "deploy" / "scenarios"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PNG = b"\x89PNG\r\n\x1a\n"


def _event(kind: str, k: int, **kw: object) -> tuple[str, bytes, int, int]:
    t = T0 + k * STEP_NS + 5000
    return (
        "hil/battery-scenario/event/coordinator",
        encode_obj(make_event(kind, "coordinator", k=k, **kw)),
        t,
        t,
    )


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """400 steps of a battery binding: on the hardware to step 250, a fault there, the model
    after; two markers; the verdicts of a scenario kept beside it (one pass, one fail)."""
    rig = load_rig(SCEN / "battery-slow.toml")
    meta = {**rig_metadata(rig), "hilmesh.software": software_versions()}
    msgs = battery_run(400, hardware_until=250, rig="battery-scenario", offset=0.5)
    msgs += [
        _event("marker", 50, text="step 1: mark (on the hardware)"),
        _event("marker", 200, text="step 2: kill cycler"),
        _event("fault", 250, binding="battery", station="cycler", reason="no measurement"),
        _event("attached", 0, binding="battery", hardware="odyssey-pc680", inputs={"I": 0.359}),
    ]
    msgs.sort(key=lambda m: m[2])
    path = write_log(tmp_path, msgs, prefix="battery-scenario", metadata=meta)
    o = Outcome(load_scenario(SCEN / "battery-station-loss.toml"), recording=path)
    o.verdicts = [
        Verdict(
            "step 2: kill cycler: event fault battery within 2 s", True, "fault after 0.1 s", "2 s"
        ),
        Verdict("step 3: every step on the model", False, "battery 3 of 99 steps", ">= 100.0%"),
    ]
    save_verdicts([o])
    return path


class _Page(HTMLParser):
    """The parts of the page the tests look at: data-check elements, rows, images, links."""

    def __init__(self) -> None:
        super().__init__()
        self.checks: dict[str, dict[str, str]] = {}
        self.rows: list[tuple[str, list[str]]] = []
        self.images: list[dict[str, str]] = []
        self.urls: list[str] = []
        self.body: dict[str, str] = {}
        self._row: tuple[str, list[str]] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if "data-check" in a:
            self.checks[a["data-check"]] = a
        self.urls += [
            a[k] for k in ("src", "href") if k in a and not a[k].startswith(("data:", "#"))
        ]
        if tag == "img":
            self.images.append(a)
        if tag == "body":
            self.body = a
        if tag == "tr":
            self._row = (a.get("class", ""), [])
        if tag == "td":
            self._cell = []

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._cell is not None and self._row is not None:
            self._row[1].append("".join(self._cell))
            self._cell = None
        if tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None


def _parse(text: str) -> _Page:
    p = _Page()
    p.feed(text)
    return p


def _report(recording: Path, out: Path) -> str:
    r = subprocess.run(
        [sys.executable, "-m", "hilmesh", "report", str(recording), "--html", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert f"hilmesh report: {out}" in r.stdout
    return out.read_text(encoding="utf-8")


def test_page_holds_verdicts_numbers_plot_events_rig_and_versions(
    recording: Path, tmp_path: Path
) -> None:
    page = _parse(_report(recording, tmp_path / "r.html"))
    verdicts = [(cls, cells) for cls, cells in page.rows if cls in ("pass", "fail")]
    assert [c for c, _ in verdicts] == ["pass", "fail"]
    assert verdicts[1][1][:3] == [
        "FAIL",
        "step 3: every step on the model",
        "battery 3 of 99 steps",
    ]
    assert "overall" in page.checks and "fail" in page.checks["overall"].get("class", "")
    analysis = [cells for _c, cells in page.rows if cells and cells[0].startswith("battery.V")]
    assert analysis and analysis[0][1] == "250"  # the hardware's steps only
    assert analysis[0][2].startswith("0.5")  # the offset: the bias
    assert any(c == "fault" and "no measurement" in cells[-1] for c, cells in page.rows)
    assert any(cells[-1:] == ["step 2: kill cycler"] for _c, cells in page.rows)  # the markers
    kv = {cells[0]: cells[1] for _c, cells in page.rows if len(cells) == 2}
    assert kv["prototype"] == "deka-6tagm-pack30" and kv["gain, input: I"] == "0.359"
    assert kv["name"] == "battery-scenario" and kv["hilmesh"]  # the rig, the software
    assert len(page.images) == 1 and page.images[0]["data-check"] == "plot:battery"
    src = page.images[0]["src"]
    assert src.startswith("data:image/png;base64,")
    assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG
    assert page.urls == []  # self-contained: nothing fetched from anywhere


def test_hilmesh_report_writes_beside_the_recording_and_says_a_bad_file(recording: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "hilmesh", "report", str(recording)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 0 and recording.with_suffix(".html").exists(), r.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "hilmesh", "report", str(recording.with_name("none.mcap"))],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no such file" in bad.stderr


def _chromium(*args: str) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={profile}",
                "--window-size=1200,2400",
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=120,
            env=dict(os.environ, HOME=profile),
        )


@pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium installed (Debian: apt-get install chromium)"
)
def test_page_renders_in_a_headless_browser(recording: Path, tmp_path: Path) -> None:
    html = tmp_path / "r.html"
    _report(recording, html)
    dom = _chromium("--virtual-time-budget=5000", "--dump-dom", html.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    page = _parse(dom.stdout)
    assert page.body.get("data-laid-out") == "yes", "the page's script never ran"
    w, h = (int(x) for x in page.checks["verdicts"]["data-box"].split("x"))
    assert w > 200 and h > 40  # the verdict table laid out, both rows
    img = page.checks["plot:battery"]
    nat_w, nat_h = (int(x) for x in img["data-rendered"].split("x"))  # "no" if not decoded
    assert nat_w > 300 and nat_h > 300
    assert int(img["data-box"].split("x")[1]) > 100

    shot = tmp_path / "shot.png"
    r = _chromium(f"--screenshot={shot}", html.as_uri())
    assert r.returncode == 0 and shot.exists(), r.stderr[-2000:]
    import matplotlib.image as mpimg

    pixels = mpimg.imread(shot)[..., :3]
    inked = (pixels < 0.9).any(axis=2)
    assert inked.mean() > 0.02  # text, tables and the figure drawn; a blank page is ~0
    assert inked[:, : pixels.shape[1] // 2].any(axis=1).sum() > pixels.shape[0] // 3
