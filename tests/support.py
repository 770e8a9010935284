"""Helpers the pass tests share: run the pipeline on a snippet, pick findings, and find
positions and apply fixes by plain string arithmetic (independently of the parser)."""

from __future__ import annotations

import textwrap

from ppme_analysis.pipeline import check


def lint(src: str):
    """The lint pipeline's context for a dedented snippet."""
    return check(textwrap.dedent(src), stop_after="liveness")


def found(ctx, family: str):
    """Sorted (line, code) of the findings whose code starts with ``family``."""
    return sorted((d.span.line, d.code) for d in ctx.diagnostics if d.code.startswith(family))


def line_of(src: str, needle: str) -> int:
    """1-based line of the first line containing needle (in the dedented source)."""
    for i, line in enumerate(textwrap.dedent(src).split("\n"), start=1):
        if needle in line:
            return i
    raise AssertionError(needle)


def position_of(src: str, needle: str, nth: int = 0, offset: int = 0) -> tuple[int, int]:
    """(line, column), 1-based, of the ``nth`` occurrence of ``needle`` in ``src`` plus
    ``offset`` characters."""
    i = -1
    for _ in range(nth + 1):
        i = src.index(needle, i + 1)
    i += offset
    return src.count("\n", 0, i) + 1, i - (src.rfind("\n", 0, i) + 1) + 1


def apply_fix(src: str, fix) -> str:
    """Apply a fix's edits (1-based lines and columns, end exclusive) to the text."""
    lines = src.split("\n")
    starts = [0]
    for line in lines:
        starts.append(starts[-1] + len(line) + 1)

    def offset(line, col):
        return starts[line - 1] + col - 1

    out = src
    for e in sorted(fix.edits, key=lambda e: (e.span.line, e.span.col), reverse=True):
        a, b = offset(e.span.line, e.span.col), offset(e.span.end_line, e.span.end_col)
        out = out[:a] + e.new_text + out[b:]
    return out


def typed(src: str):
    """The context after names and types."""
    return check(src, stop_after="types")


def typed_findings(src: str) -> list[tuple[str, int, int]]:
    return [(d.code, d.span.line, d.span.col) for d in typed(src).diagnostics]


def typed_codes(src: str) -> list[str]:
    return [d.code for d in typed(src).diagnostics]
