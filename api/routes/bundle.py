"""Whole-site import and export in one JSON document."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request
from fastapi.responses import StreamingResponse

from api.auth import READ, WRITE, CallerDep, demand
from api.deps import DatabaseDep, SessionDep, SettingsDep
from api.limits import header_int
from api.openapi import component
from api.responses import streamed
from api.routes import resource_router
from lom.access import Scope, Spanning
from lom.bundle import Bundle, ImportReport
from storage import bundle
from storage.bundle_reader import read_bundle

router = resource_router(tags=["import/export"])
BUNDLE_SCHEMA = {"application/json": {"schema": component(Bundle)}}


async def raw_json_body(request: Request, settings: SettingsDep) -> bytes:
    """The body as bytes: the import streams it rather than building one huge model."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != "application/json":
        raise HTTPException(415, f"send the bundle as application/json, not {media or 'nothing'}")
    declared = header_int("Content-Length", request.headers.get("content-length"))
    if declared is not None and declared > settings.max_body_bytes:
        raise HTTPException(413, f"bundles larger than {settings.max_body_bytes} bytes are refused")
    body = await request.body()
    if len(body) > settings.max_body_bytes:
        raise HTTPException(413, f"bundles larger than {settings.max_body_bytes} bytes are refused")
    return body


RawJsonBody = Annotated[bytes, Depends(raw_json_body)]


@router.post(
    "/import",
    openapi_extra={"requestBody": {"required": True, "content": BUNDLE_SCHEMA}},
    dependencies=[WRITE],
)
def import_bundle(
    session: SessionDep,
    caller: CallerDep,
    body: RawJsonBody,
    mode: Annotated[
        bundle.Mode, Query(description="create: existing ids are an error; upsert: replace them")
    ] = "create",
) -> ImportReport:
    """Import nodes and device types, all or nothing; device types need the registry scope."""
    caller.require_unlimited("an import", Spanning.bundle)
    device_types, items = read_bundle(body)
    if device_types:
        demand(caller, Scope.registry)
    return bundle.import_bundle(session, device_types, items, mode=mode)


@router.get(
    "/export",
    response_class=StreamingResponse,
    responses={200: {"content": BUNDLE_SCHEMA}},
    dependencies=[READ],
)
def export_bundle(database: DatabaseDep, caller: CallerDep) -> StreamingResponse:
    """Every device type and node, in the shape ``POST /import`` takes back unchanged."""
    caller.require_unlimited("an export", Spanning.bundle)
    return streamed(bundle.export_stream(database))
