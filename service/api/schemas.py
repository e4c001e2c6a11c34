"""The API's pydantic schemas: what clients send (``*Create``) and receive (``*Public``).

Separate from the tables (STYLE 7): the repository returns plain rows (``service.store.rows``)
and these are built from them with ``model_validate(row)``. Request schemas forbid unknown fields
and non-finite numbers.
"""

from __future__ import annotations

import dataclasses
from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar, get_type_hints

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    create_model,
    field_validator,
    model_validator,
)
from pydantic.json_schema import SkipJsonSchema

from sequences.models import Sequence
from service.engine.records import ChannelStats, PointRecord
from service.runs.states import RunState
from service.store.rows import StoredPoint
from service.store.tokens import MAX_LIFETIME

T = TypeVar("T")

#: a bench id as the service names them (sim-1, or a CAN profile's name)
BENCH_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"
#: database ids are 32-bit on every backend
MAX_ID = 2**31 - 1

#: a small efficiency map, valid on the simulated bench (the shipped ones: GET /library)
EXAMPLE_DOCUMENT: dict[str, Any] = {
    "name": "small-map",
    "version": 1,
    "description": "3 x 2 efficiency map, motoring",
    "steps": [
        {
            "type": "efficiency_map",
            "speeds_rpm": [500, 1000, 1500],
            "torques_nm": [10, 20],
        }
    ],
}

#: the shipped efficiency map, as an inline document example (a library name also works)
EXAMPLE_RUN_CREATE: dict[str, Any] = {
    "bench": "sim-1",
    "library": "efficiency_map",
    "start": "queue",
}


def _describe(f: dataclasses.Field[Any]) -> str:
    doc = str(f.metadata.get("doc", ""))
    unit = str(f.metadata.get("unit", ""))
    return f"{doc} ({unit})" if unit else doc


class Strict(BaseModel):
    """Base of request bodies: unknown fields and NaN/Infinity are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Public(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# --- errors ----------------------------------------------------------------------------------


class ErrorItem(BaseModel):
    loc: list[str | int] = Field(description="where: 'body', then the path to the field")
    msg: str = Field(description="what is wrong, naming the field, the value and the limit")
    type: str = Field(description="machine-readable kind, e.g. over_limit, extra_forbidden")
    model_config = ConfigDict(extra="allow")


class ErrorBody(BaseModel):
    detail: str | list[ErrorItem] = Field(
        description="a message, or (422) one item per problem found"
    )
    model_config = ConfigDict(json_schema_extra={"examples": [{"detail": "run 12345 not found"}]})


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: each listed status documented with ``ErrorBody``. A route
    that can answer 401 can answer 429 too (too many failed authentications from the client)."""
    text = {
        401: "missing, unknown, revoked or expired bearer token",
        403: "the token's role does not have this duty (admin manages tokens and bench policy, "
        "operator runs benches, engineer approves sequences and reports)",
        404: "no such resource",
        409: "the run's state (or a busy bench) does not allow this",
        413: "request body too large",
        422: "the request (or the sequence) is invalid; every problem is listed",
        429: "too many failed authentications from this client within a minute; wait "
        "Retry-After seconds",
        503: "the database does not answer",
    }
    if 401 in codes and 429 not in codes:
        codes = (*codes, 429)
    return {c: {"model": ErrorBody, "description": text.get(c, "error")} for c in codes}


def example_response(
    example: Any, media_type: str = "application/json", description: str | None = None
) -> dict[str, Any]:
    """A ``responses=`` entry showing ``example`` (Swagger UI displays it)."""
    entry: dict[str, Any] = {"content": {media_type: {"example": example}}}
    if description:
        entry["description"] = description
    return entry


# --- benches ---------------------------------------------------------------------------------


class RatingsPublic(Public):
    max_torque_nm: float
    max_speed_rpm: float
    max_power_w: float
    max_winding_temp_c: float
    max_housing_temp_c: float


class OwnerPublic(BaseModel):
    host: str
    pid: int
    since: datetime
    heartbeat_at: datetime
    heartbeat_age_s: float
    released: bool = Field(description="the owner let go of the bench cleanly")


class StopPublic(BaseModel):
    """The bench's last safe stop, as its worker recorded it once the bench was at rest."""

    at: datetime = Field(description="when the worker recorded the bench at rest")
    reason: str | None = Field(description="why: the run's end, or the bench stop's words")
    sample: dict[str, float | None] | None = Field(
        None, description="every channel of the sample read after the stop (the bench at rest)"
    )
    sample_t_s: float | None = Field(None, description="bench time of that sample")


class StopRequestPublic(BaseModel):
    """A bench stop asked for (``POST /benches/{id}/stop``)."""

    number: int = Field(description="the bench's stop requests so far, this one included")
    at: datetime | None
    by: str | None = Field(description="the operator's token name")
    reason: str | None
    pending: bool = Field(
        description="true until the bench's worker has brought the bench to a safe stop and "
        "recorded it (last_stop)"
    )


class BenchStopPublic(BaseModel):
    """The answer to ``POST /benches/{id}/stop``: what was recorded, before the bench moved."""

    bench_id: str
    request: StopRequestPublic
    aborted_run_ids: list[int] = Field(
        description="the runs this stop aborts: the executing one (within one sample block of "
        "the bench) and the queued ones (at once)"
    )
    outcome: str = Field(description="what the stop does, in words")


class BenchPublic(Public):
    id: str = Field(examples=["sim-1"])
    kind: str = Field(description="'sim' (simulated) or 'can' (CAN-attached)", examples=["sim"])
    ratings: RatingsPublic | None = Field(
        description="null for a bench known only from the database"
    )
    parameters: dict[str, Any] = Field(
        description="the bench snapshot stored with every run (model parameters or CAN profile)"
    )
    state: Literal["idle", "running", "paused", "stopping", "stopped", "offline"] = Field(
        description="what the bench's owner (its worker) says in its heartbeat; 'stopping': it "
        "lost its lease and is bringing the bench to a safe stop; 'stopped': at rest after a "
        "safe stop; 'offline': no owner beat in the last 3 s"
    )
    owner: OwnerPublic | None = Field(
        None, description="the process that holds (or last held) the bench's lease"
    )
    current_run_id: int | None = None
    last_sample: dict[str, float | None] | None = Field(
        None, description="latest value of every channel of the last sample block read"
    )
    last_sample_t_s: float | None = Field(None, description="bench time of that sample")
    last_stop: StopPublic | None = Field(
        None, description="the bench's last safe stop, with the sample read after it"
    )
    stop_request: StopRequestPublic | None = Field(
        None, description="the last bench stop asked for (POST /benches/{id}/stop), if any"
    )


# --- sequences -------------------------------------------------------------------------------


def _document(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError("a sequence document is a JSON object: name, version, steps")
    return value


SequenceDocument = Annotated[
    dict[str, Any], PlainValidator(_document, json_schema_input_type=Sequence)
]
"""A sequence document in a request: declared with the language's own schema (``Sequence``),
checked by the language itself (``service.sequencing``: 422 naming every problem, under the
document's place in the body)."""


def _library_names(schema: dict[str, Any]) -> None:
    from service import sequencing

    schema["enum"] = sorted(sequencing.library())


def _one_source(schema: dict[str, Any]) -> None:
    """Exactly one source of the document; a source not given is left out (null is none)."""
    schema["oneOf"] = [
        {"required": ["sequence"]},
        {"required": ["sequence_id"]},
        {"required": ["library"]},
    ]
    for prop in schema.get("properties", {}).values():
        if "default" in prop and prop["default"] is None:
            del prop["default"]  # absent, not null


class SequencePublic(Public):
    id: int
    name: str
    version: int = Field(description="1, 2, ... per name, in order of first storage")
    content_hash: str = Field(description="SHA-256 of the canonical JSON body")
    body: dict[str, Any]
    created_at: datetime


class SequenceCheck(Strict):
    """A sequence to validate or preview: inline, a stored id or a library name."""

    # each source optional, none nullable: what is not given is left out
    bench: Annotated[str, Field(pattern=BENCH_ID_PATTERN)] | SkipJsonSchema[None] = Field(
        None, description="bench whose ratings apply (default: the first bench)", examples=["sim-1"]
    )
    sequence: SequenceDocument | SkipJsonSchema[None] = Field(
        None, description="inline sequence document", examples=[EXAMPLE_DOCUMENT]
    )
    sequence_id: Annotated[int, Field(ge=1, le=MAX_ID)] | SkipJsonSchema[None] = Field(
        None, description="a stored sequence"
    )
    library: Annotated[str, Field(max_length=100)] | SkipJsonSchema[None] = Field(
        None,
        description="a shipped sequence by name (GET /library)",
        examples=["efficiency_map"],
        json_schema_extra=_library_names,
    )
    model_config = ConfigDict(json_schema_extra=_one_source)

    @field_validator("bench", "sequence", "sequence_id", "library", mode="before")
    @classmethod
    def _null_is_not_a_value(cls, value: Any) -> Any:
        if value is None:
            raise ValueError("null is not a value here: leave the field out")
        return value

    @model_validator(mode="after")
    def _exactly_one_source(self) -> SequenceCheck:
        given = [n for n in ("sequence", "sequence_id", "library") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of sequence, sequence_id, library (got "
                f"{', '.join(given) or 'none'})"
            )
        return self


class ValidationReport(BaseModel):
    valid: Literal[True] = True
    name: str
    bench: str
    points: int = Field(description="operating points the sequence expands into")
    steps: int = Field(description="expanded steps")


class PreviewPublic(BaseModel):
    name: str
    bench: str
    preview: dict[str, Any] = Field(description="the expansion: points, estimated bench time")


class LibraryEntry(BaseModel):
    name: str = Field(examples=["efficiency_map"])
    title: str | None = None
    description: str | None = None
    sequence: dict[str, Any]


# --- runs --------------------------------------------------------------------------------


def _run_create_schema(schema: dict[str, Any]) -> None:
    _one_source(schema)
    schema["examples"] = [EXAMPLE_RUN_CREATE]


class RunCreate(SequenceCheck):
    """Start a run: a bench and one of an inline sequence, a stored sequence id, a library name."""

    bench: str = Field(description="bench id", examples=["sim-1"], pattern=BENCH_ID_PATTERN)
    start: Literal["queue", "now"] = Field(
        "queue",
        description="'queue': wait behind the bench's other runs; 'now': 409 if the bench is busy",
    )
    accept_clipped: bool = Field(
        False,
        strict=True,  # true or false: not 0, 1 or "yes"
        description="run an efficiency map whose points the bench's envelope clips, without "
        "them; false: 422 listing each clipped point with its reason (POST /sequences/preview "
        "shows them first)",
    )
    model_config = ConfigDict(json_schema_extra=_run_create_schema)


class ActionRequest(Strict):
    reason: str | None = Field(None, max_length=500, examples=["torque ripple looks wrong"])


class ProgressPublic(BaseModel):
    points_done: int
    points_total: int
    bench_time_s: float
    eta_bench_s: float | None = Field(
        None,
        description="estimated bench time still to go (from the points so far; during a "
        "thermal hold, its estimate to equilibrium plus the other points')",
    )
    current_label: str | None = None
    thermal: dict[str, Any] | None = Field(
        None,
        description="during a thermal hold: channel, elapsed_s, temp_c, gradient_k_per_h (IEC "
        "fit over the last interval), model_gradient_k_per_h, max_gradient_k_per_h, "
        "predicted_final_c, prediction_uncertainty_k, prediction_valid, tau_s, "
        "eta_equilibrium_s, equilibrium",
    )


class RunPublic(Public):
    id: int
    bench_id: str
    sequence_id: int | None
    sequence_name: str | None = None
    state: RunState
    requested_action: str | None = Field(
        None, description="pending operator request the worker has not acted on yet"
    )
    requested_by: str | None = None
    created_by: str | None = None
    created_at: datetime
    queued_at: datetime
    started_at: datetime | None = None
    ended_at: datetime | None = None
    reason: str | None = None
    progress: ProgressPublic
    outcome: str | None = Field(
        None,
        description="in the answer to an action (pause, resume, stop, abort): what it did, in "
        "words ('nothing to abort: run 3 had already ended completed')",
    )


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int = Field(description="matching items over all pages")
    offset: int
    limit: int


def _public_type(hint: Any) -> Any:
    """The API type of a ``PointRecord`` field: JSON has no NaN, so a float may be null."""
    if hint is float:
        return float | None
    if hint == dict[str, ChannelStats]:
        return dict[str, ChannelStatsPublic]  # type: ignore[valid-type]
    return hint


ChannelStatsPublic = create_model(
    "ChannelStatsPublic",
    __base__=Public,
    **{
        f.name: (_public_type(t), ...)
        for f, t in (
            (f, get_type_hints(ChannelStats)[f.name]) for f in dataclasses.fields(ChannelStats)
        )
    },  # type: ignore[call-overload]
)

#: a stored point, as the API, the stream and the points cache send it: derived field by field
#: from the one definition, ``service.engine.records.PointRecord`` (and its metadata)
PointPublic = create_model(
    "PointPublic",
    __base__=Public,
    id=(int, Field(description="the stored point's id (commit order)")),
    **{
        f.name: (
            _public_type(get_type_hints(PointRecord)[f.name]),
            Field(description=_describe(f)),
        )
        for f in dataclasses.fields(PointRecord)
    },  # type: ignore[call-overload]
    created_at=(datetime, Field(description="when the point was committed")),
)


def point_public(point: StoredPoint) -> BaseModel:
    """A stored point as ``PointPublic``."""
    return PointPublic.model_validate(
        {"id": point.id, "created_at": point.created_at, **point.record.to_json()}
    )


class EventPublic(Public):
    id: int
    t_s: float | None = Field(description="bench time; null for events outside the engine")
    wall_at: datetime
    kind: str
    message: str
    data: dict[str, Any]


class TracePublic(Public):
    name: str
    point_index: int | None
    n_rows: int
    column_names: list[str]
    metrics: dict[str, Any]


class TokenCreate(Strict):
    role: Literal["viewer", "operator", "admin", "engineer"] = Field(
        description="viewer: reads; operator: reads and runs benches; admin: reads, manages "
        "tokens and sets a bench's approval policy; engineer: reads, approves sequences and "
        "releases run reports"
    )
    name: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.@\-]{0,199}$",
        description="unique; default: role and a random suffix",
    )
    expires_in_s: int | None = Field(
        default=None,
        ge=1,
        le=int(MAX_LIFETIME.total_seconds()),
        description="the token stops working this many seconds from now; default: never",
        examples=[86400],
    )

    @field_validator("expires_in_s", mode="before")
    @classmethod
    def _whole_seconds(cls, v: Any) -> Any:
        # a JSON number with no fraction (86400 or 86400.0), as JSON Schema's integer; true is
        # not 1 s, nor "60" a minute (pydantic's lax mode would take both)
        if isinstance(v, bool | str):
            raise ValueError("expires_in_s is a whole number of seconds, not a boolean or text")
        return v


class TokenPublic(Public):
    name: str
    role: str
    created_at: datetime
    last_used_at: datetime | None
    revoked_at: datetime | None
    expires_at: datetime | None = Field(None, description="when it stops working; null: never")


class TokenCreated(TokenPublic):
    token: str = Field(description="the bearer token; shown only in this answer, never again")


class HealthPublic(BaseModel):
    status: Literal["ok", "degraded"]
    database: Literal["ok", "unavailable"]
    benches: dict[str, str] = Field(description="bench id -> idle | running | paused | offline")
    version: str
