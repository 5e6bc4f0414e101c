"""``prs3 serve``: the operator console (web page, REST API, live stream, 3D view) on the virtual or the real robot.

Prints one line ``console: http://HOST:PORT/`` and one saying where the operator token is
(its file, never the token), then runs until Ctrl-C or SIGTERM: the platform is parked,
0 V written and the amplifiers switched off, the recording closed and the ports freed.
Every motion is recorded as a run in the runs catalog of ``--data-dir`` (default
``$PRS3_DATA_DIR`` or the user's data directory; ``prs3 runs list`` reads it).
"""

from __future__ import annotations

import argparse

from server.cli._common import ARGUMENT_ERROR, add_robot_argument, fail

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the operator console (web page, API, live 3D) on the robot")
    add_robot_argument(p)
    p.add_argument("--model", metavar="FILE", default=None, help="identified model file (default: nominal dynamics)")
    p.add_argument("--backend", choices=("sim", "comedi"), default=None,
                   help="I/O backend (default: the robot file's [hardware] backend; the default robot is virtual)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000; 0: any free port)")
    p.add_argument("--token-file", metavar="PATH", default=None,
                   help="operator token file (default ~/.config/prs3/token; created mode 0600 on the first start; "
                        "PRS3_TOKEN overrides)")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="data directory: the runs catalog (DIR/catalog.sqlite, read by prs3 runs) and every "
                        "motion's run file (DIR/runs/); default $PRS3_DATA_DIR, else the user's data directory "
                        "(~/.local/share/prs3)")
    p.add_argument("--no-realtime", action="store_true", help="run the loop without real-time settings")
    p.add_argument("--loop-name", default="prs3_console",
                   help="the control loop's shared-state name (default prs3_console; another one runs a second "
                        "console beside the first, as the tests do)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from server.console.config import ConsoleConfig
    from server.console.runner import run_console
    from server.errors import ConfigError

    try:
        config = ConsoleConfig(host=args.host, port=args.port, robot_file=args.robot, model_file=args.model,
                               backend=args.backend, token_file=args.token_file, data_dir=args.data_dir,
                               realtime=not args.no_realtime, loop_name=args.loop_name)
    except ConfigError as exc:
        return fail(str(exc), as_json=False, reason="argument", code=ARGUMENT_ERROR)
    return run_console(config)
