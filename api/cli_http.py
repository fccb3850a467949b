"""What the commands that speak to a running server share: the client, its retries, its errors.

Told 429 or 503, a request waits the answer's ``Retry-After`` and is sent
again (:data:`RETRIES` times at most): the server's rate limit paces the
project's own client, it does not stop it.
"""

from __future__ import annotations

import math
import time
from email.utils import parsedate_to_datetime
from typing import Annotated, Any, Final

import httpx
import typer

from api.cli_common import err
from storage.config import get_settings

RETRIES: Final = 30
"""Times a request refused with 429 or 503, or cut off, is sent again."""
LONGEST_WAIT_S: Final = 60.0
"""The longest Retry-After honoured; a longer one is waited this long."""

Server = Annotated[str | None, typer.Option(help="Base URL; defaults to LOM_HOST:LOM_PORT")]
Token = Annotated[
    str | None,
    typer.Option(envvar="LOM_TOKEN", show_envvar=True, help="API token (writes need 'write')"),
]


def client(server: str | None, token: str | None) -> httpx.Client:
    """A client of the server's API (``LOM_HOST:LOM_PORT`` unless ``server`` is given)."""
    settings = get_settings()
    base = server or f"http://{settings.host}:{settings.port}"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=f"{base.rstrip('/')}/api/v1", headers=headers, timeout=30)


def fail_on_error(response: httpx.Response) -> None:
    """End the command (exit 1) with the problem's detail if ``response`` is an error."""
    if response.is_error:
        try:
            detail = response.json().get("detail", response.text)
        except ValueError:
            detail = response.text
        err.print(
            f"[red]error {response.status_code}:[/red] {detail}", markup=True, highlight=False
        )
        raise typer.Exit(1)


def send(c: httpx.Client, method: str, url: str, **kwargs: Any) -> httpx.Response:
    """The request, sent again after its Retry-After while the server answers 429 or 503."""
    for _ in range(RETRIES):
        response = c.request(method, url, **kwargs)
        if response.status_code not in (429, 503):
            return response
        wait_as_told(response)
    return c.request(method, url, **kwargs)


def wait_as_told(response: httpx.Response) -> None:
    """Sleep as long as the answer's Retry-After says (seconds or a date; 1 s without)."""
    value = response.headers.get("retry-after", "1").strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            seconds = parsedate_to_datetime(value).timestamp() - time.time()
        except (TypeError, ValueError):
            seconds = 1.0
    if not math.isfinite(seconds):
        seconds = 1.0
    time.sleep(min(max(seconds, 0.0), LONGEST_WAIT_S))
