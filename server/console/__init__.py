"""The operator console: ``prs3 serve`` (FastAPI REST + WebSocket stream, the page, the 3D view).

- :mod:`~server.console.config`: :class:`ConsoleConfig`;
- :mod:`~server.console.auth`: the operator token and the control :class:`Lease`;
- :mod:`~server.console.models`: the wire models (REST and stream);
- :mod:`~server.console.service`: :class:`LoopService`, the console's handle on the loop;
- :mod:`~server.console.stream`: :class:`StreamHub`, one shared-memory reader for every page;
- :mod:`~server.console.runs_api`: the runs catalog, compare, export and replay endpoints;
- :mod:`~server.console.replay`: the replay clock and the replay robot's poses;
- :mod:`~server.console.twin_api`: the digital-twin and gain-sweep endpoints;
- :mod:`~server.console.app`: :func:`create_app`;
- :mod:`~server.console.runner`: :class:`ConsoleRuntime` (in-process) and :func:`run_console`.
"""

from server.console.app import create_app
from server.console.auth import Lease, LeaseInfo, OperatorToken, load_token, token_matches
from server.console.config import ConsoleConfig, default_data_dir, default_token_file
from server.console.runner import ConsoleRuntime, run_console
from server.console.service import LoopService, resolve_robot_file
from server.console.stream import StreamHub

__all__ = [
    "ConsoleConfig",
    "ConsoleRuntime",
    "Lease",
    "LeaseInfo",
    "LoopService",
    "OperatorToken",
    "StreamHub",
    "create_app",
    "default_data_dir",
    "default_token_file",
    "load_token",
    "resolve_robot_file",
    "run_console",
    "token_matches",
]
