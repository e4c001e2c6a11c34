"""What the report and the MDF4 file show once a run declares what other parts of the service
add: per-point uncertainties, the sensors with their certificates, identified parameters, and the
report's release. Points measured on the simulator are stored in a real database with these
declarations added, then read back as a reader would (HTML parser, pypdf, asammdf)."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from sequences import compile_sequence, plan_to_json
from sequences.models import Sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.records import EventRecord, MemorySink, PointRecord
from service.store import Repository, connect
from service.store.mdf4 import stored_run_mdf4
from service.store.report import Lab, collect_report, report_html, report_pdf
from service.store.testing import fresh_database
from tests.api.test_reports import check_pdf, parse
from tests.store_helpers import queued_run

SMALL_MAP = {
    "name": "small_map",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "p12"},
        {
            "type": "efficiency_map",
            "speeds_rpm": [500, 1000, 1500],
            "torques_nm": [10, 20, 30],
            "quadrants": ["motoring"],
            "measure": {"window_s": 1},
        },
    ],
}
SENSORS = [
    {
        "id": "torque-1",
        "channel": "torque_nm",
        "serial": "T40B-0042",
        "certificate": "DKD-K-12345 2026-03",
        "calibrated_on": "2026-03-01",
        "due_on": "2027-03-01",
    },
    {  # a certificate as a record of its own
        "id": "current-1",
        "channel": "dc_current_a",
        "serial": "IT-605-77",
        "certificate": {
            "ref": "CAL-2024-881",
            "calibrated_on": "2024-01-10",
            "due_on": "2025-01-10",
        },
    },
]
IDENTIFIED = {"j_m": {"value": 0.0421, "u95": 0.0008, "unit": "kg m²"}, "b_m": 0.0031}
RELEASE = {
    "approver": "carol",
    "role": "engineer",
    "time": datetime(2026, 12, 1, 9, 30, tzinfo=UTC),
    "hash": "ab" * 32,
}


def u95_of(point: PointRecord) -> dict[str, float]:
    """Stand-in expanded uncertainties (a fixed fraction of each value): what the renderer must
    print, whatever they are."""
    return {
        "efficiency": 0.01 * point.efficiency,
        "p_mech_w": 0.002 * abs(point.p_mech_w),
        "p_elec_w": 0.003 * abs(point.p_elec_w),
        "loss_w": 0.05 * abs(point.p_elec_w - point.p_mech_w),
    }


def with_uncertainty(point: PointRecord) -> PointRecord:
    values = {
        "efficiency": point.efficiency,
        "p_mech_w": point.p_mech_w,
        "p_elec_w": point.p_elec_w,
        "loss_w": point.p_elec_w - point.p_mech_w,
    }
    declared = {
        q: {"value": values[q], "u95": u, "k": 2.0, "budget": {"noise": u / 2}}
        for q, u in u95_of(point).items()
    }
    # the point's fields say the same as its evidence, as the engine writes them
    fields = {f"{q}_u95": u for q, u in u95_of(point).items()}
    return dataclasses.replace(
        point, evidence={**point.evidence, "uncertainty": declared}, **fields
    )


@pytest.fixture(
    params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)], scope="module"
)
def stored(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    bench = SimulatedBench("sim-1", seed=3)
    plan = compile_sequence(Sequence.model_validate(SMALL_MAP), bench.ratings)
    sink = MemorySink()
    with bench:
        assert execute(bench, plan, sink).state == "completed"
    with fresh_database(request.param, tmp_path_factory.mktemp("db")) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        snapshot = {**bench.snapshot(), "sensors": SENSORS, "identified": IDENTIFIED}
        repo.upsert_bench("sim-1", "sim", snapshot)
        run_id = queued_run(
            repo,
            document=SMALL_MAP,
            plan=plan_to_json(plan),
            points_total=plan.points_total,
            bench_snapshot=snapshot,
        )
        points = [with_uncertainty(p) for p in sink.points]
        for p in points:
            repo.add_point(run_id, p)
        for t in sink.traces:
            repo.add_trace(run_id, t)
        yield repo, run_id, points
        engine.dispose()


def test_declared_uncertainties_sensors_parameters_and_release_are_shown(stored: tuple) -> None:
    repo, run_id, points = stored
    data = collect_report(repo, run_id, lab=Lab("Lab 3"), release=RELEASE)
    page = parse(report_html(data))
    text = " ".join(page.text)
    assert "Released report" in text and "DRAFT" not in text and "not approved" not in text
    assert page.row("Authorised by")[1] == "carol (engineer), 2026-12-01 09:30:00 UTC"
    assert page.row("Date of issue")[1] == "2026-12-01 09:30:00 UTC"
    assert page.row("Released content hash")[1] == "ab" * 32
    assert "expanded uncertainty U95 (k = 2) per point" in page.row("Results")[1]
    header = next(row for row in page.rows if row and row[0] == "#")
    table = {row[0]: dict(zip(header, row, strict=True)) for row in page.rows if row[0].isdigit()}
    assert len(table) == len(points) == 9
    for p in points:
        row, u = table[str(p.index)], u95_of(p)
        assert row["U95 (%)"] == f"{100 * u['efficiency']:.2f}"
        assert [v for k, v in row.items() if k == "U95 (W)"] == [f"{u['loss_w']:.1f}"]
    # sensors with their certificates, judged against the test date (the run was not started:
    # its creation day)
    torque = page.row("torque-1")
    assert torque[1:] == [
        "torque_nm",
        "T40B-0042",
        "DKD-K-12345 2026-03",
        "2026-03-01",
        "2027-03-01",
        "in date" if datetime.now(UTC).date().isoformat() <= "2027-03-01" else "PAST DUE",
    ]
    assert page.row("current-1")[1:] == [
        "dc_current_a",
        "IT-605-77",
        "CAL-2024-881",
        "2024-01-10",
        "2025-01-10",
        "PAST DUE",
    ]
    assert page.row("calibration past due")[1].startswith("sensor current-1: due 2025-01-10")
    # identified parameters (the plant parameters' table has a j_m of its own, in four columns)
    assert ["j_m", "0.0421 ± 0.0008 kg m²"] in page.rows
    assert ["b_m", "0.0031"] in page.rows
    check_pdf(report_pdf(data), data.report_id, "released", "carol", "CAL-2024-881")


def test_without_a_release_the_report_is_a_draft(stored: tuple) -> None:
    repo, run_id, _ = stored
    when = datetime(2026, 12, 2, 8, 0, tzinfo=UTC)
    data = collect_report(repo, run_id, issued_at=when)
    page = parse(report_html(data))
    assert page.row("Authorised by")[1] == "not approved (draft)"
    assert page.row("Date of issue")[1] == "2026-12-02 08:00:00 UTC"
    assert page.row("Laboratory")[1] == "not declared"
    # the same stored results: the same report id, whoever renders it and when
    assert data.report_id == collect_report(repo, run_id, release=RELEASE).report_id


def test_the_mdf4_points_group_carries_the_declared_uncertainties(
    stored: tuple, tmp_path: Path
) -> None:
    from asammdf import MDF

    repo, run_id, points = stored
    path = tmp_path / "run.mf4"
    path.write_bytes(stored_run_mdf4(repo, run_id))
    with MDF(path) as mdf:
        (gi,) = [i for i, g in enumerate(mdf.groups) if g.channel_group.acq_name == "points"]
        for name, unit, key in (
            ("efficiency_u95_pct", "%", "efficiency"),
            ("loss_w_u95", "W", "loss_w"),
        ):
            signal = mdf.get(name, group=gi)
            assert signal.unit == unit
            scale = 100.0 if key == "efficiency" else 1.0
            expected = [scale * u95_of(p)[key] for p in points]
            np.testing.assert_allclose(signal.samples, expected, rtol=1e-12)
        loss = mdf.get("loss_w", group=gi)
        np.testing.assert_allclose(loss.samples, [p.p_elec_w - p.p_mech_w for p in points])


def test_a_report_with_no_point_still_renders(tmp_path: Path) -> None:
    with fresh_database("sqlite", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        repo.upsert_bench("sim-1", "sim", SimulatedBench("sim-1").snapshot())
        run_id = queued_run(repo, document=SMALL_MAP, points_total=9)
        alarm = "over_torque: torque_nm 58.1 N m above 57.2 N m"
        repo.add_event(run_id, EventRecord(12.5, "limit_alarm", alarm, {"limit": "over_torque"}))
        data = collect_report(repo, run_id)
        page = parse(report_html(data))
        text = " ".join(page.text)
        assert "No point was measured." in text and "1 alarm(s) or fault(s)." in text
        assert page.row("12.5")[2:] == ["limit_alarm", alarm]  # the events table
        assert page.row("limit alarm")[1] == f"t = 12.5 s: {alarm}"  # and a deviation
        assert page.row("points without a result")[1] == "9 of 9 planned points were not measured"
        assert page.row("run queued")
        texts = check_pdf(report_pdf(data), data.report_id)
        assert len(texts) >= 3
        with io.BytesIO(stored_run_mdf4(repo, run_id)) as f:
            assert f.read(8).startswith(b"MDF")
        engine.dispose()
