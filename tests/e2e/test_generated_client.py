"""A client generated from ``/openapi.json`` by openapi-python-client drives a real server.

The generator pins httpx and typer below the project's, so ``make test`` installs it
in a venv of its own (``.venv-openapi-client``, from ``openapi-client-requirements.txt``).
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import httpx
import pytest

pytestmark = pytest.mark.e2e
GENERATOR = Path(__file__).parents[2] / ".venv-openapi-client" / "bin" / "openapi-python-client"
PACKAGE = "lom_generated_client"


@pytest.fixture(scope="module")
def generated(server, tmp_path_factory) -> Iterator[ModuleType]:
    """The client package, generated from the document the server serves."""
    assert GENERATOR.exists(), "openapi-python-client is missing: run make test"
    where = tmp_path_factory.mktemp("client")
    document = where / "openapi.json"
    document.write_bytes(httpx.get(f"{server}/openapi.json").raise_for_status().content)
    command = ["generate", "--path", document, "--meta", "none", "--output-path", where / PACKAGE]
    made = subprocess.run(
        [GENERATOR, *command],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": f"{GENERATOR.parent}:{os.environ['PATH']}"},
        timeout=120,
    )
    assert made.returncode == 0, made.stdout + made.stderr
    # anything it could not render it says (and still exits 0): nothing may be left out
    assert "Warning" not in made.stdout + made.stderr, made.stdout + made.stderr
    sys.path.insert(0, str(where))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(where))
        for name in [m for m in sys.modules if m.split(".")[0] == PACKAGE]:
            del sys.modules[name]


def module(name: str) -> ModuleType:
    return importlib.import_module(f"{PACKAGE}.{name}")


@pytest.fixture
def client(generated, server):
    with generated.AuthenticatedClient(base_url=server, token=server.token) as c:
        yield c


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_every_operation_is_generated_under_its_readable_name(generated, server):
    document = httpx.get(f"{server}/openapi.json").json()
    ids = [op["operationId"] for ops in document["paths"].values() for op in ops.values()]
    made = {
        path.stem
        for path in Path(generated.__file__).parent.glob("api/*/*.py")
        if path.stem != "__init__"
    }
    snake = {"".join(f"_{c.lower()}" if c.isupper() else c for c in i) for i in ids}
    assert made == snake


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_nodes_are_listed_and_got_as_typed_models(client):
    problem = module("models.problem").Problem
    page = module("api.nodes.list_nodes").sync(client=client, kind="place", limit=5)
    assert not isinstance(page, problem), page
    assert 0 < len(page.items) <= 5
    assert page.next_cursor  # the seed has more places than five
    node = module("api.nodes.get_node").sync(page.items[0].id, client=client)
    assert not isinstance(node, problem), node
    assert node.id == page.items[0].id
    missing = module("api.nodes.get_node").sync("no-such-node", client=client)
    assert isinstance(missing, problem)
    assert missing.status == 404


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_route_is_found_with_its_legs(client):
    found = module("api.routes.find_route").sync(
        client=client, from_="lab-access", to="seminar-room"
    )
    assert not isinstance(found, module("models.problem").Problem), found
    assert found.nodes[0] == "lab-access"
    assert found.nodes[-1] == "seminar-room"
    assert found.cost == pytest.approx(sum(leg.difficulty for leg in found.legs))


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_run_is_created_and_started_at_speed_max(client):
    models = module("models")
    problem = models.Problem
    run = module("api.simulation.create_run").sync(client=client, body=models.SimCreate())
    assert not isinstance(run, problem), run
    try:
        fastest = models.SimStart.from_dict({"speed": "max"})
        started = module("api.simulation.start_run").sync(run.id, client=client, body=fastest)
        assert not isinstance(started, problem), started
        assert started.state == "running"
        assert started.speed == "max"
        again = models.SimStart(speed=2.5)
        assert again.to_dict() == {"speed": 2.5}
    finally:
        module("api.simulation.stop_run").sync(run.id, client=client)
