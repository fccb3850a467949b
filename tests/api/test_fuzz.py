"""Schemathesis against the server's own OpenAPI: no 5xx, no answer outside the schema.

Every operation is fuzzed through the app over the test's rolled-back
database, as an admin (so the checks reach past the token check), on both
backends.  The schema is taken from an app built here: the one the test
calls is the fixture's, with the same routes.

Schemathesis's coverage phase (each schema's boundaries and one-off
violations: over a thousand cases for ``POST /nodes``) runs on SQLite only:
most of its cases are refused by validation, which no backend sees, and on
both backends it took half the suite's fuzzing time.  The random fuzzing,
which reaches the stores with what they must keep (NUL bytes, huge
numbers, deep documents), runs on both.
"""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from hypothesis.stateful import run_state_machine_as_test
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from schemathesis.config import SchemathesisConfig
from schemathesis.core.transport import Response

from api import services
from api.deps import services_of
from api.main import create_app
from sim_bridge.seed import seed
from storage.config import Settings
from tests.conftest import api_client

EXAMPLES = 8
"""Examples per operation and backend: enough to find the cheap bugs, fast enough for make test."""
STATEFUL_EXAMPLES = 20

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
    response_headers_conformance,
]
DOCUMENT = create_app(Settings(database_url="sqlite://")).openapi()
schema = schemathesis.openapi.from_dict(DOCUMENT)
fuzzing_only = schemathesis.openapi.from_dict(
    DOCUMENT, config=SchemathesisConfig.from_dict({"phases": {"coverage": {"enabled": False}}})
)
# a stream that opens lasts as long as its client: its bad input is tested in test_events
STREAMS = r"/(start|stream|events)$"
HYPOTHESIS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
)


@schema.exclude(path_regex=STREAMS).parametrize()
@HYPOTHESIS
@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_no_server_error_and_no_answer_outside_the_schema(
    case: Any, app: Any, admin_token: str
) -> None:
    case.validate_response(_send(app, admin_token, case), checks=CHECKS)


@fuzzing_only.exclude(path_regex=STREAMS).parametrize()
@HYPOTHESIS
@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_no_server_error_on_postgresql_either(case: Any, app: Any, admin_token: str) -> None:
    case.validate_response(_send(app, admin_token, case), checks=CHECKS)


def _send(app: Any, token: str, case: Any) -> httpx.Response:
    """``case`` sent to ``app`` through httpx, as an admin."""
    case.headers = {**(case.headers or {}), "Authorization": f"Bearer {token}"}
    request = case.as_transport_kwargs(base_url="http://lom.test")
    if request.pop("cookies", None):  # the API reads no cookies; httpx wants them per client
        raise AssertionError("the schema declares no cookie")
    if "data" in request and isinstance(request["data"], bytes | str):
        request["content"] = request.pop("data")  # raw bodies: httpx's name for them
    # a header value schemathesis makes of Latin-1 characters goes as those bytes, as a
    # client may send it (httpx encodes str values as ASCII only)
    request["headers"] = {
        name: value if value.isascii() else value.encode("latin-1")
        for name, value in (request.get("headers") or {}).items()
    }

    async def send() -> httpx.Response:
        async with api_client(app, token) as client:
            return await client.request(**request)

    return asyncio.run(send())


def test_stateful_workflows_along_the_links(app: Any, database: Any, admin_token: str) -> None:
    """Create, then follow the 201's links (read, patch, step, revoke, delete …) at random."""
    with database.write() as s:
        seed(s, app.state.services.blobs)  # a robot to make runs of, nodes to read
    # runs are stepped in tests, never started: they share the test's one connection
    machine = schema.exclude(path_regex=STREAMS).as_state_machine()

    class Workflows(machine):  # type: ignore[misc,valid-type]
        # each workflow starts from the seeded site: a savepoint, rolled back after it
        # (and fresh in-memory runs and route graph, which would remember the last one)
        def setup(self) -> None:
            self.savepoint = database.connection.begin_nested()
            last = services_of(app)
            last.close()  # the fixture closes the one left at the end
            app.state.services = services.build(last.settings, database, blobs=last.blobs)

        def teardown(self) -> None:
            self.savepoint.rollback()

        def call(self, case: Any, **kwargs: Any) -> Any:
            return Response.from_httpx(_send(app, admin_token, case), verify=False)

        def validate_response(self, response: Any, case: Any, **kwargs: Any) -> None:
            case.validate_response(response, checks=CHECKS)

    run_state_machine_as_test(
        Workflows,
        settings=settings(
            max_examples=STATEFUL_EXAMPLES,
            stateful_step_count=8,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
        ),
    )
