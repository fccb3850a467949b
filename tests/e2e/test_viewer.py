"""The web viewer in headless Chromium (Debian's, driven by Playwright) against a real server."""

import os
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Page, sync_playwright
from playwright.sync_api import TimeoutError as PlaywrightTimeout

pytestmark = pytest.mark.e2e
CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(os.environ.get("LOM_TEST_ARTIFACTS", "test-artifacts")) / "viewer"
# the machine has no network but loopback: keep Chromium from reaching out; WebGL in software
FLAGS = [
    "--no-sandbox",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser, server, request):
    context = browser.new_context(viewport={"width": 1366, "height": 800})
    page = context.new_page()
    page.errors = []
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    yield page
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=ARTIFACTS / f"{request.node.name}.png", full_page=True)
    status = page.locator("#status").inner_text()
    context.close()
    assert not status.startswith("Error"), status


def ready(page: Page, view: str) -> None:
    page.wait_for_function(f"() => window.lomViewer && window.lomViewer.{view}")
    page.evaluate(f"() => window.lomViewer.{view}.ready")


def test_the_robot_walks_beside_its_variables(page, server):
    page.goto(f"{server}/viewer/#token={server.token}")  # as `make run` prints it
    ready(page, "robot")
    assert "token" not in page.url  # kept for the tab, out of the address
    legs = page.evaluate("() => Object.keys(window.lomViewer.robot.legTransforms())")
    assert sorted(legs) == [f"elma-leg-{leg}" for leg in ("l1", "l2", "l3", "r1", "r2", "r3")]
    assert len(page.evaluate("() => window.lomViewer.robot.meshes()")) >= 7  # chassis, six legs
    assert page.evaluate("() => window.lomViewer.robot.drawnPixels()") > 200  # really drawn
    assert page.locator("#legs article.leg").count() == 6
    page.get_by_role("button", name="Create run").click()
    page.wait_for_function("() => window.lomViewer.robot.run !== null")
    page.get_by_role("button", name="Start").click()
    page.wait_for_function("() => window.lomViewer.robot.poses > 10")
    before = page.evaluate("() => window.lomViewer.robot.legTransforms()")
    page.wait_for_function(
        "(n) => window.lomViewer.robot.poses > n",
        arg=page.evaluate("() => window.lomViewer.robot.poses + 25"),
    )
    after = page.evaluate("() => window.lomViewer.robot.legTransforms()")
    assert any(before[leg] != after[leg] for leg in legs), "no leg moved"
    page.wait_for_function(
        "() => [...document.querySelectorAll('#legs dd[data-nv=nvoAlphaPos]')]"
        ".every(d => d.textContent !== '\u2013')"
    )
    page.wait_for_function("() => window.lomViewer.robot.bandwidth.length > 0")
    page.get_by_label("Ground contact of ELMA leg L1").select_option("off")
    page.wait_for_function(
        "() => document.getElementById('status').textContent.includes('ground contact off')"
    )
    run = page.evaluate("() => window.lomViewer.robot.run.id")
    value = httpx.get(f"{server}/api/v1/nodes/elma-leg-l1/nv/nviGroundOvr").json()
    assert value["value"] == {"value": 0.0, "state": 0}
    page.get_by_role("button", name="Stop").click()
    page.wait_for_function("() => window.lomViewer.robot.run.state === 'stopped'")
    assert httpx.get(f"{server}/api/v1/sims/{run}").json()["state"] == "stopped"
    # with the run stopped, a lesion is written to the leg itself
    page.get_by_label("Ground contact of ELMA leg L1").select_option("on")
    page.wait_for_function(
        "() => document.getElementById('status').textContent.includes('ground contact on')"
    )
    value = httpx.get(f"{server}/api/v1/nodes/elma-leg-l1/nv/nviGroundOvr").json()
    assert value["value"]["state"] == 1
    assert page.errors == []


def test_another_robot_leaves_the_first_ones_run_alone(page, server):
    page.goto(f"{server}/viewer/#robot&token={server.token}")
    ready(page, "robot")
    page.get_by_role("button", name="Create run").click()
    page.wait_for_function("() => window.lomViewer.robot.run !== null")
    before = httpx.get(f"{server}/api/v1/nodes/elma-leg-l2/nv/nviGroundOvr").json()["value"]
    robot = page.locator("#sim-controls input[name=robot]")
    robot.fill("elma-2")
    robot.dispatch_event("change")
    page.wait_for_function("() => window.lomViewer.robot.site === 'elma-2'")
    ready(page, "robot")
    assert page.evaluate("() => window.lomViewer.robot.run") is None
    assert page.get_by_role("button", name="Start").is_disabled()
    page.get_by_label("Ground contact of ELMA leg L2").select_option("off")
    page.wait_for_function(
        "() => document.getElementById('status').textContent.includes('ground contact off')"
    )
    theirs = httpx.get(f"{server}/api/v1/nodes/elma-2-leg-l2/nv/nviGroundOvr").json()["value"]
    assert theirs["state"] == 0
    assert httpx.get(f"{server}/api/v1/nodes/elma-leg-l2/nv/nviGroundOvr").json()["value"] == before
    assert page.errors == []


def test_a_route_between_two_lab_nodes_is_drawn_and_spoken(page, server):
    page.goto(f"{server}/viewer/#building")
    ready(page, "building")
    assert page.locator("#plan .node").count() > 5
    assert page.locator("#plan .edge").count() > 5
    assert page.locator("#plan .feature").count() >= 2
    assert page.locator("#plan .tag").count() >= 2
    page.locator('[data-node="lab-access"] circle').first.click()
    for _ in range(40):  # by keyboard: Tab to the node, Enter picks it
        if page.evaluate("() => document.activeElement.dataset?.node") == "lift-1":
            break
        page.keyboard.press("Tab")
    else:
        pytest.fail("Tab never reached lift-1")
    page.keyboard.press("Enter")
    page.wait_for_function("() => window.lomViewer.building.route !== null")
    steps = page.locator("#route-steps li").all_inner_texts()
    assert steps[0] == "Go along the lab's main aisle to Laboratory door."
    assert steps[-1] == "You have arrived at Lift, first floor."
    points = page.locator("#plan polyline.route").get_attribute("points")
    assert len(points.split()) == 4  # lab-access, lab-door, corridor-1, lift-1
    page.get_by_label("Step-free").check()
    page.wait_for_function(
        "() => document.getElementById('route-summary').textContent.includes('step-free')"
    )
    page.locator('[data-node="lab-door"] circle').first.click()  # a third pick starts again
    assert page.locator("#route-steps li").count() == 0
    assert page.locator("#plan polyline.route").count() == 0
    assert page.errors == []


def test_without_a_token_it_shows_and_the_server_refuses_a_run(page, server):
    page.goto(f"{server}/viewer/")
    ready(page, "robot")
    assert page.locator("#legs article.leg").count() == 6  # reads need no token by default
    robot = page.locator("#sim-controls input[name=robot]")
    robot.fill("elma-2")  # a robot with no run yet: creating one is the write
    robot.dispatch_event("change")
    page.wait_for_function("() => window.lomViewer.robot.site === 'elma-2'")
    ready(page, "robot")
    page.get_by_role("button", name="Create run").click()
    try:
        page.wait_for_function(
            "() => document.getElementById('status').textContent.startsWith('Refused')"
        )
    except PlaywrightTimeout as exc:  # say what the page said instead
        raise AssertionError(page.locator("#status").inner_text()) from exc
    assert "'sim' scope" in page.locator("#status").inner_text()
    page.get_by_label("Token", exact=True).fill(server.token)
    page.get_by_role("button", name="Use", exact=True).click()
    page.get_by_role("button", name="Create run").click()
    page.wait_for_function("() => window.lomViewer.robot.run !== null")
    assert page.evaluate("() => sessionStorage.getItem('lom-token')") == server.token
    page.get_by_role("button", name="Stop").click()
    page.wait_for_function("() => window.lomViewer.robot.run.state === 'stopped'")
    # the browser logs the refused request itself; nothing else may have gone wrong
    assert [e for e in page.errors if "401" not in e] == []


def test_the_tabs_are_reachable_by_keyboard(page, server):
    page.goto(f"{server}/viewer/")
    ready(page, "robot")
    page.locator("#tab-robot").focus()
    page.keyboard.press("ArrowRight")
    assert page.locator("#building").is_visible()
    assert page.evaluate("() => document.activeElement.id") == "tab-building"
    page.keyboard.press("ArrowRight")
    assert page.locator("#experiments").is_visible()
    assert page.errors == []


def test_the_experiments_show_beside_the_chapters_values(page, server):
    page.goto(f"{server}/viewer/#experiments")
    ready(page, "experiments")
    page.get_by_label("Seconds a run").fill("10")
    page.get_by_role("button", name="Run gait").click()
    page.wait_for_selector('[data-experiment="gait"] .footfalls canvas')
    assert page.locator('[data-experiment="gait"] .footfalls canvas').count() == 6
    page.get_by_role("button", name="Run bandwidth").click()
    page.wait_for_selector('[data-experiment="bandwidth"] table')
    chapter = page.locator('[data-experiment="bandwidth"] td.chapter').all_inner_texts()
    assert "15.1" in chapter  # centralised tripod, Figure 3-16
    assert "(chapter" not in page.locator('[data-experiment="bandwidth"] table').inner_text()
    page.get_by_label("Seeds").fill("2")
    page.get_by_label("Steps").fill("50")
    page.get_by_role("button", name="Run learning").click()
    page.wait_for_selector('[data-experiment="learning"] .surfaces canvas')
    assert page.locator('[data-experiment="learning"] .surfaces canvas').count() >= 8
    page.reload()  # what was computed is shown on load, nothing asked
    ready(page, "experiments")
    assert page.locator('[data-experiment="bandwidth"] table').count() == 1
    assert page.locator('[data-experiment="learning"] table').count() == 1
    assert page.errors == []


def test_without_webgl_the_variables_and_controls_still_work(page, server):
    page.add_init_script(
        "const real = HTMLCanvasElement.prototype.getContext;"
        "HTMLCanvasElement.prototype.getContext = function (kind, ...rest) {"
        "  return kind.startsWith('webgl') ? null : real.call(this, kind, ...rest); };"
    )
    page.goto(f"{server}/viewer/")
    ready(page, "robot")
    assert "needs WebGL" in page.locator("#robot-stage").inner_text()
    assert page.locator("#legs article.leg").count() == 6
    assert page.errors == []


def test_each_floor_fits_with_labels_in_view_and_apart(page, server):
    page.goto(f"{server}/viewer/#building")
    ready(page, "building")
    floors = page.locator("#floors button").all()
    assert len(floors) >= 2
    for button in floors:
        button.click()
        page.wait_for_function(
            "f => window.lomViewer.building.floor === f", arg=button.get_attribute("data-floor")
        )
        boxes = page.evaluate(
            """() => {
              const svg = document.getElementById('plan');
              const extent = (b) => ({ x0: b.x, y0: b.y, x1: b.x + b.width, y1: b.y + b.height });
              const labels = [...svg.querySelectorAll('.node text, .stub-label')].map(
                (t) => ({ text: t.textContent, ...extent(t.getBBox()) }));
              return { view: extent(svg.viewBox.baseVal), labels };
            }"""
        )
        view, labels = boxes["view"], boxes["labels"]
        assert labels, button.inner_text()
        for b in labels:  # nothing runs off the plan
            assert view["x0"] <= b["x0"], (b, view)
            assert b["x1"] <= view["x1"], (b, view)
            assert view["y0"] <= b["y0"], (b, view)
            assert b["y1"] <= view["y1"], (b, view)
        tangled = [
            (a["text"], b["text"])
            for i, a in enumerate(labels)
            for b in labels[i + 1 :]
            if a["x0"] < b["x1"] - 0.05
            and b["x0"] < a["x1"] - 0.05
            and a["y0"] < b["y1"] - 0.05
            and b["y0"] < a["y1"] - 0.05
        ]
        assert tangled == [], (button.inner_text(), tangled)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=ARTIFACTS / f"floor-{button.get_attribute('data-floor')}.png")
    floors[0].click()
    page.locator('[data-node="lab-office"] circle').first.click()
    spot = page.locator('[data-node="lab-office"] circle').first
    assert spot.evaluate("c => getComputedStyle(c).fill") == "rgb(232, 89, 12)"  # picked: orange
    page.screenshot(path=ARTIFACTS / "picked.png")
    assert page.errors == []


@pytest.fixture
def api(server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=30) as c:
        yield c


def test_a_run_already_going_is_shown_on_load_and_its_recording_replays(page, server, api):
    for run in api.get("/sims").json()["items"]:  # one run at a time on a robot
        if run["robot"] == "elma" and run["state"] not in ("stopped", "failed"):
            api.post(f"/sims/{run['id']}/stop").raise_for_status()
    made = api.post("/sims", json={"robot": "elma", "gait": "single"}).raise_for_status().json()
    try:
        api.post(f"/sims/{made['id']}/start", json={"speed": 4}).raise_for_status()
        page.goto(f"{server}/viewer/#robot&token={server.token}")
        ready(page, "robot")
        page.wait_for_function(f"() => window.lomViewer.robot.run?.id === '{made['id']}'")
        form = page.locator("#sim-controls")
        assert form.locator("select[name=gait]").input_value() == "single"
        assert form.get_by_role("button", name="Start").is_disabled()
        assert form.get_by_role("button", name="Pause").is_enabled()
        page.wait_for_function("() => window.lomViewer.robot.poses > 5")  # it streams
        labels = page.evaluate(
            "() => { const out = []; window.lomViewer.robot.world.traverse("
            "(o) => o.isSprite && out.push(o.name)); return out.sort(); }"
        )
        assert labels == [f"label {leg}" for leg in ("L1", "L2", "L3", "R1", "R2", "R3")]
        alpha = page.locator('[data-node="elma-leg-l1"] dd[data-nv="nvoAlphaPos"]').inner_text()
        assert alpha.endswith("°"), alpha
        contact = page.locator('[data-node="elma-leg-l1"] dd[data-nv="nviGroundOvr"]')
        assert contact.inner_text() in ("model",) or contact.inner_text().endswith("%)")
        with page.expect_download() as download:
            form.get_by_role("button", name="Download recording (GLB)").click()
        saved = Path(download.value.path())
        assert saved.read_bytes()[:4] == b"glTF"
        assert download.value.suggested_filename.startswith("elma-")
        form.get_by_role("button", name="Replay last minute").click()
        page.wait_for_function("() => window.lomViewer.robot.replaying?.clip")
        assert page.evaluate("() => window.lomViewer.robot.world.visible") is False
        assert page.evaluate("() => window.lomViewer.robot.replaying.clip.duration") > 0
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=ARTIFACTS / "replaying.png")
        form.get_by_role("button", name="End replay").click()
        assert page.evaluate("() => window.lomViewer.robot.world.visible") is True
    finally:
        api.post(f"/sims/{made['id']}/stop")
    assert page.errors == []


def test_a_variable_is_plotted_over_a_range_and_follows_new_values_live(page, server, api):
    made = api.post(
        "/nodes",
        json={
            "id": "viewer-meter",
            "name": "A meter",
            "lom": {
                "control": {
                    "blocks": [
                        {
                            "name": "meter",
                            "network_variables": [
                                {"name": "nvoTemp", "direction": "out", "type": "SNVT_temp_p"}
                            ],
                        }
                    ]
                }
            },
        },
    )
    assert made.status_code in (201, 409), made.text  # 409: made by an earlier backend's run
    now = datetime.now(UTC)
    values = [
        {
            "node": "viewer-meter",
            "nv": "nvoTemp",
            "value": -5 + k,
            "t": (now - timedelta(seconds=10 * k)).isoformat(),
        }
        for k in range(20)
    ]
    assert api.post("/values", json=values).json()["applied"] == 20
    page.goto(f"{server}/viewer/#series")
    form = page.locator("#series-controls")
    form.get_by_role("textbox", name="Node").fill("viewer-meter")
    form.get_by_role("textbox", name="Variable").fill("nvoTemp")
    form.get_by_label("Range").select_option("5m")
    form.get_by_role("button", name="Plot").click()
    page.wait_for_function("() => window.lomViewer.series.shown?.count >= 20")
    shown = page.evaluate("() => window.lomViewer.series.shown")
    assert shown["node"] == "viewer-meter"
    assert "values in" in page.locator("#series-summary").inner_text()
    # drawn: the chart holds more than its axes (a band and a line of the values)
    inked = page.evaluate(
        "() => { const c = document.getElementById('series-chart');"
        " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        " let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i]) n++; return n; }"
    )
    assert inked > 2000
    before = shown["count"]
    api.post("/values", json=[{"node": "viewer-meter", "nv": "nvoTemp", "value": 30.0}])
    page.wait_for_function(f"() => window.lomViewer.series.shown.count > {before}", timeout=15_000)
    assert page.errors == []
