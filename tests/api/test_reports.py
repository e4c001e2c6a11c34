"""The test report (HTML and PDF) and the MDF4 export of runs of shipped sequences on the
simulator, on SQLite and PostgreSQL, read back by the tools a lab uses: an HTML parser, pypdf
for the pages' text, pypdfium2 for their pixels, asammdf for the MDF4 file."""

from __future__ import annotations

import base64
import io
import re
from collections.abc import Callable
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from tests.api.conftest import Api

LAB = {"lab_name": "Drive Test Lab 3", "lab_address": "Hall B, 1 Bench Street"}
#: the items of ISO/IEC 17025 7.8.2.1 the report names, as row headings
ISO_ITEMS = (
    "Title",
    "Laboratory",
    "Laboratory address",
    "Report id",
    "Place of test",
    "Customer",
    "Method",
    "Item tested",
    "Test started",
    "Test ended",
    "Date of issue",
    "Results",
    "Deviations from the method",
    "Authorised by",
)
SECTIONS = (
    "1 Report identification (ISO/IEC 17025 7.8.2.1)",
    "2 Method: the sequence and its plan as run",
    "3 Bench, item and sensors",
    "Sensors and calibration certificates",
    "Identified parameters",
    "4 Results: maps, envelope, temperature rise",
    "5 Results: every point",
    "6 Events and alarms",
    "7 Deviations from the method",
    "8 Approval",
)


class Page(HTMLParser):
    """What a browser would fetch from the page, its table cells and its text."""

    def __init__(self) -> None:
        super().__init__()
        self.references: list[str] = []
        self.images: list[str] = []
        self.rows: list[list[str]] = []
        self.text: list[str] = []
        self.tags: set[str] = set()
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        for name, value in attrs:
            if name in ("src", "href", "action", "srcset", "poster", "data") and value:
                self.references.append(value)
                if tag == "img":
                    self.images.append(value)
        if tag == "tr":
            self.rows.append([])
        if tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data: str) -> None:
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)

    def row(self, heading: str) -> list[str]:
        return next(r for r in self.rows if r and r[0] == heading)


def parse(html: str) -> Page:
    page = Page()
    page.feed(html)
    return page


def finished_run(api: Api, library: str) -> dict:
    run = api.start(library=library)
    assert api.run_next()
    state = api.get(f"/runs/{run['id']}").json()
    assert state["state"] == "completed", state["reason"]
    return state


def utc(text: str) -> str:
    """The API's ISO time as the report writes it."""
    return text[:19].replace("T", " ") + " UTC"


def pdf_pages(pdf: bytes) -> tuple[list[str], list[np.ndarray]]:
    """Each page's text (pypdf) and pixels (pypdfium2, grey levels 0..255)."""
    import pypdfium2 as pdfium
    from pypdf import PdfReader

    texts = [page.extract_text() for page in PdfReader(io.BytesIO(pdf)).pages]
    doc = pdfium.PdfDocument(pdf)
    pixels = [np.asarray(doc[i].render(scale=1.0).to_pil().convert("L")) for i in range(len(doc))]
    doc.close()
    return texts, pixels


def check_pdf(pdf: bytes, report_id: str, *expected: str) -> list[str]:
    assert pdf.startswith(b"%PDF-")
    texts, pixels = pdf_pages(pdf)
    n = len(texts)
    assert n == len(pixels) >= 3
    for i, (text, grey) in enumerate(zip(texts, pixels, strict=True), start=1):
        flat = " ".join(text.split())
        assert report_id in flat, f"page {i} does not name the report"
        assert f"page {i} of {n}" in flat, f"page {i}: no 'page {i} of {n}'"
        body = grey[int(0.08 * grey.shape[0]) :]  # below the running header
        inked = float((body < 200).mean())
        # a page with only its running header has none; the sparsest real page (the report's
        # last lines alone) about 0.002
        assert inked > 0.0005, f"page {i} is blank below its header ({inked:.4f} inked)"
    assert f"End of report {report_id}" in " ".join(texts[-1].split())
    everything = " ".join(" ".join(texts).split())
    for item in expected:
        assert item in everything, f"the PDF does not show {item!r}"
    return texts


def test_the_report_of_the_shipped_map(make_api: Callable[..., Api], tmp_path: Path) -> None:
    api = make_api(**LAB)
    run = finished_run(api, "efficiency_map")
    run_id = run["id"]
    points = api.get(f"/runs/{run_id}/points").json()
    assert len(points) == 105

    r = api.get(f"/runs/{run_id}/report.html")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/html")
    html = r.text
    page = parse(html)
    # self-contained: nothing to fetch, no script, no URL anywhere
    assert page.references and all(ref.startswith("data:") for ref in page.references)
    assert "script" not in page.tags and "link" not in page.tags
    assert "://" not in html and "url(" not in html and "@import" not in html
    for item in ISO_ITEMS:
        assert page.row(item)[1].strip(), f"{item}: empty"
    (report_id,) = set(re.findall(r"DB-R\d{6}-[0-9A-F]{8}", page.row("Report id")[1]))
    assert page.row("Laboratory")[1] == LAB["lab_name"]
    assert page.row("Laboratory address")[1] == LAB["lab_address"]
    assert page.row("Place of test")[1] == f"bench sim-1, {LAB['lab_address']}"
    assert page.row("Test started")[1] == utc(run["started_at"])
    assert page.row("Test ended")[1] == utc(run["ended_at"])
    assert "efficiency_map version 1" in page.row("Method")[1]
    assert page.row("Authorised by")[1] == "not approved (draft)"
    # the simulated bench declares its sensors: every point states its U95
    assert "expanded uncertainty U95 (k = 2) per point" in page.row("Results")[1]
    text = " ".join(page.text)
    for section in SECTIONS:
        assert section in text, section
    # the simulated bench declares its sensors' error bounds but no certificate is registered:
    # the channels are listed, none claimed in date or past due
    assert "Sensors and calibration certificates" in text and "torque_nm" in text
    assert "in date" not in text and "PAST DUE" not in text
    assert "Identified parameters: not declared" in text
    assert "DRAFT, not approved" in text
    # three figures, each a PNG: efficiency map, loss map, envelope
    assert len(page.images) == 3
    for src in page.images:
        assert base64.b64decode(src.split(",", 1)[1]).startswith(b"\x89PNG\r\n\x1a\n")
    # every point in the table, its values as the API gives them
    header = next(row for row in page.rows if row and row[0] == "#")
    table = {row[0]: dict(zip(header, row, strict=True)) for row in page.rows if row[0].isdigit()}
    assert sorted(map(int, table)) == sorted(p["index"] for p in points)
    for p in points:
        row = table[str(p["index"])]
        assert row["η (%)"] == f"{100 * p['efficiency']:.2f}"
        assert row["P mech (W)"] == f"{p['p_mech_w']:.1f}"
        assert row["loss (W)"] == f"{p['p_elec_w'] - p['p_mech_w']:.1f}"
        assert row["U95 (%)"] == f"{100 * p['efficiency_u95']:.2f}"  # as the API gives it
        assert row["steady"] == ("yes" if p["steady"] else "NO")
    assert "None: the run completed every planned point in steady state." in text

    pdf = api.get(f"/runs/{run_id}/report.pdf")
    assert pdf.status_code == 200 and pdf.headers["content-type"] == "application/pdf"
    check_pdf(pdf.content, report_id, *ISO_ITEMS, *SECTIONS, LAB["lab_name"], "not approved")

    # the command line writes the same report from the database (once: the command reads the
    # database through the same repository on either backend)
    if not api.services.settings.database_url.startswith("sqlite"):
        return
    out = tmp_path / "report.pdf"
    args = ["report", str(run_id), "--format", "pdf", "-o", str(out)]
    assert main([*args, "--database-url", api.services.settings.database_url]) == 0
    check_pdf(out.read_bytes(), report_id, *ISO_ITEMS)
    out_html = tmp_path / "report.html"
    args = ["report", str(run_id), "-o", str(out_html), "--lab-name", "Other lab"]
    assert main([*args, "--database-url", api.services.settings.database_url]) == 0
    cli_page = parse(out_html.read_text())
    assert cli_page.row("Report id") == page.row("Report id")
    assert cli_page.row("Laboratory")[1] == "Other lab"


def test_the_report_of_the_temperature_rise(api: Api) -> None:
    run_id = finished_run(api, "temperature_rise")["id"]
    (trace,) = [t for t in api.get(f"/runs/{run_id}/traces").json() if t["name"] == "thermal_0"]
    ev = trace["metrics"]
    page = parse(api.get(f"/runs/{run_id}/report.html").text)
    assert len(page.images) == 1  # the temperature-rise curve (no map point)
    assert page.row("Gradient, interval 1")[1].startswith(f"{ev['gradient_1_k_per_h']:.3f} K/h")
    assert page.row("Gradient, interval 2")[1].startswith(f"{ev['gradient_2_k_per_h']:.3f} K/h")
    assert page.row("Equilibrium")[1] == "reached (stopped by: iec60034)"
    final = ev["prediction"]["final_c"]
    assert page.row("Predicted final temperature")[1].startswith(f"{final:.2f} °C")
    report_id = re.findall(r"DB-R\d{6}-[0-9A-F]{8}", page.row("Report id")[1])[0]
    pdf = api.get(f"/runs/{run_id}/report.pdf").content
    check_pdf(pdf, report_id, "Thermal equilibrium evidence: thermal_0", "Predicted final")


def test_the_mdf4_file_holds_every_stored_trace_and_point(api: Api, tmp_path: Path) -> None:
    from asammdf import MDF

    run_id = finished_run(api, "step_torque")["id"]
    traces = [
        api.repo.get_trace(run_id, t["name"]) for t in api.get(f"/runs/{run_id}/traces").json()
    ]
    points = api.get(f"/runs/{run_id}/points").json()
    assert len(traces) == 6 and points
    r = api.get(f"/runs/{run_id}/traces.mf4")
    assert r.status_code == 200, r.text
    path = tmp_path / "run.mf4"
    path.write_bytes(r.content)
    with MDF(path) as mdf:
        assert mdf.version.startswith("4.")
        groups = {}
        for gi, group in enumerate(mdf.groups):
            names = [c.name for c in group.channels]
            groups[group.channel_group.acq_name] = (gi, names)
        assert set(groups) == {t.name for t in traces} | {"points"}
        units = {
            "speed_rpm": "rpm",
            "torque_nm": "N m",
            "speed_cmd_rpm": "rpm",
            "drive_torque_cmd_nm": "N m",
        }
        for trace in traces:
            gi, names = groups[trace.name]
            expected = [c for c in trace.columns if c != "t_s"]
            assert set(expected) <= set(names)
            t = np.asarray(trace.columns["t_s"], float)
            for name in expected:
                signal = mdf.get(name, group=gi)
                assert signal.unit == units[name]
                assert signal.comment
                np.testing.assert_array_equal(
                    signal.samples, np.asarray(trace.columns[name], float)
                )
                np.testing.assert_array_equal(signal.timestamps, t)
        gi, names = groups["points"]
        for name, unit, key in (
            ("efficiency_pct", "%", "efficiency"),
            ("p_mech_w", "W", "p_mech_w"),
            ("settle_s", "s", "settle_s"),
        ):
            signal = mdf.get(name, group=gi)
            assert signal.unit == unit
            scale = 100.0 if key == "efficiency" else 1.0
            stored = [np.nan if p[key] is None else scale * p[key] for p in points]
            np.testing.assert_allclose(signal.samples, stored, rtol=1e-12)
            np.testing.assert_array_equal(signal.timestamps, [p["t_end_s"] for p in points])
        speed = mdf.get("speed_rpm", group=gi)
        assert speed.unit == "rpm" and "mean" in speed.comment
        np.testing.assert_array_equal(
            speed.samples, [p["stats"]["speed_rpm"]["mean"] for p in points]
        )
    out = tmp_path / "cli.mf4"
    args = [
        "mdf",
        str(run_id),
        "-o",
        str(out),
        "--database-url",
        api.services.settings.database_url,
    ]
    assert main(args) == 0
    with MDF(out) as mdf:
        assert {g.channel_group.acq_name for g in mdf.groups} == set(groups)


def test_no_report_and_no_mdf4_of_a_run_that_does_not_exist(api: Api) -> None:
    for route in ("report.html", "report.pdf", "traces.mf4"):
        r = api.get(f"/runs/999/{route}")
        assert r.status_code == 404, (route, r.text)
        assert "run 999 not found" in r.text
    assert main(["report", "999", "--database-url", api.services.settings.database_url]) == 2


@pytest.mark.parametrize("route", ["report.html", "report.pdf", "traces.mf4"])
def test_a_report_needs_a_token(api: Api, route: str) -> None:
    assert api.client.get(f"/runs/1/{route}").status_code == 401
