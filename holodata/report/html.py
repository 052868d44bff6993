"""One self-contained HTML page: inline CSS, images and videos as data: URIs, no script, nothing fetched.

A page is a title and a list of `Section`s; a section's body is HTML built with the helpers here, which
escape every piece of text they are given.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from holodata.core.files import atomic_write

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#222;background:#f6f7f9}
main{max-width:1180px;margin:0 auto;padding:18px 28px 40px}
h1{font-size:22px;margin:6px 0 2px} h2{font-size:18px;margin:28px 0 6px;border-bottom:1px solid #d8dbe0;
padding-bottom:3px} h3{font-size:15px;margin:16px 0 4px}
p.note{color:#555;margin:4px 0 10px;max-width:900px}
table{border-collapse:collapse;background:#fff;margin:6px 0 12px;font-variant-numeric:tabular-nums}
th,td{border:1px solid #d8dbe0;padding:4px 9px;text-align:left;vertical-align:top}
th{background:#eef0f3;font-weight:600} td.n{text-align:right;white-space:nowrap}
tr.total td{font-weight:600;background:#f2f4f7}
.accept{color:#2a7a3b}.warn{color:#a86300}.reject,.error{color:#b3261e;font-weight:600}
.grid{display:flex;flex-wrap:wrap;gap:10px} .grid figure{margin:0;background:#fff;border:1px solid #d8dbe0;
padding:4px} figcaption{font-size:12px;color:#555;text-align:center;max-width:320px;overflow-wrap:anywhere}
img{display:block;max-width:100%} video{display:block;max-width:480px;background:#000}
details{margin:8px 0} summary{cursor:pointer;color:#333;font-weight:600}
"""


@dataclass(frozen=True)
class Section:
    """A titled part of the page; `body` is HTML."""

    title: str
    body: str


def esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def figure(png: bytes, caption: str, width: int | None = None, shown: bool = True) -> str:
    """An embedded PNG; `caption` is its alt text, and shown below it unless `shown` is False (a plot that
    carries its own title); `width` in CSS pixels (default: the image's own)."""
    size = f' width="{width}"' if width else ""
    under = f"<figcaption>{esc(caption)}</figcaption>" if shown else ""
    return f'<figure><img src="{data_uri(png, "image/png")}" alt="{esc(caption)}"{size}>{under}</figure>'


def video(mp4: bytes, caption: str, poster: bytes | None = None) -> str:
    """An embedded MP4 with controls, looping; `poster` (PNG) is shown until it plays."""
    still = f' poster="{data_uri(poster, "image/png")}"' if poster else ""
    return (f'<figure><video controls loop muted preload="metadata"{still} src="{data_uri(mp4, "video/mp4")}">'
            f"</video><figcaption>{esc(caption)}</figcaption></figure>")


def grid(items: Sequence[str]) -> str:
    return f'<div class="grid">{"".join(items)}</div>'


def note(text: str) -> str:
    return f'<p class="note">{esc(text)}</p>'


def fmt(value: object, digits: int = 4) -> str:
    """A table cell's text: floats to `digits` significant digits, missing values as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


@dataclass(frozen=True)
class Mark:
    """A table cell drawn in a CSS class of the page's (accept, warn, reject, error)."""

    value: object
    css: str


def table(headers: Sequence[str], rows: Sequence[Sequence[object]], total_last: bool = False) -> str:
    """A table of `rows` (cells: text, numbers, right-aligned, or `Mark`s). `total_last`: the last row is a
    total, in bold."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for cell in row:
            value, css = (cell.value, cell.css) if isinstance(cell, Mark) else (cell, None)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                css = "n"
            cells.append(f'<td class="{esc(css)}">' if css else "<td>")
            cells.append(f"{esc(fmt(value))}</td>")
        tr = ' class="total"' if total_last and i == len(rows) - 1 else ""
        body.append(f"<tr{tr}>{''.join(cells)}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def page(title: str, subtitle: str, sections: Sequence[Section]) -> str:
    parts = [f"<h2>{esc(s.title)}</h2>{s.body}" for s in sections]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\"><title>{esc(title)}</title>"
            f"<style>{_CSS}</style></head><body><main><h1>{esc(title)}</h1>{note(subtitle)}"
            f"{''.join(parts)}</main></body></html>\n")


def write_page(path: str | os.PathLike, text: str) -> Path:
    path = Path(path)
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
