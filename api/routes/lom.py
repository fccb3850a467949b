"""The LOM of a node, whole or one model at a time.

No ``from __future__ import annotations`` here: the model routes are made in a
loop, and FastAPI must see each body type itself, not a string naming a local.
"""

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Body, Request, Response

from api import document_responses
from api.auth import READ, WRITE, CallerDep
from api.deps import DocumentsDep, IfMatchDep, IfNoneMatchDep, SessionDep
from api.media import JSON_ONLY, MERGE_PATCH, MERGE_PATCH_ONLY
from api.openapi import component
from api.responses import json_body, matches, not_modified
from api.routes import resource_router
from lom.lom import MODEL_PATHS, MODEL_TYPES, LocalObjectModel
from lom.types import Model, NodeId
from storage import nodes

router = resource_router(prefix="/nodes/{node_id}/lom", tags=["lom"])


@router.get("", responses={200: {"model": LocalObjectModel}}, dependencies=[READ])
async def get_lom(
    documents: DocumentsDep, node_id: NodeId, if_none_match: IfNoneMatchDep
) -> Response:
    """The whole LOM: performance, control, localisation, features and adjacency."""
    return await document_responses.respond(documents, node_id, if_none_match, "lom")


def _model_routes(path: str, model: type[Model]) -> None:
    key = MODEL_PATHS[path]
    ok: dict[int | str, dict[str, Any]] = {200: {"model": model}}

    def read(session: SessionDep, node_id: NodeId, if_none_match: IfNoneMatchDep) -> Response:
        value, tag = nodes.get_model(session, node_id, path)
        if matches(tag, if_none_match):
            return not_modified(tag)
        return json_body(value, tag)

    def replace(
        request: Request,
        session: SessionDep,
        node_id: NodeId,
        if_match: IfMatchDep,
        value: Annotated[model, Body()],  # type: ignore[valid-type]
        caller: CallerDep,
    ) -> Response:
        request.state.loc_root = ("lom", key)
        return _written(
            nodes.replace_model(session, node_id, path, value, if_match=if_match, actor=caller)
        )

    def patch(
        request: Request,
        session: SessionDep,
        node_id: NodeId,
        if_match: IfMatchDep,
        body: Annotated[dict[str, Any], Body(media_type=MERGE_PATCH)],
        caller: CallerDep,
    ) -> Response:
        request.state.loc_root = ("lom", key)
        return _written(
            nodes.patch_model(session, node_id, path, body, if_match=if_match, actor=caller)
        )

    name = key.replace("_", " ")
    _route("GET", path, read, f"The node's {name} model.", ok)
    _route("PUT", path, replace, f"Replace the node's {name} model.", ok)
    _route(
        "PATCH",
        path,
        patch,
        f"Merge-patch (RFC 7396) the node's {name} model.",
        ok,
        dependencies=MERGE_PATCH_ONLY,
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {MERGE_PATCH: {"schema": component(model)}},
            }
        },
    )


def _route(
    method: str,
    path: str,
    endpoint: Callable[..., Response],
    doc: str,
    responses: dict[int | str, dict[str, Any]],
    **kwargs: Any,
) -> None:
    endpoint.__doc__ = doc
    endpoint.__name__ = f"{method.lower()}_{path.replace('-', '_')}_model"
    scope = READ if method == "GET" else WRITE
    kwargs["dependencies"] = [scope, *JSON_ONLY, *kwargs.get("dependencies", ())]
    router.add_api_route(f"/{path}", endpoint, methods=[method], responses=responses, **kwargs)


def _written(written: tuple[dict[str, Any], str]) -> Response:
    value, tag = written
    return json_body(value, tag)


for _path, _key in MODEL_PATHS.items():
    _model_routes(_path, MODEL_TYPES[_key])
