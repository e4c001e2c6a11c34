"""The test report as one self-contained HTML page: styles inline, figures as PNG data URIs, no
script and no external reference (it opens offline and prints as it shows)."""

from __future__ import annotations

import base64
from html import escape

from service.store.report.collect import ReportData
from service.store.report.figures import png_bytes
from service.store.report.layout import (
    Block,
    FigureBlock,
    Heading,
    KeyValues,
    Paragraph,
    Preformatted,
    Table,
    build,
)

STYLE = """
body { font-family: "DejaVu Sans", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 75em; color: #111; font-size: 14px; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; border-bottom: 1px solid #999;
     margin-top: 1.8em; } h3 { font-size: 1.05em; }
table { border-collapse: collapse; margin: 0.6em 0; }
th, td { border: 1px solid #bbb; padding: 2px 6px; text-align: left; vertical-align: top; }
th { background: #eee; }
table.kv th { width: 16em; }
table.small { font-size: 11px; } table.small td { text-align: right; }
p.warning { background: #fff1d6; border-left: 4px solid #d98a00; padding: 0.4em 0.8em; }
p.ok { background: #e6f4e6; border-left: 4px solid #2e8b2e; padding: 0.4em 0.8em; }
pre { background: #f6f6f6; padding: 0.6em; font-size: 12px; overflow-x: auto; }
figure { margin: 1em 0; } figure img { max-width: 100%; }
figcaption { font-size: 12px; color: #333; }
header.id, footer.end { font-size: 12px; color: #444; }
footer.end { margin-top: 2em; border-top: 1px solid #999; padding-top: 0.5em; }
"""


def _block(block: Block) -> str:
    if isinstance(block, Heading):
        level = min(block.level + 1, 4)
        return f"<h{level}>{escape(block.text)}</h{level}>"
    if isinstance(block, Paragraph):
        cls = f' class="{block.tone}"' if block.tone != "normal" else ""
        return f"<p{cls}>{escape(block.text)}</p>"
    if isinstance(block, KeyValues):
        rows = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in block.rows)
        return f'<table class="kv">{rows}</table>'
    if isinstance(block, Table):
        head = "".join(f"<th>{escape(c)}</th>" for c in block.columns)
        body = "".join(
            "<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in block.rows
        )
        cls = ' class="small"' if block.small else ""
        note = f"<p><small>{escape(block.note)}</small></p>" if block.note else ""
        return f"<table{cls}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}"
    if isinstance(block, FigureBlock):
        png = base64.b64encode(png_bytes(block.spec.draw())).decode("ascii")
        return (
            f'<figure id="{escape(block.spec.name)}"><img alt="{escape(block.spec.caption)}" '
            f'src="data:image/png;base64,{png}"><figcaption>{escape(block.spec.caption)}'
            "</figcaption></figure>"
        )
    if isinstance(block, Preformatted):
        return f"<pre>{escape(block.text)}</pre>"
    raise TypeError(f"unknown report block {type(block).__name__}")


def report_html(data: ReportData) -> str:
    """The report as HTML text (UTF-8)."""
    doc = build(data)
    body = "\n".join(_block(b) for b in doc.blocks)
    status = "DRAFT (not approved)" if doc.draft else "released"
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(doc.title)}: {escape(doc.report_id)}</title>"
        f"<style>{STYLE}</style></head><body>\n"
        f'<header class="id">Report {escape(doc.report_id)}: {status}</header>\n'
        f"{body}\n"
        f'<footer class="end">{escape(doc.end_text)}</footer>\n'
        "</body></html>\n"
    )
