"""``GET /library``: the sequences shipped with drivebench."""

from __future__ import annotations

from fastapi import APIRouter

from service import sequencing
from service.api.deps import Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import LibraryEntry, error_responses

router = APIRouter(prefix="/library", tags=["library"], route_class=StrictJSONRoute)


@router.get(
    "",
    summary='The shipped sequences (start one with POST /runs {"library": name})',
    response_model=list[LibraryEntry],
    responses=error_responses(401, 403),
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
