"""``GET /library``: the sequences shipped with drivebench."""

from __future__ import annotations

from fastapi import APIRouter

from service import sequencing
from service.api.deps import Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import LibraryEntry, error_responses, example_response

router = APIRouter(prefix="/library", tags=["library"], route_class=StrictJSONRoute)


@router.get(
    "",
    summary='The shipped sequences (start one with POST /runs {"library": name})',
    response_model=list[LibraryEntry],
    responses={
        200: example_response(
            [
                {
                    "name": "efficiency_map",
                    "title": "efficiency_map",
                    "description": "Motoring efficiency map, 200..2000 rpm, 5..50 N m",
                    "sequence": {
                        "name": "efficiency_map",
                        "version": 1,
                        "steps": [
                            {"type": "set_decoupling", "mode": "p12"},
                            {
                                "type": "efficiency_map",
                                "speeds_rpm": {"start": 200, "stop": 2000, "step": 200},
                                "torques_nm": {"start": 5, "stop": 50, "step": 5},
                            },
                        ],
                    },
                }
            ]
        ),
        **error_responses(401, 403),
    },
)
def list_library(_caller: Viewer) -> list[LibraryEntry]:
    entries = []
    for name, seq in sorted(sequencing.library().items()):
        entries.append(
            LibraryEntry(
                name=name,
                title=seq.name,
                description=seq.description or None,
                sequence=seq.model_dump(mode="json", exclude_none=True),
            )
        )
    return entries
