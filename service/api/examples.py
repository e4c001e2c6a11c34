"""Examples shown in the OpenAPI document (and so in the docs UI's "Try it out")."""

from __future__ import annotations

from typing import Any

from service.api.schemas import example_response

EXAMPLE_RUN: dict[str, Any] = {
    "id": 1,
    "bench_id": "sim-1",
    "sequence_id": 1,
    "sequence_name": "efficiency_map",
    "state": "running",
    "requested_action": None,
    "requested_by": None,
    "created_by": "alice",
    "created_at": "2026-01-05T09:00:00Z",
    "queued_at": "2026-01-05T09:00:00Z",
    "started_at": "2026-01-05T09:00:01Z",
    "ended_at": None,
    "reason": None,
    "progress": {
        "points_done": 12,
        "points_total": 48,
        "bench_time_s": 96.4,
        "eta_bench_s": 289.2,
        "current_label": None,
    },
}
RUN_CREATE_EXAMPLES: dict[str, Any] = {
    "library": {
        "summary": "the shipped efficiency map on sim-1",
        "value": {"bench": "sim-1", "library": "efficiency_map", "start": "queue"},
    },
    "stored": {
        "summary": "a stored sequence, only if the bench is free",
        "value": {"bench": "sim-1", "sequence_id": 1, "start": "now"},
    },
    "inline": {
        "summary": "an inline sequence",
        "value": {
            "bench": "sim-1",
            "sequence": {
                "name": "two-points",
                "version": 1,
                "steps": [
                    {"type": "efficiency_map", "speeds_rpm": [500, 1000], "torques_nm": [10]}
                ],
            },
        },
    },
}


RUN_EXAMPLE_RESPONSE = example_response(EXAMPLE_RUN)
EXAMPLE_POINT: dict[str, Any] = {
    "id": 1,
    "index": 0,
    "kind": "map",
    "label": "200 rpm 5 N m",
    "speed_target_rpm": 200.0,
    "torque_target_nm": 5.0,
    "quadrant": "motoring",
    "stats": {
        "speed_rpm": {"mean": 199.98, "std": 0.49, "min": 198.6, "max": 201.4, "n": 1000},
        "torque_nm": {"mean": 4.93, "std": 0.05, "min": 4.78, "max": 5.09, "n": 1000},
    },
    "p_mech_w": 103.2,
    "p_elec_w": 131.9,
    "efficiency": 0.782,
    "steady": True,
    "settle_s": 2.6,
    "measure_s": 1.0,
    "t_start_s": 0.4,
    "t_end_s": 4.0,
    "evidence": {"steady": {"method": "combined", "time_to_steady_s": 2.6}},
    "created_at": "2026-01-05T09:00:04Z",
}
EXAMPLE_EVENT: dict[str, Any] = {
    "id": 7,
    "t_s": 41.2,
    "wall_at": "2026-01-05T09:00:05Z",
    "kind": "limit_warning",
    "message": "winding_temp_c 151.2 C above the warning level 150 C",
    "data": {"limit": "winding_temp_c", "value": 151.2, "threshold": 150.0, "t_s": 41.2},
}
EXAMPLE_CSV = (
    "point_index,label,speed_rpm,torque_nm,p_mech_w,p_elec_w,efficiency_pct\n"
    "0,200 rpm 5 N m,199.98,4.93,103.2,131.9,78.2\n"
)
