"""The ``parse`` pass: source text -> ``ctx.program``; and ``decode_source`` (bytes -> text).

The P-family rules are defined in ``ppme_analysis.syntax.rules`` (next to the parser that
reports them) and re-exported here, so importing this pass registers them.
"""

from __future__ import annotations

from ..diagnostics import Diagnostic
from ..ir import Span
from ..syntax.rules import (  # noqa: F401  (re-exported: the P family)
    P_RULES,
    BadBoundaryAxis,
    BadIndentation,
    FileTooLarge,
    InvalidCharacter,
    InvalidEncoding,
    InvalidNumber,
    MalformedEquation,
    MalformedOperator,
    NestingTooDeep,
    NulByte,
    StatementTooLong,
    SyntaxError_,
    UnclosedBracket,
    UnexpectedEOF,
    UnknownReduction,
    UnterminatedString,
)
from . import Context, Pass

MAX_SOURCE_BYTES = 5_000_000
MAX_ENCODING_DIAGS = 10  # a binary file would otherwise give one diagnostic per byte
MAX_NUL_DIAGS = 10


def _position(text: str, index: int) -> tuple[int, int]:
    """1-based (line, column in code points) of ``text[index]``."""
    line = text.count("\n", 0, index) + 1
    nl = text.rfind("\n", 0, index)
    return line, index - nl


def decode_source(data: bytes | str) -> tuple[str, list[Diagnostic]]:
    """The text of a file: UTF-8 with a BOM dropped.

    Undecodable bytes give P005 (with the line and column of the first bad byte of each
    run) and are replaced by U+FFFD; NUL characters give P006 and are read as spaces, so
    positions stay exact and the rest of the file is still checked. A file larger than
    5 MB gives P007 and the empty text.
    """
    diags: list[Diagnostic] = []
    size = len(data)
    if isinstance(data, str) and size * 4 > MAX_SOURCE_BYTES:  # a str may be larger in UTF-8
        size = len(data.encode("utf-8", "surrogatepass"))
    if size > MAX_SOURCE_BYTES:
        diags.append(FileTooLarge(Span(1, 1, 1, 1), size=size, limit=MAX_SOURCE_BYTES))
        return "", diags
    if isinstance(data, str):
        text = data
    else:
        if data.startswith(b"\xef\xbb\xbf"):
            data = data[3:]
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = _decode_with_diags(data, diags)
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        count = text.count("\x00")
        index = -1
        for k in range(min(count, MAX_NUL_DIAGS)):
            index = text.index("\x00", index + 1)
            line, col = _position(text, index)
            diags.append(NulByte(Span(line, col, line, col + 1)))
        text = text.replace("\x00", " ")
    return text, diags


def _decode_with_diags(data: bytes, diags: list[Diagnostic]) -> str:
    parts: list[str] = []
    pos = 0
    line, col = 1, 1  # position of data[pos] in the decoded text
    reported = 0
    total_bad = 0
    while pos < len(data):
        try:
            chunk = data[pos:].decode("utf-8")
            parts.append(chunk)
            break
        except UnicodeDecodeError as e:
            good = data[pos : pos + e.start].decode("utf-8")
            parts.append(good)
            nl = good.count("\n")
            if nl:
                line += nl
                col = len(good) - good.rfind("\n")
            else:
                col += len(good)
            bad = data[pos + e.start : pos + e.end]
            total_bad += 1
            if reported < MAX_ENCODING_DIAGS:
                diags.append(
                    InvalidEncoding(
                        Span(line, col, line, col + 1),
                        message=f"invalid UTF-8 byte{'s' if len(bad) > 1 else ''} "
                        + " ".join(f"0x{b:02X}" for b in bad)
                        + " (is the file saved as UTF-8?)",
                    )
                )
                reported += 1
            parts.append("\ufffd")
            col += 1
            pos += e.end
            if reported >= MAX_ENCODING_DIAGS:
                # the rest at C speed; positions are no longer needed
                parts.append(data[pos:].decode("utf-8", "replace"))
                break
    return "".join(parts)


class ParsePass(Pass):
    name = "parse"
    requires = ()
    provides = "ctx.program: the IR of the source (None only when nothing could be read)"

    def apply(self, ctx: Context) -> None:
        from ..syntax.parser import parse

        if any(d.code == FileTooLarge.code for d in ctx.diagnostics):
            ctx.program = None
            return
        if len(ctx.source) > MAX_SOURCE_BYTES:  # text handed over without decode_source
            ctx.report(FileTooLarge(Span(1, 1, 1, 1), size=len(ctx.source), limit=MAX_SOURCE_BYTES))
            ctx.program = None
            return
        program, diags = parse(ctx.source)
        # a replaced bad byte or NUL was reported already by decode_source
        seen = {(d.span.line, d.span.col) for d in ctx.diagnostics if d.code in (InvalidEncoding.code, NulByte.code)}
        failed = []
        for d in diags:
            if d.code == InvalidCharacter.code and (d.span.line, d.span.col) in seen:
                continue
            ctx.report(d)
            failed.append(d.span)
        ctx.program = program
        ctx.facts["parse"] = {"errors": failed}
