"""``report.html``: the bench's ``report.md`` as one self-contained page a person opens in a browser.

Every image the report shows is inlined as a ``data:`` URI and the style sheet is in the
page, so the file can be mailed or attached alone: it loads nothing. The page is rendered
from ``report.md`` itself (the Markdown subset :mod:`bench.report` writes: headings,
paragraphs, bullet lists, pipe tables, images, ``code``, ``**bold**``, fenced blocks), so it
always shows the same tables as the Markdown; nothing else is needed to build it.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

__all__ = ["write_html_report", "markdown_to_html", "HTML_FILE"]

HTML_FILE = "report.html"

_STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;
color:#222;line-height:1.45}
table{border-collapse:collapse;margin:0.6em 0 1.2em;font-size:0.85em}
th,td{border:1px solid #ccc;padding:0.25em 0.55em;text-align:left;vertical-align:top}
th{background:#f2f2f2}tr:nth-child(even) td{background:#fafafa}
img{max-width:100%;height:auto;display:block;margin:0.4em 0 1em}
code{background:#f4f4f4;padding:0 0.2em;border-radius:3px}
pre{background:#f7f7f7;padding:0.8em;overflow-x:auto;font-size:0.8em}
h1,h2,h3{margin-top:1.4em}
"""

_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")
_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".gif": "image/gif", ".svg": "image/svg+xml"}


def _data_uri(path: Path) -> str:
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ValueError(f"report image {path}: cannot inline a {path.suffix!r} file; allowed: {sorted(_MIME)}")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _inline(text: str, folder: Path) -> str:
    """One line of Markdown inline markup to HTML (images inlined from ``folder``)."""
    parts, pos = [], 0
    for m in _IMAGE.finditer(text):
        parts.append(_spans(text[pos:m.start()]))
        src = folder / m.group(2)
        if not src.is_file():
            raise FileNotFoundError(f"report.md shows image {m.group(2)!r}, which is not in {folder}")
        parts.append(f'<img alt="{html.escape(m.group(1))}" src="{_data_uri(src)}">')
        pos = m.end()
    parts.append(_spans(text[pos:]))
    return "".join(parts)


def _spans(text: str) -> str:
    out = []
    for i, chunk in enumerate(text.split("`")):  # odd chunks are code
        esc = html.escape(chunk.replace("\\|", "|"))
        if i % 2:
            out.append(f"<code>{esc}</code>")
        else:
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", esc))
    return "".join(out)


def _cells(line: str) -> list[str]:
    body = line.strip()[1:-1] if line.strip().endswith("|") else line.strip()[1:]
    return [c.strip() for c in re.split(r"(?<!\\)\|", body)]


def markdown_to_html(md: str, folder: Path, title: str = "quad_gym benchmark") -> str:
    """A whole HTML page from the Markdown subset of ``report.md``; images read from ``folder``."""
    folder = Path(folder)
    lines = md.splitlines()
    body, para, i = [], [], 0

    def flush():
        if para:
            body.append("<p>" + " ".join(_inline(p, folder) for p in para) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if stripped.startswith("```"):
            flush()
            j = i + 1
            while j < len(lines) and not lines[j].strip().startswith("```"):
                j += 1
            body.append("<pre>" + html.escape("\n".join(lines[i + 1:j])) + "</pre>")
            i = j + 1
            continue
        if not stripped:
            flush()
        elif m := re.match(r"^(#{1,6})\s+(.*)$", stripped):
            flush()
            n = len(m.group(1))
            body.append(f"<h{n}>{_inline(m.group(2), folder)}</h{n}>")
        elif stripped.startswith("|") and i + 1 < len(lines) and re.match(r"^\|[\s:|-]+\|?$", lines[i + 1].strip()):
            flush()
            head = "".join(f"<th>{_inline(c, folder)}</th>" for c in _cells(stripped))
            rows, i = [], i + 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append("<tr>" + "".join(f"<td>{_inline(c, folder)}</td>" for c in _cells(lines[i])) + "</tr>")
                i += 1
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>")
            continue
        elif stripped.startswith("- "):
            flush()
            items = []
            while i < len(lines) and lines[i].strip().startswith("- "):
                items.append(f"<li>{_inline(lines[i].strip()[2:], folder)}</li>")
                i += 1
            body.append("<ul>" + "".join(items) + "</ul>")
            continue
        else:
            para.append(stripped)
        i += 1
    flush()
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{html.escape(title)}"
            f"</title><style>{_STYLE}</style></head>\n<body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_html_report(out) -> Path:
    """``out/report.html`` from ``out/report.md`` and the images it shows; returns its path."""
    out = Path(out)
    page = markdown_to_html((out / "report.md").read_text(encoding="utf-8"), out)
    path = out / HTML_FILE
    path.write_text(page, encoding="utf-8")
    return path
