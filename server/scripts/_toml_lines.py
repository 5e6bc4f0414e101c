"""Where a key sits in a TOML text: the line numbers tomllib does not give.

A small scanner over the text (no TOML library keeps positions and none is a dependency):
it follows ``[table]`` and ``[[array.of.tables]]`` headers (the n-th ``[[segments]]`` is
``segments[n]``, counted from 1) and ``key = value`` lines, skipping multi-line strings and
arrays. Keys inside inline tables are not located: :meth:`KeyLines.line` then falls back to
the line of the nearest enclosing key or table that is.
"""

from __future__ import annotations

import re

__all__ = ["KeyLines", "syntax_error_line"]

_BARE = r'(?:[A-Za-z0-9_-]+|"[^"]*"|\'[^\']*\')'
_DOTTED = rf"{_BARE}(?:\s*\.\s*{_BARE})*"
_ARRAY_HEADER = re.compile(rf"^\s*\[\[\s*({_DOTTED})\s*\]\]")
_TABLE_HEADER = re.compile(rf"^\s*\[\s*({_DOTTED})\s*\]")
_KEY = re.compile(rf"^\s*({_DOTTED})\s*=(.*)$")
_SYNTAX_LINE = re.compile(r"at line (\d+)")
_INDEX = re.compile(r"\[\d+\]$")


def _parts(dotted: str) -> list[str]:
    return [p.strip().strip("\"'") for p in re.findall(_BARE, dotted)]


def _strip_strings(text: str) -> str:
    return re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', '""', text).split("#", 1)[0]


class KeyLines:
    """Line (1-based) of every key and table header of a TOML text, by dotted key."""

    def __init__(self, text: str) -> None:
        self.lines: dict[str, int] = {}
        arrays: dict[str, int] = {}
        table = ""
        depth = 0
        in_string: str | None = None
        for number, raw in enumerate(text.splitlines(), start=1):
            if in_string is not None:
                if raw.count(in_string) % 2 == 1:
                    in_string = None
                continue
            if depth > 0:
                clean = _strip_strings(raw)
                depth = max(0, depth + clean.count("[") - clean.count("]"))
                continue
            stripped = raw.strip()
            if not stripped or stripped.startswith("#"):
                continue
            header = _ARRAY_HEADER.match(raw)
            if header:
                parts = _parts(header.group(1))
                parent = self._path(parts[:-1], arrays)
                base = f"{parent}.{parts[-1]}" if parent else parts[-1]
                arrays[base] = arrays.get(base, 0) + 1
                table = f"{base}[{arrays[base]}]"
                self.lines.setdefault(table, number)
                self.lines.setdefault(base, number)
                continue
            header = _TABLE_HEADER.match(raw)
            if header:
                table = self._path(_parts(header.group(1)), arrays)
                self.lines.setdefault(table, number)
                continue
            key = _KEY.match(raw)
            if key:
                path = ".".join([table, *_parts(key.group(1))] if table else _parts(key.group(1)))
                self.lines.setdefault(path, number)
                value = key.group(2)
                for quote in ('"""', "'''"):
                    if value.count(quote) % 2 == 1:
                        in_string = quote
                        break
                if in_string is None:
                    clean = _strip_strings(value)
                    depth = max(0, clean.count("[") + clean.count("{") - clean.count("]") - clean.count("}"))

    @staticmethod
    def _path(parts: list[str], arrays: dict[str, int]) -> str:
        """Dotted path of a header, with the current element of every array of tables on the way."""
        path = ""
        for part in parts:
            path = f"{path}.{part}" if path else part
            if path in arrays:
                path = f"{path}[{arrays[path]}]"
        return path

    def line(self, key: str) -> int | None:
        """The line of ``key`` (e.g. ``segments[2].amplitude_deg``), else of its nearest located parent."""
        k = key
        while k:
            if k in self.lines:
                return self.lines[k]
            if _INDEX.search(k):
                k = _INDEX.sub("", k)
                continue
            k = k.rpartition(".")[0]
        return None


def syntax_error_line(message: str) -> int | None:
    """The line tomllib's ``TOMLDecodeError`` message names (``... (at line 3, column 7)``)."""
    m = _SYNTAX_LINE.search(message)
    return int(m.group(1)) if m else None
