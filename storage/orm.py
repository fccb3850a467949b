"""ORM classes.

A node's edges, network variables, connections, static features and tags
are indexed rows, so a lookup by neighbour, variable, guid, kind or tag is an
index probe.  The parts nothing searches by (performance blocks, the shape of
the control model, localisation) are JSON columns.  ``Node.document`` caches
the node's rendered JSON: a model edit writes it in the same transaction as
the rows it is rendered from, so reads cost one probe.  Values leave it
behind (``rendered_revision``): a read lays the variables' current rows over
it until it is rendered again (storage.nodes.current).  A node's revision
lives apart from its wide row, in ``node_versions``: values move it many times
a second, and each move then rewrites a few bytes, not the node's document.
Every value is kept, by series and time, in ``series_points``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from sqlalchemy import (
    BigInteger,
    Float,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
    true,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from lom.sims import run_id
from storage.types import Bytes, Json, UTCDateTime

intpk = Annotated[int, mapped_column(Integer, primary_key=True, autoincrement=True)]
str64 = Annotated[str, mapped_column(String(64))]
str128 = Annotated[str, mapped_column(String(128))]
str200 = Annotated[str, mapped_column(String(200))]
node_fk = Annotated[int, mapped_column(ForeignKey("nodes.pk", ondelete="CASCADE"), index=True)]


class Base(DeclarativeBase):
    type_annotation_map = {
        datetime: UTCDateTime(),
        dict[str, Any]: Json,
        Any: Json,
        bytes: Bytes,
        float: Float(),
    }


class Node(Base):
    __tablename__ = "nodes"
    __table_args__ = (
        Index("ix_nodes_place", "site", "building", "floor", "room"),
        Index("ix_nodes_device_type", "device_type", "device_type_version"),
        ForeignKeyConstraint(
            ["device_type", "device_type_version"],
            ["device_types.name", "device_types.version"],
            name="fk_nodes_device_type",
        ),
    )

    pk: Mapped[intpk]
    id: Mapped[str128] = mapped_column(unique=True)
    neuron_id: Mapped[str | None] = mapped_column(String(12), unique=True)
    name: Mapped[str200]
    # casefolded name under byte-wise collation, so a name-prefix filter is a range scan
    name_key: Mapped[str] = mapped_column(
        String(200).with_variant(String(200, collation="C"), "postgresql"), index=True
    )
    kind: Mapped[str | None] = mapped_column(String(64), index=True)
    device_type: Mapped[str | None] = mapped_column(String(64))
    device_type_version: Mapped[str | None] = mapped_column(String(64))
    site: Mapped[str | None] = mapped_column(String(200))
    building: Mapped[str | None] = mapped_column(String(200))
    floor: Mapped[str | None] = mapped_column(String(200))
    room: Mapped[str | None] = mapped_column(String(200))
    x: Mapped[float | None]
    y: Mapped[float | None]
    z: Mapped[float | None]
    performance: Mapped[dict[str, Any]]
    # the perf:// reference, indexed so an artefact knows who pins it
    perf_ref: Mapped[str | None] = mapped_column(String(300), index=True)
    control: Mapped[dict[str, Any]]
    localisation: Mapped[dict[str, Any]]
    # false: out of service, so routes and agents go around it
    in_service: Mapped[bool] = mapped_column(server_default=true())
    created_at: Mapped[datetime]
    document: Mapped[bytes]
    """The node's JSON as it reads at ``version.rendered_revision``."""
    lom_offset: Mapped[int]

    version: Mapped[NodeVersion] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, lazy="joined", innerjoin=True
    )

    edges: Mapped[list[Edge]] = relationship(
        back_populates="source",
        order_by="Edge.position",
        cascade="all, delete-orphan",
        foreign_keys="Edge.src_pk",
    )
    variables: Mapped[list[NetworkVariable]] = relationship(
        back_populates="node",
        order_by="NetworkVariable.position",
        cascade="all, delete-orphan",
    )
    features: Mapped[list[StaticFeature]] = relationship(
        back_populates="node",
        order_by="StaticFeature.position",
        cascade="all, delete-orphan",
    )
    tags: Mapped[list[Tag]] = relationship(
        back_populates="node",
        order_by="Tag.position",
        cascade="all, delete-orphan",
    )

    def __repr__(self) -> str:
        return f"Node(id={self.id!r})"


class NodeVersion(Base):
    """A node's revision and times, one narrow row a node beside its wide one."""

    __tablename__ = "node_versions"

    node_pk: Mapped[int] = mapped_column(
        ForeignKey("nodes.pk", ondelete="CASCADE"), primary_key=True
    )
    revision: Mapped[int]
    """The document's version: moves with every model edit and every ingest of values (an
    ETag is this and the node's ``created_at``); only model edits enter the history."""
    rendered_revision: Mapped[int]
    """The revision the node's ``document`` was rendered at.  An ingest of values
    (storage.values) updates the variables' rows and moves ``revision`` alone; a read of a
    document behind lays the current values over it, and a refresh renders it again."""
    updated_at: Mapped[datetime]

    def __repr__(self) -> str:
        return f"NodeVersion({self.node_pk}, r{self.revision})"


Index(
    "ix_node_versions_stale",
    NodeVersion.node_pk,
    postgresql_where=NodeVersion.rendered_revision != NodeVersion.revision,
    sqlite_where=NodeVersion.rendered_revision != NodeVersion.revision,
)
"""The nodes whose document shows older values than their rows: few, and found at once."""
VERSIONED = Node.__table__.join(NodeVersion.__table__)
"""A node's row beside its version: what every read of a document or an ETag selects from."""


class Edge(Base):
    __tablename__ = "edges"

    pk: Mapped[intpk]
    src_pk: Mapped[node_fk]
    position: Mapped[int]
    dst_id: Mapped[str128] = mapped_column(ForeignKey("nodes.id"), index=True)
    difficulty: Mapped[float]
    kind: Mapped[str64] = mapped_column(index=True)
    step_free: Mapped[bool]
    direction: Mapped[str] = mapped_column(String(16))
    label: Mapped[str | None] = mapped_column(String(200))

    source: Mapped[Node] = relationship(back_populates="edges", foreign_keys="Edge.src_pk")

    def __repr__(self) -> str:
        return f"Edge({self.src_pk} -> {self.dst_id!r}, {self.kind}, {self.difficulty})"


class NetworkVariable(Base):
    __tablename__ = "network_variables"
    __table_args__ = (UniqueConstraint("node_pk", "name", name="uq_nv_node_name"),)

    pk: Mapped[intpk]
    node_pk: Mapped[node_fk]
    position: Mapped[int]
    block: Mapped[str64]
    name: Mapped[str64]
    direction: Mapped[str] = mapped_column(String(3))
    type: Mapped[str64] = mapped_column(index=True)
    type_number: Mapped[int | None]
    value: Mapped[Any] = mapped_column(nullable=True)
    updated_at: Mapped[datetime | None]
    service: Mapped[str] = mapped_column(String(16))
    description: Mapped[str200]

    node: Mapped[Node] = relationship(back_populates="variables")

    def __repr__(self) -> str:
        return f"NetworkVariable({self.name!r}, {self.direction}, {self.type})"


class Connection(Base):
    """An update of ``source_nv`` on node ``node_pk`` reaches ``target_node``'s ``target_nv``."""

    __tablename__ = "nv_connections"
    __table_args__ = (
        Index("ix_nv_connections_target", "target_node", "target_nv"),
        ForeignKeyConstraint(
            ["node_pk", "source_nv"],
            ["network_variables.node_pk", "network_variables.name"],
            ondelete="CASCADE",
            name="fk_connection_source",
        ),
    )

    pk: Mapped[intpk]
    node_pk: Mapped[node_fk]
    source_nv: Mapped[str64]
    position: Mapped[int]
    target_node: Mapped[str128] = mapped_column(ForeignKey("nodes.id"))
    target_nv: Mapped[str64]

    def __repr__(self) -> str:
        return f"Connection({self.node_pk}/{self.source_nv} -> {self.target_node}/{self.target_nv})"


class StaticFeature(Base):
    __tablename__ = "static_features"

    pk: Mapped[intpk]
    guid: Mapped[str128] = mapped_column(unique=True)
    node_pk: Mapped[node_fk]
    position: Mapped[int]
    kind: Mapped[str64] = mapped_column(index=True)
    label: Mapped[str200]
    x: Mapped[float | None]
    y: Mapped[float | None]
    z: Mapped[float | None]

    node: Mapped[Node] = relationship(back_populates="features")

    def __repr__(self) -> str:
        return f"StaticFeature({self.guid!r}, {self.kind})"


class Tag(Base):
    """A tag in one node's domain; ``tag`` is unique, so it is in one domain at a time."""

    __tablename__ = "tags"

    pk: Mapped[intpk]
    tag: Mapped[str64] = mapped_column(unique=True)
    node_pk: Mapped[node_fk]
    position: Mapped[int]
    kind: Mapped[str] = mapped_column(String(16), index=True)
    label: Mapped[str | None] = mapped_column(String(200))
    reader: Mapped[str | None] = mapped_column(String(200))
    last_seen: Mapped[datetime | None]

    node: Mapped[Node] = relationship(back_populates="tags")

    def __repr__(self) -> str:
        return f"Tag({self.tag!r} in {self.node_pk})"


class Sighting(Base):
    """Append-only: where a tag was seen.  Outlives the tag and the node."""

    __tablename__ = "tag_sightings"
    __table_args__ = (Index("ix_tag_sightings_tag_time", "tag", "seen_at"),)

    pk: Mapped[intpk]
    tag: Mapped[str64]
    node_id: Mapped[str128]
    reader: Mapped[str | None] = mapped_column(String(200))
    seen_at: Mapped[datetime]

    def __repr__(self) -> str:
        return f"Sighting({self.tag!r} at {self.node_id!r}, {self.seen_at:%Y-%m-%dT%H:%M:%S})"


class HistoryEntry(Base):
    """Append-only: one row per node revision, with the merge patch that made it."""

    __tablename__ = "node_history"
    __table_args__ = (UniqueConstraint("node_pk", "revision", name="uq_history_node_revision"),)

    pk: Mapped[intpk]
    node_pk: Mapped[int] = mapped_column(ForeignKey("nodes.pk", ondelete="CASCADE"))
    revision: Mapped[int]
    at: Mapped[datetime]
    model: Mapped[str] = mapped_column(String(32))
    change: Mapped[dict[str, Any]]

    def __repr__(self) -> str:
        return f"HistoryEntry({self.node_pk}, r{self.revision}, {self.model})"


class DeviceType(Base):
    __tablename__ = "device_types"
    __table_args__ = (UniqueConstraint("name", "version", name="uq_device_type_version"),)

    pk: Mapped[intpk]
    name: Mapped[str64]
    version: Mapped[str64]
    state: Mapped[str] = mapped_column(String(16))
    label: Mapped[str | None] = mapped_column(String(200))
    description: Mapped[str]
    node_kind: Mapped[str | None] = mapped_column(String(64))
    max_network_variables: Mapped[int]
    template: Mapped[dict[str, Any]]
    created_at: Mapped[datetime]
    released_at: Mapped[datetime | None]
    deprecated_at: Mapped[datetime | None]

    def __repr__(self) -> str:
        return f"DeviceType({self.name}@{self.version}, {self.state})"


class PerformanceArtefact(Base):
    __tablename__ = "performance_artefacts"
    __table_args__ = (
        UniqueConstraint("device_type", "model", "version", name="uq_artefact_version"),
    )

    pk: Mapped[intpk]
    device_type: Mapped[str64]
    model: Mapped[str64]
    version: Mapped[str64]
    state: Mapped[str] = mapped_column(String(16))
    media_type: Mapped[str] = mapped_column(String(100))
    description: Mapped[str]
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    size: Mapped[int]
    content: Mapped[bytes]
    created_at: Mapped[datetime]
    released_at: Mapped[datetime | None]
    deprecated_at: Mapped[datetime | None]

    def __repr__(self) -> str:
        return f"PerformanceArtefact(perf://{self.device_type}/{self.model}@{self.version})"


class Blob(Base):
    """Content stored once per sha256, whatever files point at it."""

    __tablename__ = "blobs"

    sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    size: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime]

    def __repr__(self) -> str:
        return f"Blob({self.sha256[:12]}, {self.size} bytes)"


class BlobChunk(Base):
    """A blob's bytes in fixed-size rows, so a range reads only the rows it covers."""

    __tablename__ = "blob_chunks"

    sha256: Mapped[str] = mapped_column(
        ForeignKey("blobs.sha256", ondelete="CASCADE"), primary_key=True
    )
    seq: Mapped[int] = mapped_column(primary_key=True)
    data: Mapped[bytes]

    def __repr__(self) -> str:
        return f"BlobChunk({self.sha256[:12]}#{self.seq})"


class NodeFile(Base):
    """Index -> file on a node's virtual disk."""

    __tablename__ = "node_files"
    __table_args__ = (UniqueConstraint("node_pk", "idx", name="uq_node_file_index"),)

    pk: Mapped[intpk]
    node_pk: Mapped[node_fk]
    idx: Mapped[int]
    name: Mapped[str] = mapped_column(String(16))
    media_type: Mapped[str] = mapped_column(String(100))
    sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256"), index=True)
    size: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime]
    mesh: Mapped[dict[str, Any] | None]
    """What the file is when it is a mesh (lom.files.MeshFacts), read when it was stored."""

    def __repr__(self) -> str:
        return f"NodeFile({self.node_pk}#{self.idx} {self.name!r})"


class TransferSession(Base):
    """A LonMark-style file transfer in progress, kept so any process can serve its next slice."""

    __tablename__ = "transfer_sessions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    node_pk: Mapped[node_fk]
    file_index: Mapped[int]
    request: Mapped[str] = mapped_column(String(32))
    status: Mapped[str] = mapped_column(String(32))
    slice_size: Mapped[int]
    window: Mapped[int]
    receive_timeout_ms: Mapped[int]
    sha256: Mapped[str | None] = mapped_column(String(64))
    size: Mapped[int] = mapped_column(BigInteger)
    rw_ptr: Mapped[int] = mapped_column(BigInteger)
    rw_length: Mapped[int] = mapped_column(BigInteger)
    acked_window: Mapped[int]
    next_slice: Mapped[int]
    ended: Mapped[bool]
    name: Mapped[str | None] = mapped_column(String(16))
    media_type: Mapped[str | None] = mapped_column(String(100))
    created_at: Mapped[datetime]
    expires_at: Mapped[datetime] = mapped_column(index=True)
    token_id: Mapped[str | None] = mapped_column(String(16), index=True)
    """Who opened it (a token id, or ``anonymous``): its owner, and whose quota it counts in."""

    def __repr__(self) -> str:
        return f"TransferSession({self.id}, {self.request}, {self.status})"


class TransferSlice(Base):
    """A slice written in a receive session, held until the session closes."""

    __tablename__ = "transfer_slices"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("transfer_sessions.id", ondelete="CASCADE"), primary_key=True
    )
    seq: Mapped[int] = mapped_column(primary_key=True)
    data: Mapped[bytes]

    def __repr__(self) -> str:
        return f"TransferSlice({self.session_id}#{self.seq})"


class Upload(Base):
    """A tus upload: declared length, bytes received so far, where it goes."""

    __tablename__ = "uploads"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    node_pk: Mapped[node_fk]
    file_index: Mapped[int]
    name: Mapped[str] = mapped_column(String(16))
    media_type: Mapped[str] = mapped_column(String(100))
    metadata_header: Mapped[str] = mapped_column(String(2000))
    length: Mapped[int] = mapped_column(BigInteger)
    offset: Mapped[int] = mapped_column(BigInteger)
    chunks: Mapped[int]
    created_at: Mapped[datetime]
    expires_at: Mapped[datetime] = mapped_column(index=True)
    completed_at: Mapped[datetime | None]
    """Set when the file was published; the record stays so a client that lost the
    answer to its last PATCH learns from HEAD that the upload is complete."""
    token_id: Mapped[str | None] = mapped_column(String(16), index=True)
    """Who created it (a token id, or ``anonymous``): its owner, and whose quota it counts in."""

    def __repr__(self) -> str:
        return f"Upload({self.id}, {self.offset}/{self.length})"


class UploadChunk(Base):
    __tablename__ = "upload_chunks"

    upload_id: Mapped[str] = mapped_column(
        ForeignKey("uploads.id", ondelete="CASCADE"), primary_key=True
    )
    seq: Mapped[int] = mapped_column(primary_key=True)
    data: Mapped[bytes]

    def __repr__(self) -> str:
        return f"UploadChunk({self.upload_id}#{self.seq})"


class PoseSample(Base):
    """One node's joint angles at one instant of a robot's recording."""

    __tablename__ = "pose_samples"
    __table_args__ = (Index("ix_pose_samples_site_t", "site", "t"),)

    pk: Mapped[intpk]
    site: Mapped[str] = mapped_column(String(200))
    t: Mapped[float]
    node_id: Mapped[str128]
    joints: Mapped[dict[str, Any]]

    def __repr__(self) -> str:
        return f"PoseSample({self.site} t={self.t} {self.node_id})"


class Series(Base):
    """The time series of one network variable of one node.

    Its own row, not the variable's: a model edit rewrites a node's variable rows, and a
    series outlives that (it goes with its node)."""

    __tablename__ = "series"
    __table_args__ = (UniqueConstraint("node_pk", "name", name="uq_series_node_name"),)

    pk: Mapped[intpk]
    node_pk: Mapped[int] = mapped_column(ForeignKey("nodes.pk", ondelete="CASCADE"))
    name: Mapped[str64]

    def __repr__(self) -> str:
        return f"Series({self.pk} node {self.node_pk} {self.name})"


class SeriesPoint(Base):
    """One value of a series at one instant (UTC microseconds since the epoch).

    Keyed by (series, time), so a range of one series is one index range; on SQLite the
    table is that key (``WITHOUT ROWID``); on PostgreSQL it is partitioned by the UTC day,
    so retention drops whole days.  ``num`` is the value as a number where it is
    one (a scalar, or a structure's first field), what the aggregates read; ``value`` is
    the value as it was stored."""

    __tablename__ = "series_points"
    __table_args__ = (
        # PostgreSQL: one partition a UTC day (storage.partitions), found by a BRIN on time
        Index("ix_series_points_t_us", "t_us", postgresql_using="brin").ddl_if(
            dialect="postgresql"
        ),
        {"sqlite_with_rowid": False, "postgresql_partition_by": "RANGE (t_us)"},
    )

    series: Mapped[int] = mapped_column(
        ForeignKey("series.pk", ondelete="CASCADE"), primary_key=True
    )
    t_us: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    num: Mapped[float | None]
    value: Mapped[Any]
    source: Mapped[str] = mapped_column(String(8))

    def __repr__(self) -> str:
        return f"SeriesPoint({self.series} @{self.t_us} {self.value!r})"


class SeriesRollup(Base):
    """A series' points aggregated over one aligned window (``width_us`` wide, from ``t_us``,
    a multiple of it since the epoch), so a long range in wide buckets reads a row a window
    instead of every point.  Which points it holds yet is :class:`RollupMark`'s to say.

    ``n`` counts every point; the rest is over those with a number (``num``): their count,
    sum, least and greatest, and the earliest and latest of them with their times."""

    __tablename__ = "series_rollups"
    __table_args__ = ({"sqlite_with_rowid": False},)

    series: Mapped[int] = mapped_column(
        ForeignKey("series.pk", ondelete="CASCADE"), primary_key=True
    )
    width_us: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    t_us: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    n: Mapped[int]
    n_num: Mapped[int]
    total: Mapped[float | None]
    low: Mapped[float | None]
    high: Mapped[float | None]
    first_t: Mapped[int | None] = mapped_column(BigInteger)
    first: Mapped[float | None]
    last_t: Mapped[int | None] = mapped_column(BigInteger)
    last: Mapped[float | None]

    def __repr__(self) -> str:
        return f"SeriesRollup({self.series} {self.width_us}us @{self.t_us} n={self.n})"


class RollupMark(Base):
    """How far the rollups hold the points: every point at or before ``t_us`` is in its
    windows, added as it came (storage.rollups.add); those after it are added later, in a
    batch of the stretch (storage.rollups.catch_up), and read from the raw points until
    then.  One row."""

    __tablename__ = "series_rollup_marks"

    pk: Mapped[int] = mapped_column(primary_key=True, autoincrement=False)
    t_us: Mapped[int] = mapped_column(BigInteger)

    def __repr__(self) -> str:
        return f"RollupMark(@{self.t_us})"


class AdjacencyRevision(Base):
    """The one row counting changes to the site's adjacency: every process compares it."""

    __tablename__ = "adjacency_revision"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    revision: Mapped[int] = mapped_column(Integer, default=0)


class AdjacencyChange(Base):
    """Which node's adjacency a revision changed; no node: the whole graph (an import)."""

    __tablename__ = "adjacency_changes"

    pk: Mapped[intpk]
    revision: Mapped[int] = mapped_column(Integer, index=True)
    node_id: Mapped[str | None] = mapped_column(String(128))
    at: Mapped[datetime]


class AgentJob(Base):
    """A searching agent sent into the network: its task, how far it got, what it found."""

    __tablename__ = "agent_jobs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    task: Mapped[dict[str, Any]]
    status: Mapped[str] = mapped_column(String(16))
    budget: Mapped[int]
    visits: Mapped[int]
    result: Mapped[dict[str, Any] | None]
    message: Mapped[str | None] = mapped_column(String(500))
    trace: Mapped[list[str]] = mapped_column(Json)
    created_at: Mapped[datetime] = mapped_column(index=True)
    updated_at: Mapped[datetime]
    token_id: Mapped[str | None] = mapped_column(String(16), index=True)
    """Who sent it (a token id, or ``anonymous``): the one caller that may read it."""


class ApiToken(Base):
    """An API token: its grants, and its secret only as a digest (lom.access)."""

    __tablename__ = "api_tokens"

    id: Mapped[str] = mapped_column(String(16), primary_key=True)
    name: Mapped[str200]
    secret_sha256: Mapped[str] = mapped_column(String(64))
    scopes: Mapped[list[str]] = mapped_column(Json)
    node_prefixes: Mapped[list[str]] = mapped_column(Json)
    sites: Mapped[list[str]] = mapped_column(Json)
    created_at: Mapped[datetime]
    expires_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]

    def __repr__(self) -> str:
        return f"ApiToken({self.id} {self.name!r})"


class Event(Base):
    """One entry of the event log every process reads: ``seq`` is its order and its SSE id.

    Entries are appended at commit, under one lock (storage.events), so ``seq`` order is
    commit order on both backends: a reader that has seen ``seq`` n has seen all before it.
    """

    __tablename__ = "events"
    __table_args__ = (Index("ix_events_topic_seq", "topic", "seq"),)

    seq: Mapped[int] = mapped_column(
        BigInteger().with_variant(Integer, "sqlite"), primary_key=True, autoincrement=True
    )
    topic: Mapped[str200]
    kind: Mapped[str] = mapped_column(String(32))
    data: Mapped[dict[str, Any]]
    at: Mapped[datetime] = mapped_column(index=True)

    def __repr__(self) -> str:
        return f"Event({self.seq} {self.topic} {self.kind})"


class SimRunRow(Base):
    """A simulation run as every process sees it; only its leader writes it
    (sim_bridge.leadership)."""

    __tablename__ = "sim_runs"
    __table_args__ = (
        # one live run per robot, whichever process creates it
        Index(
            "uq_sim_runs_live_robot",
            "robot",
            unique=True,
            sqlite_where=text("state IN ('created', 'running', 'paused')"),
            postgresql_where=text("state IN ('created', 'running', 'paused')"),
        ),
        # a run's number is never given twice: events and leases name runs by it
        {"sqlite_autoincrement": True},
    )

    n: Mapped[intpk]
    robot: Mapped[str200]
    request: Mapped[dict[str, Any]]
    state: Mapped[str] = mapped_column(String(16))
    speed: Mapped[float | None]
    error: Mapped[str | None] = mapped_column(Text)
    log_offset_s: Mapped[float]
    public: Mapped[dict[str, Any]]
    checkpoint: Mapped[bytes | None] = mapped_column(Bytes)
    leader: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime]
    updated_at: Mapped[datetime]

    @property
    def id(self) -> str:
        return run_id(self.n)

    def __repr__(self) -> str:
        return f"SimRunRow({self.id} {self.robot} {self.state})"


class RateBucket(Base):
    """A caller's rate bucket shared by every server process (PostgreSQL; unlogged there).

    ``level`` is the requests the caller may still make at ``at`` (the database's clock, in
    epoch seconds); it refills at the caller's rate up to its burst, and may be negative
    while expensive requests are paid off.  ``granted`` is what the last taker got, so one
    UPSERT both takes and tells (api.rate.SharedRate)."""

    __tablename__ = "rate_buckets"

    key: Mapped[str] = mapped_column(String(120), primary_key=True)
    level: Mapped[float] = mapped_column(Float)
    granted: Mapped[float] = mapped_column(Float)
    at: Mapped[float] = mapped_column(Float)
