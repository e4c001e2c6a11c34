"""The test report as PDF, made in-process with fpdf2 (no browser): A4 landscape, the report id
and "page n of N" on every page, the figures as images, the tables split across pages with their
headings repeated, and "End of report <id>" last.

Fonts are the DejaVu faces matplotlib ships (fpdf2's core fonts have no ±, η or °), embedded.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from service.store.report.collect import ReportData
from service.store.report.figures import png_bytes
from service.store.report.layout import (
    Block,
    Document,
    FigureBlock,
    Heading,
    KeyValues,
    Paragraph,
    Preformatted,
    Table,
    build,
)

FONT = "DejaVu"
MONO = "DejaVuMono"
#: a figure's height on the page (with its caption it fits a page under its heading)
FIGURE_MM = 120.0
TONES = {"warning": (255, 241, 214), "ok": (230, 244, 230)}


def _font_dir() -> Path:
    import matplotlib

    return Path(matplotlib.get_data_path()) / "fonts" / "ttf"


def _pdf_class() -> Any:
    from fpdf import FPDF

    class ReportPDF(FPDF):
        report_id = ""
        draft = True

        def header(self) -> None:
            self.set_font(FONT, "", 8)
            self.set_text_color(80, 80, 80)
            status = "DRAFT, not approved" if self.draft else "released"
            self.cell(0, 5, f"Report {self.report_id} ({status})", align="L")
            self.cell(0, 5, f"page {self.page_no()} of {{nb}}", align="R")
            self.ln(7)
            self.set_text_color(0, 0, 0)

    return ReportPDF


def _new_pdf(doc: Document) -> Any:
    pdf = _pdf_class()(orientation="L", format="A4")
    pdf.report_id, pdf.draft = doc.report_id, doc.draft
    fonts = _font_dir()
    pdf.add_font(FONT, "", fonts / "DejaVuSans.ttf")
    pdf.add_font(FONT, "B", fonts / "DejaVuSans-Bold.ttf")
    pdf.add_font(MONO, "", fonts / "DejaVuSansMono.ttf")
    pdf.set_title(f"{doc.title}: {doc.report_id}")
    pdf.set_creator("drivebench")
    pdf.set_auto_page_break(True, margin=12)
    pdf.set_margins(12, 10, 12)
    pdf.add_page()
    return pdf


def _heading(pdf: Any, block: Heading) -> None:
    size = {1: 15, 2: 12}.get(block.level, 10)
    if block.level == 1 and pdf.get_y() > pdf.h - 40:
        pdf.add_page()
    pdf.ln(2)
    pdf.set_font(FONT, "B", size)
    pdf.multi_cell(0, size * 0.5, block.text, new_x="LMARGIN", new_y="NEXT")
    pdf.ln(1)


def _paragraph(pdf: Any, block: Paragraph) -> None:
    pdf.set_font(FONT, "", 9)
    fill = block.tone in TONES
    if fill:
        pdf.set_fill_color(*TONES[block.tone])
    pdf.multi_cell(0, 5, block.text, fill=fill, new_x="LMARGIN", new_y="NEXT", padding=1)
    pdf.set_fill_color(255, 255, 255)
    pdf.ln(1)


def _table(
    pdf: Any,
    columns: tuple[str, ...] | None,
    rows: Any,
    *,
    size: float,
    widths: tuple[float, ...] | None = None,
) -> None:
    pdf.set_font(FONT, "", size)
    data = [list(columns)] if columns else []
    data += [list(r) for r in rows]
    with pdf.table(
        data,
        col_widths=widths,
        first_row_as_headings=columns is not None,
        line_height=size * 0.5,
        text_align="LEFT",
        repeat_headings=1,
    ):
        pass
    pdf.ln(2)


def _grid(pdf: Any, columns: tuple[str, ...], rows: Any, *, size: float) -> None:
    """A table of short cells (the points): one line per row, each column as wide as its
    widest cell, the heading repeated on every page. Ten times faster than ``pdf.table``,
    which wraps every cell: a map has thousands."""
    pdf.set_font(FONT, "", size)
    widths = [
        max(pdf.get_string_width(str(c)) for c in (heading, *(r[i] for r in rows))) + 2.0
        for i, heading in enumerate(columns)
    ]
    scale = min(1.0, pdf.epw / sum(widths))
    widths = [w * scale for w in widths]
    line = size * 0.5

    def heading() -> None:
        pdf.set_font(FONT, "B", size)
        pdf.set_fill_color(235, 235, 235)
        for w, c in zip(widths, columns, strict=True):
            pdf.cell(w, line, c, border=1, fill=True)
        pdf.ln(line)
        pdf.set_font(FONT, "", size)
        pdf.set_fill_color(255, 255, 255)

    heading()
    for row in rows:
        if pdf.get_y() + line > pdf.h - pdf.b_margin:
            pdf.add_page()
            heading()
        for w, c in zip(widths, row, strict=True):
            pdf.cell(w, line, c, border=1, align="R")
        pdf.ln(line)
    pdf.ln(2)


def _block(pdf: Any, block: Block) -> None:
    if isinstance(block, Heading):
        _heading(pdf, block)
    elif isinstance(block, Paragraph):
        _paragraph(pdf, block)
    elif isinstance(block, KeyValues):
        _table(pdf, None, block.rows, size=8.5, widths=(1, 4))
    elif isinstance(block, Table) and block.small:
        _grid(pdf, block.columns, block.rows, size=6.5)
        if block.note:
            pdf.set_font(FONT, "", 7)
            pdf.multi_cell(0, 4, block.note, new_x="LMARGIN", new_y="NEXT")
    elif isinstance(block, Table):
        _table(pdf, block.columns, block.rows, size=8)
        if block.note:
            pdf.set_font(FONT, "", 7)
            pdf.multi_cell(0, 4, block.note, new_x="LMARGIN", new_y="NEXT")
    elif isinstance(block, FigureBlock):
        png = png_bytes(block.spec.draw(), dpi=150)
        if pdf.get_y() + FIGURE_MM + 12 > pdf.h - pdf.b_margin:
            pdf.add_page()
        pdf.image(io.BytesIO(png), h=FIGURE_MM, x="C", alt_text=block.spec.caption)
        pdf.set_font(FONT, "", 8)
        pdf.multi_cell(0, 4, block.spec.caption, new_x="LMARGIN", new_y="NEXT")
        pdf.ln(2)
    elif isinstance(block, Preformatted):
        pdf.set_font(MONO, "", 7)
        pdf.set_fill_color(246, 246, 246)
        pdf.multi_cell(0, 3.4, block.text.rstrip(), fill=True, new_x="LMARGIN", new_y="NEXT")
        pdf.set_fill_color(255, 255, 255)
        pdf.ln(2)
    else:
        raise TypeError(f"unknown report block {type(block).__name__}")


def report_pdf(data: ReportData) -> bytes:
    """The report as PDF bytes."""
    doc = build(data)
    pdf = _new_pdf(doc)
    for block, after in zip(doc.blocks, [*doc.blocks[1:], None], strict=True):
        keep_together = isinstance(block, Heading) and isinstance(after, FigureBlock)
        if keep_together and pdf.get_y() + FIGURE_MM + 30 > pdf.h - pdf.b_margin:
            pdf.add_page()
        _block(pdf, block)
    pdf.ln(4)
    pdf.set_font(FONT, "B", 10)
    pdf.cell(0, 6, doc.end_text, align="C")
    return bytes(pdf.output())
