"""Applying diagnostics' fixes (text edits) to source text, and writing files atomically.

Spans are 1-based lines and columns in Unicode code points, the end column exclusive
(docs/architecture.md). A fix is applied whole or not at all; fixes whose edits overlap an
already chosen fix wait for the next round (the caller re-lints and tries again), as ruff
does.
"""

from __future__ import annotations

import os
import stat
import tempfile
from typing import Iterable

from .diagnostics import Diagnostic, Fix, TextEdit


class EditError(ValueError):
    """An edit that does not fit the text (overlapping, reversed)."""


class LineIndex:
    """Maps (line, column) to offsets in one text. A ``\\r`` before ``\\n`` belongs to the
    line break, so a column past the line's end lands before it."""

    def __init__(self, text: str):
        self.text = text
        self.starts = [0]
        pos = text.find("\n")
        while pos >= 0:
            self.starts.append(pos + 1)
            pos = text.find("\n", pos + 1)

    def line_end(self, index: int) -> int:
        """Offset of the end of line ``index`` (0-based), before its line break."""
        if index + 1 < len(self.starts):
            end = self.starts[index + 1] - 1
            if end > self.starts[index] and self.text[end - 1] == "\r":
                end -= 1
            return end
        return len(self.text)

    def offset(self, line: int, col: int) -> int:
        if line < 1:
            return 0
        if line > len(self.starts):
            return len(self.text)
        start = self.starts[line - 1]
        return min(start + max(col, 1) - 1, self.line_end(line - 1))


def _offsets(index: LineIndex, edit: TextEdit) -> tuple[int, int]:
    s = edit.span
    a = index.offset(s.line, s.col)
    b = index.offset(s.end_line, s.end_col)
    if b < a:
        raise EditError(f"edit ends before it starts: {s}")
    return a, b


def _conflicts(a: int, b: int, taken: list[tuple[int, int]]) -> bool:
    for c, d in taken:
        if a < d and c < b:  # ranges overlap
            return True
        if a == b == c == d:  # two insertions at one point: order would be a guess
            return True
    return False


def apply_edits(text: str, edits: Iterable[TextEdit]) -> str:
    """The text with all edits made; raises EditError when two edits overlap."""
    index = LineIndex(text)
    ranges = sorted(((*_offsets(index, e), e.new_text) for e in edits), key=lambda r: (r[0], r[1]))
    taken: list[tuple[int, int]] = []
    for a, b, _ in ranges:
        if _conflicts(a, b, taken):
            raise EditError("overlapping edits")
        taken.append((a, b))
    out, pos = [], 0
    for a, b, new in ranges:
        out.append(text[pos:a])
        out.append(new)
        pos = b
    out.append(text[pos:])
    return "".join(out)


def safe_fix(diag: Diagnostic) -> Fix | None:
    """The fix ``--fix`` applies for a finding: its first safe one."""
    for f in diag.fixes:
        if f.safe and f.edits:
            return f
    return None


def apply_fixes(text: str, diagnostics: Iterable[Diagnostic]) -> tuple[str, list[Diagnostic]]:
    """Apply the safe fix of every finding that does not collide with one applied before
    (in source order). Returns the new text and the findings whose fix was applied."""
    index = LineIndex(text)
    taken: list[tuple[int, int]] = []
    chosen: list[TextEdit] = []
    fixed: list[Diagnostic] = []
    for diag in sorted(diagnostics, key=Diagnostic.sort_key):
        fix = safe_fix(diag)
        if fix is None:
            continue
        try:
            ranges = [_offsets(index, e) for e in fix.edits]
        except EditError:
            continue
        mine: list[tuple[int, int]] = []
        for a, b in ranges:
            if _conflicts(a, b, taken) or _conflicts(a, b, mine):
                break
            mine.append((a, b))
        else:
            taken += mine
            chosen += fix.edits
            fixed.append(diag)
    if not chosen:
        return text, []
    new = apply_edits(text, chosen)
    if new == text:
        return text, []
    return new, fixed


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Replace a file's contents so that readers see the old or the new file, never half:
    write a temporary file in the same folder, flush it to disk, then ``os.replace``.
    Keeps the file's permission bits; a symbolic link keeps pointing at the edited file."""
    real = os.path.realpath(path)
    folder = os.path.dirname(real) or "."
    try:
        mode = stat.S_IMODE(os.stat(real).st_mode)
    except FileNotFoundError:
        mode = None
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(real) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, real)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _lines(text: str) -> list[str]:
    # Only "\n" breaks lines (as in spans); str.splitlines would also split at \x0c, \u2028...
    parts = text.split("\n")
    return [p + "\n" for p in parts[:-1]] + ([parts[-1]] if parts[-1] else [])


def unified_diff(old: str, new: str, path: str) -> str:
    import difflib

    lines = difflib.unified_diff(
        _lines(old),
        _lines(new),
        fromfile=f"a/{path}" if path != "-" else "-",
        tofile=f"b/{path}" if path != "-" else "-",
    )
    # A last line without a line break is marked as diff(1) and git do.
    return "".join(l if l.endswith("\n") else l + "\n\\ No newline at end of file\n" for l in lines)
