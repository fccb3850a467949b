"""What one caller or one node may hold at once: open transfers, searching agents, file bytes."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lom.errors import TooLarge, TooMany
from storage import orm


def open_transfers(session: Session, token_key: str, now: datetime) -> int:
    """Transfer sessions and unfinished tus uploads the caller has open."""
    sessions = session.scalar(
        select(func.count())
        .select_from(orm.TransferSession)
        .where(orm.TransferSession.token_id == token_key, orm.TransferSession.expires_at > now)
    )
    uploads = session.scalar(
        select(func.count())
        .select_from(orm.Upload)
        .where(
            orm.Upload.token_id == token_key,
            orm.Upload.completed_at.is_(None),
            orm.Upload.expires_at > now,
        )
    )
    return (sessions or 0) + (uploads or 0)


def check_transfers(session: Session, token_key: str, limit: int, now: datetime) -> None:
    if (count := open_transfers(session, token_key, now)) >= limit:
        raise TooMany(
            f"{count} transfers are open for this token, the most it may have "
            "(LOM_MAX_TRANSFERS_PER_TOKEN): close one or let it expire"
        )


def check_agent_jobs(session: Session, token_key: str, limit: int) -> None:
    running = session.scalar(
        select(func.count())
        .select_from(orm.AgentJob)
        .where(orm.AgentJob.token_id == token_key, orm.AgentJob.status == "running")
    )
    if (running or 0) >= limit:
        raise TooMany(
            f"{running} agents of this token are still searching, the most it may have "
            "(LOM_MAX_AGENT_JOBS_PER_TOKEN): wait for one to finish"
        )


def check_node_bytes(
    session: Session, node_pk: int, index: int, size: int, quota: int | None
) -> None:
    """Refuse a file of ``size`` bytes at ``index`` that would take the node over ``quota``."""
    if quota is None:
        return
    others = session.scalar(
        select(func.coalesce(func.sum(orm.NodeFile.size), 0)).where(
            orm.NodeFile.node_pk == node_pk, orm.NodeFile.idx != index
        )
    )
    total = int(others or 0) + size
    if total > quota:
        raise TooLarge(
            f"the node's files would take {total} bytes, over its quota of {quota} "
            "(LOM_NODE_QUOTA_BYTES)",
            loc=("index",),
        )
