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
    sqlite_checkpoint_s: Annotated[
        float,
        Field(
            ge=0,
            le=3600,
            description="SQLite: how often a server copies the write-ahead log into the "
            "database in the background, so that no commit waits for it (0: SQLite does it "
            "itself, within the commit that fills 1,000 pages)",
        ),
    ] = 1.0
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
    access_log: Annotated[bool, Field(description="One line per request on stdout (lom serve)")] = (
        True
    )
    log_format: Annotated[
        Literal["json", "text"],
        Field(description="lom serve's log lines: JSON objects or plain text, each timed"),
    ] = "json"
    telemetry: Annotated[
        bool,
        Field(description="FastAPI's OpenTelemetry spans and metrics (~50 µs a request)"),
    ] = False

    # --- mesh work (models3d) ---
    mesh_max_triangles: Annotated[
        int,
        Field(
            ge=1,
            le=10**9,
            description="Most triangles a mesh may make after instancing (every glTF node "
            "drawing a mesh counts it again; about 150 MiB of loader memory a million)",
        ),
    ] = 2_000_000
    mesh_max_nodes: Annotated[
        int, Field(ge=1, le=10**7, description="Most nodes a glTF mesh file may have")
    ] = 10_000
    mesh_max_depth: Annotated[
        int, Field(ge=1, le=10_000, description="Most levels of nested nodes in a glTF file")
    ] = 64
    mesh_max_primitives: Annotated[
        int,
        Field(ge=1, le=10**7, description="Most glTF primitives a mesh may draw after instancing"),
    ] = 10_000
    mesh_max_texture_pixels: Annotated[
        int,
        Field(
            ge=0,
            le=10**10,
            description="Most pixels of all a glTF file's images together, read from their "
            "headers (4 bytes each once decoded)",
        ),
    ] = 33_554_432
    mesh_max_face_corners: Annotated[
        int, Field(ge=3, le=10**6, description="Most corners of one OBJ face")
    ] = 256
    mesh_load_memory_bytes: Annotated[
        int,
        Field(
            ge=512 << 20,
            le=1 << 40,
            description="Address space of a mesh loader process (RLIMIT_AS, about 280 MiB of "
            "it the interpreter's own): a read needing more is refused with 422",
        ),
    ] = 2 << 30
    mesh_load_seconds: Annotated[
        float,
        Field(
            ge=1,
            le=3600,
            description="Wall time one mesh read may take in its loader before it is killed",
        ),
    ] = 60.0
    posed_cache_bytes: Annotated[
        int,
        Field(
            ge=0,
            le=1 << 40,
            description="Bytes of arrays the posed-mesh caches (meshes, parts, scene templates) "
            "keep between requests; an entry bigger than this is not kept",
        ),
    ] = 256 << 20

    # --- request cost (routes, agents, experiments) ---
    route_max_work: Annotated[
        int,
        Field(
            ge=10_000,
            le=10**10,
            description="Most units of work one route request may do (node expansions and "
            "labels, and 1000 a search call: roughly a million a second of one core): over "
            "it, 422 saying to lower k or max_hops",
        ),
    ] = 3_000_000
    route_max_seconds: Annotated[
        float,
        Field(
            gt=0,
            le=600,
            description="Most wall seconds one route request may take, waiting for the "
            "expensive lane included: over it, 503 with Retry-After",
        ),
    ] = 10.0
    agent_max_seconds: Annotated[
        float,
        Field(gt=0, le=3600, description="Most wall seconds one searching agent may run"),
    ] = 60.0
    experiment_max_seconds: Annotated[
        float,
        Field(
            gt=0,
            le=3600,
            description="Most wall seconds one experiment may compute, waiting included: "
            "over it, 503 saying to lower seconds, seeds or steps",
        ),
    ] = 120.0
    expensive_threads: Annotated[
        int,
        Field(
            ge=1,
            le=64,
            description="Threads route searches may hold at once, and worker processes "
            "agents may walk in as many (experiments have one thread of their own); more "
            "wait their turn, so plain requests and /health keep answering",
        ),
    ] = 2

    # --- connections, rate and edge (uvicorn, rate limits, quotas) ---
    header_timeout_s: Annotated[
        float,
        Field(
            ge=0.5,
            le=300,
            description="Seconds a connection has to send a complete request head (then closed)",
        ),
    ] = 10.0
    max_header_bytes: Annotated[
        int,
        Field(
            ge=4096, le=1024 * 1024, description="Largest request head (request line and headers)"
        ),
    ] = 64 * 1024
    max_headers: Annotated[
        int, Field(ge=8, le=10_000, description="Most header fields in one request")
    ] = 100
    keep_alive_s: Annotated[
        int, Field(ge=1, le=300, description="Seconds an idle keep-alive connection is kept")
    ] = 5
    max_connections: Annotated[
        int,
        Field(
            ge=16,
            le=1_000_000,
            description="Open connections a process keeps: past it the idlest is closed",
        ),
    ] = 4096
    max_concurrency: Annotated[
        int,
        Field(ge=16, le=1_000_000, description="Requests a process answers at once (then 503)"),
    ] = 2048
    backlog: Annotated[
        int, Field(ge=16, le=65_535, description="Connections the kernel queues unaccepted")
    ] = 2048
    forwarded_allow_ips: Annotated[
        list[str],
        Field(
            description="Proxies (addresses or networks, JSON list) whose X-Forwarded-For "
            "and X-Forwarded-Proto are believed; none by default"
        ),
    ] = Field(default_factory=list)
    rate_sync_ms: Annotated[
        int,
        Field(
            ge=0,
            le=10_000,
            description="PostgreSQL: how long a process spends a share of the shared "
            "rate bucket before settling with the database; 0: per process only",
        ),
    ] = 200
    anonymous_rate_per_s: Annotated[
        float, Field(ge=0, description="Requests a second per anonymous address; 0: off")
    ] = 50.0
    anonymous_rate_burst: Annotated[
        int, Field(ge=1, description="Requests an anonymous address may make at once")
    ] = 100
    anonymous_max_transfers: Annotated[
        int,
        Field(
            ge=0,
            description="Transfer sessions and tus uploads one anonymous address may have open",
        ),
    ] = 4
    anonymous_max_agent_jobs: Annotated[
        int, Field(ge=0, description="Agents one anonymous address may have searching at once")
    ] = 1
    max_json_depth: Annotated[
        int,
        Field(ge=4, le=200, description="Deepest nesting of arrays and objects in a JSON body"),
    ] = 64

    # --- nothing lost (writers, frames, bridge) ---
    sqlite_write_queue_ms: Annotated[
        int,
        Field(
            ge=0,
            le=600_000,
            description="SQLite: how long a writer waits for its turn behind this process's "
            "other writers (in arrival order) before a 503; other processes' writers are "
            "waited for by LOM_SQLITE_BUSY_TIMEOUT_MS",
        ),
    ] = 30_000
    sim_samples_held: Annotated[
        int,
        Field(
            ge=100,
            le=10_000_000,
            description="Pose samples a run holds for a database that is late to take them; "
            "past it, older samples are thinned (counted as merged), never dropped silently",
        ),
    ] = 50_000
    mqtt_session_expiry_s: Annotated[
        int,
        Field(
            ge=0,
            le=7 * 24 * 3600,
            description="How long the broker keeps the bridge's session, queueing /set "
            "messages while no process holds the bridge's lease",
        ),
    ] = 3600
    mqtt_outbox: Annotated[
        int,
        Field(
            ge=1,
            le=1_000_000,
            description="Messages held for a broker that is away; past it the oldest are "
            "dropped and counted (GET /health)",
        ),
    ] = 10_000

    switch_interval_ms: Annotated[
        float,
        Field(
            gt=0,
            le=5,
            description="How long a thread holds the GIL before another may run: the event "
            "loop waits at most about this behind a search, a mesh or a frame on a worker "
            "thread (Python's default is 5)",
        ),
    ] = 0.5

    # --- durability (checkpoints, housekeeping, database away) ---
    housekeeping_every_s: Annotated[
        float,
        Field(
            ge=1,
            le=3600,
            description="How often the process holding the housekeeping lease prunes old rows "
            "and collects unreferenced blobs",
        ),
    ] = 60.0
    housekeeping_batch: Annotated[
        int,
        Field(
            ge=10,
            le=100_000,
            description="Rows one housekeeping statement deletes at most: each batch is its own "
            "short transaction; lower it if writers wait on the pruning",
        ),
    ] = 500
    agent_job_retention_s: Annotated[
        float,
        Field(ge=60, le=365 * 86400, description="How long a finished agent job stays readable"),
    ] = 7 * 86400.0
    adjacency_retention_s: Annotated[
        float,
        Field(
            ge=60,
            le=365 * 86400,
            description="How long adjacency changes are kept for route graphs to catch up by "
            "patching; a graph older than that reloads whole",
        ),
    ] = 86400.0
    values_max_future_s: Annotated[
        float,
        Field(
            ge=0,
            le=86400,
            description="How far ahead of the server's clock a value's own time may be (a "
            "device's clock runs fast): one further ahead is refused",
        ),
    ] = 60.0
    values_max_batch: Annotated[
        int,
        Field(ge=1, le=100_000, description="Items one POST /values may carry"),
    ] = 5000
    series_max_points: Annotated[
        int, Field(ge=1, le=1_000_000, description="Raw points one series read answers at most")
    ] = 10_000
    series_max_buckets: Annotated[
        int,
        Field(
            ge=1,
            le=1_000_000,
            description="Buckets one series read may ask for (the range over the bucket width)",
        ),
    ] = 10_000
    series_retention_s: Annotated[
        float,
        Field(
            ge=60,
            le=10 * 365 * 86400,
            description="How long raw points are kept",
        ),
    ] = 30 * 86400.0
    series_rollup_retention_s: Annotated[
        float,
        Field(
            ge=60,
            le=10 * 365 * 86400,
            description="How long the 1 min and 1 h rollups are kept: wide buckets over "
            "ranges whose points are gone",
        ),
    ] = 400 * 86400.0
    series_rollup_every_s: Annotated[
        float,
        Field(
            gt=0,
            le=3600,
            description="How often the rollups catch up with the points that came since (by "
            "the process holding the housekeeping lease); until then a bucket read takes "
            "them from the raw points",
        ),
    ] = 2.0
    series_rollup_lag_s: Annotated[
        float,
        Field(
            ge=0,
            le=3600,
            description="How far behind now the rollups catch up: a point older than their "
            "mark is added to its windows as it is written, a dearer write, so a value "
            "reported this late still waits for the catch-up",
        ),
    ] = 10.0
    document_refresh_s: Annotated[
        float,
        Field(
            ge=0.01,
            le=60,
            description="How often a node document behind its values is rendered again; until "
            "then a read lays the current values over it",
        ),
    ] = 0.25
    document_refresh_batch: Annotated[
        int,
        Field(ge=1, le=100_000, description="Documents one refresh renders at most"),
    ] = 200
    blob_grace_s: Annotated[
        float,
        Field(
            ge=60,
            le=365 * 86400,
            description="How long a blob no file points at is kept before it is collected",
        ),
    ] = 3600.0
    database_retry_max_s: Annotated[
        float,
        Field(
            ge=0.1,
            le=600,
            description="Longest wait between attempts to reach a database that was away at "
            "start-up (the waits double up to it)",
        ),
    ] = 10.0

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
