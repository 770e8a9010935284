"""GitHub Actions workflow commands: one ``::error``/``::warning``/``::notice`` per finding,
shown as annotations on the pull request's diff."""

from __future__ import annotations

from . import end, start

LEVEL = {"error": "error", "warning": "warning", "info": "notice"}


def _data(s: str) -> str:
    # escaping rules of the workflow-command format (actions/toolkit, command.ts)
    return s.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _prop(s: str) -> str:
    return _data(s).replace(":", "%3A").replace(",", "%2C")


def line(path: str, d) -> str:
    ln, col = start(d)
    end_line, end_col = end(d)
    props = (
        f"file={_prop(path)},line={ln},col={col},endLine={end_line},endColumn={end_col},"
        f"title={_prop(d.code)}"
    )
    return f"::{LEVEL.get(d.severity, 'error')} {props}::{_data(d.message)}"


def render(reports) -> str:
    return "".join(line(r.path, d) + "\n" for r in reports for d in r.diagnostics)
