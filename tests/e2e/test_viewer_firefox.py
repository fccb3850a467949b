"""The same viewer in Debian's Firefox ESR, driven over WebDriver BiDi (no geckodriver)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.e2e.bidi import FIREFOX, Firefox

pytestmark = pytest.mark.e2e
ARTIFACTS = Path(os.environ.get("LOM_TEST_ARTIFACTS", "test-artifacts")) / "viewer"


@pytest.fixture(scope="module")
def display():
    """A virtual X screen: headless Firefox has no WebGL on a machine without a GPU."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.fail("Xvfb is missing: `make test` installs Debian's xvfb")
    read, write = os.pipe()
    proc = subprocess.Popen(
        [xvfb, "-displayfd", str(write), "-screen", "0", "1366x800x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as chosen:
        number = chosen.readline().strip()
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture
def firefox(request, display):
    if not Path(FIREFOX).exists():
        pytest.fail(f"{FIREFOX} is missing: `make test` installs Debian's firefox-esr")
    browser = Firefox(display=display)
    yield browser
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    browser.screenshot(ARTIFACTS / f"firefox-{request.node.name}.png")
    browser.close()


def test_the_robot_and_a_route_in_firefox(firefox, server):
    firefox.goto(f"{server}/viewer/")
    firefox.wait_for("window.lomViewer && window.lomViewer.robot")
    firefox.evaluate("window.lomViewer.robot.ready")
    legs = firefox.evaluate("Object.keys(window.lomViewer.robot.legTransforms())")
    assert len(legs) == 6
    assert firefox.evaluate("window.lomViewer.robot.meshes().length") >= 7
    assert firefox.evaluate("window.lomViewer.robot.drawnPixels()") > 200  # WebGL really drew
    firefox.evaluate("document.getElementById('tab-building').click()")
    firefox.wait_for("window.lomViewer.building")
    firefox.evaluate("window.lomViewer.building.ready")
    click = (
        "document.querySelector('[data-node=\"{}\"] circle')"
        ".dispatchEvent(new MouseEvent('click', {{bubbles: true}}))"
    )
    firefox.evaluate(click.format("lab-access"))
    firefox.evaluate("document.querySelector('#floors [data-floor=\"2\"]').click()")
    firefox.evaluate(click.format("seminar-room"))
    steps = firefox.wait_for(
        "[...document.querySelectorAll('#route-steps li')].map(li => li.textContent)"
    )
    assert steps[-1] == "You have arrived at Seminar room."
    assert firefox.evaluate("document.querySelectorAll('#plan polyline.route').length") == 1
    assert not firefox.evaluate("document.getElementById('status').textContent").startswith("Error")
    assert firefox.errors() == []
