"""Service settings: command-line options or ``DRIVEBENCH_*`` environment variables.

``Settings()`` reads the environment; ``drivebench serve`` overrides fields from its options.
Nothing here is read at import time: the app factory and the commands receive a ``Settings``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: ``sqlite:///drivebench.db`` is relative to the working directory (SQLAlchemy URL rules).
DEFAULT_DATABASE_URL = "sqlite:///drivebench.db"


class Settings(BaseSettings):
    """Everything the service needs to start. Environment: ``DRIVEBENCH_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="DRIVEBENCH_", extra="ignore")

    database_url: str = Field(
        default=DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL; postgresql+psycopg://user@host:5432/db for a shared lab",
    )
    host: str = Field(default="127.0.0.1", description="address uvicorn listens on")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0: any free port)")
    benches: list[str] = Field(
        default_factory=lambda: ["sim"],
        description="one entry per bench: 'sim' (simulated, Table 1 parameters) or a CAN "
        'profile path; JSON list in the environment, e.g. \'["sim", "sim"]\'',
    )
    pace: float | None = Field(
        default=None,
        gt=0,
        description="simulated benches run at this multiple of real time; None: as fast as "
        "possible",
    )
    sim_calibration_policy: Literal["refuse", "deviation"] = Field(
        default="refuse",
        description="simulated benches: a run while a registered sensor is past its calibration "
        "due date is refused, or allowed with a recorded deviation (CAN benches: their "
        "profile's calibration_policy)",
    )
    emulate: bool = Field(
        default=False, description="CAN benches talk to the in-process emulator on a virtual bus"
    )
    can_interface: str = Field(
        default="socketcan",
        description="python-can interface of CAN benches without --emulate (socketcan, pcan, ...)",
    )
    can_channel: str = Field(default="can0", description="CAN channel of those benches")
    data_dir: Path = Field(
        default=Path("drivebench-data"),
        description="where run artefacts are written (raw CAN logs: runs/<id>/can*.blf)",
    )
    lab_name: str | None = Field(
        default=None,
        description="the laboratory named in test reports (ISO/IEC 17025 7.8.2.1 b); unset: the "
        "report says 'not declared'",
    )
    lab_address: str | None = Field(default=None, description="its address, in test reports")
    max_body_bytes: int = Field(
        default=1_000_000, gt=0, description="largest accepted request body; larger bodies get 413"
    )
    worker_poll_s: float = Field(
        default=0.5,
        gt=0,
        description="how often an idle worker looks for queued runs in the database (it is "
        "also woken at once when this process queues a run)",
    )
    token_cache_s: float = Field(
        default=1.0,
        ge=0,
        le=1.0,
        description="a verified API token is remembered this long, at most 1 s: a token revoked "
        "through this process stops working at once, one revoked elsewhere (the CLI, another "
        "host) within this time; 0: look every request up",
    )
    auth_failures_per_minute: int = Field(
        default=20,
        ge=1,
        description="failed authentications (401) a client may have within a minute; beyond "
        "them its requests get 429 until the oldest is a minute old (an operator's abort is "
        "never refused)",
    )
    start_workers: bool = Field(
        default=True,
        description="drivebench serve starts one worker process per bench (off: the workers run "
        "elsewhere, drivebench worker on the bench hosts)",
    )
    worker_rt_priority: int = Field(
        default=5,
        ge=0,
        le=9,
        description="a CAN bench's worker runs SCHED_FIFO at this priority (Linux; needs "
        "CAP_SYS_NICE or an rtprio limit, else it says so and runs at normal priority), so other "
        "load on the host cannot delay its frames; below the bus threads' own 10, so they still "
        "preempt the engine; 0: normal scheduling. Simulated benches always run at normal "
        "priority",
    )
    lease_takeover_s: float = Field(
        default=10.0,
        gt=0,
        description="PostgreSQL: a worker that takes a bench's lease while the last holder's "
        "heartbeat is younger than this waits until it is this old before commanding (the "
        "last holder, cut off, stops within a heartbeat and a safe stop)",
    )

    @field_validator("benches")
    @classmethod
    def _at_least_one_bench(cls, value: list[str]) -> list[str]:
        if not value:
            raise ValueError("benches: give at least one bench ('sim' or a CAN profile path)")
        return value
