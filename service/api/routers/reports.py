"""``/runs/{id}/report.html``, ``.pdf`` and ``traces.mf4``: a run's test report and its traces
in ASAM MDF4, made from the stored run (``service.store.report``, ``service.store.mdf4``).

Rendering is CPU work (figures, PDF layout): the routes are sync, so it runs in the thread pool.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

from fastapi import APIRouter, Path
from fastapi.responses import Response

from service.api.deps import ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import MAX_ID, error_responses
from service.api.services import Services

if TYPE_CHECKING:
    from service.store.report import ReportData

router = APIRouter(prefix="/runs", tags=["runs"], route_class=StrictJSONRoute)

RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id", examples=[1])]


def _binary(media_type: str, description: str) -> dict[int | str, dict[str, object]]:
    return {
        200: {
            "content": {media_type: {"schema": {"type": "string", "format": "binary"}}},
            "description": description,
        },
        **error_responses(401, 403, 404, 422),
    }


def _report_data(services: Services, run_id: int) -> ReportData:
    from service.store.report import Lab, collect_report

    settings = services.settings
    return collect_report(services.repo, run_id, lab=Lab(settings.lab_name, settings.lab_address))


@router.get(
    "/{run_id}/report.html",
    summary="The run's test report (ISO/IEC 17025 7.8 items), one self-contained HTML page",
    response_class=Response,
    responses=_binary("text/html", "no external reference: figures are inline data URIs"),
)
def report_html(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    from service.store.report import report_html as render

    data = _report_data(services, run_id)
    return Response(
        render(data),
        media_type="text/html; charset=utf-8",
        headers={"Content-Disposition": f'inline; filename="{data.report_id}.html"'},
    )


@router.get(
    "/{run_id}/report.pdf",
    summary="The run's test report as PDF (the same content as report.html)",
    response_class=Response,
    responses=_binary("application/pdf", "A4 landscape; report id and page n of N on every page"),
)
def report_pdf(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    from service.store.report import report_pdf as render

    data = _report_data(services, run_id)
    return Response(
        render(data),
        media_type="application/pdf",
        headers={"Content-Disposition": f'attachment; filename="{data.report_id}.pdf"'},
    )


@router.get(
    "/{run_id}/traces.mf4",
    summary="The run's traces and points in ASAM MDF4 (one channel group per trace, one for "
    "the points; units and comments on every channel)",
    response_class=Response,
    responses=_binary("application/octet-stream", "MDF 4.10, opens with asammdf"),
)
def traces_mf4(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    from service.store.mdf4 import stored_run_mdf4

    return Response(
        stored_run_mdf4(services.repo, run_id),
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-traces.mf4"'},
    )
