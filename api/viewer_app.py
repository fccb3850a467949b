"""``/viewer``: the web viewer's built files, served same-origin with the API it calls.

The bundle (three.js and the viewer's modules) is built by ``npm run
build:viewer`` into ``LOM_VIEWER_DIR``; ``make run`` and ``make test`` do it.
Without a build the page answers 503 with a problem saying how to make one.
"""

from __future__ import annotations

from pathlib import Path

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response
from starlette.routing import Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp

from api.problems import problem

PREFIX = "/viewer"


def viewer(directory: Path) -> ASGIApp:
    if (directory / "index.html").is_file():
        return StaticFiles(directory=directory, html=True)

    async def not_built(request: Request) -> Response:
        return problem(
            503,
            "Viewer not built",
            f"no viewer in {directory}: `make run` builds it (npm ci && npm run build:viewer)",
            instance=request.url.path,
        )

    return Starlette(routes=[Route("/{path:path}", not_built)])


async def to_viewer(request: Request) -> Response:
    """``/viewer`` without its slash: relative asset paths need it."""
    return RedirectResponse(f"{PREFIX}/", status_code=308)
