"""The operator console and the 3D viewer in a real browser (Debian's chromium through Playwright).

One real uvicorn (in a thread) serves the real app (create_app + SimulationService) with the viser
viewer on its own free loopback port, under the access policy `nfatc serve` builds on loopback (no
token: JSON commands from the page's own origin only); the scenario is stream_crossing, paused, so
what is on screen is deterministic.  A second service is served with a required operator token
twice -- as on loopback (the console page carries the token) and as beyond loopback (the console
asks for it) -- with a viewer that hides its controls until a tab enters the token.  Screenshots are saved under a temporary directory whose path is printed; with
NFATC_UPDATE_SCREENSHOT=1 the console+viewer picture is also copied to docs/screenshot.png.

Skipped when chromium or the playwright package is missing, unless NFATC_REQUIRE_BROWSER=1 (CI),
where that is a failure.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = os.environ.get("NFATC_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
# WebGL2 through SwiftShader in headless chromium; never --disable-software-rasterizer (kills WebGL)
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1400, "height": 850}


def _missing(reason: str):
    if os.environ.get("NFATC_REQUIRE_BROWSER"):
        pytest.fail(f"browser tests required (NFATC_REQUIRE_BROWSER) but {reason}")
    pytest.skip(reason)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.1, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value is not None and value is not False and (isinstance(value, np.ndarray) or value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def artefacts():
    path = Path(tempfile.mkdtemp(prefix="nfatc-browser-"))
    print(f"\nbrowser test screenshots: {path}")
    return path


OPERATOR_TOKEN = "browser-operator-token-2718281828"
JSON = {"content-type": "application/json"}


def serve_in_thread(app, port: int, headers: dict[str, str] | None = None):
    """A real uvicorn serving ``app`` on 127.0.0.1:port in a daemon thread, up; (server, thread, http)."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, name=f"uvicorn-test-{port}", daemon=True)
    thread.start()
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0, headers={**JSON, **(headers or {})})

    def up():
        try:
            return http.get("/api/health").status_code == 200
        except httpx.HTTPError:
            return False

    wait_for(up, 30.0, what="uvicorn")
    return server, thread, http


def stop_serving(server, thread, http) -> None:
    http.close()
    server.should_exit = True
    thread.join(5.0)


@pytest.fixture(scope="module")
def live():
    """service + viewer + real uvicorn on free loopback ports, with the loopback policy of nfatc serve."""
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.security import build_policy
    from server.service import SimulationService
    from server.viewer import ViserViewer

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    service.start_runner()
    viewer = ViserViewer(service, host="127.0.0.1", port=0).start()
    port = free_port()
    policy = build_policy(host="127.0.0.1", port=port, viewer_port=viewer.port)
    app = create_app(service, viewer_port=viewer.port, policy=policy)
    serving = serve_in_thread(app, port)
    yield {"service": service, "viewer": viewer, "base": f"http://127.0.0.1:{port}", "http": serving[2],
           "viewer_url": f"http://127.0.0.1:{viewer.port}/"}
    stop_serving(*serving)
    viewer.stop()
    service.stop_runner()


@pytest.fixture(scope="module")
def guarded():
    """One service behind a required operator token: a console that carries it (loopback), one that
    asks for it (as beyond loopback), and a viewer that needs it."""
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.security import build_policy
    from server.service import SimulationService
    from server.viewer import ViserViewer

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    service.start_runner()
    viewer = ViserViewer(service, host="127.0.0.1", port=0, token=OPERATOR_TOKEN).start()
    servings, bases = [], {}
    for name in ("revealing", "asking"):
        port = free_port()
        policy = build_policy(host="127.0.0.1", port=port, viewer_port=viewer.port, token=OPERATOR_TOKEN,
                              require_token=True)
        assert policy.console_reveals_token
        if name == "asking":
            policy = policy.model_copy(update={"console_reveals_token": False})
        servings.append(serve_in_thread(create_app(service, viewer_port=viewer.port, policy=policy), port,
                                        headers={"X-NFATC-Token": OPERATOR_TOKEN}))
        bases[name] = f"http://127.0.0.1:{port}"
    yield {"service": service, "viewer": viewer, "http": servings[0][2], **bases,
           "viewer_url": f"http://127.0.0.1:{viewer.port}/"}
    for serving in servings:
        stop_serving(*serving)
    viewer.stop()
    service.stop_runner()


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        _missing(f"no chromium at {CHROMIUM} (apt-get install -y chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("the playwright package is not installed (pip install playwright)")
    profile = tempfile.mkdtemp(prefix="nfatc-chromium-")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                       args=CHROMIUM_FLAGS, viewport=VIEWPORT)
        try:
            yield context
        finally:
            context.close()
            shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser):
    page = browser.new_page()
    page.console_lines = []
    page.on("console", lambda message: page.console_lines.append(message.text))
    yield page
    page.close()


def reset_world(live) -> None:
    """stream_crossing, paused at t = 0, every aircraft in its scenario class."""
    http = live["http"]          # JSON content type (and the token, if any) on every command
    assert http.post("/api/simulation/pause").status_code == 200
    assert http.post("/api/simulation/load", json={"scenario": "stream_crossing", "paused": True}).status_code == 200
    live["viewer"].select(None)


def image_of(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int64)


def share_of_class(pixels: np.ndarray, cls: int) -> float:
    """Fraction of pixels whose nearest colour, among the background and the class palette, is the
    colour of class ``cls`` (robust to the renderer's shading of the exact palette values)."""
    from server.viewer_scene import CLASS_COLORS, HIGH_CLASS_COLOR

    palette = np.array([(14, 19, 26)] + [CLASS_COLORS[k] for k in sorted(CLASS_COLORS)] + [HIGH_CLASS_COLOR])
    flat = pixels.reshape(-1, 3)
    nearest = np.argmin(((flat[:, None, :] - palette[None, :, :]) ** 2).sum(axis=2), axis=1)
    return float((nearest == cls + 1).mean())


# ---------------------------------------------------------------------------- console
def test_console_lists_the_aircraft(live, page, artefacts):
    reset_world(live)
    page.goto(live["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"]', timeout=15000)
    callsigns = page.eval_on_selector_all("#aircraft-body tr", "rows => rows.map(r => r.dataset.callsign)")
    assert sorted(callsigns) == ["A1", "A2", "A3", "A4", "A5"]
    assert page.locator('tr[data-callsign="A5"] td.cls').inner_text().strip() == "2"
    assert page.locator('tr[data-callsign="A5"] select.priority').input_value() == "2"
    assert page.locator("#scenario-select").input_value() == "stream_crossing"
    page.wait_for_function("document.querySelector('#m-state').textContent === 'paused'", timeout=10000)
    # sorting by class (click the header twice: descending puts the class-2 aircraft first)
    page.click('th[data-sort="priority"]')
    page.click('th[data-sort="priority"]')
    assert page.eval_on_selector("#aircraft-body tr", "r => r.dataset.callsign") == "A5"
    # the filter box
    page.fill("#filter", "A3")
    page.wait_for_function("document.querySelectorAll('#aircraft-body tr').length === 1")
    page.fill("#filter", "")
    page.wait_for_function("document.querySelectorAll('#aircraft-body tr').length === 5")
    assert page.locator("#error-banner").is_hidden()
    page.screenshot(path=str(artefacts / "console.png"))


def test_console_priority_change_goes_to_the_api(live, page):
    reset_world(live)
    page.goto(live["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"] select.priority', timeout=15000)
    page.select_option('tr[data-callsign="A5"] select.priority', "3")
    http = live["http"]
    wait_for(lambda: http.get("/api/aircraft/A5").json()["priority"] == 3, 10.0, what="A5 in class 3")
    page.wait_for_function("document.querySelector('tr[data-callsign=\"A5\"] td.cls').textContent === '3'",
                           timeout=10000)
    # the live events feed shows the change (newest on top)
    page.wait_for_selector('#events li[data-type="priority_change"]', timeout=10000)
    assert "A5" in page.locator('#events li[data-type="priority_change"]').first.inner_text()
    # and the Emergency button makes it class 0 / emergency
    page.click('tr[data-callsign="A4"] button.emergency')
    wait_for(lambda: http.get("/api/aircraft/A4").json()["mode"] == "emergency", 10.0, what="A4 emergency")
    assert http.get("/api/aircraft/A4").json()["priority"] == 0
    assert page.locator("#error-banner").is_hidden()


def test_console_shows_api_errors(live, page, artefacts):
    reset_world(live)
    page.goto(live["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A3"] select.priority', timeout=15000)
    # an invalid value forced into the request: the 422 names the field
    page.evaluate("""() => {
        const select = document.querySelector('tr[data-callsign="A3"] select.priority');
        const bad = document.createElement('option');
        bad.value = '-7'; bad.textContent = '-7';
        select.appendChild(bad);
        select.value = '-7';
        select.dispatchEvent(new Event('change'));
    }""")
    banner = page.locator("#error-banner")
    banner.wait_for(state="visible", timeout=10000)
    text = banner.inner_text()
    assert "422" in text and "priority" in text, text
    assert live["http"].get("/api/aircraft/A3").json()["priority"] == 1      # nothing changed
    page.click("#error-close")
    assert banner.is_hidden()
    # an aircraft deleted through REST behind the operator's back, then patched from its row
    page.evaluate("""async () => {
        const button = document.querySelector('tr[data-callsign="A1"] button.emergency');
        const response = await fetch('/api/aircraft/A1', {method: 'DELETE',
                                                          headers: {'content-type': 'application/json'}});
        if (!response.ok) throw new Error('delete failed ' + response.status);
        button.click();
    }""")
    banner.wait_for(state="visible", timeout=10000)
    text = banner.inner_text()
    assert "404" in text and "A1" in text, text
    page.wait_for_function("!document.querySelector('tr[data-callsign=\"A1\"]')", timeout=10000)
    page.screenshot(path=str(artefacts / "console-error.png"))


# ---------------------------------------------------------------------------- viewer
def test_viewer_connects_and_draws(live, page, artefacts):
    reset_world(live)
    viewer = live["viewer"]
    page.goto(live["viewer_url"])
    page.wait_for_selector("svg.tabler-icon-cloud-check", timeout=30000)
    wait_for(lambda: len(viewer.server.get_clients()) >= 1, 15.0, what="a viser client")
    assert any("Connected" in line for line in page.console_lines), page.console_lines[-10:]
    page.wait_for_selector("canvas", timeout=15000)
    time.sleep(2.0)                       # software WebGL: let a few frames render
    png = page.locator("canvas").first.screenshot()
    (artefacts / "viewer.png").write_bytes(png)
    pixels = image_of(png)
    assert pixels.std() > 5.0, "the canvas is blank"
    assert len(np.unique(pixels.reshape(-1, 3)[::7], axis=0)) > 50, "the canvas shows next to nothing"
    # the class-2 crosser and the class-1 stream are on screen in their class colours
    assert share_of_class(pixels, 2) > 0 and share_of_class(pixels, 1) > 0


def test_viewer_colour_follows_a_rest_priority_change(live, page, artefacts):
    reset_world(live)
    service, viewer, http = live["service"], live["viewer"], live["http"]
    page.goto(live["viewer_url"])
    page.wait_for_selector("svg.tabler-icon-cloud-check", timeout=30000)
    client = wait_for(lambda: list(viewer.server.get_clients().values())[-1:], 15.0, what="a viser client")[0]
    snap = service.snapshot()
    x, y = (float(v) for v in snap.position[snap.row("A5")])
    # look straight down at A5 from close by: it fills the middle of the canvas
    client.camera.position = (x, y - 0.05, 2.2)      # position first: it moves the camera rigidly
    client.camera.look_at = (x, y, 0.0)
    canvas = page.locator("canvas").first
    box = canvas.bounding_box()
    cx, cy = box["width"] / 2, box["height"] / 2

    def centre() -> np.ndarray:
        pixels = image_of(canvas.screenshot())
        return pixels[int(cy) - 25:int(cy) + 25, int(cx) - 25:int(cx) + 25]

    before = wait_for(lambda: (lambda c: c if share_of_class(c, 2) > 0.5 else None)(centre()), 20.0,
                      interval=0.3, what="A5 drawn in the class-2 colour in the middle of the canvas")
    (artefacts / "viewer-before.png").write_bytes(canvas.screenshot())
    assert share_of_class(before, 0) < 0.05
    response = http.patch("/api/aircraft/A5", json={"priority": 0})
    assert response.status_code == 200, response.text
    assert response.json()["aircraft"]["mode"] == "emergency"
    after = wait_for(lambda: (lambda c: c if share_of_class(c, 0) > 0.5 else None)(centre()), 20.0,
                     interval=0.3, what="A5 drawn red (class 0) after the PATCH")
    (artefacts / "viewer-after.png").write_bytes(canvas.screenshot())
    assert share_of_class(after, 2) < 0.05
    mean_before, mean_after = (tuple(int(v) for v in c.reshape(-1, 3).mean(0)) for c in (before, after))
    assert mean_after[0] > mean_after[1] + 80 and mean_after[0] > mean_after[2] + 80      # red
    # a real click on the aircraft selects it in the viewer (batched mesh instance -> callsign)
    box_page = canvas.bounding_box()
    for _ in range(3):          # software WebGL is slow: a click during a busy frame may be dropped
        page.mouse.click(box_page["x"] + cx, box_page["y"] + cy)
        try:
            wait_for(lambda: viewer.selected == "A5", 5.0, interval=0.2, what="A5 selected by a click")
            break
        except AssertionError:
            continue
    assert viewer.selected == "A5", f"clicks did not select A5 ({viewer._gui['message'].content!r}, {viewer.last_error})"
    viewer.select(None)
    print(f"\nA5 on screen: class 2 {share_of_class(before, 2):.0%} (mean RGB {mean_before}) -> "
          f"class 0 {share_of_class(after, 0):.0%} (mean RGB {mean_after})")


def test_console_embeds_the_viewer(live, page, artefacts):
    """The console with the viewer beside it (the docs screenshot): sector_random_50 four minutes in,
    the aircraft with the most close threats selected, with its Phi heat map."""
    reset_world(live)
    service, viewer, http = live["service"], live["viewer"], live["http"]
    assert http.get("/api/viewer").json()["port"] == viewer.port
    assert http.post("/api/simulation/load", json={"scenario": "sector_random_50", "paused": True}).status_code == 200
    for _ in range(4):      # in a few steps, so the trails have several samples
        assert http.post("/api/simulation/step", json={"count": 60}).status_code == 200
        viewer.push()
    snap = service.snapshot()
    busiest = int(np.bincount(snap.threat_owner, minlength=snap.size).argmax()) if snap.threat_owner.size else 0
    selected = str(snap.callsign[busiest])
    viewer.select(selected)
    viewer._toggle_field(True)
    page.set_viewport_size({"width": 1920, "height": 1080})
    page.goto(live["base"] + "/")
    frame_element = page.wait_for_selector("#viewer-frame", timeout=15000)
    assert frame_element.get_attribute("src").startswith(live["viewer_url"])     # (+ this tab's viewer link)
    frame = frame_element.content_frame()
    frame.wait_for_selector("svg.tabler-icon-cloud-check", timeout=30000)
    wait_for(lambda: len(viewer.server.get_clients()) >= 1, 15.0, what="the embedded viewer's client")
    try:        # the client's own "software WebGL" notice would cover the picture
        frame.locator(".mantine-Notification-root button, .mantine-Notification-closeButton").first.click(timeout=3000)
    except Exception:
        pass
    page.wait_for_selector(f'tr[data-callsign="{selected}"]', timeout=15000)
    page.wait_for_selector("#events li", timeout=15000)
    time.sleep(3.0)                        # heat map (1 Hz) and a few frames of software WebGL
    path = artefacts / "console-viewer.png"
    page.screenshot(path=str(path))
    assert path.stat().st_size > 20_000
    if os.environ.get("NFATC_UPDATE_SCREENSHOT"):
        from PIL import Image

        target = REPO / "docs" / "screenshot.png"
        target.parent.mkdir(exist_ok=True)
        Image.open(path).convert("RGB").quantize(colors=192).save(target, optimize=True)
        print(f"\nupdated {target.relative_to(REPO)} ({target.stat().st_size // 1024} kB)")
    viewer._toggle_field(False)


# ---------------------------------------------------------------------------- operator token
def class_of(guarded, callsign: str) -> int:
    return int(guarded["http"].get(f"/api/aircraft/{callsign}").json()["priority"])


def test_console_on_loopback_carries_the_token(guarded, page):
    reset_world(guarded)
    page.goto(guarded["revealing"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"] select.priority', timeout=15000)
    assert page.locator("#access-state").inner_text() == "operator"
    assert page.locator("#token-form").is_hidden()
    page.select_option('tr[data-callsign="A5"] select.priority', "3")
    wait_for(lambda: class_of(guarded, "A5") == 3, 10.0, what="A5 in class 3 through the console")
    page.click('tr[data-callsign="A4"] button.emergency')
    wait_for(lambda: guarded["http"].get("/api/aircraft/A4").json()["mode"] == "emergency", 10.0,
             what="A4 emergency through the console")
    page.click("#btn-step")
    wait_for(lambda: guarded["http"].get("/api/simulation").json()["step"] == 1, 10.0, what="one step")
    assert page.locator("#error-banner").is_hidden()


def test_console_beyond_loopback_asks_for_the_token(guarded, page, artefacts):
    reset_world(guarded)
    page.goto(guarded["asking"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"] select.priority', timeout=15000)
    assert OPERATOR_TOKEN not in page.content()
    assert page.locator("#access-state").inner_text() == "read-only"
    assert page.locator("#token-form").is_visible()
    # without the token a class change is refused with a clear message, and nothing changes
    page.select_option('tr[data-callsign="A5"] select.priority', "4")
    banner = page.locator("#error-banner")
    banner.wait_for(state="visible", timeout=10000)
    text = banner.inner_text()
    assert "401" in text and "operator token" in text, text
    page.screenshot(path=str(artefacts / "console-401.png"))
    assert class_of(guarded, "A5") == 2
    # a wrong token is refused too, and forgotten
    page.fill("#token-input", "not-the-operator-token")
    page.click("#token-save")
    page.select_option('tr[data-callsign="A5"] select.priority', "4")
    page.wait_for_function("document.querySelector('#error-text').textContent.includes('wrong')", timeout=10000)
    assert class_of(guarded, "A5") == 2 and page.locator("#token-form").is_visible()
    # the right token: the change goes through, and the tab keeps it across a reload
    page.fill("#token-input", OPERATOR_TOKEN)
    page.click("#token-save")
    assert page.locator("#access-state").inner_text() == "operator" and banner.is_hidden()
    page.select_option('tr[data-callsign="A5"] select.priority', "4")
    wait_for(lambda: class_of(guarded, "A5") == 4, 10.0, what="A5 in class 4 after the token was entered")
    page.reload()
    page.wait_for_selector('tr[data-callsign="A3"] button.emergency', timeout=15000)
    page.click('tr[data-callsign="A3"] button.emergency')
    wait_for(lambda: class_of(guarded, "A3") == 0, 10.0, what="A3 emergency after a reload")
    assert banner.is_hidden()


def test_viewer_controls_need_the_token(guarded, page):
    reset_world(guarded)
    viewer, http = guarded["viewer"], guarded["http"]
    page.goto(guarded["viewer_url"])
    page.wait_for_selector("text=Operator token", timeout=30000)
    emergency = page.get_by_role("button", name="Declare emergency")
    assert emergency.count() == 0                        # read-only: the controls are not there
    assert page.get_by_role("button", name="Load scenario").count() == 0
    assert page.get_by_text("Read-only view").count() >= 1
    token_box = page.locator('xpath=//label[text()="Operator token"]'
                             '/ancestor::div[contains(@class,"mantine-Flex-root")][1]//input')
    token_box.fill(OPERATOR_TOKEN)
    emergency.wait_for(state="visible", timeout=10000)
    assert page.get_by_text("Operator token").count() == 0
    viewer.select("A2")
    emergency.click()
    page.get_by_role("button", name="Confirm emergency").click()       # an emergency asks first
    wait_for(lambda: http.get("/api/aircraft/A2").json()["mode"] == "emergency", 10.0, what="A2 emergency")
    changes = http.get("/api/events", params={"type": "priority_change"}).json()["events"]
    assert [(e["callsign"], e["source"]) for e in changes][-1] == ("A2", "viewer")
    # a second tab is read-only until it, too, enters the token
    other = page.context.new_page()
    try:
        other.goto(guarded["viewer_url"])
        other.wait_for_selector("text=Operator token", timeout=30000)
        assert other.get_by_role("button", name="Declare emergency").count() == 0
    finally:
        other.close()


# ---------------------------------------------------------------------------- recorded runs
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A recording service (its own run store) with one run of stream_crossing: 3 s, A5 moved to
    class 3 through the API, 5 s more; served by a real uvicorn under the loopback policy."""
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.run_store import RunStore
    from server.security import build_policy
    from server.service import SimulationService

    store = RunStore(tmp_path_factory.mktemp("recorded") / "runs.sqlite")
    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True, store=store, fresh=True)
    service.start_runner()
    port = free_port()
    serving = serve_in_thread(create_app(service, policy=build_policy(host="127.0.0.1", port=port)), port)
    http = serving[2]
    assert http.post("/api/simulation/step", json={"count": 300}).status_code == 200
    assert http.patch("/api/aircraft/A5", json={"priority": 3}).status_code == 200
    assert http.post("/api/simulation/step", json={"count": 500}).status_code == 200
    store.flush()
    yield {"service": service, "base": f"http://127.0.0.1:{port}", "http": http, "run_id": service.run_id}
    stop_serving(*serving)
    service.close()


def canvas_pixels(page) -> np.ndarray:
    return image_of(page.locator("#run-canvas").screenshot())


def pixels_of_class(pixels: np.ndarray, cls: int, tolerance: int = 24) -> int:
    """Pixels within ``tolerance`` (per channel) of the exact colour of class ``cls`` (a 2D canvas
    draws the palette exactly; only anti-aliased edges blend)."""
    from server.viewer_scene import CLASS_COLORS

    return int((np.abs(pixels - np.array(CLASS_COLORS[cls])).max(axis=2) <= tolerance).sum())


def test_console_opens_a_recorded_run(recorded, page, artefacts):
    run_id, http = recorded["run_id"], recorded["http"]
    page.goto(recorded["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"]', timeout=15000)
    page.click("#btn-runs")
    assert page.locator("#live-view").is_hidden() and page.locator("#btn-runs").inner_text() == "Live"
    row = page.locator(f'#runs-body tr[data-run-id="{run_id}"]')
    row.wait_for(timeout=10000)
    assert "stream_crossing" in row.inner_text() and "live" in row.inner_text()
    row.click()
    # the audit trail: who changed which priority when
    change = page.locator('#run-commands-body tr[data-name="patch_aircraft"][data-callsign="A5"]')
    change.wait_for(timeout=10000)
    text = change.inner_text()
    assert "class → 3" in text and "api" in text and "ok" in text and "3.0 s" in text, text
    # the events of the run, the summary and the export links
    page.wait_for_selector('#run-events li[data-type="priority_change"]', timeout=10000)
    assert "A5" in page.locator('#run-events li[data-type="priority_change"]').first.inner_text()
    assert page.locator('#run-summary dd[data-field="samples"]').inner_text() == "9"
    href = page.locator('#run-downloads a[data-what="commands"][data-format="csv"]').get_attribute("href")
    export = http.get(href)
    assert export.status_code == 200 and "patch_aircraft" in export.text
    assert page.locator('#run-downloads a[data-what="trajectories"][data-format="parquet"]').count() == 1
    # the playback canvas draws the five aircraft of the first sample in their class colours
    page.wait_for_function("document.querySelector('#run-canvas').dataset.aircraft === '5'", timeout=10000)
    pixels = canvas_pixels(page)
    (artefacts / "run-playback-start.png").write_bytes(page.locator("#run-canvas").screenshot())
    assert pixels_of_class(pixels, 1) > 40 and pixels_of_class(pixels, 2) > 10 and pixels_of_class(pixels, 3) == 0
    # seeking past the change: A5 is drawn in class 3's colour, between two samples
    page.evaluate("""() => {
        const seek = document.querySelector('#run-seek');
        seek.value = '6.5';
        seek.dispatchEvent(new Event('input'));
    }""")
    page.wait_for_function("Math.abs(Number(document.querySelector('#run-canvas').dataset.t) - 6.5) < 0.01 "
                           "&& document.querySelector('#run-canvas').dataset.aircraft === '5'", timeout=10000)
    pixels = canvas_pixels(page)
    (artefacts / "run-playback-seek.png").write_bytes(page.locator("#run-canvas").screenshot())
    assert pixels_of_class(pixels, 3) > 10 and pixels_of_class(pixels, 2) == 0
    assert "6.5 s" in page.locator("#run-time").inner_text()
    # play runs the clock until the end of the run
    page.select_option("#run-speed", "5")
    page.click("#run-play")
    page.wait_for_function("Number(document.querySelector('#run-canvas').dataset.t) > 7.5", timeout=10000)
    page.wait_for_function("document.querySelector('#run-play').textContent.includes('Play')", timeout=10000)
    page.screenshot(path=str(artefacts / "console-runs.png"))
    assert page.locator("#error-banner").is_hidden()
    # back to the live view, which kept working
    page.click("#btn-runs")
    assert page.locator("#runs-view").is_hidden()
    page.wait_for_selector('tr[data-callsign="A5"] td.cls', timeout=10000)
    assert page.locator('tr[data-callsign="A5"] td.cls').inner_text().strip() == "3"


# ---------------------------------------------------------------------------- events feed, /docs, layout (issue 9)
def test_console_events_feed_clears_on_load_and_filters_by_type(live, page, artefacts):
    """The feed starts at the present, pushes events as they come (the stream), hides limit_binding
    by default and shows it one row per aircraft when asked, filters by type, and a scenario load
    clears it behind a 'scenario loaded' marker."""
    reset_world(live)
    http = live["http"]
    assert http.post("/api/simulation/load", json={"scenario": "sector_random_50", "paused": True}).status_code == 200
    page.goto(live["base"] + "/")
    page.wait_for_selector('#events li[data-type="scenario_loaded"]', timeout=15000)
    assert page.locator("#events li").count() == 1            # the earlier runs' events are not replayed
    page.select_option('tr[data-callsign="RND0007"] select.priority', "3")
    change = page.locator('#events li[data-type="priority_change"]').first
    change.wait_for(timeout=10000)
    assert "RND0007" in change.inner_text() and "by console" in change.inner_text()
    assert http.post("/api/simulation/step", json={"count": 200}).status_code == 200
    marker = http.get("/api/events", params={"type": "scenario_loaded", "before": 2**53 - 1, "limit": 1}).json()
    limits = http.get("/api/events", params={"type": "limit_binding", "limit": 1000,
                                             "since": marker["events"][0]["seq"]}).json()["events"]
    assert len(limits) > 20, "sector_random_50 binds its limits within 200 s"
    page.wait_for_function("document.querySelector('#event-filters label[data-group=\"limits\"] .n')"
                           f".textContent.startsWith('{len(limits)} ')", timeout=10000)
    assert page.locator('#events li[data-type="limit_binding"]').count() == 0          # hidden by default
    page.check('[data-testid="event-filter-limits"]')
    page.wait_for_selector('#events li[data-type="limit_binding"]', timeout=5000)
    shown = page.eval_on_selector_all('#events li[data-type="limit_binding"]', "rows => rows.map(r => r.dataset.callsign)")
    assert sorted(shown) == sorted({e["callsign"] for e in limits})                     # one row per aircraft
    page.uncheck('[data-testid="event-filter-class"]')
    page.wait_for_function("!document.querySelector('#events li[data-type=\"priority_change\"]')", timeout=5000)
    page.check('[data-testid="event-filter-class"]')
    page.wait_for_selector('#events li[data-type="priority_change"]', timeout=5000)
    page.screenshot(path=str(artefacts / "console-events-filtered.png"))
    # a load clears the feed: only its marker (and what the new run logs) is left
    assert http.post("/api/simulation/load", json={"scenario": "stream_crossing", "paused": True}).status_code == 200
    page.wait_for_function("document.querySelector('#events li').dataset.type === 'scenario_loaded' && "
                           "!document.querySelector('#events li[data-type=\"priority_change\"]') && "
                           "!document.querySelector('#events li[data-type=\"limit_binding\"]')", timeout=10000)
    assert page.locator("#events li").count() == 1
    assert page.locator("#m-time").inner_text() == "0.0 s"
    # a console opened now starts at the present run, not at the service's first event
    other = page.context.new_page()
    try:
        other.goto(live["base"] + "/")
        other.wait_for_selector('#events li[data-type="scenario_loaded"]', timeout=15000)
        assert other.locator("#events li").count() == 1
    finally:
        other.close()
    assert page.locator("#error-banner").is_hidden()


def test_console_keys_and_the_step_box(live, page):
    reset_world(live)
    http = live["http"]
    page.goto(live["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A5"]', timeout=15000)
    page.keyboard.press("s")
    wait_for(lambda: http.get("/api/simulation").json()["step"] == 1, 10.0, what="one step by the S key")
    page.fill("#step-count", "0")
    page.click("#btn-step")
    banner = page.locator("#error-banner")
    banner.wait_for(state="visible", timeout=5000)
    assert "1..10000" in banner.inner_text() and http.get("/api/simulation").json()["step"] == 1
    page.click("#error-close")
    page.fill("#step-count", "5")
    page.locator("body").click(position={"x": 5, "y": 5})
    page.keyboard.press("Space")
    wait_for(lambda: http.get("/api/simulation").json()["running"], 10.0, what="started by Space")
    page.wait_for_function("document.querySelector('#m-state').textContent === 'running'", timeout=10000)
    page.keyboard.press("Space")
    wait_for(lambda: not http.get("/api/simulation").json()["running"], 10.0, what="paused by Space")
    starts = http.get("/api/events", params={"type": "priority_change"}).json()
    assert starts["events"] == [] or all(e["source"] for e in starts["events"])
    assert banner.is_hidden()


def test_docs_render_offline(live, page, artefacts):
    """/docs draws the API from this server's own files: every request to another host is refused."""
    outside: list[str] = []

    def only_local(route):
        url = route.request.url
        if url.startswith(live["base"]):
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    page.route("**/*", only_local)
    page.goto(live["base"] + "/docs")
    page.wait_for_selector(".swagger-ui .opblock", timeout=20000)
    assert page.locator(".swagger-ui .opblock").count() > 15
    assert "NF-ATC" in page.locator(".swagger-ui .title").first.inner_text()
    assert outside == []
    page.screenshot(path=str(artefacts / "docs-offline.png"))


LAYOUTS = [(1440, 900), (1024, 700)]


@pytest.mark.parametrize("width, height", LAYOUTS)
def test_console_layout_fits_one_screen(live, page, artefacts, width, height):
    """Table, embedded viewer and events all on screen, with no page scroll (docs/console-WxH.png)."""
    reset_world(live)
    http = live["http"]
    assert http.post("/api/simulation/load", json={"scenario": "sector_random_50", "paused": True}).status_code == 200
    assert http.post("/api/simulation/step", json={"count": 120}).status_code == 200
    page.set_viewport_size({"width": width, "height": height})
    page.goto(live["base"] + "/")
    page.wait_for_selector("#aircraft-body tr", timeout=15000)
    frame_element = page.wait_for_selector("#viewer-frame", timeout=15000)
    frame = frame_element.content_frame()
    frame.wait_for_selector("canvas", timeout=30000)
    try:        # the client's own "software WebGL" notice would cover the picture
        frame.locator(".mantine-Notification-root button, .mantine-Notification-closeButton").first.click(timeout=3000)
    except Exception:
        pass
    page.wait_for_selector("#events li", timeout=15000)
    page.check('[data-testid="event-filter-limits"]')        # the limits, one row per aircraft
    page.wait_for_selector('#events li[data-type="limit_binding"]', timeout=5000)
    scroll = page.evaluate("[document.documentElement.scrollWidth, document.documentElement.scrollHeight,"
                           " window.innerWidth, window.innerHeight]")
    assert scroll[0] <= scroll[2] and scroll[1] <= scroll[3], f"the page scrolls: {scroll}"

    def box(selector: str) -> dict[str, float]:
        return page.locator(selector).first.bounding_box()

    for selector in ("#aircraft-table", "#viewer-box", "#events", "#m-time", "#btn-step"):
        b = box(selector)
        assert b is not None and b["width"] > 0 and b["height"] > 0, selector
        assert b["x"] >= 0 and b["y"] >= 0 and b["x"] + b["width"] <= width + 1, (selector, b)
    assert box(".traffic")["y"] + box(".traffic")["height"] <= height + 1
    assert box(".events")["y"] + box(".events")["height"] <= height + 1
    assert box(".viewer")["y"] + box(".viewer")["height"] <= height + 1
    rows_visible = page.evaluate("""() => {
        const wrap = document.querySelector('.traffic .table-wrap').getBoundingClientRect();
        return [...document.querySelectorAll('#aircraft-body tr')]
            .filter(r => r.getBoundingClientRect().bottom <= wrap.bottom).length;
    }""")
    assert rows_visible >= 12, f"only {rows_visible} table rows on screen"
    assert box("#viewer-box")["height"] >= 0.6 * height and box("#events")["height"] >= 100
    # the header of every column is whole (no cut-off text)
    cut = page.evaluate("[...document.querySelectorAll('#aircraft-table th')].filter(th => th.scrollWidth > "
                        "th.clientWidth + 1).map(th => th.textContent)")
    assert cut == [], cut
    time.sleep(2.0)                        # a few frames of software WebGL
    path = artefacts / f"console-{width}x{height}.png"
    page.screenshot(path=str(path))
    if os.environ.get("NFATC_UPDATE_SCREENSHOT"):
        from PIL import Image

        target = REPO / "docs" / f"console-{width}x{height}.png"
        Image.open(path).convert("RGB").quantize(colors=192).save(target, optimize=True)
        print(f"\nupdated {target.relative_to(REPO)} ({target.stat().st_size // 1024} kB)")


def test_console_commands_speed_target_spawn_remove_upload(live, page, tmp_path):
    """The controller's commands from the console: a row click selects the aircraft; its speed and
    target are set from the command bar; an aircraft is added through the dialog and removed (two
    clicks); a scenario file is uploaded into the list.  All logged as by console."""
    reset_world(live)
    http = live["http"]
    page.goto(live["base"] + "/")
    page.wait_for_selector('tr[data-callsign="A2"]', timeout=15000)
    page.click('tr[data-callsign="A2"] td.cs')
    page.wait_for_selector("#command-bar:not([hidden])", timeout=5000)
    assert page.locator("#cmd-callsign").inner_text() == "A2"
    assert page.locator('tr[data-callsign="A2"]').get_attribute("class").count("selected") == 1
    page.fill("#cmd-speed", "1.5")
    page.click("#cmd-speed-set")
    wait_for(lambda: abs(http.get("/api/aircraft/A2").json()["desired_speed"] - 1.5) < 1e-9, 10.0, what="A2 at 1.5")
    page.fill("#cmd-tx", "10")
    page.fill("#cmd-ty", "3")
    page.click("#cmd-target-set")
    wait_for(lambda: http.get("/api/aircraft/A2").json()["target"] == {"x": 10.0, "y": 3.0}, 10.0, what="new fix")
    changes = http.get("/api/events", params={"type": "aircraft_change"}).json()["events"]
    assert [e["source"] for e in changes[-2:]] == ["console", "console"]
    # a target outside the sector: the server's field and message, no raw HTTP
    page.fill("#cmd-tx", "100")
    page.click("#cmd-target-set")
    banner = page.locator("#error-banner")
    banner.wait_for(state="visible", timeout=5000)
    text = banner.inner_text()
    assert "New target of A2 refused (422 invalid value): target:" in text and "outside the sector" in text, text
    page.click("#error-close")
    # spawn through the dialog
    page.click("#btn-spawn")
    form = page.locator("#spawn-form")
    for name, value in (("callsign", "NEW7"), ("x", "0"), ("y", "-15"), ("heading", "0"), ("speed", "1"),
                        ("radius", "0.5"), ("priority", "2"), ("tx", "0"), ("ty", "15")):
        form.locator(f'[name="{name}"]').fill(value)
    page.click('[data-testid="spawn-submit"]')
    page.wait_for_selector('tr[data-callsign="NEW7"]', timeout=10000)
    assert http.get("/api/aircraft/NEW7").json()["priority"] == 2
    assert page.locator("#spawn-dialog").evaluate("d => d.open") is False
    # remove it: the first click asks, the second removes
    page.click('tr[data-callsign="NEW7"] td.cs')
    page.click("#cmd-remove")
    assert "NEW7?" in page.locator("#cmd-remove").inner_text()
    assert http.get("/api/aircraft/NEW7").status_code == 200
    page.click("#cmd-remove")
    page.wait_for_function("!document.querySelector('tr[data-callsign=\"NEW7\"]')", timeout=10000)
    removed = http.get("/api/events", params={"type": "removed"}).json()["events"]
    assert (removed[-1]["callsign"], removed[-1]["source"]) == ("NEW7", "console")
    # upload a scenario file
    scenario = http.get("/api/scenarios/stream_crossing").json()
    scenario["name"] = f"uploaded_{int(time.time() * 1000) % 100000}"
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(scenario))
    page.set_input_files("#upload-file", str(path))
    page.wait_for_function(f"[...document.querySelectorAll('#scenario-select option')].some(o => o.value === "
                           f"'{scenario['name']}')", timeout=10000)
    assert page.locator("#scenario-select").input_value() == scenario["name"]
    assert "press Load" in page.locator("#error-text").inner_text()


def test_console_says_complete_and_offline(page):
    """When every aircraft has gone the pill says complete; when the server stops it says offline."""
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.security import build_policy
    from server.service import SimulationService

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    service.start_runner()
    port = free_port()
    serving = serve_in_thread(create_app(service, policy=build_policy(host="127.0.0.1", port=port)), port)
    http = serving[2]
    try:
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_selector('tr[data-callsign="A5"]', timeout=15000)
        page.wait_for_function("document.querySelector('#m-state').textContent === 'paused'", timeout=10000)
        for callsign in ("A1", "A2", "A3", "A4", "A5"):
            assert http.delete(f"/api/aircraft/{callsign}").status_code == 200
        page.wait_for_function("document.querySelector('#m-state').textContent === 'complete'", timeout=10000)
        assert page.locator("#m-count").inner_text() == "0" and page.locator("#row-count").inner_text() == "0 in sector"
    finally:
        stop_serving(*serving)
        service.stop_runner()
    page.wait_for_function("document.querySelector('#m-state').textContent === 'offline'", timeout=15000)


# ---------------------------------------------------------------------------- viewer: plan view, per-tab state, link
@pytest.fixture(scope="module")
def linked():
    """A service + viewer + real uvicorn whose app carries the console <-> viewer link endpoints
    (server/viewer_api.py), under the loopback policy of nfatc serve."""
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.security import build_policy
    from server.service import SimulationService
    from server.viewer import ViserViewer
    from server.viewer_api import install_viewer_link

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    service.start_runner()
    viewer = ViserViewer(service, host="127.0.0.1", port=0).start()
    port = free_port()
    policy = build_policy(host="127.0.0.1", port=port, viewer_port=viewer.port)
    app = create_app(service, viewer_port=viewer.port, policy=policy)
    install_viewer_link(app, viewer)
    serving = serve_in_thread(app, port)
    yield {"service": service, "viewer": viewer, "base": f"http://127.0.0.1:{port}", "http": serving[2],
           "viewer_url": f"http://127.0.0.1:{viewer.port}/"}
    stop_serving(*serving)
    viewer.stop()
    service.stop_runner()


def load_world(world, scenario: str = "stream_crossing", steps: int = 0) -> None:
    http = world["http"]
    assert http.post("/api/simulation/pause").status_code == 200
    assert http.post("/api/simulation/load", json={"scenario": scenario, "paused": True}).status_code == 200
    if steps:
        assert http.post("/api/simulation/step", json={"count": steps}).status_code == 200
    world["viewer"].select(None)
    world["viewer"].push()


def open_viewer_tab(world, page, known: set[int] | None = None):
    """Open the viewer in ``page``; returns that tab's ClientView (the view that appeared)."""
    viewer = world["viewer"]
    known = {view.client_id for view in viewer.views()} if known is None else known
    page.goto(world["viewer_url"])
    page.wait_for_selector("svg.tabler-icon-cloud-check", timeout=30000)
    view = wait_for(lambda: next((v for v in viewer.views() if v.client_id not in known), None), 15.0,
                    what="the tab's view")
    try:        # the client's own "software WebGL" notice would cover part of the canvas
        page.locator(".mantine-Notification-root button, .mantine-Notification-closeButton").first.click(timeout=3000)
    except Exception:
        pass
    return view


def panel_input(page, label: str):
    return page.locator(f'xpath=//label[text()="{label}"]/ancestor::div[contains(@class,"mantine-Flex-root")][1]//input')


def text_lines(crop: np.ndarray) -> int:
    """Runs of pixel rows with dark (text) pixels in a crop of a label: its lines of text."""
    rows = (crop.max(axis=2) < 110).sum(axis=1) >= 2
    return int(np.count_nonzero(rows[1:] & ~rows[:-1]) + int(rows[0]))


def test_viewer_plan_view_shows_readable_data_blocks(linked, page, artefacts):
    """sector_random_50 four minutes in, plan view: every aircraft near the camera target has a data
    block (callsign and class; speed and heading), they do not overlap, and each is drawn as a light
    box with two lines of dark text on screen (and goes when the tab turns labels off)."""
    load_world(linked, "sector_random_50", steps=240)
    viewer = linked["viewer"]
    snap = linked["service"].snapshot()
    selected = str(snap.callsign[int(np.bincount(snap.threat_owner, minlength=snap.size).argmax())])
    view = open_viewer_tab(linked, page)
    viewer.select(selected, client_id=view.client_id)
    wait_for(lambda: view.block_callsigns.size >= 20 and selected in view.block_callsigns
             and view.block_callsigns.size + view.tag_callsigns.size >= 40, 15.0, what="data blocks for the tab")
    time.sleep(3.0)                                    # software WebGL: a few frames
    canvas = page.locator("canvas").first
    png = canvas.screenshot()
    (artefacts / "viewer-plan-50.png").write_bytes(png)
    pixels = image_of(png)
    camera = view.camera_pose()
    assert (camera.width, camera.height) == (pixels.shape[1], pixels.shape[0])
    # the layout: blocks with callsign / class and speed / heading, no two labels overlapping
    texts = [str(t) for t in view.block_texts]
    assert all(len(t.split("\n")) == 2 and " c" in t.split("\n")[0] and " kt " in t.split("\n")[1] and
               t.endswith("°") for t in texts), texts[:3]
    assert any(t.startswith(selected + " c") for t in texts)
    boxes = view.label_boxes
    overlap = (boxes[:, None, 0] < boxes[None, :, 2]) & (boxes[None, :, 0] < boxes[:, None, 2]) & \
        (boxes[:, None, 1] < boxes[None, :, 3]) & (boxes[None, :, 1] < boxes[:, None, 3])
    np.fill_diagonal(overlap, False)
    assert not overlap.any()
    # on screen: each block is a light box with two lines of dark text where the layout put it
    readable = []
    for left, top, right, bottom in boxes[:view.block_callsigns.size]:
        crop = pixels[int(bottom) - 25:int(bottom) - 1, int(left) + 2:int(left) + 58]
        if crop.size == 0:
            continue
        light = (crop.min(axis=2) > 170).mean()
        dark = (crop.max(axis=2) < 110).mean()
        readable.append(light > 0.45 and dark > 0.04 and text_lines(crop) == 2)
    assert len(readable) >= 20 and np.mean(readable) >= 0.9, readable
    print(f"\n{len(readable)} data blocks on screen, {np.mean(readable):.0%} read as two lines of dark text on "
          f"a light box; {view.tag_callsigns.size} callsign tags; scale bar {view.scale_text}")
    if os.environ.get("NFATC_UPDATE_SCREENSHOT"):
        from PIL import Image

        target = REPO / "docs" / "viewer-plan.png"
        Image.open(io.BytesIO(page.screenshot())).convert("RGB").quantize(colors=192).save(target, optimize=True)
        print(f"\nupdated {target.relative_to(REPO)} ({target.stat().st_size // 1024} kB)")
    # labels off in this tab: the blocks go (the selected one stays)
    other = next(k for k, name in enumerate(view.block_callsigns) if name != selected)
    left, top, right, bottom = boxes[other]
    viewer._set_blocks_mode(view, "off")
    wait_for(lambda: view.block_callsigns.tolist() == [selected], 10.0, what="labels off")
    time.sleep(2.0)
    crop = image_of(canvas.screenshot())[int(bottom) - 25:int(bottom) - 1, int(left) + 2:int(left) + 58]
    assert (crop.min(axis=2) > 170).mean() < 0.2
    viewer._set_blocks_mode(view, "auto")


def test_console_row_click_selects_in_its_viewer_and_back(linked, page):
    """A row click selects and centres that aircraft in the console's own embedded viewer (and in
    no other tab); a pick in that viewer reaches the console; the selection goes when a load removes
    the callsign."""
    load_world(linked)
    viewer, service = linked["viewer"], linked["service"]
    other_page = page.context.new_page()
    try:
        other = open_viewer_tab(linked, other_page)                  # a plain viewer tab beside it
        page.goto(linked["base"] + "/")
        page.wait_for_selector('tr[data-callsign="A3"]', timeout=15000)
        link = page.evaluate("window.nfatcViewerLink.linkId")
        assert page.locator("#viewer-frame").get_attribute("src").endswith("nfatc-link%2F" + link)
        wait_for(lambda: viewer.link_state(link)["connected"], 30.0, what="the embedded viewer linked")
        page.wait_for_function("window.nfatcViewerLink.state().connected", timeout=15000)
        embedded = viewer._links[link]
        page.evaluate("() => { window.__picked = []; window.nfatcViewerLink.onSelect((cs) => window.__picked.push(cs)); }")
        # the row click (app.js calls nfatcViewerLink.select): selected and centred in that viewer only
        page.click('tr[data-callsign="A3"] td >> nth=0')
        wait_for(lambda: embedded.selected == "A3", 10.0, what="A3 selected in the embedded viewer")
        x, y = (float(v) for v in service.snapshot().position[service.snapshot().row("A3")])
        wait_for(lambda: np.allclose(embedded.camera_pose().look_at[:2], (x, y), atol=1e-3), 10.0,
                 what="the embedded viewer centred on A3")
        assert other.selected is None
        # a pick in the viewer (what a click on an aircraft does) highlights the row here
        viewer.select_instance(list(viewer.shown_callsigns).index("A5"), client_id=embedded.client_id)
        page.wait_for_function("window.__picked.includes('A5')", timeout=10000)
        page.wait_for_selector('tr[data-callsign="A5"].selected', timeout=10000)
        assert other.selected is None and viewer.link_state(link)["selected"] == "A5"
        # the contract never throws: unknown callsigns are refused quietly
        assert page.evaluate("window.nfatcViewerLink.select('NOPE')") is False
        # a load without A5: the viewer's selection goes, and the console hears of it
        assert linked["http"].post("/api/simulation/load", json={"scenario": "sector_random_50",
                                                                   "paused": True}).status_code == 200
        wait_for(lambda: embedded.selected is None, 10.0, what="the selection cleared by the load")
        page.wait_for_function("window.__picked[window.__picked.length - 1] === null", timeout=10000)
    finally:
        other_page.close()


def test_two_viewer_tabs_have_independent_selections(linked, page):
    """Each tab has its own selection, Find box and panel: typing in one changes nothing in the other."""
    load_world(linked)
    viewer = linked["viewer"]
    second = page.context.new_page()
    try:
        one = open_viewer_tab(linked, page)
        two = open_viewer_tab(linked, second)
        panel_input(page, "Find").fill("A2")
        panel_input(page, "Find").press("Enter")
        wait_for(lambda: one.selected == "A2", 10.0, what="A2 selected in tab one")
        panel_input(second, "Find").fill("A4")
        panel_input(second, "Find").press("Enter")
        wait_for(lambda: two.selected == "A4", 10.0, what="A4 selected in tab two")
        assert one.selected == "A2"
        page.wait_for_selector("text=A2 · class", timeout=10000)
        second.wait_for_selector("text=A4 · class", timeout=10000)
        assert page.get_by_text("A4 · class").count() == 0 and second.get_by_text("A2 · class").count() == 0
        assert panel_input(second, "Find").input_value() == "A4" and panel_input(page, "Find").input_value() == "A2"
        # each tab's data block for its own selection
        wait_for(lambda: "A2" in one.block_callsigns and "A4" in two.block_callsigns, 10.0, what="each tab's blocks")
        # and its own camera: tab one in 3D, tab two still in plan view
        page.get_by_role("button", name="3D").click()
        wait_for(lambda: one.camera_mode == "3d", 10.0, what="tab one in 3D")
        assert two.camera_mode == "plan"
    finally:
        second.close()


def test_viewer_refuses_a_bad_class_and_asks_before_an_emergency(linked, page):
    """-3 in the Class box is refused with the REST API's own message (nothing changes); 0 and
    "Declare emergency" ask first; after the emergency the box shows 0 and the button is disabled."""
    load_world(linked)
    http = linked["http"]
    view = open_viewer_tab(linked, page)
    panel_input(page, "Find").fill("A2")
    panel_input(page, "Find").press("Enter")
    wait_for(lambda: view.selected == "A2", 10.0, what="A2 selected")
    box = panel_input(page, "Class")
    wait_for(lambda: box.input_value() == "1", 10.0, what="the class box showing A2's class")
    box.fill("-3")
    page.get_by_role("button", name="Set class").click()
    page.wait_for_selector("text=priority: Input should be greater than or equal to 0", timeout=10000)
    assert http.get("/api/aircraft/A2").json()["priority"] == 1
    rest = http.patch("/api/aircraft/A2", json={"priority": -3})
    assert rest.status_code == 422 and rest.json()["detail"][0]["message"] == "Input should be greater than or equal to 0"
    # 0 is an emergency: a confirmation first; cancel changes nothing
    box.fill("0")
    page.get_by_role("button", name="Set class").click()
    page.get_by_text("Declare an emergency for A2?").wait_for(timeout=10000)
    page.get_by_role("button", name="Cancel").click()
    time.sleep(0.5)
    assert http.get("/api/aircraft/A2").json()["mode"] == "normal"
    # the emergency button asks too; confirmed, it is applied and then disabled (class 0)
    page.get_by_role("button", name="Declare emergency").click()
    page.get_by_role("button", name="Confirm emergency").click()
    wait_for(lambda: http.get("/api/aircraft/A2").json()["mode"] == "emergency", 10.0, what="A2 emergency")
    wait_for(lambda: box.input_value() == "0", 10.0, what="the class box following the emergency")
    emergency = page.get_by_role("button", name="Declare emergency")
    wait_for(lambda: emergency.is_disabled(), 10.0, what="the emergency button disabled for class 0")
