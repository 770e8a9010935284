"""Output formats of ``ppme-lint``: ``text`` (ruff style), ``json``, ``sarif`` (2.1.0) and
``github`` (workflow annotations). Each module has ``render(reports) -> str``; a report is
one file's display path and its findings. Formats are imported only when used."""

from __future__ import annotations

import importlib
from ..diagnostics import Diagnostic

FORMATS = {
    "text": "text",
    "json": "json_format",
    "sarif": "sarif",
    "github": "github",
}


class FileReport:
    __slots__ = ("path", "diagnostics")

    def __init__(self, path: str, diagnostics: list[Diagnostic] | None = None):
        self.path = path  # as shown to the user (relative paths stay relative)
        self.diagnostics = list(diagnostics or ())


def start(d: Diagnostic) -> tuple[int, int]:
    """1-based start; a finding without a position (an internal error) points at 1:1."""
    return max(d.span.line, 1), max(d.span.col, 1)


def end(d: Diagnostic) -> tuple[int, int]:
    line, col = start(d)
    e = (d.span.end_line, d.span.end_col)
    return max(e, (line, col))


def render(fmt: str, reports: list[FileReport]) -> str:
    module = importlib.import_module(f"{__name__}.{FORMATS[fmt]}")
    return module.render(reports)
