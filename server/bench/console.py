"""``prs3 bench console``: the operator console's latency and frame rates, and what its viewers cost the loop.

The console runs in this process on the virtual robot with the control process real-time
(as ``prs3 serve`` runs it) on a free port, the platform following heave sines. Two
conditions take turns in ``rounds`` rounds, ``seconds / rounds`` each (0 viewers, N viewers,
0, N, ...), so that a virtual machine's slow spells fall on both alike:

- ``idle``: nobody watches: no WebSocket client, no browser page.
- ``loaded``: ``viewers`` real WebSocket clients of ``/api/stream`` (a separate process of
  python ``websockets`` clients, each reading and parsing every frame) and one real browser
  (Debian's Chromium driven by Playwright) showing the console page with its 3D view.

Measured in the loaded turns, in the browser: the latency from the loop's publish of a
sample to its arrival in the page's ``/api/stream`` WebSocket (``performance.timeOrigin +
performance.now()`` at the message event minus the frame's ``published`` wall-clock time:
one clock, this machine's), the page's ``requestAnimationFrame`` rate, the rate of sample
frames it receives, and the frames the viser canvas (the 3D iframe) draws: the animation
frames in which WebGL drew anything. The python viewers' frame rate and latency
(``time.time()`` minus ``published``) alongside.

Measured in every turn, from the loop's own history records as ``prs3 bench loop`` reads
them (every period counts): the loop's p50/p99/max lateness and its periods late by more
than 2 ms, and the hypervisor's steal time on the loop's CPU. The console's front end (this
process and the viewers' process) is pinned to the CPUs the loop is not pinned to, as a
deployment pins it. The browser is not pinned: it stands for the operator's browser, which
runs on another machine (with a GPU) in a deployment, not beside the console's server on the
one CPU the loop leaves. Pinned there, a browser without a GPU (software GL) shares that CPU
with the console and the viewers and measures their contention rather than the console. Left
on every CPU, it may run on the loop's CPU whenever the loop sleeps; the loop (SCHED_FIFO)
preempts it, and the loaded turns' loop figures (jitter, late periods, alongside the idle
turns') are the cost of a browser on the loop's own machine, which the targets judge.

Targets: browser latency p95 <= 50 ms; >= 30 frames per second seen by the browser (its
animation frames, the sample frames, the 3D canvas); the loop with the viewers no worse
than without (p99 jitter, median over rounds, within 20 %; periods late by > 2 ms no more
often).

Without Playwright (a test extra) or without Chromium the benchmark measures the parts
that need no browser, says so in its output and marks the browser's targets "not
measured"; it does not fail, since what it measured still holds.
"""

from __future__ import annotations

import asyncio
import json
import math
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from typing import Any

import numpy as np

from server.errors import ConfigError
from server.model import Robot

__all__ = ["BROWSER_ARGS", "CHROMIUM", "TARGETS", "report", "run"]

CHROMIUM = "/usr/bin/chromium"
"""Debian's chromium package: the browser the benchmark drives (Playwright downloads none)."""

BROWSER_ARGS = ("--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--no-first-run")
"""Chromium switches: no sandbox (containers), and no traffic of its own beside the console's."""

TARGETS = {"latency_p95_ms": 50.0, "fps": 30.0, "p99_ratio": 1.2}
"""Browser latency p95 [ms], frames per second seen by the browser [Hz], loaded/idle loop p99 jitter."""

_SETTLE = 30.0
"""How long a turn waits for its viewers and its page to be receiving samples before its window opens [s]."""

_WARM_UP = 1.0
"""How long the page shows samples before a turn's window opens [s]: its first frames build the plots and the scene."""

# Installed in every frame of the page (the 3D iframe included) before its own scripts run.
_PROBE_JS = r"""
(() => {
  if (window.__prs3bench) return;
  const b = window.__prs3bench = {lat: [], samples: 0, raf: 0, drawn: 0, drew: false, drewEver: false,
                                  sampleEver: false, streams: 0, t0: 0, counting: false};
  const Native = window.WebSocket;
  class Probed extends Native {
    constructor(url, protocols) {
      super(url, protocols);
      if (String(url).includes('/api/stream')) {
        b.streams++;
        // registered before the page's own handlers: the arrival time is taken first
        this.addEventListener('message', (ev) => {
          const now = performance.timeOrigin + performance.now();
          if (typeof ev.data !== 'string' || ev.data.indexOf('"sample"') < 0) return;
          let m;
          try { m = JSON.parse(ev.data); } catch (e) { return; }
          if (m.type !== 'sample' || typeof m.published !== 'number') return;
          b.sampleEver = true;
          if (b.counting) { b.samples++; b.lat.push(now - m.published * 1000.0); }
        });
      }
    }
  }
  window.WebSocket = Probed;
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    for (const name of ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced',
                        'drawRangeElements']) {
      const f = C.prototype[name];
      if (!f) continue;
      C.prototype[name] = function (...args) { b.drew = true; b.drewEver = true; return f.apply(this, args); };
    }
  }
  // registered before the page's render loops, so each tick sees the previous frame's draws
  const tick = () => {
    if (b.counting) { b.raf++; if (b.drew) b.drawn++; }
    b.drew = false;
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
  b.start = () => { Object.assign(b, {lat: [], samples: 0, raf: 0, drawn: 0, t0: performance.now(), counting: true}); };
  b.stop = () => { b.counting = false;
                   return {lat: b.lat, samples: b.samples, raf: b.raf, drawn: b.drawn,
                           seconds: (performance.now() - b.t0) / 1000.0, streams: b.streams}; };
})();
"""

_OWN_STREAM_JS = """(url) => { window.__prs3bench_ws = new WebSocket(url); }"""
"""A stream socket opened by the bench in the page, when the page opens none of its own."""


def _percentiles(values: list[float] | np.ndarray, *qs: float) -> list[float | None]:
    a = np.asarray(values, dtype=np.float64)
    return [float(np.percentile(a, q)) if a.size else None for q in qs]


# -- python viewers (a process of their own: their parsing must not take the console's GIL) ----------------------
async def _viewer(url: str, counting: asyncio.Event, stop: asyncio.Event, out: dict[str, Any]) -> None:
    from websockets.asyncio.client import connect

    async with connect(url, max_size=1 << 22, open_timeout=_SETTLE) as ws:
        out["connected"] = True
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            now = time.time()
            frame = json.loads(raw)
            if frame.get("type") != "sample":
                continue
            out["ever"] = True
            if counting.is_set():
                out["frames"] += 1
                out["latency_ms"].append((now - float(frame["published"])) * 1e3)


async def _viewers(url: str, n: int, ready: Any, go: Any, done: Any, queue: Any) -> None:
    counting, stop = asyncio.Event(), asyncio.Event()
    outs = [{"connected": False, "ever": False, "frames": 0, "latency_ms": []} for _ in range(n)]
    tasks = [asyncio.create_task(_viewer(url, counting, stop, o)) for o in outs]
    deadline = time.monotonic() + _SETTLE
    while not all(o["ever"] for o in outs) and time.monotonic() < deadline and not any(t.done() for t in tasks):
        await asyncio.sleep(0.05)
    ready.set()
    while not go.is_set() and not done.is_set():
        await asyncio.sleep(0.01)
    counting.set()
    t0 = time.monotonic()
    while not done.is_set():
        await asyncio.sleep(0.01)
    counting.clear()
    seconds = time.monotonic() - t0
    stop.set()
    errors = [repr(r) for r in await asyncio.gather(*tasks, return_exceptions=True) if isinstance(r, BaseException)]
    queue.put({"viewers": outs, "seconds": seconds, "errors": errors})


def _viewers_main(url: str, n: int, ready: Any, go: Any, done: Any, queue: Any) -> None:
    asyncio.run(_viewers(url, n, ready, go, done, queue))


class _ViewerCrowd:
    """``n`` WebSocket clients of the stream in a process of their own, counting between :meth:`go` and :meth:`done`."""

    def __init__(self, url: str, n: int) -> None:
        ctx = mp.get_context("spawn")
        self._ready, self._go, self._done, self._queue = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Queue()
        self._process = ctx.Process(target=_viewers_main, args=(url, n, self._ready, self._go, self._done, self._queue),
                                    name="prs3-bench-viewers", daemon=True)
        self._process.start()

    def wait_ready(self) -> None:
        self._ready.wait(_SETTLE + 15.0)

    def go(self) -> None:
        self._go.set()

    def done(self) -> dict[str, Any]:
        self._done.set()
        try:
            result: dict[str, Any] = self._queue.get(timeout=15.0)
        except Exception as e:  # a crowd that died is reported, not raised
            result = {"viewers": [], "seconds": 0.0, "errors": [f"the viewers' process gave no result: {e!r}"]}
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()
        return result


# -- the browser ---------------------------------------------------------------------------------------------------
class _Browser:
    """Chromium through Playwright: the console page opened for a loaded turn, closed (about:blank) otherwise."""

    def __init__(self) -> None:
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        try:
            self._browser = self._pw.chromium.launch(executable_path=CHROMIUM, args=list(BROWSER_ARGS))
            self._context = self._browser.new_context(viewport={"width": 1600, "height": 1000})
            self._context.add_init_script(_PROBE_JS)
            self.page = self._context.new_page()
        except BaseException:
            self._pw.stop()
            raise
        self.version = self._browser.version
        self.notes: list[str] = []

    def close(self) -> None:
        with suppress(Exception):
            self._browser.close()
        with suppress(Exception):
            self._pw.stop()

    def _viser_frame(self) -> Any:
        for frame in self.page.frames:
            if "/viser/" in frame.url:
                return frame
        return None

    def attempt(self, what: str, action: Callable[..., Any], *args: Any) -> Any:
        """``action(*args)``; False (and a note saying what failed) if the browser raised: that turn goes on
        without the page, the loop's figures still count."""
        try:
            return action(*args)
        except Exception as e:  # Playwright's errors (a timeout, a crashed page) have no common base here
            self.notes.append(f"{what} failed in a turn: {str(e).splitlines()[0] if str(e) else repr(e)}")
            return False

    def open(self, url: str) -> None:
        """Load the console page and wait until its stream delivers samples (and its 3D view draws)."""
        page = self.page
        page.goto(url, wait_until="load", timeout=_SETTLE * 1e3)
        deadline = time.monotonic() + _SETTLE
        while time.monotonic() < deadline and not page.evaluate("window.__prs3bench.sampleEver"):
            if time.monotonic() > deadline - _SETTLE / 2 and not page.evaluate("window.__prs3bench.streams"):
                ws_url = url.replace("http", "ws", 1).rstrip("/") + "/api/stream"
                page.evaluate(_OWN_STREAM_JS, ws_url)
                self.notes.append("the page opened no /api/stream socket of its own: the bench opened one in it")
            page.wait_for_timeout(100)
        while time.monotonic() < deadline:
            frame = self._viser_frame()
            if frame is not None and frame.evaluate("window.__prs3bench ? window.__prs3bench.drewEver : false"):
                break
            page.wait_for_timeout(100)
        if self._viser_frame() is None:
            self.notes.append("the page shows no 3D view (no /viser/ frame): its frame rate is not measured")
        page.wait_for_timeout(_WARM_UP * 1e3)

    def start(self) -> None:
        self.page.evaluate("window.__prs3bench.start()")
        frame = self._viser_frame()
        if frame is not None:
            frame.evaluate("window.__prs3bench && window.__prs3bench.start()")

    def stop(self) -> dict[str, Any]:
        got: dict[str, Any] = self.page.evaluate("window.__prs3bench.stop()")
        frame = self._viser_frame()
        got["viser"] = frame.evaluate("window.__prs3bench ? window.__prs3bench.stop() : null") \
            if frame is not None else None
        return got

    def blank(self) -> None:
        self.page.goto("about:blank")


def _open_browser() -> tuple[_Browser | None, str]:
    """The browser, or None and why not."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return None, ("browser not measured: the Python package 'playwright' is not installed "
                      "(pip install playwright, or install prs3 with its test extra)")
    if shutil.which(CHROMIUM) is None:
        return None, f"browser not measured: {CHROMIUM} not found (apt-get install chromium)"
    try:
        return _Browser(), ""
    except Exception as e:  # the loop's figures are still worth having
        return None, f"browser not measured: Chromium did not start: {e}"


# -- the console ---------------------------------------------------------------------------------------------------
class _Console:
    """What the turns need of a running console: its addresses, its operator client, the loop's process."""

    def __init__(self, runtime: Any) -> None:
        self.runtime = runtime
        self.url: str = runtime.url
        self.stream_url = self.url.replace("http", "ws", 1) + "api/stream"
        self.client: Any = runtime.service.client
        self.loop_pid: int = self.client.state.owner_pid
        self.loop_cpu = max(os.sched_getaffinity(self.loop_pid))
        self.stream_rate: float = runtime.config.stream_rate
        self.scene = runtime.scene is not None


@contextmanager
def _console(robot_file: str | None) -> Iterator[_Console]:
    """A console on a free port with a real-time loop of a name of its own, its token and runs in a
    temporary directory; stopped (parked, 0 V, ports freed) on leaving."""
    import tempfile

    from server.console.config import ConsoleConfig
    from server.console.runner import ConsoleRuntime

    with tempfile.TemporaryDirectory(prefix="prs3-bench-console-") as tmp:
        config = ConsoleConfig(port=0, robot_file=robot_file, backend="sim", loop_name=f"prs3_bconsole_{os.getpid()}",
                               realtime=True, token_file=os.path.join(tmp, "token"), data_dir=os.path.join(tmp, "runs"))
        with ConsoleRuntime(config) as runtime:
            runtime.wait_ready(config.startup_timeout)
            yield _Console(runtime)


# -- the turns -----------------------------------------------------------------------------------------------------
def _turn(kind: str, console: _Console, browser: _Browser | None, viewers: int, seconds: float,
          phase: Any) -> dict[str, Any]:
    """One turn of ``seconds`` [s]: ``idle`` (nobody watches) or ``loaded`` (the viewers and the page);
    the loop's records go into ``phase``. The turn's figures."""
    from server.bench.loop import _steal_ms, _steal_since, _watch

    loaded = kind == "loaded"
    page = browser if loaded else None
    crowd = _ViewerCrowd(console.stream_url, viewers) if loaded else None
    out: dict[str, Any] = {"kind": kind}
    try:
        if page is not None and page.attempt("opening the console page", page.open, console.url) is False:
            page = None
        if crowd is not None:
            crowd.wait_ready()
        steal0 = _steal_ms()
        if crowd is not None:
            crowd.go()
        if page is not None and page.attempt("starting the page's counters", page.start) is False:
            page = None
        _watch(phase, seconds)
        out["steal_ms"] = _steal_since(steal0, console.loop_cpu)
        if page is not None:
            got = page.attempt("reading the page's counters", page.stop)
            if isinstance(got, dict):
                out["browser"] = got
    finally:
        if crowd is not None:
            out["viewers"] = crowd.done()
        if loaded and browser is not None:
            browser.attempt("closing the console page", browser.blank)
    return out


def _rate(count: float, seconds: float) -> float | None:
    return count / seconds if seconds > 0 else None


def _browser_figures(turns: list[dict[str, Any]]) -> dict[str, Any]:
    """Latency [ms] pooled over the loaded turns; rates [Hz] per turn and their median."""
    lat: list[float] = []
    per: list[dict[str, Any]] = []
    for t in turns:
        b = t.get("browser")
        if not b:
            continue
        lat.extend(b["lat"])
        v = b.get("viser") or {}
        per.append({"latency_p50_ms": _percentiles(b["lat"], 50)[0], "latency_p95_ms": _percentiles(b["lat"], 95)[0],
                    "samples": b["samples"], "sample_hz": _rate(b["samples"], b["seconds"]),
                    "raf_hz": _rate(b["raf"], b["seconds"]),
                    "viser_raf_hz": _rate(v["raf"], v["seconds"]) if v else None,
                    "viser_drawn_hz": _rate(v["drawn"], v["seconds"]) if v else None,
                    "streams": b["streams"]})
    out: dict[str, Any] = {"measured": bool(per), "by_round": per, "samples": sum(p["samples"] for p in per)}
    out["latency_p50_ms"], out["latency_p95_ms"], out["latency_max_ms"] = _percentiles(lat, 50, 95, 100)
    for key in ("sample_hz", "raf_hz", "viser_raf_hz", "viser_drawn_hz"):
        values = [p[key] for p in per if p[key] is not None]
        out[key] = float(np.median(values)) if values else None
    return out


def _viewer_figures(turns: list[dict[str, Any]]) -> dict[str, Any]:
    lat: list[float] = []
    rates: list[float] = []
    errors: list[str] = []
    connected = frames = 0
    for t in turns:
        v = t.get("viewers")
        if not v:
            continue
        errors.extend(v["errors"])
        for one in v["viewers"]:
            connected += bool(one["connected"])
            frames += one["frames"]
            lat.extend(one["latency_ms"])
            rate = _rate(one["frames"], v["seconds"])
            if rate is not None:
                rates.append(rate)
    out: dict[str, Any] = {"connected": connected, "frames": frames, "errors": errors[:5]}
    out["frame_hz_median"] = float(np.median(rates)) if rates else None
    out["frame_hz_min"] = float(min(rates)) if rates else None
    out["latency_p50_ms"], out["latency_p95_ms"], out["latency_max_ms"] = _percentiles(lat, 50, 95, 100)
    return out


def _loop_figures(per_round: list[Any], merged: Any, turns: list[dict[str, Any]]) -> dict[str, Any]:
    """The loop's lateness in one condition: pooled over its turns, and the median over rounds of each turn's p99."""
    out: dict[str, Any] = {k: v for k, v in merged.figures("").items()}
    rounds = [p.figures("") for p in per_round]
    out["jitter_p99_us_by_round"] = [r.get("jitter_p99_us") for r in rounds]
    out["late_over_2ms_by_round"] = [r.get("late_over_2ms") for r in rounds]
    p99s = [v for v in out["jitter_p99_us_by_round"] if v is not None]
    out["jitter_p99_us_median"] = float(np.median(p99s)) if p99s else None
    out["late_rate"] = out.get("late_over_2ms", 0) / max(out.get("cycles", 0), 1)
    out["steal_ms"] = float(sum(t.get("steal_ms", 0.0) for t in turns if math.isfinite(t.get("steal_ms", math.nan))))
    return out


def _verdicts(r: dict[str, Any]) -> dict[str, dict[str, Any]]:
    b, idle, loaded = r["browser"], r["idle"], r["loaded"]
    fps = [b[k] for k in ("raf_hz", "sample_hz", "viser_drawn_hz") if b.get(k) is not None]
    p95 = b.get("latency_p95_ms")
    ratio = (loaded["jitter_p99_us_median"] / idle["jitter_p99_us_median"]
             if loaded.get("jitter_p99_us_median") and idle.get("jitter_p99_us_median") else None)
    return {
        "latency_p95": {"value": p95, "target": f"<= {TARGETS['latency_p95_ms']:g} ms",
                        "pass": None if p95 is None else p95 <= TARGETS["latency_p95_ms"]},
        "fps": {"value": min(fps) if fps else None, "target": f">= {TARGETS['fps']:g} Hz (page, samples, 3D)",
                "pass": None if not fps else min(fps) >= TARGETS["fps"]},
        "loop_p99": {"value": ratio, "target": f"loaded / idle <= {TARGETS['p99_ratio']:g}",
                     "pass": None if ratio is None else ratio <= TARGETS["p99_ratio"]},
        "late_periods": {"value": [idle["late_over_2ms"], loaded["late_over_2ms"]],
                         "target": "loaded no more often than idle",
                         "pass": loaded["late_rate"] <= idle["late_rate"]},
    }


def run(robot: Robot, *, seconds: float = 20.0, rounds: int = 1, viewers: int = 10,
        robot_file: str | None = None) -> dict[str, Any]:
    """Idle and loaded turns of the console, ``seconds / rounds`` [s] each, alternating in ``rounds`` rounds.

    Args:
        robot: the robot (its period, its home pose).
        seconds: time in each condition [s], split over the rounds.
        rounds: rounds of one idle and one loaded turn.
        viewers: python WebSocket clients of the stream in a loaded turn (the browser page besides).
        robot_file: the robot file the console loads (None: the robot that ships with prs3).

    Raises:
        ConfigError: ``seconds``, ``rounds`` or ``viewers`` out of bounds.
    """
    from server.bench.loop import _Phase, _pin_front_end, _set_affinity, _to_ready
    from server.control.trajectories import Sine

    if not (isinstance(rounds, int) and 1 <= rounds <= 100):
        raise ConfigError(f"rounds must be a whole number in [1, 100], got {rounds!r}")
    if not (isinstance(viewers, int) and 1 <= viewers <= 100):
        raise ConfigError(f"viewers must be a whole number in [1, 100], got {viewers!r}")
    if not (math.isfinite(seconds) and 0.5 <= seconds / rounds <= 3600.0):
        raise ConfigError(f"seconds / rounds = {seconds / rounds:g} [s] must be in [0.5, 3600] (each turn)")
    each = seconds / rounds
    sine = Sine((robot.params.geometry.home_heave, 0.0, 0.0), "heave", 0.01, 0.5, cycles=5, fade=1.0)
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "viewers": viewers,
                           "period_s": robot.params.control.period, "load_average_start": list(os.getloadavg())}
    cpus = os.sched_getaffinity(0)
    turns: dict[str, list[dict[str, Any]]] = {"idle": [], "loaded": []}
    phases: dict[str, list[Any]] = {"idle": [], "loaded": []}
    try:
        with _console(robot_file) as console:
            out["front_end_cpus"] = _pin_front_end(console.loop_pid)
            out["loop_cpus"] = sorted(os.sched_getaffinity(console.loop_pid))
            out["stream_rate_hz"] = console.stream_rate
            out["scene"] = console.scene
            out["setup_faults"] = _to_ready(console.client, parked=True)
            # Chromium's processes inherit the CPUs of the thread that starts them: every CPU (see above)
            _set_affinity(cpus)
            try:
                browser, why = _open_browser()
            finally:
                _pin_front_end(console.loop_pid)
            out["browser_cpus"] = sorted(cpus)
            try:
                out["browser_version"] = browser.version if browser is not None else None
                for _ in range(rounds):
                    for kind in ("idle", "loaded"):
                        phase = _Phase(console.client, sine)
                        turns[kind].append(_turn(kind, console, browser, viewers, each, phase))
                        phases[kind].append(phase)
                out["final_state"] = console.client.status().state.value
            finally:
                if browser is not None:
                    out["browser_notes"] = sorted(set(browser.notes))
                    browser.close()
    finally:
        _set_affinity(cpus)
    for kind in ("idle", "loaded"):
        merged = _Phase(None, sine)
        for p in phases[kind]:
            merged.late += p.late
            merged.compute += p.compute
            merged.overrun_count += p.overrun_count
            merged.faults += p.faults
        out[kind] = _loop_figures(phases[kind], merged, turns[kind])
    out["browser"] = _browser_figures(turns["loaded"])
    out["browser"]["note"] = why or "; ".join(out.get("browser_notes", []))
    out["stream_viewers"] = _viewer_figures(turns["loaded"])
    out["load_average_end"] = list(os.getloadavg())
    out["targets"] = _verdicts(out)
    return out


def _num(v: float | None, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else "pass" if ok else "FAIL"


def report(r: dict[str, Any]) -> str:
    """A table of the loop in each condition, the browser's figures and the targets with pass or fail."""
    idle, loaded, b, v = r["idle"], r["loaded"], r["browser"], r["stream_viewers"]
    each = r["seconds"] / r["rounds"]
    rows = [("loop jitter p99 [us], median of rounds", "jitter_p99_us_median", ".1f"),
            ("loop jitter p99 [us], all periods", "jitter_p99_us", ".1f"),
            ("loop jitter p50 [us]", "jitter_p50_us", ".1f"), ("loop jitter max [us]", "jitter_max_us", ".1f"),
            ("periods late > 2 ms", "late_over_2ms", "d"), ("periods measured", "cycles", "d"),
            ("overruns", "overruns", "d"), ("steal on the loop's CPU [ms]", "steal_ms", ".0f")]
    lines = [f"console on the virtual robot, loop at {1.0 / r['period_s']:g} Hz (real-time), stream "
             f"{_num(r.get('stream_rate_hz'), 'g')} Hz; {r['rounds']} round(s) of an idle and a loaded turn, "
             f"{each:g} s each; load average {r['load_average_start'][0]:.2f} -> {r['load_average_end'][0]:.2f}",
             f"loop on CPU {r.get('loop_cpus')}, front end (console, viewers) on CPU "
             f"{r.get('front_end_cpus')}; "
             f"browser: Chromium {r.get('browser_version') or '-'} on CPU {r.get('browser_cpus')}",
             f"{'':40s} {'idle (0 viewers)':>18s} {'loaded (' + str(r['viewers']) + ' + browser)':>22s}"]
    for label, key, fmt in rows:
        lines.append(f"{label:40s} {_num(idle.get(key), fmt):>18s} {_num(loaded.get(key), fmt):>22s}")
    lines.append("p99 by round [us]: idle " + ", ".join(_num(x) for x in idle["jitter_p99_us_by_round"]) +
                 "; loaded " + ", ".join(_num(x) for x in loaded["jitter_p99_us_by_round"]))
    if b["measured"]:
        lines += [f"browser: loop sample -> page WebSocket p50 {_num(b['latency_p50_ms'])} ms, p95 "
                  f"{_num(b['latency_p95_ms'])} ms, max {_num(b['latency_max_ms'])} ms ({b['samples']} samples)",
                  f"browser: page animation frames {_num(b['raf_hz'])} Hz, sample frames {_num(b['sample_hz'])} Hz, "
                  f"3D canvas drawn {_num(b['viser_drawn_hz'])} Hz (its animation frames {_num(b['viser_raf_hz'])} Hz)"]
    if b.get("note"):
        lines.append(f"browser: {b['note']}")
    lines.append(f"python viewers: {v['connected']} of {r['viewers'] * r['rounds']} connections made (all loaded "
                 f"turns), frames per viewer {_num(v['frame_hz_median'])} Hz "
                 f"(min {_num(v['frame_hz_min'])}), loop sample -> viewer p50 {_num(v['latency_p50_ms'])} ms, "
                 f"p95 {_num(v['latency_p95_ms'])} ms" + (f"; errors: {'; '.join(v['errors'])}" if v["errors"] else ""))
    faults = idle["faults"] + loaded["faults"]
    lines.append("faults during the turns: " + (", ".join(faults) if faults else "none") +
                 f"; during set-up: {', '.join(r['setup_faults']) or 'none'}; final state {r.get('final_state')}")
    t = r["targets"]
    lines.append("targets (measured here):")
    lines.append(f"  browser latency p95 {t['latency_p95']['target']:>26s}: {_num(t['latency_p95']['value'])} ms  "
                 f"{_verdict(t['latency_p95']['pass'])}")
    lines.append(f"  frames per second   {t['fps']['target']:>26s}: {_num(t['fps']['value'])} Hz  "
                 f"{_verdict(t['fps']['pass'])}")
    lines.append(f"  loop p99 jitter     {t['loop_p99']['target']:>26s}: {_num(t['loop_p99']['value'], '.2f')}  "
                 f"{_verdict(t['loop_p99']['pass'])}")
    lines.append(f"  late periods        {t['late_periods']['target']:>26s}: idle {idle['late_over_2ms']}, "
                 f"loaded {loaded['late_over_2ms']}  {_verdict(t['late_periods']['pass'])}")
    return "\n".join(lines)
