"""Whole-site import and export in one JSON document."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from api.deps import DatabaseDep, SessionDep
from lom.transfer import Bundle, ImportReport
from storage import bundle
from storage.db import Database

router = APIRouter(tags=["import/export"])
EXPORT_BATCH = 1000


@router.post("/import")
def import_bundle(
    session: SessionDep,
    body: Bundle,
    mode: Annotated[
        bundle.Mode, Query(description="create: existing ids are an error; upsert: replace them")
    ] = "create",
) -> ImportReport:
    """Import nodes and device types, all or nothing."""
    return bundle.import_bundle(session, body, mode=mode)


@router.get(
    "/export",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/json": {"schema": Bundle.model_json_schema()}}}},
)
def export_bundle(database: DatabaseDep) -> StreamingResponse:
    """Every device type and node, in the shape ``POST /import`` takes back unchanged."""
    return StreamingResponse(_export(database), media_type="application/json")


def _export(database: Database) -> Iterator[bytes]:
    # one short read transaction per batch, so a long export never pins the WAL
    with database.read() as session:
        yield bundle.export_head(session)
    after: str | None = None
    first = True
    while True:
        with database.read() as session:
            found = bundle.export_batch(session, after=after, limit=EXPORT_BATCH)
        if not found:
            break
        for _, document in found:
            yield document if first else b"," + document
            first = False
        after = found[-1][0]
    yield bundle.EXPORT_TAIL
