"""The API's docs pages in headless Chromium with no network but the server: both render."""

from pathlib import Path

import pytest
from playwright.sync_api import sync_playwright

from tests.e2e.test_viewer import ARTIFACTS, CHROMIUM, FLAGS

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def offline(server):
    """A page whose every request to anywhere but ``server`` fails, as on an air-gapped site."""
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        context = browser.new_context(viewport={"width": 1366, "height": 800})
        elsewhere: list[str] = []

        def only_the_server(route):
            if route.request.url.startswith(str(server)):
                route.continue_()
            else:
                elsewhere.append(route.request.url)
                route.abort()

        context.route("**/*", only_the_server)
        page = context.new_page()
        page.elsewhere = elsewhere
        yield page
        browser.close()


@pytest.mark.parametrize(
    ("path", "operation"),
    [("/docs", ".opblock-summary-path"), ("/redoc", "[data-section-id^='tag/']")],
)
def test_the_docs_render_from_the_server_alone(offline, server, path, operation):
    offline.goto(f"{server}{path}")
    offline.wait_for_selector(operation, timeout=30_000)
    assert offline.locator(operation).count() > 5
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    offline.screenshot(path=ARTIFACTS / f"docs{path.replace('/', '-')}.png")
    assert offline.elsewhere == []  # nothing was even asked of another host
