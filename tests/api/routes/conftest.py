import pytest

from sim_bridge.seed import seed


@pytest.fixture
def lab(database, app):
    """The seeded demo: ELMA and the laboratory building."""
    with database.write() as s:
        seed(s, app.state.services.blobs)
