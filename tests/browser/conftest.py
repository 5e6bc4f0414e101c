"""Browser-test fixtures: one in-process console on the virtual robot, Debian's chromium via Playwright.

Run under ``flock /tmp/prs3-rt.lock`` (the console starts a control loop), e.g.
``flock /tmp/prs3-rt.lock .venv/bin/pytest tests/browser``.
"""

from __future__ import annotations

import json
import os
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from uuid import uuid4

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
WATCHDOG = 0.5
"""Hardware watchdog of the test robot [s] (the default robot's is 0.05 s)."""
PAGE_CLIENT = "page-browser-test"
"""The page's client id (set in its sessionStorage) and the one :meth:`Console.call` uses: one lease holder."""


@dataclass
class Console:
    """A running console and a REST helper that speaks as the page's client."""

    url: str
    token: str
    runtime: Any
    started_at_home: bool = False

    def call(self, method: str, path: str, body: dict[str, Any] | None = None, *,
             token: bool = True) -> tuple[int, Any]:
        """One REST call; returns (HTTP status, decoded JSON or None)."""
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(self.url.rstrip("/") + path, data=data, method=method)
        request.add_header("X-Prs3-Client", PAGE_CLIENT)
        if body is not None:
            request.add_header("Content-Type", "application/json")
        if token:
            request.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(request, timeout=30) as resp:
                return resp.status, json.loads(resp.read() or b"null")
        except urllib.error.HTTPError as err:
            raw = err.read()
            return err.code, json.loads(raw) if raw else None

    def loop(self) -> dict[str, Any]:
        """The loop's status (``GET /api/status`` -> ``loop``)."""
        status, body = self.call("GET", "/api/status")
        assert status == 200, body
        return body["loop"]

    def wait(self, predicate: Callable[[dict[str, Any]], bool], what: str, timeout: float = 30.0) -> dict[str, Any]:
        """Poll the loop's status until ``predicate`` holds (a wait, not a timing assertion)."""
        deadline = time.monotonic() + timeout
        while True:
            loop = self.loop()
            if predicate(loop):
                return loop
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not within {timeout:g} s; "
                                     f"state {loop['state']}, cause {loop['cause']!r} {loop['hardware_error']!r}")
            time.sleep(0.05)

    def ready_at_home(self) -> None:
        """From whatever state to ready at the home pose (the loop client, as ``bench loop`` does)."""
        from server.bench.loop import ready_at_home

        client = self.runtime.service.client
        ready_at_home(client, parked=not self.started_at_home)  # the first time: just started, parked
        self.started_at_home = True


@pytest.fixture(scope="package")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    """One console (HTTP, loop on the virtual robot, 3D scene) for the browser tests, not real-time.

    Package scope: it stops when the last browser test ends. Kept for the whole session, its loop
    and 3D scene ran on beside every later test on CI's 2 cores (and once starved another test
    module's loop into a 0.65 s stall)."""
    import tomli_w

    from server.console import ConsoleConfig, ConsoleRuntime
    from server.model import load_params

    tmp = tmp_path_factory.mktemp("console")
    # The default virtual robot with a slacker hardware watchdog: the loop runs without real-time
    # priority beside a software-rendering Chromium on a shared machine, where a 50 ms stall (the
    # default watchdog) would fault the robot and fail a test about the page, not about timing.
    robot_file = tmp / "robot.toml"
    params = load_params(None)
    robot_file.write_text(tomli_w.dumps(params.replace(hardware={"watchdog": WATCHDOG}).to_dict()), encoding="utf-8")
    saved = os.environ.pop("PRS3_TOKEN", None)  # the token file's token, not the caller's
    config = ConsoleConfig(port=0, loop_name=f"t_{uuid4().hex[:8]}", realtime=False, record=False,
                           robot_file=str(robot_file), token_file=str(tmp / "token"), data_dir=str(tmp / "runs"),
                           lease_timeout=60.0)
    try:
        with ConsoleRuntime(config) as runtime:
            runtime.wait_ready(300)
            yield Console(runtime.url, runtime.token, runtime)
    finally:
        if saved is not None:
            os.environ["PRS3_TOKEN"] = saved


@pytest.fixture(scope="package")
def browser() -> Iterator[Any]:
    """Debian's chromium driven by Playwright (no browser download)."""
    if not CHROMIUM.exists():
        raise RuntimeError(f"the browser tests need Debian's chromium at {CHROMIUM} "
                           "(apt-get install chromium; .ci/run installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def open_page(browser: Any, console: Console) -> Iterator[Callable[..., Any]]:
    """Open the console page in a fresh context: ``open_page(token=True, theme="dark", view3d=False,
    client=PAGE_CLIENT, name="")`` (``client``: the page's client id, ``name``: its operator's name).

    Without ``view3d`` the 3D view's requests are refused: Chromium renders WebGL in software
    here, and a 60 fps software renderer would take the CPU the control loop needs.
    """
    contexts: list[Any] = []

    def opener(*, token: bool = True, theme: str = "dark", view3d: bool = False, client: str = PAGE_CLIENT,
               name: str = "") -> Any:
        context = browser.new_context(viewport={"width": 1440, "height": 900})
        contexts.append(context)
        if not view3d:
            context.route("**/viser/**", lambda route: route.abort())
        init = {"prs3.theme": theme, **({"prs3.token": console.token} if token else {}),
                **({"prs3.name": name} if name else {})}
        # try: the script runs in every frame, also in error pages that have no storage
        context.add_init_script(
            f"try {{ sessionStorage.setItem('prs3.client', {json.dumps(client)});"
            + "".join(f"localStorage.setItem({json.dumps(k)}, {json.dumps(v)});" for k, v in init.items())
            + "} catch (e) {}")
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.errors = errors
        page.goto(console.url)
        page.wait_for_function("() => window.prs3 && window.prs3.state.status && window.prs3.state.sample")
        return page

    yield opener
    for context in contexts:
        context.close()
