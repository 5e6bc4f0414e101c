"""Running a coroutine from a test, also beside Playwright's event loop."""

from __future__ import annotations

import asyncio
import threading
from typing import Any


def run_async(coro: Any) -> Any:
    """``asyncio.run`` on a thread of its own: the browser tests' Playwright (a session fixture) keeps an
    event loop running on the main thread, and asyncio.run refuses to start beside it."""
    result: dict[str, Any] = {}

    def target() -> None:
        try:
            result["value"] = asyncio.run(coro)
        except BaseException as exc:
            result["error"] = exc

    thread = threading.Thread(target=target)
    thread.start()
    thread.join()
    if "error" in result:
        raise result["error"]
    return result.get("value")
