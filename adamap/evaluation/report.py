"""report.html: every figure (PNG beside it) and every table, with the checks on the targets."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

from adamap.evaluation.checks import Check


@dataclass
class Section:
    """A heading, a paragraph, figures (file names beside report.html) and tables (headers, rows)."""

    title: str
    text: str = ""
    figures: list[str] = field(default_factory=list)
    tables: list[tuple[str, tuple[list[str], list[list[str]]]]] = field(default_factory=list)


STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.6em 0;font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px;text-align:right}
th{background:#eee}td:first-child{text-align:left}img{max-width:100%;border:1px solid #ddd;margin:4px 0}
.pass{color:#070;font-weight:bold}.fail{color:#b00;font-weight:bold}.na{color:#777}.note{color:#555;font-size:13px}"""


def table_html(caption: str, table: tuple[list[str], list[list[str]]]) -> str:
    headers, rows = table
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><caption>{html.escape(caption)}</caption><tr>{head}</tr>{body}</table>"


def checks_html(items: list[Check]) -> str:
    rows = []
    for item in items:
        verdict, css = {True: ("pass", "pass"), False: ("fail", "fail"), None: ("not computable", "na")}[item.passed]
        rows.append(f"<tr><td>{html.escape(item.name)}</td><td>{html.escape(item.target)}</td>"
                    f"<td>{html.escape(item.computed)}</td><td class='{css}'>{verdict}</td></tr>")
    return ("<table><tr><th>check</th><th>target</th><th>computed</th><th>verdict</th></tr>" + "".join(rows) + "</table>")


def section_html(section: Section) -> str:
    parts = [f"<h2>{html.escape(section.title)}</h2>"]
    if section.text:
        parts.append(f"<p class='note'>{html.escape(section.text)}</p>")
    parts += [f"<img src='{html.escape(name)}' alt='{html.escape(name)}'>" for name in section.figures]
    parts += [table_html(caption, table) for caption, table in section.tables]
    return "\n".join(parts)


def write_report(path: Path, *, title: str, intro: str, checks: list[Check], sections: list[Section]) -> Path:
    """Write report.html; figure names in `sections` are relative to its folder."""
    body = [f"<h1>{html.escape(title)}</h1>", f"<p class='note'>{html.escape(intro)}</p>",
            "<h2>Checks on the targets</h2>", checks_html(checks)]
    body += [section_html(s) for s in sections]
    path = Path(path)
    path.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                    f"<style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    return path
