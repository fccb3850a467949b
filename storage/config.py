"""Settings, read from ``LOM_*`` environment variables (and a ``.env`` file)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DB_PATH = Path("var") / "lom.db"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="LOM_", env_file=".env", extra="ignore")

    database_url: Annotated[
        str, Field(description="Any SQLAlchemy URL; SQLite in WAL mode by default")
    ] = f"sqlite:///{DEFAULT_DB_PATH}"
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 8000
    max_body_bytes: Annotated[int, Field(ge=1024, description="Largest POST /import body")] = (
        256 * 1024 * 1024
    )
    max_json_bytes: Annotated[
        int, Field(ge=1024, description="Largest body of any other request but a file's")
    ] = 8 * 1024 * 1024
    max_page: Annotated[
        int, Field(ge=1, le=10_000, description="Most items a list answers with at once")
    ] = 1000
    max_ranges: Annotated[
        int,
        Field(ge=1, le=1000, description="Most byte ranges served at once; more get the file"),
    ] = 16
    max_slice_bytes: Annotated[
        int, Field(ge=1, le=228, description="Largest slice a transfer session may ask for")
    ] = 228
    max_window: Annotated[
        int, Field(ge=1, le=16, description="Largest window a transfer session may ask for")
    ] = 16
    node_quota_bytes: Annotated[
        int, Field(ge=1, description="Most bytes of files one node may hold")
    ] = 1024 * 1024 * 1024
    max_transfers_per_token: Annotated[
        int,
        Field(ge=1, description="Open transfer sessions and unfinished uploads per token"),
    ] = 32
    max_agent_jobs_per_token: Annotated[
        int, Field(ge=1, description="Agents one token may have searching at once")
    ] = 4
    sqlite_busy_timeout_ms: Annotated[int, Field(ge=0)] = 5000
    db_pool_size: Annotated[int, Field(ge=1)] = 10
    db_read_pool_size: Annotated[
        int,
        Field(
            ge=1,
            le=64,
            description="PostgreSQL connections of the event loop's document reads, per process",
        ),
    ] = 4
    log_level: str = "info"
    blob_backend: Annotated[
        Literal["database", "filesystem"],
        Field(description="Where file contents live; the database lets every process see them"),
    ] = "database"
    blob_dir: Annotated[Path, Field(description="Root of the filesystem backend")] = (
        Path("var") / "blobs"
    )
    blob_chunk_bytes: Annotated[int, Field(ge=1024, le=16 * 1024 * 1024)] = 64 * 1024
    max_file_bytes: Annotated[int, Field(ge=1)] = 64 * 1024 * 1024
    upload_expires_s: Annotated[
        int, Field(ge=1, description="How long an unfinished tus upload is kept")
    ] = 24 * 3600
    sim_persist_hz: Annotated[
        float,
        Field(
            ge=25,
            le=200,
            description="How often a running simulation writes its poses and values (wall time)",
        ),
    ] = 25.0
    sim_max_runs: Annotated[
        int, Field(ge=1, le=64, description="Simulation runs that may exist at once")
    ] = 8
    sim_pose_retention_s: Annotated[
        float,
        Field(ge=60, description="Simulated seconds of a robot's pose log kept for animations"),
    ] = 3600.0
    sim_claim_s: Annotated[
        float,
        Field(
            gt=0,
            le=30,
            description="How often a process looks for runs no process leads (a leader's "
            "death is noticed within this)",
        ),
    ] = 1.0
    sim_checkpoint_s: Annotated[
        float,
        Field(
            gt=0,
            le=600,
            description="Wall seconds between a running simulation's saved states: a new "
            "leader goes on from the last one",
        ),
    ] = 1.0
    sim_forward_timeout_s: Annotated[
        float,
        Field(
            gt=0,
            le=600,
            description="How long a process waits for a run's leader to answer a call it forwarded",
        ),
    ] = 60.0
    event_retention_s: Annotated[
        float,
        Field(ge=10, description="How long the event log keeps entries for resuming streams"),
    ] = 600.0
    event_poll_s: Annotated[
        float,
        Field(
            gt=0,
            le=60,
            description="How often a process reads the event log unprompted (PostgreSQL "
            "notifies it at once; SQLite processes hear each other only this way)",
        ),
    ] = 1.0
    mqtt_url: Annotated[
        str | None,
        Field(
            description="An MQTT 5 broker to bridge to (mqtt://host:port); unset: no bridge",
            pattern=r"^mqtt://[^/:]+(:[0-9]{1,5})?/?$",
        ),
    ] = None
    mqtt_prefix: Annotated[
        str,
        Field(
            description="The first level of the bridge's topics",
            pattern=r"^[A-Za-z0-9_.-]{1,64}$",
        ),
    ] = "lom"
    route_landmarks: Annotated[
        int | None,
        Field(
            ge=0,
            le=64,
            description="Landmarks for route search; unset: 16, or 8 above 300,000 nodes (memory)",
        ),
    ] = None
    route_preload: Annotated[
        bool,
        Field(
            description="Load the route graph at start-up rather than at the first route request "
            "(it competes with serving while it loads)"
        ),
    ] = False
    agent_max_budget: Annotated[
        int, Field(ge=1, description="Most node visits one searching agent may be given")
    ] = 100_000
    agent_wait_s: Annotated[
        float,
        Field(ge=0, le=30, description="How long POST /agents waits for a job before 202"),
    ] = 2.0
    viewer_dir: Annotated[
        Path, Field(description="The built web viewer (npm run build:viewer writes it)")
    ] = Path("var") / "viewer"
    cors_origins: Annotated[
        list[str],
        Field(description="Origins allowed cross-origin requests (JSON list); none by default"),
    ] = Field(default_factory=list)
    reads_need_token: Annotated[
        bool,
        Field(description="Refuse reads without a token too (writes always need one)"),
    ] = False
    token_cache_s: Annotated[
        float,
        Field(
            ge=0,
            le=60,
            description="How long a process trusts a token it checked: a revocation "
            "elsewhere takes this long to reach it",
        ),
    ] = 1.0
    rate_per_s: Annotated[
        float,
        Field(ge=0, description="Requests a second per token (anonymous: per address); 0: off"),
    ] = 200.0
    rate_burst: Annotated[
        int, Field(ge=1, description="Requests a token may make at once above its rate")
    ] = 400
    access_log: Annotated[
        bool, Field(description="One JSON line per request on stdout (lom serve)")
    ] = True
    telemetry: Annotated[
        bool,
        Field(description="FastAPI's OpenTelemetry spans and metrics (~50 µs a request)"),
    ] = False

    @field_validator("database_url")
    @classmethod
    def _psycopg_by_default(cls, url: str) -> str:
        # a bare postgresql:// would ask SQLAlchemy for psycopg2, which is not installed
        for bare in ("postgresql://", "postgres://"):
            if url.startswith(bare):
                return "postgresql+psycopg://" + url.removeprefix(bare)
        return url


@lru_cache
def get_settings() -> Settings:
    return Settings()
