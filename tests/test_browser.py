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
    assert frame_element.get_attribute("src") == live["viewer_url"]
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
