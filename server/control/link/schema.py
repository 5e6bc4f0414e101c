"""The contracts the console uses, as pydantic models and JSON schema (front end only).

The commands, replies, loop status and history sample are defined once, as the stdlib
dataclasses of :mod:`~server.control.link.commands`, :mod:`~server.control.link.status` and
:mod:`~server.control.link.sample` (the loop process never imports pydantic). This module
derives from them, for the web front end:

- :data:`COMMAND_ADAPTER`: a union of the console's commands discriminated by ``kind``;
  :func:`parse_command` validates JSON from the console into the command's dataclass
  (strict types: no bool for a number, no text for a number), then runs the command's own
  validation; every problem is a :class:`~server.errors.CommandError` naming the field.
- :data:`REPLY_ADAPTER`: the replies, discriminated by ``reply`` (``ack``, ``reject``,
  ``status``); :func:`reply_json` writes one.
- :data:`STATUS_ADAPTER` (:class:`LoopStatus`) and :data:`SAMPLE_ADAPTER` (:class:`Sample`).

:func:`export_schema` writes their JSON schemas into ``web/schema/`` (``python -m
server.control.link.schema`` rewrites them); a guard test regenerates them and compares
byte for byte, so the page and the server cannot drift. :class:`RunTrajectory` is not a
console command: trajectories are planned on the front end and cross through shared memory.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    TypeAdapter,
    ValidationError,
    create_model,
)

from server.control.link import commands
from server.control.link.sample import Sample
from server.control.link.status import LoopStatus
from server.errors import CommandError

__all__ = ["COMMAND_ADAPTER", "COMMAND_MODELS", "CONSOLE_COMMANDS", "REPLY_ADAPTER", "SAMPLE_ADAPTER", "SCHEMA_DIR",
           "STATUS_ADAPTER", "export_schema", "main", "parse_command", "reply_json", "schemas"]

CONSOLE_COMMANDS: tuple[type[commands.Command], ...] = tuple(
    cls for cls in commands.COMMANDS.values() if cls is not commands.RunTrajectory)
"""The commands the console sends as JSON (every command but RunTrajectory)."""

SCHEMA_DIR = Path(__file__).resolve().parents[3] / "web" / "schema"
"""Where the exported schemas live (``web/schema/`` of the repository)."""

_SCALARS: dict[Any, Any] = {bool: Annotated[bool, Strict()], int: Annotated[int, Strict()],
                            float: Annotated[float, Strict(), Field(allow_inf_nan=False)],
                            str: Annotated[str, Strict()]}


def _strict(hint: Any) -> Any:
    """The field type with strict scalars (a bool is not a number, a number not a string)."""
    if hint in _SCALARS:
        return _SCALARS[hint]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        return tuple[tuple(Ellipsis if a is Ellipsis else _strict(a) for a in args)]  # type: ignore[misc]
    if origin in (Union, types.UnionType):
        return Union[tuple(_strict(a) for a in args)]  # noqa: UP007 - built at run time (Annotated has no |)
    return hint


def _command_model(cls: type[commands.Command]) -> type[BaseModel]:
    """A pydantic model of ``cls``'s fields, tagged ``kind: Literal[cls.kind]``."""
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {"kind": (Literal[cls.kind], ...)}
    for f in dataclasses.fields(cls):
        default = ... if f.default is dataclasses.MISSING else f.default
        fields[f.name] = (_strict(hints[f.name]), default)
    config = ConfigDict(extra="forbid", title=cls.__name__)
    model = create_model(cls.__name__, __config__=config, __doc__=(cls.__doc__ or "").strip(), **fields)
    return model


COMMAND_MODELS: Mapping[str, type[BaseModel]] = {cls.kind: _command_model(cls) for cls in CONSOLE_COMMANDS}
"""A pydantic model of each console command, by kind."""

COMMAND_ADAPTER: TypeAdapter[Any] = TypeAdapter(
    Annotated[Union[tuple(COMMAND_MODELS.values())], Field(discriminator="kind")])  # type: ignore[arg-type]  # noqa: UP007
"""Validates a console command (JSON or a mapping) into its model."""


def _errors(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False, include_input=False):
        loc = ".".join(str(p) for p in err["loc"]) or "command"
        parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts[:8])


def parse_command(data: str | bytes | Mapping[str, Any]) -> commands.Command:
    """A console command (JSON text or the decoded mapping) as its command dataclass.

    Raises:
        CommandError: the JSON is malformed, the ``kind`` unknown, a field missing, extra,
            of the wrong type (each named by its path), or the command's own validation
            refuses a value (field, unit and bound named).
    """
    try:
        model = (COMMAND_ADAPTER.validate_json(data) if isinstance(data, (str, bytes))
                 else COMMAND_ADAPTER.validate_python(data))
    except ValidationError as exc:
        estop = _estop_of(data)
        if estop is not None:
            return estop
        raise CommandError(f"malformed command: {_errors(exc)}") from None
    values = {k: v for k, v in model.model_dump().items() if k != "kind"}
    cls = commands.COMMANDS[model.kind]
    return cls(**_as_tuples(values))


def _estop_of(data: str | bytes | Mapping[str, Any]) -> commands.EStop | None:
    """An e-stop whatever else its fields hold (never refused: its cause is coerced), else None."""
    try:
        obj = json.loads(data) if isinstance(data, (str, bytes)) else data
    except (ValueError, RecursionError):
        return None
    if isinstance(obj, Mapping) and obj.get("kind") == commands.EStop.kind:
        return commands.EStop.of(obj.get("cause"), obj.get("id", -1))
    return None


def _as_tuples(value: Any) -> Any:
    """model_dump gives tuples back as tuples; nested lists (none today) would become tuples too."""
    if isinstance(value, dict):
        return {k: _as_tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(_as_tuples(v) for v in value)
    return value


class _Ack(BaseModel):
    """The command was accepted (and carried out or started); ``message`` may say how."""

    model_config = ConfigDict(extra="forbid", title="Ack")
    reply: Literal["ack"]
    id: int
    kind: str
    message: str = ""


class _Reject(BaseModel):
    """The command was refused; ``reason`` says why (state, limit, malformed field)."""

    model_config = ConfigDict(extra="forbid", title="Reject")
    reply: Literal["reject"]
    id: int
    kind: str
    reason: str


class _StatusReply(BaseModel):
    """The answer to a status query: the loop's status."""

    model_config = ConfigDict(extra="forbid", title="StatusReply")
    reply: Literal["status"]
    id: int
    kind: str
    status: LoopStatus


REPLY_ADAPTER: TypeAdapter[Any] = TypeAdapter(Annotated[_Ack | _Reject | _StatusReply, Field(discriminator="reply")])
"""Validates a reply's JSON (the console's side of :func:`reply_json`)."""

STATUS_ADAPTER: TypeAdapter[LoopStatus] = TypeAdapter(LoopStatus)
"""Validates and dumps a :class:`LoopStatus`."""

SAMPLE_ADAPTER: TypeAdapter[Sample] = TypeAdapter(Sample)
"""Validates and dumps a :class:`Sample`."""


def reply_json(reply: commands.Reply) -> str:
    """A reply as the console's JSON (tagged by ``reply``; the schema of :data:`REPLY_ADAPTER`)."""
    if isinstance(reply, commands.StatusReply):
        body: dict[str, Any] = {"status": reply.status.to_dict()}
    elif isinstance(reply, commands.Reject):
        body = {"reason": reply.reason}
    else:
        body = {"message": reply.message}
    return json.dumps({"reply": reply.reply, "id": reply.id, "kind": reply.kind, **body}, allow_nan=False)


def schemas() -> dict[str, dict[str, Any]]:
    """The JSON schema of each contract, by file stem: command, reply, loop_status, sample."""
    return {"command": COMMAND_ADAPTER.json_schema(), "reply": REPLY_ADAPTER.json_schema(),
            "loop_status": STATUS_ADAPTER.json_schema(), "sample": SAMPLE_ADAPTER.json_schema()}


def export_schema(directory: str | Path = SCHEMA_DIR) -> list[Path]:
    """Write ``<stem>.schema.json`` for each contract into ``directory`` (created); the paths written."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for stem, schema in schemas().items():
        path = out / f"{stem}.schema.json"
        path.write_text(json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n", encoding="utf-8")
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """``python -m server.control.link.schema [DIR]``: rewrite the exported schemas (default web/schema/)."""
    args = sys.argv[1:] if argv is None else argv
    for path in export_schema(args[0] if args else SCHEMA_DIR):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
