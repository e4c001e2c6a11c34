"""Exports read back by the tools an operator uses: pandas for CSVs, a PNG decoder for plots."""

from __future__ import annotations

import io
import math
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from service.engine.records import ChannelStats, PointRecord, TraceRecord
from service.store import Repository, connect
from service.store.exports import (
    EFFICIENCY_MAP_COLUMNS,
    efficiency_map_csv,
    efficiency_map_png,
    plain,
    trace_csv,
)
from service.store.testing import fresh_database
from tests.store_helpers import queued_run

RPM_TO_RAD_S = 2 * math.pi / 60
#: the header a lab's scripts read (derived from PointRecord, pinned here: a change is visible)
PINNED_HEADER = (
    "point_index",
    "label",
    "kind",
    "quadrant",
    "speed_target_rpm",
    "torque_target_nm",
    "speed_rpm",
    "speed_std_rpm",
    "torque_nm",
    "torque_std_nm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
    "p_mech_w",
    "p_mech_w_u95",
    "p_elec_w",
    "p_elec_w_u95",
    "loss_w",
    "loss_w_u95",
    "efficiency_pct",
    "efficiency_u95_pct",
    "steady",
    "settle_s",
    "measure_s",
    "t_start_s",
    "t_end_s",
)
SPEEDS_RPM = (500.0, 1000.0, 1500.0, 2000.0)
TORQUES_NM = (-40.0, -20.0, -5.0, 5.0, 20.0, 40.0)


def grid_point(index: int, speed: float, torque: float) -> PointRecord:
    """A point with a simple loss model (copper + friction + iron), both quadrants."""
    p_mech = torque * speed * RPM_TO_RAD_S
    loss = 40.0 + 0.15 * torque**2 + 2e-5 * speed**2
    p_elec = p_mech + loss  # motoring: draws more; generating: returns less
    eff = math.nan  # no power flow: undefined
    if p_mech > 0:
        eff = p_mech / p_elec
    elif p_mech < 0:
        eff = p_elec / p_mech
    volts = 400.0
    return PointRecord(
        index=index,
        kind="map",
        label=f"n={speed:g} rpm, T={torque:g} N m",
        speed_target_rpm=speed,
        torque_target_nm=torque,
        quadrant="motoring" if p_mech > 0 else "generating",
        stats={
            "speed_rpm": ChannelStats(speed + 0.3, 0.8, speed - 2, speed + 2, 500),
            "torque_nm": ChannelStats(torque - 0.01, 0.00002, torque - 0.1, torque + 0.1, 500),
            "dc_voltage_v": ChannelStats(volts, 0.1, volts - 0.5, volts + 0.5, 500),
            "dc_current_a": ChannelStats(p_elec / volts, 0.01, 0.0, 0.0, 500),
            "winding_temp_c": ChannelStats(60.0, 0.0, 60.0, 60.0, 500),
            "housing_temp_c": ChannelStats(40.0, 0.0, 40.0, 40.0, 500),
        },
        p_mech_w=p_mech,
        p_elec_w=p_elec,
        efficiency=eff,
        steady=index % 7 != 3,
        settle_s=0.25,
        measure_s=0.5,
        t_start_s=1.0 * index,
        t_end_s=1.0 * index + 0.75,
    )


@pytest.fixture(scope="module")
def stored_map(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Repository, int]]:
    """A 4 x 6 grid committed to a real SQLite file, read back through the repository."""
    with fresh_database("sqlite", Path(tmp_path_factory.mktemp("exports"))) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        repo.upsert_bench("sim-1", "sim", {})
        run_id = queued_run(repo)
        grid = [(s, t) for s in SPEEDS_RPM for t in TORQUES_NM]
        for i in reversed(range(len(grid))):  # committed out of order; exported in index order
            repo.add_point(run_id, grid_point(i, *grid[i]))
        repo.add_point(run_id, grid_point(len(grid), 0.0, 0.0))  # standstill: no efficiency
        yield repo, run_id
        engine.dispose()


def test_efficiency_map_csv_opens_in_pandas_unmodified(stored_map: tuple[Repository, int]) -> None:
    repo, run_id = stored_map
    points = [p.record for p in repo.list_points(run_id)]
    df = pd.read_csv(io.StringIO(efficiency_map_csv(points)))
    assert tuple(df.columns) == EFFICIENCY_MAP_COLUMNS == PINNED_HEADER
    for name in ("speed_rpm", "torque_nm", "p_mech_w", "p_elec_w", "efficiency_pct", "settle_s"):
        assert any(name.endswith(unit) for unit in ("_rpm", "_nm", "_w", "_pct", "_s")), name
        assert df[name].dtype == np.float64, name
    assert len(df) == len(SPEEDS_RPM) * len(TORQUES_NM) + 1  # one row per point
    assert list(df["point_index"]) == list(range(len(df)))
    by_index = {p.index: p for p in points}
    for _, row in df.iterrows():
        p = by_index[int(row["point_index"])]
        assert row["label"] == p.label  # commas in labels survive quoting
        assert row["speed_rpm"] == p.mean("speed_rpm")
        assert row["torque_std_nm"] == p.stats["torque_nm"].std  # 2e-05 written as 0.00002
        assert row["p_mech_w"] == p.p_mech_w  # full precision round trip
        assert row["steady"] == p.steady
        if math.isnan(p.efficiency):
            assert math.isnan(row["efficiency_pct"])
        else:
            assert row["efficiency_pct"] == pytest.approx(100 * p.efficiency, rel=1e-15)
    motoring = df[df["quadrant"] == "motoring"]
    assert (motoring["p_elec_w"] > motoring["p_mech_w"]).all()
    assert ((df["efficiency_pct"] > 0) & (df["efficiency_pct"] < 100)).sum() == len(df) - 1


def test_plain_numbers_never_use_exponents() -> None:
    assert plain(2e-05) == "0.00002"
    assert plain(1.5e17) == "150000000000000000.0"
    assert plain(1000.0) == "1000.0"
    assert plain(math.nan) == "" and plain(None) == "" and plain(math.inf) == ""
    assert plain(True) == "True" and plain(7) == "7"


def _png_chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, pos = [], 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert zlib.crc32(kind + body) == crc, kind
        chunks.append((kind, body))
        pos += 12 + length
    return chunks


def test_efficiency_map_png_is_a_valid_png_with_a_contour(
    stored_map: tuple[Repository, int],
) -> None:
    repo, run_id = stored_map
    data = efficiency_map_png([p.record for p in repo.list_points(run_id)], title=f"run {run_id}")
    chunks = _png_chunks(data)
    assert chunks[0][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    width, height = struct.unpack(">II", chunks[0][1][:8])
    assert (width, height) == (800, 600)
    image = imread(io.BytesIO(data))
    assert image.shape[:2] == (600, 800)
    # filled contours: many distinct colours, not an empty axes with a few markers
    colours = np.unique((image[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50


def test_efficiency_map_png_with_too_few_points_still_draws() -> None:
    few = efficiency_map_png([], title="empty")
    assert _png_chunks(few)[0][0] == b"IHDR"


def test_trace_csv_round_trips(tmp_path: Path) -> None:
    with fresh_database("sqlite", tmp_path) as url:
        engine, sessions = connect(url)
        try:
            repo = Repository(sessions)
            repo.upsert_bench("sim-1", "sim", {})
            run_id = queued_run(repo)
            t = [i * 0.002 for i in range(300)]
            speed = [1000.0 * (1 - math.exp(-x / 0.05)) for x in t]
            repo.add_trace(
                run_id,
                TraceRecord("step_speed", 4, {"t_s": t, "speed_rpm": speed}, {"rise_s": 0.11}),
            )
            df = pd.read_csv(io.StringIO(trace_csv(repo.get_trace(run_id, "step_speed"))))
        finally:
            engine.dispose()
    assert list(df.columns) == ["t_s", "speed_rpm"]
    assert len(df) == 300
    assert df["t_s"].tolist() == t and df["speed_rpm"].tolist() == speed
