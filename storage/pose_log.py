"""Recorded poses, by robot (site) and time: written by the simulation, read by animations."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import delete, func, insert, select
from sqlalchemy.orm import Session

from lom.errors import LimitExceeded, NotFound
from lom.poses import MAX_SAMPLES, PoseSample
from storage import orm


def record(session: Session, site: str, samples: Sequence[PoseSample]) -> int:
    """Append ``samples`` to the robot's recording; every node must be one of the robot's."""
    members = set(session.scalars(select(orm.Node.id).where(orm.Node.site == site)))
    if not members:
        raise NotFound(f"no robot {site!r}", loc=("robot",))
    for i, sample in enumerate(samples):
        if sample.node not in members:
            raise NotFound(
                f"node {sample.node!r} is not part of robot {site!r}", loc=("samples", i, "node")
            )
    session.execute(
        insert(orm.PoseSample),
        [{"site": site, "t": s.t, "node_id": s.node, "joints": s.joints} for s in samples],
    )
    return len(samples)


def append(
    session: Session, site: str, rows: Sequence[tuple[float, str, dict[str, float]]]
) -> None:
    """A simulation's samples ``(t, node, joints)``: its nodes are the robot's already."""
    if rows:
        session.execute(
            insert(orm.PoseSample),
            [{"site": site, "t": t, "node_id": node, "joints": joints} for t, node, joints in rows],
        )


def last_t(session: Session, site: str) -> float | None:
    """The latest time in the robot's recording, if it has one."""
    found: float | None = session.scalar(
        select(func.max(orm.PoseSample.t)).where(orm.PoseSample.site == site)
    )
    return found


def drop_after(session: Session, site: str, t: float) -> None:
    """Forget the robot's samples later than ``t``: a run resumed from a saved state will take
    them again."""
    session.execute(
        delete(orm.PoseSample).where(orm.PoseSample.site == site, orm.PoseSample.t > t + 1e-9)
    )


def prune(session: Session, site: str, before: float) -> None:
    """Forget the robot's samples older than ``before``."""
    session.execute(
        delete(orm.PoseSample).where(orm.PoseSample.site == site, orm.PoseSample.t < before)
    )


def read(
    session: Session,
    site: str,
    start: float | None = None,
    stop: float | None = None,
    *,
    limit: int = MAX_SAMPLES,
) -> list[PoseSample]:
    """The robot's samples with ``start <= t <= stop``, in time order.

    An interval holding more than ``limit`` samples is refused rather than cut short: an
    animation that silently stopped early would replay a different walk.  The error says
    where the first ``limit`` samples end, so the caller can ask for that much instead.
    """
    query = select(orm.PoseSample.t, orm.PoseSample.node_id, orm.PoseSample.joints).where(
        orm.PoseSample.site == site
    )
    if start is not None:
        query = query.where(orm.PoseSample.t >= start)
    if stop is not None:
        query = query.where(orm.PoseSample.t <= stop)
    found = session.execute(query.order_by(orm.PoseSample.t, orm.PoseSample.pk).limit(limit + 1))
    samples = [PoseSample(t=t, node=node, joints=joints) for t, node, joints in found]
    if len(samples) > limit:
        raise _too_many(samples, limit)
    return samples


def _too_many(samples: list[PoseSample], limit: int) -> LimitExceeded:
    """The refusal for ``limit + 1`` samples, naming the largest ``to`` that would fit."""
    cut = samples[limit].t
    # samples sharing the first excluded sample's time go with it, or ``to`` would still
    # take in too many
    fits = next((s.t for s in reversed(samples[:limit]) if s.t < cut), None)
    hint = f"ask for to < {cut}" if fits is None else f"ask for to={fits} or less"
    return LimitExceeded(
        f"the interval holds more than {limit} samples; {hint}",
        loc=("to",),
        extra={"limit": limit, "fits_to": fits},
    )
