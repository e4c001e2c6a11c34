"""The test report of a run (HTML and PDF) and its figures, from the stored run.

``collect_report(repo, run_id)`` reads the run into a ``ReportData``; ``report_html(data)`` and
``report_pdf(data)`` render it. Modules: ``collect`` (the data model), ``layout`` (the content as
blocks, shared by both formats), ``figures`` (matplotlib), ``html``, ``pdf`` (fpdf2), ``units``.
Names load on first use (matplotlib and fpdf2 only when a report is rendered).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.store.report.collect import Lab, ReportData, collect_report
    from service.store.report.html import report_html
    from service.store.report.pdf import report_pdf

_WHERE = {
    "Lab": "service.store.report.collect",
    "ReportData": "service.store.report.collect",
    "collect_report": "service.store.report.collect",
    "report_html": "service.store.report.html",
    "report_pdf": "service.store.report.pdf",
}

__all__ = ["Lab", "ReportData", "collect_report", "report_html", "report_pdf"]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'service.store.report' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
