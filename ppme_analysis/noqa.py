"""``# noqa`` comments: silence findings on one line (shared by ``ppme-lint`` and ``ppme-lsp``).

``# noqa`` silences every finding that starts on its line; ``# noqa: U001, T002`` (codes
separated by commas or spaces) only those codes. As in ruff, a ``# noqa:`` followed by no
valid code silences nothing, so a typo never hides everything. The directive may follow
other comment text (``# (4)  # noqa: U001``); a ``#`` inside a string is not a comment.
"""

from __future__ import annotations

import re
from typing import Iterable

ALL = "*"  # the blanket directive

_NOQA = re.compile(r"#\s*noqa(?P<colon>\s*:\s*(?P<codes>[A-Za-z]+[0-9]+(?:[\s,]+[A-Za-z]+[0-9]+)*)?)?", re.I)
_CODE = re.compile(r"[A-Za-z]+[0-9]+")


def comment_start(line: str) -> int:
    """Index of the ``#`` that starts the line's comment, -1 if none (strings skipped)."""
    in_string = False
    i, n = 0, len(line)
    while i < n:
        ch = line[i]
        if in_string:
            if ch == "\\":
                i += 1
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch == "#":
            return i
        i += 1
    return -1


def parse_line(line: str):
    """``None`` (no directive), ``ALL``, or the frozenset of codes a line's noqa names."""
    start = comment_start(line)
    if start < 0:
        return None
    m = _NOQA.search(line, start)
    if m is None:
        return None
    if m.group("colon") is None:
        return ALL
    if m.group("codes") is None:
        return None  # "# noqa:" with nothing usable after it
    return frozenset(c.upper() for c in _CODE.findall(m.group("codes")))


def directives(source: str) -> dict[int, object]:
    """1-based line number -> what the line's ``# noqa`` silences."""
    out: dict[int, object] = {}
    if "noqa" not in source.lower():  # the common case: no directive at all
        return out
    for number, line in enumerate(source.split("\n"), start=1):
        if "#" in line:
            d = parse_line(line)
            if d is not None:
                out[number] = d
    return out


def is_silenced(code: str, line: int, table: dict[int, object]) -> bool:
    d = table.get(line)
    return d is not None and (d is ALL or code in d)


def split(diagnostics: Iterable, source: str) -> tuple[list, list]:
    """(kept, silenced) diagnostics of one file, by their start line."""
    table = directives(source)
    kept, silenced = [], []
    for d in diagnostics:
        (silenced if is_silenced(d.code, d.span.line, table) else kept).append(d)
    return kept, silenced
