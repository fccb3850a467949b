"""``/docs`` and ``/redoc``: the API's documentation pages, with nothing fetched from elsewhere.

FastAPI's own pages load Swagger UI and ReDoc from a CDN, so on a building
network with no way out they stay blank.  These are the same pages with
their scripts, styles and icon served from the viewer's build
(``npm run build:viewer`` copies them from the pinned ``swagger-ui-dist``
and ``redoc`` packages), and ReDoc without Google's fonts.
"""

from __future__ import annotations

from typing import Final

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from starlette.requests import Request
from starlette.responses import HTMLResponse

from api.viewer_app import PREFIX

ASSETS: Final = f"{PREFIX}/docs"


def add(app: FastAPI) -> None:
    """Serve the two pages on ``app`` (made with ``docs_url=None, redoc_url=None``)."""
    assert app.openapi_url is not None
    openapi_url = app.openapi_url
    title = app.title

    async def swagger_ui(request: Request) -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=f"{title}: Swagger UI",
            swagger_js_url=f"{ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS}/favicon.png",
        )

    async def redoc(request: Request) -> HTMLResponse:
        return get_redoc_html(
            openapi_url=openapi_url,
            title=f"{title}: ReDoc",
            redoc_js_url=f"{ASSETS}/redoc.standalone.js",
            redoc_favicon_url=f"{ASSETS}/favicon.png",
            with_google_fonts=False,
        )

    app.add_route("/docs", swagger_ui, include_in_schema=False)
    app.add_route("/redoc", redoc, include_in_schema=False)
