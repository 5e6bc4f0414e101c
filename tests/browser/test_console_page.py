"""The console page (web/) in real Chromium against an in-process console on the virtual robot.

Run: ``flock /tmp/prs3-rt.lock .venv/bin/pytest tests/browser`` (needs /usr/bin/chromium).
"""

from __future__ import annotations

import io
import time
import urllib.error
import urllib.request
from typing import Any

import numpy as np
from PIL import Image

from tests.browser.conftest import Console


def sample(page: Any) -> dict[str, Any]:
    """The newest stream sample the page holds."""
    return page.evaluate("() => window.prs3.state.sample")


def wait_sample(page: Any, expression: str, timeout: float = 20_000) -> None:
    """Wait until ``expression`` (JS, over ``s`` = the page's newest sample) holds."""
    page.wait_for_function(f"() => {{ const s = window.prs3.state.sample; return !!s && ({expression}); }}",
                           timeout=timeout)


def cut_off_beyond(context: Any, url: str) -> list[str]:
    """Cut ``context`` off from everything but the console at ``url``; the list fills with every
    address beyond it that was tried (and refused)."""
    origin = url.rstrip("/")
    outside: list[str] = []

    def route(r: Any) -> None:
        target = r.request.url
        if target == origin or target.startswith(origin + "/"):
            r.continue_()
        else:
            outside.append(target)
            r.abort()

    context.route("**/*", route)
    return outside


def test_page_loads_with_the_network_cut_off(browser: Any, console: Console) -> None:
    """The page, its plots, its stream and its 3D view need nothing but the console's own origin."""
    context = browser.new_context(viewport={"width": 1440, "height": 900})
    outside = cut_off_beyond(context, console.url)
    try:
        page = context.new_page()
        sockets: list[str] = []
        page.on("websocket", lambda ws: sockets.append(ws.url))
        page.goto(console.url)
        page.wait_for_function("() => window.prs3 && window.prs3.state.sample && window.prs3.state.robot "
                               "&& window.prs3.state.laws.length > 0")
        frame = page.frame_locator("#viser-frame")
        frame.locator("canvas").first.wait_for(state="visible")
        page.wait_for_timeout(2000)  # let the 3D view fetch whatever it fetches
        assert outside == [], f"requests beyond the console's origin: {outside}"
        ws_origin = "ws" + console.url.rstrip("/")[len("http"):]
        assert any(u == ws_origin + "/api/stream" for u in sockets), sockets
        assert all(u.startswith(ws_origin + "/") for u in sockets), sockets
        assert page.evaluate("() => typeof window.prs3.plots().pose.setData") == "function"
        # The default robot file has no [sim]: the virtual robot on its ideal plant, said in the status bar.
        assert page.locator("#st-robot").inner_text() == "virtual · ideal"
    finally:
        context.close()


def test_3d_view_renders_the_platform(open_page: Any) -> None:
    """The 3D view's canvas is not blank and shows the platform (its blue, ≥ 0.2 % of the pixels)."""
    page = open_page(view3d=True)
    page.frame_locator("#viser-frame").locator("canvas").first.wait_for(state="visible")
    frame = page.frame("viser")
    assert frame is not None
    # The 3D drawing is the largest canvas; only it counts: viser's panels (blue buttons too) are hidden.
    frame.evaluate("() => [...document.querySelectorAll('canvas')].sort((a, b) => b.width * b.height"
                   " - a.width * a.height)[0].setAttribute('data-scene', '')")
    frame.add_style_tag(content="* { visibility: hidden !important; } canvas[data-scene] { visibility: visible "
                                "!important; }")
    canvas = frame.locator("canvas[data-scene]")
    deadline = time.monotonic() + 30
    while True:
        rgb = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"), dtype=np.int32)
        r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
        # The plate is (70, 120, 200) (server/console/scene.py): shading keeps blue > green > red.
        platform = ((b > r + 60) & (b > g + 30) & (g > r + 15)).mean()
        if rgb.std() > 5.0 and platform > 0.002:
            break
        assert time.monotonic() < deadline, (f"3D view: pixel std {rgb.std():.1f}, "
                                             f"platform-blue {100 * platform:.2f} % of the pixels")
        page.wait_for_timeout(500)


def test_3d_view_without_a_gpu_draws_fewer_pixels_without_multisampling(open_page: Any) -> None:
    """With software WebGL (this machine) the page asks the 3D view for pixel ratio 0.6 and no
    antialiasing, and viser's WebGL context is made so."""
    page = open_page(view3d=True)
    page.frame_locator("#viser-frame").locator("canvas").first.wait_for(state="visible")
    src = page.locator("#viser-frame").get_attribute("src") or ""
    assert "fixedDpr=0.6" in src and "noAntialias" in src, src
    frame = page.frame("viser")
    assert frame is not None
    attributes = frame.evaluate("""() => {
        const c = [...document.querySelectorAll('canvas')].sort((a, b) => b.width * b.height - a.width * a.height)[0];
        const gl = c.getContext('webgl2') || c.getContext('webgl');
        return gl ? gl.getContextAttributes() : null; }""")
    assert attributes is not None and attributes["antialias"] is False, attributes


def test_plots_update_from_the_stream(open_page: Any) -> None:
    """The plots' data grows as samples stream in."""
    page = open_page()
    n0 = page.evaluate("() => window.prs3.plots().pose.data[0].length")
    page.wait_for_function(f"() => window.prs3.plots().pose.data[0].length > {n0} + 20")
    errors = page.evaluate("() => window.prs3.plots().errors.data[0].length")
    volts = page.evaluate("() => window.prs3.plots().volts.data[0].length")
    assert errors > n0 and volts > n0
    assert page.errors == []


def _other_law(console: Console) -> tuple[str, dict[str, Any], float]:
    """A law other than the running one, its first gain and a new in-bounds value for it."""
    status, laws = console.call("GET", "/api/controllers")
    assert status == 200
    running = console.loop()["controller"]
    law = next(law for law in laws["controllers"] if law["name"] != running and law["gains"])
    gain = law["gains"][0]
    upper = min(gain["upper"], gain.get("stable_upper") or gain["upper"])
    value = float(f"{min(gain['default'] * 1.5, (gain['default'] + upper) / 2):.6g}")
    return law["name"], gain, value


def test_choosing_a_controller_and_a_gain_changes_the_status(console: Console, open_page: Any) -> None:
    """Picking a law and a gain in the page and pressing Apply is what GET /api/status then reports."""
    original = console.loop()["controller"]
    name, gain, value = _other_law(console)
    page = open_page()
    try:
        page.select_option("#ctl-select", name)
        page.fill(f"#gain-{gain['name']}", str(value))
        page.click("#gains-apply")
        loop = console.wait(lambda s: s["controller"] == name and np.allclose(s["gains"][gain["name"]], value),
                            f"controller {name} with {gain['name']} = {value}")
        assert loop["gains"][gain["name"]] == [value] * 3
        page.wait_for_function(f"() => document.getElementById('st-controller').textContent === {name!r}")
        assert "err" not in page.get_attribute("#fb-controller", "class")
    finally:
        console.call("POST", "/api/controller", {"name": original})


def test_a_gain_beyond_its_stability_bound_is_refused_in_the_page(console: Console, open_page: Any) -> None:
    """A gain above its bound marks the field, says the bound and sends nothing."""
    page = open_page()
    loop = console.loop()
    status, laws = console.call("GET", "/api/controllers")
    assert status == 200
    law = next(law for law in laws["controllers"] if law["name"] == loop["controller"])
    gain = law["gains"][0]
    upper = min(gain["upper"], gain.get("stable_upper") or gain["upper"])
    page.select_option("#ctl-select", law["name"])
    page.fill(f"#gain-{gain['name']}", str(upper * 2))
    page.click("#gains-apply")
    message = page.text_content("#fb-controller") or ""
    assert gain["name"] in message and "≤" in message and gain["unit"] in message, message
    assert "invalid" in (page.get_attribute(f"#gain-{gain['name']}", "class") or "")
    assert console.loop()["gains"] == loop["gains"]


def test_jog_buttons_and_keys_move_the_platform(console: Console, open_page: Any) -> None:
    """Holding the heave-up button raises the platform, holding → rolls it; releasing stops the jog."""
    console.ready_at_home()
    page = open_page()
    wait_sample(page, "s.pose[0] !== null")
    heave0 = sample(page)["pose"][0]
    button = page.locator("[data-jog='heave,+1']")
    button.hover()
    page.mouse.down()
    page.wait_for_timeout(1200)  # held: the page renews the jog every 100 ms
    page.mouse.up()
    wait_sample(page, f"s.pose[0] > {heave0} + 0.002")
    console.wait(lambda s: s["source"] != "jog", "the jog ends on release")

    roll0 = sample(page)["pose"][1]
    page.locator("body").click(position={"x": 5, "y": 5})  # focus the page, not a field
    page.keyboard.down("ArrowRight")
    page.wait_for_timeout(1200)
    page.keyboard.up("ArrowRight")
    wait_sample(page, f"s.pose[1] > {roll0} + {np.radians(0.5)}")
    console.wait(lambda s: s["source"] != "jog", "the jog ends on key release")


def test_jog_stops_when_the_page_loses_focus(console: Console, open_page: Any) -> None:
    """A held jog key stops jogging when the window loses focus (dead-man), the key still down."""
    console.ready_at_home()
    page = open_page()
    page.locator("body").click(position={"x": 5, "y": 5})
    page.keyboard.down("KeyW")
    console.wait(lambda s: s["source"] == "jog", "jogging")
    page.evaluate("() => window.dispatchEvent(new Event('blur'))")
    after = console.wait(lambda s: s["source"] != "jog", "the jog ends on blur")
    assert after["source"] != "jog" and after["state"] in ("ready", "running"), after
    page.keyboard.up("KeyW")


def _reset_from_page(console: Console, page: Any) -> None:
    """Press the page's Reset until the loop leaves the e-stop (a category-1 stop brakes first)."""
    deadline = time.monotonic() + 30
    while console.loop()["state"] == "estop":
        assert time.monotonic() < deadline, page.text_content("#fb-stop")
        page.click("#reset-btn")
        page.wait_for_timeout(500)


def test_estop_button_latches_shows_and_reset_clears(console: Console, open_page: Any) -> None:
    """The E-STOP button latches the e-stop, the page shows it in the status bar and a banner; Reset clears it."""
    console.ready_at_home()
    page = open_page()
    page.click("#estop-btn")
    console.wait(lambda s: s["state"] == "estop", "e-stop latched")
    page.wait_for_function("() => document.getElementById('st-state').dataset.state === 'estop'")
    assert page.is_visible("#estop-banner")
    assert "E-STOP" in (page.text_content("#estop-banner") or "")
    assert console.loop()["state"] == "estop"  # latched: still there
    _reset_from_page(console, page)
    page.wait_for_function("() => document.getElementById('st-state').dataset.state !== 'estop'")
    assert page.is_hidden("#estop-banner")


def test_estop_keys_work_from_anywhere_on_the_page(console: Console, open_page: Any) -> None:
    """Space on a focused button and Escape in a number field both e-stop (Space never clicks the button)."""
    for key, focus in (("Space", "[data-cmd='enable']"), ("Escape", "#jog-heave-speed")):
        console.ready_at_home()
        page = open_page()
        page.focus(focus)
        page.keyboard.press(key)
        console.wait(lambda s: s["state"] == "estop", f"e-stop by {key}")
        page.wait_for_function("() => document.getElementById('st-state').dataset.state === 'estop'")
        assert (page.text_content("#fb-machine") or "") == ""  # the focused Enable was not pressed
        _reset_from_page(console, page)


def test_a_viewer_without_the_token_cannot_command_and_sees_why(console: Console, open_page: Any) -> None:
    """Without the token every command panel is disabled with the reason shown; Reset says it needs the token."""
    page = open_page(token=False)
    reason = page.text_content("#viewer-reason") or ""
    assert "token" in reason and "viewer" in reason, reason
    assert page.text_content("#role") == "viewer"
    for panel in ("#machine", "#controller", "#trajectory", "#jog"):
        assert page.get_attribute(panel, "disabled") is not None, panel
    for button in ("[data-cmd='enable']", "#gains-apply", "#traj-send", "[data-jog='heave,+1']"):
        assert page.is_disabled(button), button
    state = console.loop()["state"]
    page.locator("body").click(position={"x": 5, "y": 5})
    page.keyboard.down("KeyW")
    page.wait_for_timeout(300)
    page.keyboard.up("KeyW")
    assert console.loop()["source"] != "jog"
    page.click("#reset-btn")
    assert "token" in (page.text_content("#fb-stop") or "")
    assert console.loop()["state"] == state
    answer = page.evaluate("() => fetch('/api/enable', {method: 'POST', headers: {'Content-Type': 'application/json'},"
                           " body: '{}'}).then(r => r.status)")
    assert answer == 401


def test_a_viewer_can_still_estop(console: Console, open_page: Any) -> None:
    """The e-stop works from a page without the token and is recorded as token-less."""
    console.ready_at_home()
    page = open_page(token=False)
    page.click("#estop-btn")
    console.wait(lambda s: s["state"] == "estop", "viewer e-stop")
    status, body = console.call("GET", "/api/status")
    assert status == 200
    assert body["estops"][-1]["token"] is False
    console.ready_at_home()


def _as_client(console: Console, method: str, path: str, client: str) -> int:
    """One REST call with the token as client ``client``; its HTTP status."""
    request = urllib.request.Request(console.url.rstrip("/") + path, method=method,
                                     headers={"Authorization": f"Bearer {console.token}", "X-Prs3-Client": client})
    try:
        with urllib.request.urlopen(request, timeout=30) as resp:
            return int(resp.status)
    except urllib.error.HTTPError as err:
        return int(err.code)


def test_a_second_operator_sees_the_holder_and_takes_control_only_explicitly(console: Console,
                                                                             open_page: Any) -> None:
    """Page B (token, another client) sees that Ada on page A holds control, its commands are refused naming
    her, only its Take control takes the lease, and page A then shows that it lost control."""
    role = "() => document.getElementById('role').textContent === {!r}"
    reason_has = "() => (document.getElementById('viewer-reason').textContent || '').includes({!r})"
    a = open_page(client="page-a", name="Ada")
    b = None
    try:
        a.click("#lease-take")
        a.wait_for_function(role.format("operator · in control"))
        b = open_page(client="page-b", name="Bob")
        b.wait_for_function(reason_has.format("Control is held by Ada"))
        assert "Take control" in (b.text_content("#viewer-reason") or "")
        assert b.text_content("#st-lease") == "Ada" and "Ada" in (b.text_content("#lease-text") or "")
        assert b.text_content("#role") == "operator" and not b.is_disabled("#lease-take")
        for panel in ("#machine", "#controller", "#trajectory", "#jog"):
            assert b.get_attribute(panel, "disabled") is not None, panel
        # a command B sends anyway (a page with stale controls) is refused by the console, naming the holder
        b.evaluate("() => { document.getElementById('machine').disabled = false;"
                   " document.querySelector(\"[data-cmd='stop']\").click(); }")
        b.wait_for_function("() => document.getElementById('fb-machine').textContent.includes('409')")
        assert "held by Ada (page-a)" in (b.text_content("#fb-machine") or "")
        b.wait_for_timeout(500)
        status, body = console.call("GET", "/api/status")
        assert status == 200 and body["lease"]["holder"] == "page-a"  # nothing B did took it

        b.click("#lease-take")
        # the answer's feedback and the role (from the status, which may come first) in either order
        b.wait_for_function("() => (document.getElementById('fb-lease').textContent || '')"
                            ".includes('you have control')")
        b.wait_for_function(role.format("operator · in control"))
        assert b.get_attribute("#machine", "disabled") is None
        a.wait_for_function(role.format("operator"))
        a.wait_for_function(reason_has.format("Control is held by Bob"))
        assert a.get_attribute("#machine", "disabled") is not None
        status, body = console.call("GET", "/api/status")
        assert status == 200 and (body["lease"]["holder"], body["lease"]["name"]) == ("page-b", "Bob")
        assert a.errors == [] and b.errors == []
    finally:  # the other tests command as the fixture's client: free the lease (pages closed first: no renewal)
        a.close()
        if b is not None:
            b.close()
        for client in ("page-a", "page-b"):
            _as_client(console, "DELETE", "/api/lease", client)


def test_api_docs_render_offline(browser: Any, console: Console) -> None:
    """/docs renders every endpoint of the OpenAPI 3.1 schema with nothing fetched beyond the console."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    outside = cut_off_beyond(context, console.url)
    try:
        page = context.new_page()
        page.goto(console.url + "docs")
        page.wait_for_selector(".opblock", timeout=20_000)
        paths = set(page.locator(".opblock-summary-path").all_inner_texts())
        assert {"/api/status", "/api/gains", "/api/estop", "/api/trajectory/preview"} <= {p.strip() for p in paths}
        assert page.locator(".errors-wrapper").count() == 0, "Swagger UI reports errors in the schema"
        assert outside == [], f"requests beyond the console's origin: {outside}"
    finally:
        context.close()
