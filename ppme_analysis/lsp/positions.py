"""Between ppme spans and LSP positions.

ppme spans are 1-based lines and columns counted in Unicode code points, the end column
exclusive (docs/architecture.md). LSP positions are 0-based, and their ``character`` counts
code units of the encoding agreed at initialisation: UTF-16 unless the client offers another
(``general.positionEncodings``). ``γ`` and ``∇`` are one UTF-16 unit each, but a character
outside the Basic Multilingual Plane (``𝜈``, an emoji) is two, so a column after it differs.

Lines are split at ``\\n`` only, as ppme's spans are; a ``\\r`` before it stays at the end of
its line, where it shifts no column that a span can name.
"""

from __future__ import annotations

from lsprotocol import types as lsp

from ..ir import Span

UTF8, UTF16, UTF32 = "utf-8", "utf-16", "utf-32"


def _units(ch: str, encoding: str) -> int:
    o = ord(ch)
    if encoding == UTF32:
        return 1
    if encoding == UTF8:
        return 1 if o < 0x80 else 2 if o < 0x800 else 3 if o < 0x10000 else 4
    return 2 if o > 0xFFFF else 1


def units_of(text: str, encoding: str) -> int:
    """Length of ``text`` in the encoding's code units."""
    if encoding == UTF32 or text.isascii():
        return len(text)
    return sum(_units(c, encoding) for c in text)


def split_lines(text: str) -> list[str]:
    return text.split("\n")


class LineMap:
    """One text's lines, for converting positions both ways."""

    __slots__ = ("lines", "encoding")

    def __init__(self, text: str, encoding: str = UTF16):
        self.lines = split_lines(text)
        self.encoding = str(encoding or UTF16)

    def _line(self, index: int) -> str:
        line = self.lines[index]
        return line[:-1] if line.endswith("\r") else line

    # ---- ppme (1-based code points) -> LSP
    def position(self, line: int, col: int) -> lsp.Position:
        if line < 1:
            return lsp.Position(0, 0)
        if line > len(self.lines):  # past the end: the end of the last line
            last = len(self.lines) - 1
            return lsp.Position(last, units_of(self._line(last), self.encoding))
        text = self._line(line - 1)
        prefix = text[: max(col, 1) - 1]
        return lsp.Position(line - 1, units_of(prefix, self.encoding))

    def range(self, span: Span) -> lsp.Range:
        if not span.line:
            return lsp.Range(lsp.Position(0, 0), lsp.Position(0, 0))
        start = self.position(span.line, span.col)
        end = self.position(span.end_line, span.end_col)
        if (end.line, end.character) < (start.line, start.character):
            end = start
        return lsp.Range(start, end)

    # ---- LSP -> ppme
    def ppme_position(self, pos: lsp.Position) -> tuple[int, int]:
        """(line, col) of an LSP position, 1-based code points; a character inside a
        surrogate pair (or a UTF-8 sequence) lands on that code point."""
        if pos.line >= len(self.lines):
            last = len(self.lines)
            return last, len(self._line(last - 1)) + 1
        text = self._line(pos.line)
        if self.encoding == UTF32:
            return pos.line + 1, min(pos.character, len(text)) + 1
        seen = 0
        for i, ch in enumerate(text):
            if seen >= pos.character:
                return pos.line + 1, i + 1
            seen += _units(ch, self.encoding)
            if seen > pos.character:
                return pos.line + 1, i + 1
        return pos.line + 1, len(text) + 1

    def offset(self, line: int, col: int) -> int:
        """Offset into the text of a 1-based (line, col)."""
        line = min(max(line, 1), len(self.lines))
        start = sum(len(l) + 1 for l in self.lines[: line - 1])
        return start + min(max(col, 1) - 1, len(self._line(line - 1)))


def span_key(span: Span) -> tuple[int, int, int, int]:
    return (span.line, span.col, span.end_line, span.end_col)
