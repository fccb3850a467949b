"""Whole-site import and export in one JSON document."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from api.deps import DatabaseDep, SessionDep
from lom.transfer import Bundle, ImportReport
from storage import bundle

router = APIRouter(tags=["import/export"])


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
    return StreamingResponse(bundle.export_stream(database), media_type="application/json")
