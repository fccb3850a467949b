"""What one caller or one node may hold at once: open transfers, searching agents, file bytes."""

from __future__ import annotations

import hashlib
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


ANONYMOUS_PREFIX = "anon@"
"""How an anonymous caller's key begins (``api.auth.AnonymousCaller``): a digest of its
address follows, so the key fits the 16 characters an owner column has."""


def anonymous_key(address: str) -> str:
    """The key (owner, quotas, rate) of a caller without a token at ``address``."""
    digest = hashlib.blake2b(address.encode(), digest_size=8).hexdigest()
    return ANONYMOUS_PREFIX + digest[: 16 - len(ANONYMOUS_PREFIX)]


def _limit_for(token_key: str, limit: int, anonymous_limit: int | None) -> tuple[int, str]:
    """The limit ``token_key`` has, and the setting that says so."""
    if anonymous_limit is not None and token_key.startswith(ANONYMOUS_PREFIX):
        return anonymous_limit, "anonymous address"
    return limit, "token"


def check_transfers(
    session: Session,
    token_key: str,
    limit: int,
    now: datetime,
    *,
    anonymous_limit: int | None = None,
) -> None:
    """Refuse one more transfer over the caller's limit (an anonymous address's is smaller)."""
    most, whose = _limit_for(token_key, limit, anonymous_limit)
    if (count := open_transfers(session, token_key, now)) >= most:
        setting = (
            "LOM_ANONYMOUS_MAX_TRANSFERS" if whose != "token" else "LOM_MAX_TRANSFERS_PER_TOKEN"
        )
        raise TooMany(
            f"{count} transfers are open for this {whose}, the most it may have "
            f"({setting}): close one or let it expire"
        )


def check_agent_jobs(
    session: Session, token_key: str, limit: int, *, anonymous_limit: int | None = None
) -> None:
    """Refuse one more agent over the caller's limit (an anonymous address's is smaller)."""
    most, whose = _limit_for(token_key, limit, anonymous_limit)
    running = session.scalar(
        select(func.count())
        .select_from(orm.AgentJob)
        .where(orm.AgentJob.token_id == token_key, orm.AgentJob.status == "running")
    )
    if (running or 0) >= most:
        setting = (
            "LOM_ANONYMOUS_MAX_AGENT_JOBS" if whose != "token" else "LOM_MAX_AGENT_JOBS_PER_TOKEN"
        )
        raise TooMany(
            f"{running} agents of this {whose} are still searching, the most it may have "
            f"({setting}): wait for one to finish"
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
