"""Small HTML builders: escaped text, tables and sections, nothing else (no template engine)."""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence


def esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def table(
    head: Sequence[str],
    rows: Iterable[Sequence[object]],
    cls: str = "",
    row_cls: Sequence[str] | None = None,
    check: str = "",
) -> str:
    """A table of escaped cells; `row_cls` gives each row a class (e.g. pass/fail); `check`
    names the table for the page's layout probe (`data-check`)."""
    attrs = f' class="{esc(cls)}"' if cls else ""
    attrs += f' data-check="{esc(check)}"' if check else ""
    out = [f"<table{attrs}><thead><tr>"]
    out += [f"<th>{esc(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for i, row in enumerate(rows):
        c = f' class="{esc(row_cls[i])}"' if row_cls is not None and i < len(row_cls) else ""
        out.append(f"<tr{c}>" + "".join(f"<td>{esc(x)}</td>" for x in row) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def pairs(items: Iterable[tuple[str, object]], check: str = "") -> str:
    """A two-column table of names and values."""
    return table(("", ""), list(items), cls="kv", check=check)


def section(ident: str, title: str, body: str) -> str:
    return f'<section id="{esc(ident)}"><h2>{esc(title)}</h2>{body}</section>'


def note(text: str) -> str:
    return f'<p class="note">{esc(text)}</p>'
