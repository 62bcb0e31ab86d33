"""A run's report page: the sections in order, inline CSS, one small inline script.

The script only records what the browser laid out (each `data-check` element's box, each
figure's decoded size) into the DOM, so a headless browser's `--dump-dom` shows whether the
verdict table and every figure really rendered; the page reads the same without it.
"""

from __future__ import annotations

from pathlib import Path

from hilmesh import __version__
from hilmesh.errors import HilmeshError
from hilmesh.report import figures, sections
from hilmesh.report.html import esc
from hilmesh.report.run import RunData, load_run

CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em auto;max-width:72em;color:#222;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;margin-top:1.6em}
h3{font-size:1.05em;margin:1em 0 .3em}
table{border-collapse:collapse;margin:.4em 0;font-size:13px}
td,th{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:top}
th{background:#f3f3f3}table.kv td:first-child{color:#555;white-space:nowrap}
table.kv thead{display:none}
tr.pass td:first-child{background:#d8f0d8;font-weight:bold}
tr.fail td:first-child{background:#f6d0d0;font-weight:bold}tr.fail{background:#fff4f4}
tr.fault{background:#fde4e4}
p.overall{font-size:1.1em;font-weight:bold;padding:.4em .6em;display:inline-block}
p.overall.pass{background:#d8f0d8}p.overall.fail{background:#f6d0d0}
p.overall.none{background:#eee}
p.note{color:#666;margin:.2em 0}
figure{margin:1em 0}img.plot{max-width:100%;border:1px solid #ddd}
figcaption{color:#555;font-size:12px}nav a{margin-right:1em}
"""

SCRIPT = """
addEventListener('load', function () {
  document.querySelectorAll('[data-check]').forEach(function (el) {
    var r = el.getBoundingClientRect();
    el.setAttribute('data-box', Math.round(r.width) + 'x' + Math.round(r.height));
    if (el.tagName === 'IMG') {
      el.setAttribute('data-rendered', el.complete && el.naturalWidth > 0 ?
        el.naturalWidth + 'x' + el.naturalHeight : 'no');
    }
  });
  document.body.setAttribute('data-laid-out', 'yes');
});
"""

ORDER = (
    ("summary", "Run"),
    ("verdicts", "Verdicts"),
    ("analysis", "Numbers"),
    ("plots", "Plots"),
    ("markers", "Markers"),
    ("events", "Events"),
    ("rig", "Rig"),
    ("bindings", "Ratings and gains"),
    ("versions", "Versions"),
)


def build_page(run: RunData) -> str:
    """The whole page as one string."""
    body = [
        sections.summary(run),
        sections.verdicts(run),
        sections.analysis(run),
        figures.figures(run),
        sections.markers(run),
        sections.events(run),
        sections.rig(run),
        sections.bindings(run),
        sections.versions(run),
    ]
    nav = "".join(f'<a href="#{i}">{esc(t)}</a>' for i, t in ORDER)
    title = f"hilmesh report: {run.path.name}"
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>'
        f"<style>{CSS}</style><script>{SCRIPT}</script></head><body>"
        f'<h1>{esc(title)}</h1><p class="note">hilmesh {esc(__version__)}, from '
        f"{esc(run.path)}</p><nav>{nav}</nav>{''.join(body)}</body></html>"
    )


def report_path(recording: Path) -> Path:
    """Where a recording's report goes by default: beside it, `RUN.html`."""
    return recording.with_suffix(".html")


def write_report(recording: str | Path, out: str | Path | None = None) -> Path:
    """Write the report of a recording (to `out`, default beside it); its path."""
    rec = Path(recording)
    target = Path(out) if out is not None else report_path(rec)
    page = build_page(load_run(rec))
    try:
        target.write_text(page, encoding="utf-8")
    except OSError as exc:
        raise HilmeshError(f"cannot write {target}: {exc.strerror or exc}") from None
    return target
