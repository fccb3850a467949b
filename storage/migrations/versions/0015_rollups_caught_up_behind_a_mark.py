"""rollups caught up behind a mark: live points wait in the raw table, a stretch at a time

Until now every ingest added each point to its 1 min and 1 h windows (an
upsert of two rows a value).  ``series_rollup_marks`` holds one time: the
windows hold every point at or before it, and the points after it are added
in a batch later (storage.rollups.catch_up).  Every point stored so far is in
its windows, so the mark starts at the latest of them (or now, if later).

A downgrade goes back to windows that hold everything: those holding the mark
or later are computed again from the raw points.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-18 17:10:00
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0015"
down_revision: str | None = "0014"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_WIDTHS_US = (60_000_000, 3_600_000_000)
"""The rollups' widths at this revision."""


def _points() -> sa.TableClause:
    return sa.table("series_points", sa.column("series"), sa.column("t_us"), sa.column("num"))


def _marks() -> sa.TableClause:
    return sa.table("series_rollup_marks", sa.column("pk"), sa.column("t_us"))


def upgrade() -> None:
    op.create_table(
        "series_rollup_marks",
        sa.Column("pk", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("t_us", sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint("pk"),
    )
    latest = op.get_bind().scalar(sa.select(sa.func.max(_points().c.t_us)))
    now_us = time.time_ns() // 1000
    op.execute(sa.insert(_marks()).values(pk=1, t_us=max(now_us, latest or 0)))


def downgrade() -> None:
    bind = op.get_bind()
    mark = int(bind.execute(sa.select(_marks().c.t_us)).scalar_one())
    points = _points()
    rollups = sa.table(
        "series_rollups",
        *(
            sa.column(c)
            for c in (
                "series",
                "width_us",
                "t_us",
                "n",
                "n_num",
                "total",
                "low",
                "high",
                "first_t",
                "first",
                "last_t",
                "last",
            )
        ),
    )
    for width in _WIDTHS_US:
        start = mark - mark % width
        op.execute(sa.delete(rollups).where(rollups.c.width_us == width, rollups.c.t_us >= start))
        wide = sa.literal_column(str(width), sa.BigInteger())  # the same text where grouped
        window = (points.c.t_us - points.c.t_us % wide).label("w")
        numbered = sa.case((points.c.num.is_not(None), points.c.t_us))
        grouped = (
            sa.select(
                points.c.series,
                window,
                sa.func.count().label("n"),
                sa.func.count(points.c.num).label("n_num"),
                sa.func.sum(points.c.num).label("total"),
                sa.func.min(points.c.num).label("low"),
                sa.func.max(points.c.num).label("high"),
                sa.func.min(numbered).label("first_t"),
                sa.func.max(numbered).label("last_t"),
            )
            .where(points.c.t_us >= start)
            .group_by(points.c.series, points.c.t_us - points.c.t_us % wide)
            .subquery()
        )
        first, last = points.alias("first_point"), points.alias("last_point")
        g = grouped.c
        op.execute(
            sa.insert(rollups).from_select(
                [c.name for c in rollups.c],
                sa.select(
                    g.series,
                    wide,
                    g.w,
                    g.n,
                    g.n_num,
                    g.total,
                    g.low,
                    g.high,
                    g.first_t,
                    first.c.num,
                    g.last_t,
                    last.c.num,
                )
                .select_from(grouped)
                .outerjoin(first, (first.c.series == g.series) & (first.c.t_us == g.first_t))
                .outerjoin(last, (last.c.series == g.series) & (last.c.t_us == g.last_t)),
            )
        )
    op.drop_table("series_rollup_marks")
