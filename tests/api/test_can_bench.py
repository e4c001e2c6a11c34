"""The service driving a CAN bench (shipped profile, in-process emulator on a virtual bus): the
same routes, and the run's raw CAN log. The emulated bench runs in real time: a short sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can

from tests.api.conftest import TINY_MAP, Api

SHORT: dict[str, Any] = {
    "name": "can-short",
    "version": 1,
    "steps": [
        {"type": "set_point", "speed_rpm": 300, "torque_nm": 5},
        {"type": "wait_steady", "max_s": 2.0},
        {"type": "measure", "window_s": 0.5},
    ],
}


def test_can_bench_runs_and_serves_its_raw_log(make_api: Any, tmp_path: Path) -> None:
    api: Api = make_api(
        benches=["sim", "drivebench-default"], emulate=True, data_dir=tmp_path / "data"
    )
    benches = {b["id"]: b for b in api.get("/benches").json()}
    assert benches["drivebench-default"]["kind"] == "can"
    assert benches["drivebench-default"]["ratings"]["max_torque_nm"] == 52.0

    for _attempt in range(3):
        run = api.start(SHORT, bench="drivebench-default")
        assert api.run_next("drivebench-default")
        done = api.get(f"/runs/{run['id']}").json()
        # the emulator, the bench and pytest share this process (and its interpreter lock):
        # another attempt only when the bench reports that this process stalled (it measured
        # the machine); a real bench's worker has a process of its own, SCHED_FIFO
        if "process_stall" not in (done["reason"] or ""):
            break
    assert done["state"] == "completed", done
    points = api.get(f"/runs/{run['id']}/points").json()
    assert len(points) == 1 and abs(points[0]["stats"]["speed_rpm"]["mean"] - 300) < 5

    log = api.get(f"/runs/{run['id']}/can-log")
    assert log.status_code == 200
    saved = tmp_path / "got.blf"
    saved.write_bytes(log.content)
    frames = list(can.LogReader(str(saved)))
    assert frames, "the raw log holds the frames of the run"

    sim_run = api.start(TINY_MAP, bench="sim-1")
    r = api.get(f"/runs/{sim_run['id']}/can-log")
    assert r.status_code == 404 and "only CAN benches" in r.json()["detail"]


def test_a_limit_on_a_channel_the_bench_lacks_is_refused_at_submission(
    make_api: Any, tmp_path: Path
) -> None:
    from tests.can_fixtures import write_lab

    api: Api = make_api(benches=[str(write_lab(tmp_path / "lab"))], emulate=True)
    limited = {**SHORT, "limits": {"max_housing_temp_c": 80}}
    for url in ("/runs", "/sequences/validate", "/sequences/preview"):
        r = api.post(url, json={"sequence": limited, "bench": "lab-float-mux"})
        assert r.status_code == 422, r.text
        (detail,) = r.json()["detail"]
        assert detail["loc"] == ["body", "sequence", "limits", "max_housing_temp_c"]
        assert detail["field"] == "housing_temp_c" and "does not measure" in detail["msg"]
    assert api.queued_count() == 0
    # without the limit the same sequence is accepted
    r = api.post("/sequences/validate", json={"sequence": SHORT, "bench": "lab-float-mux"})
    assert r.status_code == 200, r.text


def test_full_decoupling_on_a_bench_without_p21_is_refused_at_submission(
    make_api: Any, tmp_path: Path
) -> None:
    """The lab's dynamometer takes a torque feed-forward (p12) but reports no regulator output
    and its profile gives no P21 parameters: a sequence that sets full is refused at every
    door, naming what is missing."""
    from tests.can_fixtures import write_lab

    api: Api = make_api(benches=[str(write_lab(tmp_path / "lab"))], emulate=True)

    def decoupled(mode: str) -> dict[str, Any]:
        return {**SHORT, "steps": [{"type": "set_decoupling", "mode": mode}, *SHORT["steps"]]}

    for url in ("/runs", "/sequences/validate", "/sequences/preview"):
        r = api.post(url, json={"sequence": decoupled("full"), "bench": "lab-float-mux"})
        assert r.status_code == 422, r.text
        (detail,) = r.json()["detail"]
        assert "sets decoupling 'full'" in detail["msg"]
        assert "measurements.dyno_regulator_nm" in detail["msg"]
        assert "decoupling: {j_m, b_m, j_dn, b_d}" in detail["msg"]
    assert api.queued_count() == 0
    p12 = {"sequence": decoupled("p12"), "bench": "lab-float-mux"}
    r = api.post("/sequences/validate", json=p12)
    assert r.status_code == 200, r.text


COARSE_PROFILE = Path(__file__).resolve().parents[1] / "profiles" / "coarse-dc.yaml"


def test_a_coarse_profile_is_warned_about_at_load_and_at_preview(
    make_api: Any, tmp_path: Path, caplog: Any
) -> None:
    """The coarse test profile (DC current in 0.1 A steps): loading it logs, per shipped
    sequence, where its resolution is coarse; the preview on that bench lists the warnings
    naming the signal, the resolution and the points; on the simulated bench there are none."""
    with caplog.at_level("WARNING", logger="service.composition"):
        api: Api = make_api(
            benches=["sim", str(COARSE_PROFILE)], emulate=True, data_dir=tmp_path / "data"
        )
    loaded = [r.getMessage() for r in caplog.records if "shipped sequence" in r.getMessage()]
    assert any(
        "bench coarse-dc, shipped sequence efficiency_map: dc_current_a "
        "(DB_DRIVE_STAT.DcCurrent): resolution 0.1 A" in m
        for m in loaded
    )
    body = {"library": "efficiency_map", "bench": "coarse-dc"}
    preview = api.post("/sequences/preview", role="viewer", json=body).json()["preview"]
    warnings = preview["resolution_warnings"]
    assert any("DB_DRIVE_STAT.DcCurrent" in w and "#1 200 rpm 5 N m" in w for w in warnings)
    body["bench"] = "sim-1"
    preview = api.post("/sequences/preview", role="viewer", json=body).json()["preview"]
    assert preview["resolution_warnings"] == []
