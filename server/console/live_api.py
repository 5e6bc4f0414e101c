"""Live driving cueing in the console: UDP telemetry → classical washout → the loop's streamed reference.

``POST /api/live`` (token and lease) opens a :class:`~server.scripts.udp.TelemetryReceiver` on
the loopback (``port``; 0: the system picks one, the answer names it), builds the washout of a
driving profile (``profile``: ``default`` or a saved one, ``prs3 script profiles``) about the
present reference pose, and starts the loop's stream (:meth:`LoopClient.start_stream`): the
loop checks every pose (workspace, slider speed and acceleration) and smooths it. A thread
steps the washout every ``period_s`` (:class:`~server.scripts.live.LiveCue`) and streams the
poses. When no datagram has come for ``silence_s`` the console stops streaming: the loop's
stream goes stale after its ``timeout_s``, fades to neutral over ``fade_s`` and parks — the
same path a console that dies takes. ``DELETE /api/live`` ends it at once (glide to neutral,
hold). ``GET /api/live`` (public) shows the session: port, datagrams taken and malformed,
poses sent and refused, the loop's stream phase.

Datagram format (JSON or binary ``<6d``): :mod:`server.scripts.udp` and the README, "Motion scripts".
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends, HTTPException
from pydantic import BaseModel, ConfigDict, Field

from server.control.link import commands
from server.errors import ConfigError

__all__ = ["LiveRequest", "LiveService", "live_router"]

log = logging.getLogger("prs3.console")

_ENDED = frozenset({"done", "ended", "parking"})
"""Loop stream phases after which the session is over."""


class LiveRequest(BaseModel):
    """Start live cueing from UDP telemetry on the loopback."""

    model_config = ConfigDict(extra="forbid")
    port: int = Field(0, ge=0, le=65535, description="UDP port on 127.0.0.1 [-] (0: the system picks one)")
    profile: str = Field("default", min_length=1, max_length=100,
                         description="driving profile: 'default' or a saved one (prs3 script profiles list)")
    period_s: float = Field(0.01, ge=0.002, le=0.05, description="washout step and streaming period [s]")
    silence_s: float = Field(1.0, ge=0.1, le=30.0,
                             description="no datagram for this long [s] and the console stops streaming: the "
                                         "loop fades to neutral and parks")
    timeout_s: float = Field(0.5, ge=0.05, le=10.0, description="the loop's stream timeout [s]")
    fade_s: float = Field(2.0, ge=0.1, le=60.0, description="the loop's fade to neutral [s]")


@dataclass
class _Session:
    port: int
    profile: str
    period: float
    silence: float
    neutral: tuple[float, float, float]
    started: float = field(default_factory=time.time)
    state: str = "streaming"  # streaming, silent (stopped sending: the loop fades and parks), stopped, ended
    sent: int = 0
    refused: int = 0
    last_refusal: str = ""
    reason: str = ""
    stop: threading.Event = field(default_factory=threading.Event)
    receiver: Any = None
    thread: threading.Thread | None = None

    def to_dict(self) -> dict[str, Any]:
        receiver = self.receiver
        return {"state": self.state, "port": self.port, "profile": self.profile, "period_s": self.period,
                "silence_s": self.silence, "neutral": {"heave_m": self.neutral[0],
                                                       "roll_deg": math.degrees(self.neutral[1]),
                                                       "pitch_deg": math.degrees(self.neutral[2])},
                "started_unix": self.started, "datagrams": receiver.received if receiver is not None else 0,
                "malformed": receiver.malformed if receiver is not None else 0,
                "last_malformed": (receiver.last_error or "") if receiver is not None else "",
                "poses_sent": self.sent, "poses_refused": self.refused, "last_refusal": self.last_refusal,
                "reason": self.reason}


class LiveService:
    """One live cueing session at a time, for the console's loop.

    Args:
        service: the console's :class:`~server.console.service.LoopService`.
    """

    def __init__(self, service: Any) -> None:
        self.service = service
        self._lock = threading.Lock()
        self._session: _Session | None = None

    def status(self) -> dict[str, Any]:
        """The session (or ``{"state": "idle"}``) with the loop's stream status."""
        with self._lock:
            session = self._session
        out: dict[str, Any] = session.to_dict() if session is not None else {"state": "idle"}
        status = self.service.loop_status()
        stream = getattr(status, "stream", None) if status is not None else None
        out["stream"] = stream.to_dict() if stream is not None else None
        return out

    def start(self, body: LiveRequest) -> dict[str, Any]:
        """Open the port, start the loop's stream about the present reference pose, start streaming.

        Raises:
            HTTPException: 409 a session runs already, or the loop refused the stream; 422 a port
                that cannot be opened or an unknown profile.
            NotReadyError: the loop is not up (503).
        """
        from server.scripts.driving_profile import DEFAULT_PROFILE, load_profile
        from server.scripts.live import LiveCue
        from server.scripts.udp import TelemetryReceiver
        from server.scripts.washout import ClassicalWashout

        service = self.service
        client = service._ready()
        with self._lock:
            if self._session is not None and self._session.state in ("streaming", "silent"):
                raise HTTPException(409, f"live cueing runs already on UDP port {self._session.port}: "
                                         f"DELETE /api/live first")
        try:
            profile = DEFAULT_PROFILE if body.profile == "default" else \
                load_profile(body.profile, service.config.data_path)
        except ConfigError as exc:
            raise HTTPException(422, f"profile {body.profile!r}: {exc}") from None
        neutral = tuple(float(v) for v in service._reference())
        try:
            washout = ClassicalWashout(profile, service.robot, body.period_s, neutral=np.array(neutral))
            receiver = TelemetryReceiver(body.port)
        except (ConfigError, OSError) as exc:
            raise HTTPException(422, f"port = {body.port}: cannot listen on 127.0.0.1 UDP ({exc})") from None
        cue = LiveCue(washout, receiver, stale_s=min(0.5, body.silence_s), fade_s=1.0)
        cue.start(np.array(neutral))
        reply = client.start_stream(np.array(neutral), timeout_s=body.timeout_s, fade_s=body.fade_s)
        if isinstance(reply, commands.Reject):
            receiver.close()
            raise HTTPException(409, f"the loop refused the stream: {reply.reason}")
        session = _Session(receiver.port, body.profile, body.period_s, body.silence_s, neutral,  # type: ignore[arg-type]
                           receiver=receiver)
        service._note_motion(f"live telemetry cue: UDP port {receiver.port}, profile {body.profile}",
                             f"live:{body.profile}", "stream")
        session.thread = threading.Thread(target=self._run, args=(session, cue, client), daemon=True,
                                          name="prs3-console-live")
        with self._lock:
            self._session = session
        session.thread.start()
        service._after(reply)
        log.info("live cueing on UDP 127.0.0.1:%d, profile %s", receiver.port, body.profile)
        return session.to_dict()

    def stop(self) -> dict[str, Any]:
        """End the session: the loop glides to neutral and holds (no park)."""
        with self._lock:
            session = self._session
        if session is None or session.state not in ("streaming", "silent"):
            return self.status()
        session.stop.set()
        if session.thread is not None:
            session.thread.join(timeout=2.0)
        client = self.service.client
        if client is not None and session.state == "stopped":
            try:
                reply = client.stop_stream(to_neutral=True)
                if isinstance(reply, commands.Reject):
                    session.reason = f"stop: {reply.reason}"
            except Exception as exc:  # the loop may be gone; its own timeout fades and parks
                session.reason = f"stop: {exc}"
        return self.status()

    def close(self) -> None:
        """Stop streaming (the console is stopping; the loop's stream times out, fades and parks)."""
        with self._lock:
            session = self._session
        if session is not None:
            session.stop.set()
            if session.thread is not None:
                session.thread.join(timeout=2.0)

    def _run(self, session: _Session, cue: Any, client: Any) -> None:
        period = session.period
        last = time.monotonic()
        heard = last  # when the last datagram came
        seen = 0
        try:
            while not session.stop.wait(period):
                now = time.monotonic()
                poses = cue.advance(now - last)
                last = now
                if cue.samples != seen:
                    seen, heard = cue.samples, now
                if now - heard > session.silence:
                    session.state = "silent"
                    session.reason = (f"no telemetry for {now - heard:.3g} s (silence_s {session.silence:g} s): "
                                      f"streaming stopped, the loop fades to neutral and parks")
                    log.info("live cueing: %s", session.reason)
                    return
                if poses:
                    t, pose = poses[-1]
                    reply = client.stream_pose(t, pose)
                    if isinstance(reply, commands.Reject):
                        session.refused += 1
                        session.last_refusal = reply.reason
                        status = self.service.loop_status()
                        stream = getattr(status, "stream", None) if status is not None else None
                        if (stream is not None and stream.phase in _ENDED) or "no stream" in reply.reason:
                            session.state, session.reason = "ended", f"the loop's stream ended: {reply.reason}"
                            return
                    else:
                        session.sent += 1
            session.state = "stopped"
        except Exception as exc:  # the loop is gone or frozen: it fades and parks by itself
            session.state, session.reason = "ended", f"{type(exc).__name__}: {exc}"
            log.warning("live cueing ended: %s", session.reason)
        finally:
            session.receiver.close()


def live_router(live: LiveService, operator: Callable[..., Any]) -> APIRouter:
    """``/api/live``: start (token and lease), status (public), stop (token and lease)."""
    router = APIRouter(tags=["scripts"])
    OPERATOR = Depends(operator)

    @router.get("/api/live")
    def live_status() -> dict[str, Any]:
        """The live cueing session: port, datagrams, poses sent and refused, the loop's stream phase."""
        return live.status()

    @router.post("/api/live")
    def live_start(body: Annotated[LiveRequest, Body()], who: Any = OPERATOR) -> dict[str, Any]:
        """Cue UDP telemetry (JSON or binary datagrams on 127.0.0.1) live through the loop's streamed reference."""
        return live.start(body)  # NotReadyError: the app's 503

    @router.delete("/api/live")
    def live_stop(who: Any = OPERATOR) -> dict[str, Any]:
        """End live cueing: glide to neutral and hold."""
        return live.stop()

    return router
