"""Device-type registry: versions with templates, performance artefacts, life cycle.

Everybody reads it; writing it needs the ``registry`` scope (releases and
deprecations ``admin``) and a token limited to no nodes: every node made
from a type carries its template, so the registry spans every node.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Body, Depends, Request, Response

from api.auth import ADMIN, READ, REGISTRY, CallerDep
from api.deps import Cursor, PageSize, SessionDep
from api.media import JSON_ONLY, MERGE_PATCH, MERGE_PATCH_ONLY
from api.openapi import component
from api.responses import page
from api.routes import location, resource_router
from lom.access import Spanning
from lom.device_types import (
    ArtefactCreate,
    ArtefactPublic,
    DeviceTypeCreate,
    DeviceTypePage,
    DeviceTypePublic,
    DeviceTypeUpdate,
)
from lom.types import Slug, Version
from storage import registry

router = resource_router(prefix="/device-types", tags=["device types"])
ARTEFACT = "/{name}/performance-models/{model}/versions/{version}"


async def unlimited(caller: CallerDep) -> None:
    """Refuse a token limited to some nodes: what the registry holds reaches every node."""
    caller.require_unlimited("the device-type registry", Spanning.registry)


UNLIMITED = Depends(unlimited)
"""After the route's scope: a registry write also needs a token limited to no nodes."""


@router.get("", response_model=DeviceTypePage, dependencies=[READ, *JSON_ONLY])
def list_device_types(
    request: Request, session: SessionDep, limit: PageSize, cursor: Cursor = None
) -> Response:
    """Device types in name order, a page at a time, with their versions and states."""
    return page(request, registry.list_device_types(session, limit=limit, cursor=cursor))


@router.post("", status_code=201, dependencies=[REGISTRY, UNLIMITED, *JSON_ONLY])
def create_device_type(
    request: Request, session: SessionDep, body: DeviceTypeCreate, response: Response
) -> DeviceTypePublic:
    """Register a new version of a device type, as a draft."""
    created = registry.create_device_type(session, body)
    response.headers["Location"] = location(
        request, "get_device_type", name=created.name, version=created.version
    )
    return created


@router.get("/{name}", dependencies=[READ, *JSON_ONLY])
def list_device_type_versions(session: SessionDep, name: Slug) -> dict[str, list[DeviceTypePublic]]:
    """All versions of a device type, oldest first."""
    return {"items": registry.device_type_versions(session, name)}


@router.get("/{name}/versions/{version}", dependencies=[READ, *JSON_ONLY])
def get_device_type(session: SessionDep, name: Slug, version: Version) -> DeviceTypePublic:
    """One version of a device type, with its template LOM."""
    return registry.get_device_type(session, name, version)


@router.patch(
    "/{name}/versions/{version}",
    dependencies=[REGISTRY, UNLIMITED, *JSON_ONLY, *MERGE_PATCH_ONLY],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {MERGE_PATCH: {"schema": component(DeviceTypeUpdate)}},
        }
    },
)
def patch_device_type(
    session: SessionDep,
    name: Slug,
    version: Version,
    patch: Annotated[dict[str, Any], Body(media_type=MERGE_PATCH)],
) -> DeviceTypePublic:
    """Change a draft version (merge patch); released versions never change."""
    return registry.update_device_type(session, name, version, patch)


@router.post("/{name}/versions/{version}/release", dependencies=[ADMIN, UNLIMITED, *JSON_ONLY])
def release_device_type(session: SessionDep, name: Slug, version: Version) -> DeviceTypePublic:
    """Freeze a draft: from now on the version is immutable."""
    return registry.release_device_type(session, name, version)


@router.post("/{name}/versions/{version}/deprecate", dependencies=[ADMIN, UNLIMITED, *JSON_ONLY])
def deprecate_device_type(session: SessionDep, name: Slug, version: Version) -> DeviceTypePublic:
    """Flag a released version as not for new designs (it still resolves)."""
    return registry.deprecate_device_type(session, name, version)


@router.get("/{name}/performance-models", dependencies=[READ, *JSON_ONLY])
def list_artefacts(session: SessionDep, name: Slug) -> dict[str, list[ArtefactPublic]]:
    """The performance-model artefacts registered for a device type."""
    return {"items": registry.list_artefacts(session, name)}


@router.post(
    "/{name}/performance-models", status_code=201, dependencies=[REGISTRY, UNLIMITED, *JSON_ONLY]
)
def create_artefact(
    request: Request, session: SessionDep, name: Slug, body: ArtefactCreate, response: Response
) -> ArtefactPublic:
    """Register a performance-model artefact (a draft) under ``perf://name/model@version``."""
    created = registry.create_artefact(session, name, body)
    response.headers["Location"] = location(
        request, "get_artefact", name=name, model=created.model, version=created.version
    )
    return created


@router.get(ARTEFACT, dependencies=[READ, *JSON_ONLY])
def get_artefact(session: SessionDep, name: Slug, model: Slug, version: Version) -> ArtefactPublic:
    """An artefact's metadata: sha256, size, media type, state and where its bytes are."""
    return registry.get_artefact(session, name, model, version)


@router.put(ARTEFACT, dependencies=[REGISTRY, UNLIMITED, *JSON_ONLY])
def replace_artefact(
    session: SessionDep, name: Slug, model: Slug, version: Version, body: ArtefactCreate
) -> ArtefactPublic:
    """Replace a draft artefact's content."""
    return registry.replace_artefact(session, name, model, version, body)


@router.get(ARTEFACT + "/content", dependencies=[READ, *JSON_ONLY])
def get_artefact_content(
    session: SessionDep, name: Slug, model: Slug, version: Version
) -> Response:
    """The artefact's bytes."""
    content, media_type, sha256 = registry.artefact_content(session, name, model, version)
    return Response(content, media_type=media_type, headers={"ETag": f'"{sha256}"'})


@router.post(ARTEFACT + "/release", dependencies=[ADMIN, UNLIMITED, *JSON_ONLY])
def release_artefact(
    session: SessionDep, name: Slug, model: Slug, version: Version
) -> ArtefactPublic:
    """Freeze a draft artefact."""
    return registry.release_artefact(session, name, model, version)


@router.post(ARTEFACT + "/deprecate", dependencies=[ADMIN, UNLIMITED, *JSON_ONLY])
def deprecate_artefact(
    session: SessionDep, name: Slug, model: Slug, version: Version
) -> ArtefactPublic:
    """Flag a released artefact as superseded."""
    return registry.deprecate_artefact(session, name, model, version)
