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
from starlette.types import ASGIApp, Receive, Scope, Send

from api.problems import problem

PREFIX = "/viewer"


def viewer(directory: Path) -> ASGIApp:
    """The built files under ``directory``, or a 503 while there is no build (checked each time,
    so a build made after start-up is served without a restart)."""
    files = StaticFiles(directory=directory, html=True, check_dir=False)

    async def not_built(request: Request) -> Response:
        return problem(
            503,
            f"no viewer in {directory}: `make run` builds it (npm ci && npm run build:viewer)",
            instance=request.url.path,
        )

    missing = Starlette(routes=[Route("/{path:path}", not_built)])

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        built = (directory / "index.html").is_file()
        await (files if built else missing)(scope, receive, send)

    return app


async def to_viewer(request: Request) -> Response:
    """``/viewer`` without its slash: relative asset paths need it."""
    return RedirectResponse(f"{PREFIX}/", status_code=308)
