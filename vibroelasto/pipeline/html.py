"""HTML pages: the per-scan report and the batch index, written atomically.

A report is one self-contained page: PNG images are embedded as base64 ``data:`` URIs, so
the file can be mailed or archived alone. The batch index links each scan's report and
shows its elastogram as a thumbnail (relative links, so the batch folder can move).
"""
from __future__ import annotations

import base64
import html
from pathlib import Path

from vibroelasto._util.atomic import write_bytes_atomic

CSS = """
body { font-family: sans-serif; max-width: 1100px; margin: 1em auto; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 2px 8px; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.figs { display: flex; flex-wrap: wrap; gap: 8px; } .figs figure { margin: 0; }
figcaption { font-size: 0.85em; color: #555; max-width: 640px; }
.def { font-size: 0.9em; color: #333; background: #f7f7f7; padding: 4px 8px; }
.failed { color: #a00; } .ok { color: #070; }
pre { background: #f7f7f7; padding: 6px; font-size: 0.8em; overflow-x: auto; }
"""


def esc(text) -> str:
    return html.escape(str(text), quote=True)


def png_data_uri(path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode()


def figure(path, caption: str, *, embed: bool = True, width: int | None = None) -> str:
    """An ``<figure>`` with the PNG at ``path`` (embedded) and its caption."""
    src = png_data_uri(path) if embed else esc(path)
    w = f' width="{width}"' if width else ""
    return (f'<figure><img src="{src}" alt="{esc(caption)}"{w}>'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def table(header, rows, *, left_columns: int = 1) -> str:
    """A table; cells are escaped text, the first ``left_columns`` left-aligned."""
    def cell(tag, i, v):
        cls = ' class="l"' if i < left_columns else ""
        return f"<{tag}{cls}>{esc(v)}</{tag}>"

    head = "".join(cell("th", i, h) for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def page(title: str, sections, *, head_extra: str = "") -> str:
    """A whole HTML page; ``sections`` is a list of ``(heading or None, html fragment)``."""
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{esc(title)}</title>", head_extra, f"<style>{CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>"]
    for heading, fragment in sections:
        if heading:
            parts.append(f"<h2>{esc(heading)}</h2>")
        parts.append(fragment)
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_page(path, title: str, sections, *, head_extra: str = "") -> Path:
    """Write :func:`page` to ``path`` atomically (UTF-8; a file name that is not UTF-8,
    quoted in a message, shows its odd bytes as ``\\udcNN`` rather than stopping the
    page)."""
    write_bytes_atomic(path, page(title, sections, head_extra=head_extra)
                       .encode("utf-8", "backslashreplace"))
    return Path(path)
