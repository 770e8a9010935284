"""Source text -> IR (``ppme_analysis.ir``), with a span on every node.

The grammar is ``ppme.lark``; lark builds its LALR(1) table and the per-rule callbacks,
which lower straight to IR nodes (an inline transformer: no parse tree is kept). The table
and a description of each callback are cached on disk (see ``_tables``), so a process that
finds the cache never imports lark (a quarter of a cold ``ppme-lint``). Three pieces are
ours, for speed and for messages:

- ``PpmeLexer``: one master regex per token, contextual keywords decided from the
  parser state (as lark's contextual lexer does), INDENT/DEDENT, nesting limits; a test
  checks that it yields exactly the tokens of lark's own lexer on the grammar;
- ``_Driver``: a lean LALR loop over lark's table and callbacks;
- expressions: the grammar reads an operand/operator sequence and ``_Lower._climb`` builds
  the tree by precedence, iteratively;
- the expression fast path (``_expression_fast_path``): where the parser expects an
  expression, the lexer reads the whole expression itself and hands the parser its IR
  node as one token (a goto on ``expr``). It builds what the LALR parser and ``_Lower``
  would build, and leaves anything it does not cover, and every error, to them, so the
  IR and the diagnostics are the same with it and without it (a test checks both);
- the statement fast path (``_statement_fast_path``), the same idea one level up: a
  ``let NAME = expr`` or ``target op= expr`` line (the commonest lines) is read whole, in
  one pass over its tokens, and given to the driver as one token carrying the statement;
  the parse table gets a state for it that accepts what the LALR parser's state after
  the line accepts, and a run of lets in one block is added to the block's list directly
  (``_let_lane``; the lexer does that itself for the lets after the first, with no token
  and no trip through the driver); where another let follows directly at the same
  indentation, one regex match reads the newline, that ``let`` and its header with the
  end of the line before (``next_let``). A line with anything else (a type, a unit, ∇ ∂ √, a
  reduction, a bracket left open at the end of the line, any error) goes the usual way.

The hot path (a token, a reduction, a node each cost a few microseconds, and a long
program has 100,000s of them) avoids generic machinery: spans and the expression nodes
are made by ``_mkspan`` and ``_node_factory`` rather than the dataclass constructors
(the statement fast path's nodes with their one-line span in one call),
lark's child filters are specialised by shape (``_compiled_filter``), one-child
reductions replace the top of the stacks in place, and the lexer scans with one
``re`` scanner. ``tests/test_parser_speed_equivalence.py`` checks each against the
plain form.

Nothing recurses over the input, so ``"(" * 100000`` or ``"1+" * 200000`` cannot hit
Python's recursion limit; depth and length limits give P004/P016 diagnostics instead of
trees too deep for the passes or unbounded work.

Error recovery: when a file does not parse, the items finished before the error are kept
and every later top-level item (a line beginning in column 1 up to the next one) is parsed
on its own, so one bad item does not hide errors in the others. Every diagnostic has an
absolute position (1-based line, column in code points, end exclusive).
"""

from __future__ import annotations

import gc
import marshal
import os
import sys
import threading
import zlib
from fractions import Fraction
from pathlib import Path

import re

from .. import ir
from ..ir import IfExp
from ..diagnostics import Diagnostic
from . import rules as R

GRAMMAR_PATH = Path(__file__).with_name("ppme.lark")

MAX_PAREN_DEPTH = 100  # open ( and [ at once
MAX_INDENT_DEPTH = 50  # nested blocks
MAX_EXPR_DEPTH = 150  # IR expression tree depth (passes may walk expressions recursively)
MAX_LINE_TOKENS = 5000  # tokens in one logical line: bounds the time spent on junk

_SUPERSCRIPT_DIGITS = {c: i for i, c in enumerate("⁰¹²³⁴⁵⁶⁷⁸⁹")}
_UNICODE_CMP = {"≤": "<=", "≥": ">=", "≠": "!="}
_POW = {"^": "^", "**": "^"}
_AXES = ir.AXES
# precedence of the infix operators (higher binds tighter); 9 (^) is right-associative,
# 5 (comparisons) non-associative, the rest left-associative
_INFIX_PREC = {
    "or": 2, "and": 3,
    "<": 5, "<=": 5, ">": 5, ">=": 5, "==": 5, "!=": 5, "≤": 5, "≥": 5, "≠": 5,
    "+": 6, "-": 6,
    "*": 7, "/": 7, "·": 7, "×": 7,
    "^": 9, "**": 9,
}


def _misplaced_prefix(op: str, ops) -> str:
    after = ops[-1][2] if ops else ""
    if op == "not":
        return f"'not' cannot follow '{after}' without parentheses: write a {after} (not b)"
    return f"'{op}' cannot follow '{after}' without parentheses: write {after}({op}a)"
_REDUCTIONS = ("sum", "mean", "min", "max")


_mkspan = ir.new_span


# a slotted object of ``ir.Span``'s layout: filled, then made a Span (as ``ir.new_span``
# does), inside the node makers below
_SpanDraft = ir._SpanDraft


def _node_factory(cls, on_line: bool = False):
    """A faster ``cls(*content, span=span)`` for the node classes made once per operand
    or operator: the dataclass ``__init__`` with its keyword-only span and ``ann``
    factory costs twice setting the attributes in the same order. With ``on_line``,
    ``make(*content, line, col, end_col)`` makes the node's one-line span too (one call
    instead of two: the fast paths make 80,000 nodes on a long program). Checked against
    the constructor (same attributes, same order, same span); the constructor otherwise."""
    from dataclasses import fields

    names = [f.name for f in fields(cls)]
    content = names[2:]

    def fallback(*args, span):  # pragma: no cover - a node class of another shape
        return cls(*args, span=span)

    def fallback_on_line(*args):  # pragma: no cover
        *args, line, col, end_col = args
        return cls(*args, span=ir.Span(line, col, line, end_col))

    if names[:2] != ["span", "ann"] or hasattr(cls, "__post_init__") or not all(n.isidentifier() for n in content):
        return fallback_on_line if on_line else fallback  # pragma: no cover
    params = "".join(f"{n}, " for n in content)
    body = "".join(f"    n.{n} = {n}\n" for n in content)
    if on_line:
        # (a _SpanDraft may take Span as its class: the same slots)
        source = (f"def make({params}line, col, end_col):\n    span = draft()\n    span.line = line\n"
                  "    span.col = col\n    span.end_line = line\n    span.end_col = end_col\n    span.__class__ = Span\n")
    else:
        source = f"def make({params}span):\n"
    source += f"    n = new(cls)\n    n.span = span\n    n.ann = {{}}\n{body}    return n\n"
    namespace = {"new": object.__new__, "cls": cls, "draft": _SpanDraft, "Span": ir.Span}
    exec(source, namespace)  # noqa: S102 - built from the class's field names
    make = namespace["make"]
    probe_args = [object() for _ in content]
    sp = ir.Span(1, 2, 1, 4)
    fast = make(*probe_args, 1, 2, 4) if on_line else make(*probe_args, sp)
    real = cls(*probe_args, span=sp)
    if type(fast) is not cls or list(vars(fast).items()) != list(vars(real).items()) or type(fast.span) is not ir.Span:
        return fallback_on_line if on_line else fallback  # pragma: no cover
    return make


_Name = _node_factory(ir.Name)
_Num = _node_factory(ir.Num)
_Attr = _node_factory(ir.Attr)
_BinOp = _node_factory(ir.BinOp)
_Unary = _node_factory(ir.Unary)
_Call = _node_factory(ir.Call)
_Let = _node_factory(ir.Let)
# (the same, for nodes on one line, with their span: the statement fast path's)
_Name_at = _node_factory(ir.Name, on_line=True)
_Num_at = _node_factory(ir.Num, on_line=True)
_Attr_at = _node_factory(ir.Attr, on_line=True)
_BinOp_at = _node_factory(ir.BinOp, on_line=True)
_Unary_at = _node_factory(ir.Unary, on_line=True)
_IfExp_at = _node_factory(ir.IfExp, on_line=True)
_Let_at = _node_factory(ir.Let, on_line=True)
_Call_at = _node_factory(ir.Call, on_line=True)


def _reduce_operators(ops: list, operands: list, least: int, line: int, col: int) -> bool:
    """The statement fast path's reduction: the operators of precedence ``least`` or more
    on top of ``ops`` applied to their operands (each node ending at ``col``, where the
    last token ended). False when two comparisons would chain (``a < b < c``)."""
    while ops:
        entry = ops[-1]
        if entry[0] < least:
            break
        if least == 5 and entry[0] == 5:  # comparisons do not chain
            return False
        ops.pop()
        if entry[1]:
            operands[-1] = _Unary_at(entry[2], operands[-1], line, entry[3], col)
        else:
            right = operands.pop()
            left = operands[-1]
            operands[-1] = _BinOp_at(entry[2], left, right, line, left.span.col, col)
    return True


class _Abort(Exception):
    """Stops the parse of one item with a diagnostic (nesting too deep, bad indentation)."""

    def __init__(self, diag: Diagnostic):
        super().__init__(diag.message)
        self.diag = diag


# --------------------------------------------------------------------------- lexer


class Tok:
    """A token: lighter than lark's (a slotted object, not a str subclass with a dict).
    Lines are absolute (the lexer adds the line offset of the item being parsed)."""

    __slots__ = ("type", "value", "line", "column", "end_line", "end_column", "start_pos", "end_pos")

    def __init__(self, type, value, line, column, end_line, end_column, start_pos, end_pos):
        self.type = type
        self.value = value
        self.line = line
        self.column = column
        self.end_line = end_line
        self.end_column = end_column
        self.start_pos = start_pos
        self.end_pos = end_pos

    def __repr__(self):
        return f"Tok({self.type}, {self.value!r}, {self.line}:{self.column})"


_SUPERSCRIPTS = "⁰¹²³⁴⁵⁶⁷⁸⁹"
# Mirrors the terminals of ppme.lark (the grammar stays the reference: its literal
# terminals are looked up by value when the lexer is built, and tests compare both).
# The alternatives are disjoint except "." (NUMBER ".5" before PUNCT "."), so their order
# is the order of frequency. A word that is ASCII letters and digits, the common case, is
# matched by a plain class (the Unicode classes test each character's category);
# the lookahead hands a word that goes on with other letters to the general branch.
_TOKEN_KINDS = (None, "WORD", "NUMBER", "PUNCT", "NL", "STRING", "SUPERSCRIPT")
_WORD, _NUMBER, _PUNCT, _NL, _STRING, _SUPERSCRIPT = range(1, 7)
_WORD_RE = rf"[A-Za-z_][A-Za-z0-9_]*+(?![^\W{_SUPERSCRIPTS}])|(?:[^\W\d{_SUPERSCRIPTS}]|_)[^\W{_SUPERSCRIPTS}]*"
_NUMBER_RE = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
_PUNCT_RE = r"\*\*|\+=|-=|\*=|/=|<=|>=|==|!=|->|∇²|∇·|[-+*/^<>=()\[\],:.·×≤≥≠∇∂√]"
_NL_RE = r"(?:(?:#[^\n]*)?\r?\n[\t ]*)+"
_STRING_RE = r'"(?:[^"\\\n]|\\.)*"'
_SUPERSCRIPT_RE = rf"⁻?[{_SUPERSCRIPTS}]+"
_TOKEN_ALTERNATIVES = "|".join(f"({x})" for x in (_WORD_RE, _NUMBER_RE, _PUNCT_RE, _NL_RE, _STRING_RE, _SUPERSCRIPT_RE))
# One token with the blanks (WS) before it in one match: a third of all matches were
# blanks alone. The token is group ``m.lastindex`` (one of _WORD ... _SUPERSCRIPT).
_TOKEN = re.compile(r"[ \t\f]*+(?:" + _TOKEN_ALTERNATIVES + ")")
_BLANKS = re.compile(r"[ \t\f]*")
_OPEN = {"LPAR": "RPAR", "LSQB": "RSQB"}
_CLOSE = ("RPAR", "RSQB")


class PpmeLexer:
    """The lexer the driver runs (lark's interface 2: it sees the parser state).

    One master-regex match per token. Keywords are contextual as with lark's contextual
    lexer: a word is a keyword only where the parser accepts that keyword, otherwise a
    name; a name directly followed by "(" is FUNC where a call may stand. Indentation
    (INDENT/DEDENT, newlines ignored inside brackets) is handled here too, with limits
    on nesting and a diagnostic for a dedent that matches no enclosing block.
    """

    __future_interface__ = 2

    def __init__(self, keywords: dict[str, str], punct: dict[str, str]):
        self.keywords = keywords  # literal terminals: word -> terminal name
        self.punct = punct  # and the other literals
        self.line0 = 0
        self.top_level = True  # parsing items (not an expression): the first line starts at column 1
        self.open_stack: list[Tok] = []
        self.last_real: Tok | None = None
        # the expression fast path (``use_fast_path``); off for lark's own use of the lexer
        self.fast_entries: dict = {}
        self.fast_read = None
        self.lower = None  # whose ``depth`` table learns the depth of a fast-read expression
        # the statement fast path (``_statement_fast_path``), and whether `let` may follow one
        self.let_read = None
        self.let_done = None
        self.assign_read = None
        self.assign_state = None
        self.let_next = None
        self.append_let = None  # _Driver.append_let: a let added to its block without the driver
        # a list to record every token read, as (type, value, line, column) (for tests)
        self.trace: list | None = None

    def use_fast_path(self, rows, lower, tables: dict) -> bool:
        """Turn on the expression fast path; its table facts are taken from (or, when
        missing or made for other token sets, put in) ``tables["fast_path"]``. Returns
        whether they were put there (then the tables are worth saving again)."""
        cached = tables.get("fast_path")
        built = _expression_fast_path(rows, self.keywords, self.punct, cached)
        if built is None:
            return False
        self.fast_entries, self.fast_read, analysis = built
        self.lower = lower
        for k, v in _statement_fast_path(rows, self.keywords, self.punct, analysis).items():
            setattr(self, k, v)
        if self.let_read is not None and "LET" in rows[self.let_done] and self.keywords.get("let") == "LET":
            # `let` after a let statement is the keyword: where the word `let` stands
            # alone, as the token regex would read it
            self.let_next = re.compile(rf"let(?![^\W{_SUPERSCRIPTS}])").match
        if analysis is not cached:
            tables["fast_path"] = analysis
            return True
        return False

    def lex(self, lexer_state, parser_state):
        # the driver passes the text itself; lark passes a LexerState holding a TextSlice
        ts = lexer_state if isinstance(lexer_state, str) else lexer_state.text
        text = ts.text if hasattr(ts, "text") else ts
        pos = ts.start if hasattr(ts, "start") else 0
        end = ts.end if hasattr(ts, "end") else len(text)
        states = parser_state.parse_conf.states
        stack = parser_state.state_stack
        keywords = self.keywords
        punct = self.punct
        opened = self.open_stack = []
        self.last_real = None
        self.parser_state = parser_state  # for salvaging the finished items after an error
        levels = [0]
        line = 1 + self.line0
        line_start = pos  # index of the first character of the current line
        line_tokens = 0
        if self.top_level:
            m = _BLANKS.match(text, pos)
            if m.end() > pos:
                after = _TOKEN.match(text, m.end())
                if after is not None and after.lastindex != _NL:
                    col = m.end() - pos + 1
                    raise _Abort(R.BadIndentation(ir.Span(line, col, line, col + 1), detail="unexpected indentation at the top level"))
        # the loop runs once per token: locals only, the common kinds tested first; the
        # scanner matches at the end of the previous match (every match is anchored)
        match = _TOKEN.scanner(text, pos, end).match
        new_tok = object.__new__
        fast_entries = self.fast_entries
        fast_read = self.fast_read
        trace = self.trace
        give_up_at = -1  # where the fast path last gave up: it is not tried again before that
        let_read = self.let_read if trace is None else None
        assign_read = self.assign_read if trace is None else None
        assign_state = self.assign_state
        let_next = self.let_next
        append_let = self.append_let
        values = parser_state.value_stack
        held = None  # a newline the statement fast path has matched already
        held_nl = False  # ... and that its token includes
        while pos < end:
            if held is None:
                m = match()
            else:
                m, held = held, None
            if m is None:
                pos = _BLANKS.match(text, pos).end()
                if pos >= end:
                    break
                col = pos - line_start + 1
                sp = ir.Span(line, col, line, col + 1)
                ch = text[pos]
                if ch == '"':
                    raise _Abort(R.UnterminatedString(sp))
                shown = repr(ch)[1:-1] if not ch.isprintable() or ch.isspace() else ch
                raise _Abort(R.InvalidCharacter(sp, char=shown, codepoint=f"U+{ord(ch):04X}"))
            kind = m.lastindex
            pos, nxt = m.span(kind)
            value = text[pos:nxt]
            col = pos - line_start + 1
            if kind == _NL:
                nl_line, nl_col, nl_pos = line, col, pos
                line += value.count("\n")
                line_start = pos + value.rfind("\n") + 1
                pos = nxt
                if opened:
                    continue
                line_tokens = 0
                tok = new_tok(Tok)  # Tok("_NL", value, nl_line, nl_col, line, ..., nl_pos, nxt)
                tok.type = "_NL"
                tok.value = value
                tok.line = nl_line
                tok.column = nl_col
                tok.end_line = line
                tok.end_column = nxt - line_start + 1
                tok.start_pos = nl_pos
                tok.end_pos = nxt
                if trace is not None:
                    trace.append(("_NL", value, nl_line, nl_col))
                if held_nl:
                    held_nl = False  # the newline of a `let!`, which the parser has taken
                else:
                    yield tok
                indent_str = value[value.rfind("\n") + 1 :]
                indent = indent_str.count(" ") + indent_str.count("\t") * 8
                if indent > levels[-1]:
                    levels.append(indent)
                    if len(levels) > MAX_INDENT_DEPTH:
                        raise _Abort(R.NestingTooDeep(_after_nl(tok), limit=MAX_INDENT_DEPTH, what="nested blocks"))
                    yield Tok("_INDENT", indent_str, *_borrow(tok))
                else:
                    while indent < levels[-1]:
                        levels.pop()
                        yield Tok("_DEDENT", indent_str, *_borrow(tok))
                    if indent != levels[-1]:
                        raise _Abort(R.BadIndentation(
                            _after_nl(tok),
                            detail=f"this line is indented {indent} columns, which matches no enclosing block",
                        ))
                continue
            line_tokens += 1
            if line_tokens > MAX_LINE_TOKENS:
                raise _Abort(R.StatementTooLong(ir.Span(line, col, line, col + len(value)), limit=MAX_LINE_TOKENS))
            if kind == _WORD:
                acc = states[stack[-1]]
                typ = keywords.get(value)
                if typ is None or typ not in acc:
                    if typ is None or "NAME" in acc or "FUNC" in acc:
                        typ = "FUNC" if nxt < end and text[nxt] == "(" and "FUNC" in acc else "NAME"
            elif kind == _PUNCT:
                typ = punct[value]
            elif kind == _NUMBER:
                acc = states[stack[-1]]
                typ = "INT" if "INT" in acc and "NUMBER" not in acc and value.isdigit() else "NUMBER"
            else:
                typ = _TOKEN_KINDS[kind]
            if typ == "LET" and let_read is not None and line_tokens == 1 and not opened:
                # a let statement: the rest of the line may be read whole, and the
                # statement given to the parser as one token carrying its Let node
                indent = text[line_start:pos]  # (this line's: the block's indentation)
                got = let_read(text, nxt, line, line_start, indent)
                if got is not None:
                    lane = None  # the block's list of statements, while the lets go straight in
                    while True:
                        name, node, held, header = got
                        end_col = node.span.end_col
                        let = _Let_at(name, None, node, line, col, end_col)
                        if lane is not None:
                            # (the parser's stacks are as append_let left them)
                            lane.append(values[-1])
                            values[-1] = let
                        elif append_let is None or (lane := append_let(stack, values, let)) is None:
                            tok = _let_token(let, line, col, pos, line_start + end_col - 1)
                            self.last_real = tok
                            yield tok
                        # another `let` on the next line, at the same indentation (no
                        # INDENT or DEDENT between): its newline is taken here, then the
                        # statement is read as this one was
                        if header is not None:
                            # (directly on the next line, with this indentation: the
                            # reader has read its newline and header already)
                            next_line = line + 1
                            k = header.start(1) - 1  # (the newline)
                            e_nl = header.end(1)  # (the `let`)
                        else:
                            # (after blank lines or comments, or other blanks of the same width)
                            s_nl, e_nl = held.span(_NL)
                            if let_next is None or let_next(text, e_nl) is None:
                                break
                            k = text.rfind("\n", s_nl, e_nl)  # (the indentation: blanks after it)
                            if text[k + 1 : e_nl] != indent:  # (the same text is the same width)
                                if e_nl - k - 1 + 7 * text.count("\t", k, e_nl) != levels[-1]:
                                    break
                            next_line = line + (1 if k == s_nl else text.count("\n", s_nl, e_nl))
                        got = let_read(text, e_nl + 3, next_line, k + 1, indent, header)
                        if got is None:
                            held = None  # (the usual way, from that `let`)
                            break
                        line = next_line
                        line_start = k + 1
                        pos = e_nl
                        col = e_nl - k
                    if lane is not None:  # (the last let went straight in: no token was made for it)
                        self.last_real = _let_token(let, line, col, pos, line_start + end_col - 1)
                    pos = line_start + end_col - 1
                    if held is None:
                        line, line_start, pos, col = next_line, k + 1, e_nl, e_nl - k
                        line_tokens = 0
                        match = _TOKEN.scanner(text, pos, end).match
                    else:
                        held_nl = True  # (the newline is the let's: not given to the parser)
                        match = _TOKEN.scanner(text, held.end(), end).match  # (after the newline)
                    continue
            entry = fast_entries.get(stack[-1])
            if entry is not None and typ in entry[1] and pos >= give_up_at:
                # an expression starts here: read it whole if the fast path can. Where it
                # gave up, the expressions that started before are left to the LALR
                # parser (trying each one inside would cost time quadratic in the line).
                mark = len(trace) if trace is not None else 0
                try:
                    node, depth, more, after = fast_read(
                        text, pos, nxt, typ, line, line_start, end, not opened, len(opened), states[entry[0]], trace)
                except _Bail as stop:
                    node = None
                    give_up_at = max(give_up_at, stop.args[0], nxt)
                else:
                    if line_tokens + more > MAX_LINE_TOKENS:
                        node = None
                        give_up_at = after
                if node is not None:
                    if depth > 1:
                        self.lower.depth[id(node)] = depth
                    if trace is not None:
                        trace.insert(mark, (typ, value, line, col))
                    line_tokens += more
                    sp = node.span
                    tok = new_tok(Tok)
                    tok.type = "expr"
                    tok.value = node
                    tok.line = sp.line
                    tok.column = sp.col
                    tok.end_line = line
                    tok.end_column = sp.end_col
                    tok.start_pos = pos
                    tok.end_pos = line_start + sp.end_col - 1
                    self.last_real = tok  # (where its last token ends)
                    pos = after
                    match = _TOKEN.scanner(text, pos, end).match
                    yield tok
                    continue
                if trace is not None:
                    del trace[mark:]
            # Tok(typ, value, line, col, line, col + nxt - pos, pos, nxt) without the
            # call of __init__ (a tenth of the lexer's time)
            tok = new_tok(Tok)
            tok.type = typ
            tok.value = value
            tok.line = tok.end_line = line
            tok.column = col
            tok.end_column = col + nxt - pos
            tok.start_pos = pos
            tok.end_pos = nxt
            if kind == _PUNCT:
                if typ in _OPEN:
                    opened.append(tok)
                    if len(opened) > MAX_PAREN_DEPTH:
                        raise _Abort(R.NestingTooDeep(_tok_span(tok), limit=MAX_PAREN_DEPTH, what="open brackets"))
                elif typ in _CLOSE:
                    if opened and _OPEN[opened[-1].type] == typ:
                        opened.pop()
                    # a stray or mismatched bracket is left to the parser to reject
            self.last_real = tok
            pos = nxt
            if trace is not None:
                trace.append((typ, value, line, col))
            yield tok
            if typ == "NAME" and assign_read is not None and line_tokens == 1 and stack[-1] == assign_state and not opened:
                # the parser took the name as a statement's first: the rest of an
                # assignment may be read whole, as one token carrying the Assign node
                got = assign_read(match, text, line, line_start, tok)
                if got is None:
                    match = _TOKEN.scanner(text, pos, end).match  # (back to just after the name)
                    continue
                node, held = got
                held_nl = True
                match = _TOKEN.scanner(text, held.end(), end).match  # (after the newline)
                sp = node.value.span
                tok = new_tok(Tok)
                tok.type = "assign!"
                tok.value = node
                tok.line = line
                tok.column = col
                tok.start_pos = pos
                tok.end_line = sp.end_line  # (where its last token ends)
                tok.end_column = sp.end_col
                tok.end_pos = line_start + sp.end_col - 1
                self.last_real = tok
                pos = tok.end_pos
                yield tok
        while len(levels) > 1:
            levels.pop()
            yield Tok("_DEDENT", "", None, None, None, None, None, None)


def _let_token(let: ir.Let, line: int, col: int, start_pos: int, end_pos: int) -> Tok:
    """The ``let!`` token of a let statement read whole (starting where its ``let`` starts,
    ending where its last token ends), without the call of Tok.__init__."""
    tok = object.__new__(Tok)
    tok.type = "let!"
    tok.value = let
    tok.line = tok.end_line = line
    tok.column = col
    tok.end_column = let.span.end_col
    tok.start_pos = start_pos
    tok.end_pos = end_pos
    return tok


def _borrow(tok: Tok):
    return tok.line, tok.column, tok.end_line, tok.end_column, tok.start_pos, tok.end_pos


def _tok_span(t: Tok) -> ir.Span:
    return ir.Span(t.line, t.column, t.end_line, t.end_column)


def _after_nl(tok: Tok) -> ir.Span:
    """The span of the first character after a newline token (the next line's first token)."""
    line, col = tok.end_line, tok.end_column
    return ir.Span(line, col, line, col + 1)


# --------------------------------------------------------------------------- lowering


def _unescape(s: str) -> str:
    body = s[1:-1]
    if "\\" not in body:
        return body
    out = []
    i = 0
    n = len(body)
    while i < n:
        c = body[i]
        if c == "\\" and i + 1 < n:
            nxt = body[i + 1]
            out.append({"n": "\n", "t": "\t", "r": "\r"}.get(nxt, nxt))
            i += 2
        else:
            out.append(c)
            i += 1
    return "".join(out)


def _superscript_value(s: str) -> int:
    neg = s.startswith("⁻")
    v = 0
    for c in s[1:] if neg else s:
        v = v * 10 + _SUPERSCRIPT_DIGITS[c]
    return -v if neg else v


def _superscript_power(base, value: str, line: int, col: int, end: int):
    """``base`` raised to the superscript ``value`` (``x²``, ``x⁻¹``) that spans columns
    ``col``..``end`` of ``line``: what the grammar's superscript rule builds."""
    v = _superscript_value(value)
    sp = _mkspan(line, col, line, end)
    if v < 0:
        num = ir.Num(-v, span=ir.Span(line, col + 1, line, end))
        exponent = ir.Unary("-", num, span=sp)
    else:
        exponent = _Num(v, None, sp)
    bs = base.span
    return _BinOp("^", base, exponent, _mkspan(bs.line, bs.col, line, end))


class _Tree:
    """What lark's Tree is here: the node of a helper rule (``__block_plus_8``), whose
    children the parent rule's child filter splices in."""

    __slots__ = ("data", "children")

    def __init__(self, data, children):
        self.data = data
        self.children = children


class _Lower:
    """Inline LALR callbacks: parse-tree rule -> IR node (children are tokens or IR).
    lark's transformer protocol: a method per rule (or alias), ``__default__`` for the
    others."""

    def __init__(self):
        self.diags: list[Diagnostic] = []
        self.depth: dict[int, int] = {}

    def __default__(self, data, children, meta):
        return _Tree(data, children)

    # ----------------------------------------------------------------- span helpers

    def _tspan(self, t: Tok) -> ir.Span:
        return _mkspan(t.line, t.column, t.end_line, t.end_column)

    def _start(self, x):
        if isinstance(x, Tok):
            return x.line, x.column
        if isinstance(x, tuple):
            return self._start(x[0])
        return x.span.line, x.span.col

    def _end(self, x):
        if isinstance(x, Tok):
            return x.end_line, x.end_column
        if isinstance(x, tuple):
            return self._end(x[-1])
        return x.span.end_line, x.span.end_col

    def _cover(self, first, last) -> ir.Span:
        # the span from the start of one child (a token, node or tuple of nodes) to the end
        # of another; written out because it runs once per node
        if type(first) is Tok:
            line, col = first.line, first.column
        elif type(first) is tuple:
            line, col = self._start(first)
        else:
            sp = first.span
            line, col = sp.line, sp.col
        if type(last) is Tok:
            return _mkspan(line, col, last.end_line, last.end_column)
        if type(last) is tuple:
            end_line, end_col = self._end(last)
            return _mkspan(line, col, end_line, end_col)
        sp = last.span
        return _mkspan(line, col, sp.end_line, sp.end_col)

    def _last(self, children):
        """The last child that is real source text (not a placeholder, newline or dedent)."""
        for c in reversed(children):
            if c is None:
                continue
            if isinstance(c, Tok):
                if c.type in ("_NL", "_INDENT", "_DEDENT"):
                    continue
            elif isinstance(c, tuple) and not c:
                continue
            return c
        return children[0]

    def _item_span(self, children) -> ir.Span:
        return self._cover(children[0], self._last(children))

    def _expr(self, node: ir.Expr, *kids) -> ir.Expr:
        d = self.depth
        depth = 1
        for k in kids:
            kd = d.get(id(k), 1)
            if kd >= depth:
                depth = kd + 1
        if depth > 1:
            if depth > MAX_EXPR_DEPTH:
                raise _Abort(R.NestingTooDeep(node.span, limit=MAX_EXPR_DEPTH, what="expression levels"))
            d[id(node)] = depth
        return node

    def _report(self, diag: Diagnostic) -> None:
        # A malformed form stops its item like a syntax error: a half-lowered node would
        # only cause follow-on findings in the later passes.
        raise _Abort(diag)

    # ----------------------------------------------------------------- start

    def start(self, c):
        return [x for x in c if not isinstance(x, Tok)]

    def expr_start(self, c):
        return next(x for x in c if not isinstance(x, Tok))

    # ----------------------------------------------------------------- numbers, units

    def _number(self, tok: Tok):
        s = tok.value
        try:
            if "." in s or "e" in s or "E" in s:
                v = float(s)
                if v == float("inf"):
                    raise OverflowError
                return v
            return int(s)
        except (OverflowError, ValueError):
            self._report(R.InvalidNumber(self._tspan(tok), message=f"the number {s[:30]} is out of range"))
            return 0

    def number(self, c):
        tok, unit = c
        if unit is None:
            return _Num(self._number(tok), None, _mkspan(tok.line, tok.column, tok.end_line, tok.end_column))
        sp = unit.span
        return _Num(self._number(tok), unit, _mkspan(tok.line, tok.column, sp.end_line, sp.end_col))

    def uexpval(self, c):
        toks = [t.value for t in c]
        neg = "-" in toks
        ints = [int(t) for t in toks if t.isdigit()]
        if len(ints) == 2:
            if ints[1] == 0:
                self._report(R.InvalidNumber(self._cover(c[0], c[-1]), message="a unit exponent's denominator is zero"))
                return Fraction(0)
            f = Fraction(ints[0], ints[1])
        else:
            f = Fraction(ints[0])
        return -f if neg else f

    def uexp(self, c):
        if len(c) == 1:  # SUPERSCRIPT
            return Fraction(_superscript_value(c[0].value))
        return c[1]

    def ufactor(self, c):
        name, exp = c
        return ((name.value, Fraction(1) if exp is None else exp),)

    def ugroup(self, c):
        # "(" ufactor ufactor_op* ")" [uexp]
        exp = c[-1]
        terms = []
        for part in c[1:-2]:
            terms.extend(part)
        if exp is not None:
            terms = [(n, e * exp) for n, e in terms]
        return tuple(terms)

    def ufactor_op(self, c):
        if len(c) == 1:
            return c[0]
        if c[0].value == "/":
            return tuple((n, -e) for n, e in c[1])
        return c[1]

    def _unit(self, c, scale, parts):
        terms = []
        for p in parts:
            terms.extend(p)
        return ir.Unit(tuple(terms), scale, span=self._cover(c[0], c[-1]))

    def unit(self, c):
        return self._unit(c, 1.0, c[1:-1])

    def unit_scaled(self, c):
        return self._unit(c, self._number(c[1]), c[2:-1])

    def typespec(self, c):
        kind = precision = unit = None
        for x in c:
            if isinstance(x, ir.Unit):
                unit = x
            elif isinstance(x, Tok):
                if x.type in ("SCALAR", "VECTOR", "INTEGER"):
                    kind = x.value
                else:
                    precision = x.value
        real = [x for x in c if x is not None]
        return ir.TypeSpec(kind, precision, unit, span=self._cover(real[0], real[-1]))

    # ----------------------------------------------------------------- expressions

    def name(self, c):
        t = c[0]
        return _Name(t.value, _mkspan(t.line, t.column, t.end_line, t.end_column))

    def paren(self, c):
        inner = c[1]
        # The node keeps its identity; its span grows to the parentheses so that an
        # enclosing node's span starts and ends at the right character.
        inner.span = self._cover(c[0], c[2])
        return inner

    def expr(self, c):
        if len(c) == 1:
            seq = c[0]
            return seq[0] if len(seq) == 1 else self._climb(seq)
        then, _if, cond, _else, orelse = c
        then = self._climb(then)
        cond = self._climb(cond)
        return self._expr(IfExp(cond, then, orelse, span=self._cover(then, orelse)), cond, then, orelse)

    def seq_first(self, c):
        x = c[0]
        return x if type(x) is list else [x]

    def seq_more(self, c):
        # [seq, operator, operand] or [seq, operand]; a prefixed operand is a list
        items = c[0]
        if len(c) == 3:
            items.append(c[1])
        x = c[-1]
        if type(x) is list:
            items.extend(x)
        else:
            items.append(x)
        return items

    def prefixed(self, c):
        return list(c)

    def _climb(self, c):
        """Operands, prefix/infix operators and superscripts -> the expression tree.

        Shunting-yard with an explicit operator stack (no recursion). Besides precedence it
        enforces what the flat grammar cannot: ``not`` only where a boolean operand may
        stand (``a * not b`` is an error), and comparisons do not chain. Operands are IR
        nodes, operators tokens; a new node's span runs from its first operand's (or the
        prefix operator's) start to its last operand's end, and its depth (kept in
        ``self.depth`` as ``_expr`` does) is one more than its deepest operand's.
        """
        if len(c) == 1:
            return c[0]
        if len(c) == 3:  # `a op b`, the commonest: one node, no stacks
            left, x, right = c
            if type(left) is not Tok and type(x) is Tok and type(right) is not Tok and x.type != "SUPERSCRIPT":
                op = x.value
                _INFIX_PREC[op]  # an operator (KeyError otherwise, as below)
                op = _UNICODE_CMP.get(op, _POW.get(op, op))
                ls, rs = left.span, right.span
                node = _BinOp(op, left, right, _mkspan(ls.line, ls.col, rs.end_line, rs.end_col))
                depth = self.depth
                d = depth.get(id(left), 1)
                dr = depth.get(id(right), 1)
                d = (d if d > dr else dr) + 1
                if d > MAX_EXPR_DEPTH:
                    raise _Abort(R.NestingTooDeep(node.span, limit=MAX_EXPR_DEPTH, what="expression levels"))
                depth[id(node)] = d
                return node
        operands: list = []
        ops: list = []  # (prec, kind, op, token): kind "pre" or "in"
        min_prec = 1  # the lowest precedence the next operand (or prefix op) may have
        expect_operand = True
        depth = self.depth
        depth_of = depth.get
        mkspan = _mkspan
        c.append(None)  # the end: reduces every operator left on the stack
        for x in c:
            if expect_operand:
                if type(x) is Tok:
                    v = x.value
                    prec = 4 if v == "not" else 8
                    if prec < min_prec:
                        raise _Abort(R.SyntaxError_(self._tspan(x), message=_misplaced_prefix(v, ops)))
                    ops.append((prec, "pre", v, x))
                    min_prec = prec
                else:
                    operands.append(x)
                    expect_operand = False
                continue
            if type(x) is Tok:
                if x.type == "SUPERSCRIPT":
                    operands[-1] = self._superscript(operands[-1], x)
                    continue
                op = x.value
                prec = _INFIX_PREC[op]
                op = _UNICODE_CMP.get(op, _POW.get(op, op))
            elif x is None:
                prec = 0
                op = None
            else:  # juxtaposition: implicit multiplication
                prec = 7
                op = None
            while ops:
                entry = ops[-1]
                top = entry[0]
                if top > prec or (top == prec and prec != 9):
                    if top == prec == 5:
                        raise _Abort(R.SyntaxError_(
                            self._tspan(x),
                            message=f"comparisons do not chain: write (a {entry[2]} b) and (b {op} c), not a {entry[2]} b {op} c",
                        ))
                    ops.pop()
                    # reduce the operator (inline: it runs once per operator)
                    if entry[1] == "pre":
                        operand = operands[-1]
                        tok = entry[3]
                        sp = operand.span
                        node = _Unary(entry[2], operand, mkspan(tok.line, tok.column, sp.end_line, sp.end_col))
                        d = depth_of(id(operand), 1) + 1
                    else:
                        right = operands.pop()
                        left = operands[-1]
                        ls, rs = left.span, right.span
                        node = _BinOp(entry[2], left, right, mkspan(ls.line, ls.col, rs.end_line, rs.end_col))
                        d = depth_of(id(left), 1)
                        dr = depth_of(id(right), 1)
                        d = (d if d > dr else dr) + 1
                    if d > MAX_EXPR_DEPTH:
                        raise _Abort(R.NestingTooDeep(node.span, limit=MAX_EXPR_DEPTH, what="expression levels"))
                    depth[id(node)] = d
                    operands[-1] = node
                else:
                    break
            if op is not None:
                ops.append((prec, "in", op, x))
                min_prec = 8 if prec == 9 else prec + 1
                expect_operand = True
            elif x is not None:
                ops.append((7, "in", "*", None))
                operands.append(x)
                min_prec = 8
        return operands[0]

    def _superscript(self, base, tok):
        v = _superscript_value(tok.value)
        sp = self._tspan(tok)
        if v < 0:
            # ⁻ covers the first character, the digits the rest
            num = ir.Num(-v, span=ir.Span(sp.line, sp.col + 1, sp.end_line, sp.end_col))
            exp: ir.Expr = ir.Unary("-", num, span=sp)
        else:
            exp = _Num(v, None, sp)
        bs = base.span
        return self._expr(_BinOp("^", base, exp, _mkspan(bs.line, bs.col, tok.end_line, tok.end_column)), base)

    def attr(self, c):
        value, _dot, name = c
        vs = value.span
        node = _Attr(value, name.value, _mkspan(vs.line, vs.col, name.end_line, name.end_column))
        d = self.depth
        depth = d.get(id(value), 1) + 1
        if depth > MAX_EXPR_DEPTH:
            raise _Abort(R.NestingTooDeep(node.span, limit=MAX_EXPR_DEPTH, what="expression levels"))
        d[id(node)] = depth
        return node

    def args(self, c):
        return tuple([x for x in c if type(x) is not Tok])

    def call(self, c):
        func, _lp, args, rp = c
        args = args or ()
        sp = _mkspan(func.line, func.column, rp.end_line, rp.end_column)
        name = func.value
        n = len(args)
        node: ir.Expr
        if name in ("dot", "cross") and n == 2:
            node = ir.BinOp("·" if name == "dot" else "×", args[0], args[1], span=sp)
        elif name in ("lap", "grad", "div") and n == 1:
            node = ir.Diff(name, args[0], span=sp)
        elif name == "diff" and n == 2 and isinstance(args[1], ir.Name) and args[1].id in _AXES:
            node = ir.Diff("partial", args[0], args[1].id, span=sp)
        else:
            if name in ("lap", "grad", "div", "diff"):
                want = "diff(U, x) with an axis x, y or z" if name == "diff" else f"{name}(U)"
                self._report(R.MalformedOperator(sp, message=f"{name} is written {want}"))
            node = _Call(name, args, sp)
        return self._expr(node, *args)

    def reduction(self, c):
        func, _lp, expr, _for, var, _in, set_, rp = c
        sp = self._cover(func, rp)
        if func.value not in _REDUCTIONS:
            self._report(R.UnknownReduction(self._tspan(func), func=func.value))
            return self._expr(ir.Call(func.value, (expr,), span=sp), expr)
        return self._expr(ir.Reduction(func.value, expr, var.value, set_.value, span=sp), expr)

    def count(self, c):
        func, _lp, var, _in, set_, rp = c
        sp = self._cover(func, rp)
        if func.value != "count":
            self._report(R.UnknownReduction(self._tspan(func), func=func.value))
        return ir.Reduction("count", None, var.value, set_.value, span=sp)

    def _diff(self, op, c, axis=None):
        operand = c[1]
        return self._expr(ir.Diff(op, operand, axis, span=self._cover(c[0], c[-1])), operand)

    def lap(self, c):
        return self._diff("lap", c)

    def grad(self, c):
        return self._diff("grad", c)

    def div(self, c):
        return self._diff("div", c)

    def partial(self, c):
        axis = c[4]
        if axis.value not in _AXES:
            self._report(R.MalformedOperator(self._tspan(axis), message=f"∂/∂{axis.value}: the axis must be x, y or z"))
        return self._diff("partial", c, axis.value)

    def sqrt(self, c):
        operand = c[1]
        return self._expr(ir.Call("sqrt", (operand,), span=self._cover(c[0], operand)), operand)


    # ----------------------------------------------------------------- statements

    def block(self, c):
        return tuple(x for x in c if not isinstance(x, Tok))

    def let(self, c):
        # "let" NAME [":" typespec] "=" expr _NL: from "let" to the end of expr
        kw, value = c[0], c[5]
        sp = value.span
        return _Let(c[1].value, c[3], value, _mkspan(kw.line, kw.column, sp.end_line, sp.end_col))

    def attr_target(self, c):
        value, _dot, name = c
        if isinstance(value, Tok):
            value = ir.Name(value.value, span=self._tspan(value))
        return ir.Attr(value, name.value, span=self._cover(value, name))

    def assign(self, c):
        target, op, value = c[0], c[1], c[2]
        if isinstance(target, Tok):
            target = ir.Name(target.value, span=self._tspan(target))
        return ir.Assign(target, op.value, value, span=self._item_span(c))

    def if_stmt(self, c):
        # "if" expr ":" _NL block elif_clause* [else_clause]
        orelse: tuple = c[-1] or ()
        for clause in reversed(c[5:-1]):
            kw, cond, body = clause
            end = orelse[-1] if orelse else body[-1]
            orelse = (ir.If(cond, body, orelse, span=self._cover(kw, end)),)
        body = c[4]
        return ir.If(c[1], body, orelse, span=self._cover(c[0], orelse[-1] if orelse else body[-1]))

    def elif_clause(self, c):
        return (c[0], c[1], c[4])

    def else_clause(self, c):
        return c[3]

    def foreach(self, c):
        # "foreach" NAME "in" NAME ":" _NL block
        return ir.Foreach(c[1].value, set=c[3].value, body=c[6], span=self._item_span(c))

    def foreach_nb(self, c):
        # "foreach" NAME "in" FUNC "(" NAME ["," NAME] ")" ":" _NL block
        func = c[3]
        if func.value != "neighbours":
            self._report(R.MalformedOperator(
                self._tspan(func), message=f"a loop over pairs is written neighbours(p) or neighbours(p, nlist), not {func.value}(...)"
            ))
        nlist = c[7].value if c[7] is not None else None
        return ir.Foreach(c[1].value, neighbours_of=c[5].value, nlist=nlist, body=c[-1], span=self._item_span(c))

    def integrate(self, c):
        return ir.Integrate(c[0].value, c[1].value, c[4], span=self._item_span(c))

    def every(self, c):
        return ir.Every(c[1], c[5], span=self._item_span(c))

    def print(self, c):
        # "print" (NAME|FUNC) "(" [NAME ("," NAME)*] ")" "to" STRING _NL
        props = tuple(t.value for t in c[3:-4] if t is not None and t.type == "NAME")
        return ir.Print(c[1].value, props, _unescape(c[-2].value), span=self._item_span(c))

    def output(self, c):
        cols = tuple(x for x in c if isinstance(x, ir.Column))
        return ir.Output(_unescape(c[1].value), cols, span=self._item_span(c))

    def column(self, c):
        return ir.Column(c[0].value, c[2], span=self._item_span(c))

    def equation(self, c):
        # "∂" NAME "/" "∂" NAME "=" expr _NL
        if c[4].value != "t":
            self._report(R.MalformedEquation(self._cover(c[0], c[4]), written=f"∂{c[1].value}/∂{c[4].value}"))
        return ir.Equation(c[1].value, c[6], span=self._item_span(c))

    def equation_ascii(self, c):
        # FUNC "(" NAME ")" "/" NAME "=" expr _NL
        if c[0].value != "d" or c[5].value != "dt":
            self._report(R.MalformedEquation(
                self._cover(c[0], c[5]), written=f"{c[0].value}({c[2].value})/{c[5].value}"
            ))
        return ir.Equation(c[2].value, c[7], span=self._item_span(c))

    # ----------------------------------------------------------------- declarations

    def module(self, c):
        doc = _unescape(c[2].value) if c[2] is not None else None
        return ir.ModuleDecl(c[1].value, doc, span=self._item_span(c))

    def unit_def(self, c):
        # "unit" NAME "=" NUMBER [unit] _NL
        num = ir.Num(self._number(c[3]), c[4], span=self._cover(c[3], c[4] or c[3]))
        return ir.UnitDef(c[1].value, num, span=self._item_span(c))

    def param(self, c):
        # "param" NAME [":" typespec] ["=" expr] [STRING] _NL
        doc = _unescape(c[6].value) if c[6] is not None else None
        return ir.Param(c[1].value, c[3], c[5], doc, span=self._item_span(c))

    def intervals(self, c):
        return tuple(x for x in c if isinstance(x, ir.Interval))

    def interval(self, c):
        return ir.Interval(c[1], c[3], span=self._cover(c[0], c[4]))

    def domain(self, c):
        # "domain" NAME "=" intervals [unit] [boundary] _NL
        axes = c[3]
        bc = c[5].value if c[5] is not None else None
        return ir.Domain(c[1].value, axes, c[4], (bc,) * len(axes), span=self._item_span(c))

    def domain_block(self, c):
        # "domain" NAME "=" intervals [unit] ":" _NL _INDENT axis_bc+ _DEDENT
        axes = c[3]
        bcs: list[str | None] = [None] * len(axes)
        seen = set()
        for name_tok, bc_tok in (x for x in c[8:] if isinstance(x, tuple)):
            axis = name_tok.value
            sp = self._tspan(name_tok)
            if axis not in _AXES[: len(axes)]:
                have = ", ".join(_AXES[: len(axes)])
                self._report(R.BadBoundaryAxis(sp, message=f"the domain has the axes {have}; there is no axis {axis}"))
            elif axis in seen:
                self._report(R.BadBoundaryAxis(sp, message=f"the boundary of axis {axis} is given twice"))
            else:
                seen.add(axis)
                bcs[_AXES.index(axis)] = bc_tok.value
        return ir.Domain(c[1].value, axes, c[4], tuple(bcs), span=self._item_span(c))

    def axis_bc(self, c):
        return (c[0], c[2])

    def pdoc(self, c):
        # (doc, the pdoc's tokens): the tokens end the set's span
        doc = next((_unescape(t.value) for t in c if t.type == "STRING"), None)
        return (doc, tuple(c))

    def prop_block(self, c):
        return tuple(x for x in c if isinstance(x, ir.Property))

    def prop(self, c):
        # NAME ":" typespec ["=" expr] [STRING] _NL
        doc = _unescape(c[5].value) if c[5] is not None else None
        return ir.Property(c[0].value, c[2], c[4], doc, span=self._item_span(c))

    def layouts(self, c):
        return tuple(x for x in c if isinstance(x, ir.Layout))

    def grid(self, c):
        return ir.Layout("grid", c[2], span=self._cover(c[0], c[3]))

    def lattice(self, c):
        return ir.Layout("lattice", (c[4],), lattice=c[2].value, span=self._cover(c[0], c[5]))

    def box(self, c):
        # "box" "(" intervals [unit] "," expr ")"
        axes, unit = c[2], c[3]
        region = ir.Region(axes, unit, span=self._cover(axes[0], unit or axes[-1]))
        return ir.Layout("box", (c[5],), region=region, span=self._cover(c[0], c[6]))

    def particles(self, c):
        # "particles" NAME "on" layouts "in" NAME [IMMOBILE] pdoc _NL [prop_block]
        props = c[9] or ()
        doc, doc_toks = c[7]
        last = props or (doc_toks[-1] if doc_toks else None) or c[6] or c[5]
        return ir.ParticleSet(
            c[1].value, c[3], c[5].value, c[6] is not None, props, doc, span=self._cover(c[0], last)
        )

    def neighbours(self, c):
        # "neighbours" NAME "of" NAME ("," NAME)* "cutoff" expr ["skin" expr] _NL
        i = next(k for k, t in enumerate(c) if isinstance(t, Tok) and t.type == "CUTOFF")
        sets = tuple(t.value for t in c[3:i] if t.type == "NAME")
        return ir.Neighbours(c[1].value, sets, c[i + 1], c[i + 3], span=self._item_span(c))

    def contact(self, c):
        # "contact" NAME ":" typespec ["=" expr] "on" NAME [STRING] _NL
        doc = _unescape(c[8].value) if c[8] is not None else None
        return ir.Contact(c[1].value, c[3], c[5], c[7].value, doc=doc, span=self._item_span(c))

    def extern_param(self, c):
        return ir.ExternParam(c[0].value, c[2], span=self._cover(c[0], c[2]))

    def extern(self, c):
        params = tuple(x for x in c if isinstance(x, ir.ExternParam))
        result = next(x for x in c if isinstance(x, ir.TypeSpec))
        return ir.Extern(c[1].value, params, result, _unescape(c[-2].value), span=self._item_span(c))

    def init(self, c):
        return ir.Init(c[3], span=self._item_span(c))

    def timeloop_for(self, c):
        return ir.Timeloop(c[2], steps=c[4], body=c[7], span=self._item_span(c))

    def timeloop_until(self, c):
        return ir.Timeloop(c[2], until=c[4], body=c[7], span=self._item_span(c))


# --------------------------------------------------------------------------- expressions, fast


class _Bail(Exception):
    """The expression fast path met something it leaves to the LALR parser."""


def _expression_fast_path(rows, keywords: dict, punct: dict, analysis: dict | None = None):
    """A reader for whole expressions that builds the IR the LALR parser and ``_Lower``
    would build from the same tokens, without the table walk: most tokens of a program
    are in expressions, and a shift, a reduction and a callback per token cost more
    than the node itself.

    It covers names, numbers without a unit, parentheses, calls, ``.name``, ∇² ∇· ∇ √,
    prefix and infix operators, superscripts, juxtaposition and ``a if c else b``; for
    anything else (a unit, a reduction, ∂/∂x, a line break inside brackets, an error of
    any kind, a limit) it gives up (``_Bail``) and the LALR parser reads the expression,
    so diagnostics are always the LALR parser's own.

    Keywords are contextual (``PpmeLexer``): the type of a word depends on the LALR state
    on top of the stack. That state is not tracked here; instead, for each token type P
    the fast path may just have read, every state that can be on top after reading P
    inside an expression is taken from the table (all states reachable from a state that
    expects an expression, over the expression's tokens and any rule), and a word is
    given a type only when all of them agree (otherwise: ``_Bail``).

    Returns ``(entries, read, analysis)``: ``entries[state]`` is (the state after
    ``expr`` there, the token types that start the fast path there), ``analysis`` the
    table facts (``_analyse_expression_states``, given when cached); None when the
    grammar lacks a token the fast path needs (then the LALR parser reads everything).
    """
    try:
        LPAR, RPAR, COMMA, ATTR, LSQB = punct["("], punct[")"], punct[","], punct["."], punct["["]
        LAP, DIV, GRAD, SQRT = punct["∇²"], punct["∇·"], punct["∇"], punct["√"]
        MINUS, PLUS = punct["-"], punct["+"]
        NOT, IF, ELSE = keywords["not"], keywords["if"], keywords["else"]
        infix_types = {punct[v] for v in _INFIX_PREC if v in punct}
        infix_types |= {keywords["or"], keywords["and"]}
    except KeyError:  # pragma: no cover - a grammar without these tokens
        return None
    if len(infix_types) != len(_INFIX_PREC):  # pragma: no cover
        return None
    NAME, FUNC, NUMBER, SUP = "NAME", "FUNC", "NUMBER", "SUPERSCRIPT"
    prefix_types = {MINUS, PLUS, NOT}
    primary_start = {NAME, FUNC, NUMBER, LPAR, LAP, DIV, GRAD, SQRT}
    operand_start = primary_start | prefix_types
    sigma = primary_start | prefix_types | infix_types | {RPAR, COMMA, ATTR, SUP, IF, ELSE}
    diff_ops = {LAP: "lap", DIV: "div", GRAD: "grad"}
    openers, closers = {LPAR, LSQB}, {RPAR, punct["]"]}

    key = (tuple(sorted(sigma)), tuple(sorted(operand_start)))
    if not isinstance(analysis, dict) or analysis.get("key") != key:
        analysis = _analyse_expression_states(rows, keywords, sigma, operand_start)
        analysis["key"] = key
    entries = analysis["entries"]
    func_ok, word_types, number_ok = analysis["func_ok"], analysis["word_types"], analysis["number_ok"]
    prec_of = _INFIX_PREC
    normal = {op: _UNICODE_CMP.get(op, _POW.get(op, op)) for op in _INFIX_PREC}
    scanner = _TOKEN.scanner
    mkspan = _mkspan
    MAX_DEPTH = MAX_EXPR_DEPTH
    NESTING = 40  # brackets and operators like ∇² read recursively here (the LALR parser: any)

    # A token below is (type, text, column, end column); all are on one line, `line`.
    # A _Bail carries the column where the fast path gave up.

    def primary(toks, i, line, nesting, opened):
        # the primary starting at toks[i], with its .name suffixes: (node, depth, i after)
        typ, value, col, end = toks[i]
        i += 1
        if typ == NAME:
            node = _Name(value, mkspan(line, col, line, end))
            depth = 1
        elif typ == NUMBER:
            node = _Num(_fast_number(value, col), None, mkspan(line, col, line, end))
            depth = 1
            if toks[i][0] == LSQB:  # a unit
                raise _Bail(toks[i][2])
        elif typ == LPAR or typ == FUNC:
            nesting += 1
            opened += 1
            if nesting > NESTING or opened > MAX_PAREN_DEPTH:
                raise _Bail(col)
            if typ == FUNC:
                if toks[i][0] != LPAR:  # (FUNC is a name directly followed by "(")
                    raise _Bail(col)
                i += 1
            if typ == LPAR:
                node, depth, i = expr(toks, i, line, nesting, opened)
                rp = toks[i]
                if rp[0] != RPAR:
                    raise _Bail(rp[2])
                node.span = mkspan(line, col, line, rp[3])  # as _Lower.paren
            else:
                args = []
                depth = 1
                if toks[i][0] != RPAR:
                    while True:
                        arg, d, i = expr(toks, i, line, nesting, opened)
                        args.append(arg)
                        if d >= depth:
                            depth = d + 1
                        sep = toks[i][0]
                        if sep == COMMA:
                            i += 1
                        elif sep == RPAR:
                            break
                        else:  # a reduction (`for`), or an error
                            raise _Bail(toks[i][2])
                node = _call_node(value, tuple(args), mkspan(line, col, line, toks[i][3]))
                if depth > MAX_DEPTH:
                    raise _Bail(col)
            i += 1
        elif typ in diff_ops or typ == SQRT:
            nesting += 1
            if nesting > NESTING or toks[i][0] not in primary_start:
                raise _Bail(col)
            inner, depth, i = primary(toks, i, line, nesting, opened)
            sp = inner.span
            span = mkspan(line, col, sp.end_line, sp.end_col)
            node = ir.Call("sqrt", (inner,), span=span) if typ == SQRT else ir.Diff(diff_ops[typ], inner, None, span=span)
            depth += 1
            if depth > MAX_DEPTH:
                raise _Bail(col)
            return node, depth, i  # the operand took the .name suffixes
        else:
            raise _Bail(col)
        while toks[i][0] == ATTR:
            typ, value, col, end = toks[i + 1]
            if typ != NAME:
                raise _Bail(toks[i][2])
            sp = node.span
            node = _Attr(node, value, mkspan(sp.line, sp.col, line, end))
            depth += 1
            if depth > MAX_DEPTH:
                raise _Bail(col)
            i += 2
        return node, depth, i

    def seq(toks, i, line, nesting, opened):
        # operands and operators by precedence, as _Lower._climb: (node, depth, i after)
        operands = []
        depths = []
        ops = []  # (precedence, prefix?, operator, column of a prefix operator)
        min_prec = 1
        while True:
            typ, value, col, end = toks[i]
            while typ in prefix_types:
                prec = 4 if value == "not" else 8
                if prec < min_prec:
                    raise _Bail(col)
                ops.append((prec, True, value, col))
                min_prec = prec
                i += 1
                typ, value, col, end = toks[i]
            if typ == NAME and toks[i + 1][0] != ATTR:  # the commonest operand, inline
                operands.append(_Name(value, mkspan(line, col, line, end)))
                depths.append(1)
                i += 1
            elif typ in primary_start:
                node, depth, i = primary(toks, i, line, nesting, opened)
                operands.append(node)
                depths.append(depth)
            else:
                raise _Bail(col)
            while True:
                typ, value, col, end = toks[i]
                if typ in infix_types:
                    prec = prec_of[value]
                    after = 1
                elif typ in primary_start:  # juxtaposition
                    prec = 7
                    after = 2
                elif typ == SUP:
                    operands[-1] = _superscript_power(operands[-1], value, line, col, end)
                    depth = depths[-1] + 1
                    if depth > MAX_DEPTH:
                        raise _Bail(col)
                    depths[-1] = depth
                    i += 1
                    continue
                else:
                    prec = after = 0  # the end of the sequence
                while ops:
                    entry = ops[-1]
                    top = entry[0]
                    if top > prec or (top == prec and prec != 9):
                        if top == 5 and prec == 5:  # comparisons do not chain
                            raise _Bail(col)
                        ops.pop()
                        if entry[1]:
                            arg = operands[-1]
                            sp = arg.span
                            node = _Unary(entry[2], arg, mkspan(line, entry[3], sp.end_line, sp.end_col))
                            depth = depths[-1] + 1
                        else:
                            right = operands.pop()
                            dr = depths.pop()
                            left = operands[-1]
                            lsp, rsp = left.span, right.span
                            node = _BinOp(entry[2], left, right, mkspan(lsp.line, lsp.col, rsp.end_line, rsp.end_col))
                            depth = depths[-1]
                            depth = (depth if depth > dr else dr) + 1
                        if depth > MAX_DEPTH:
                            raise _Bail(col)
                        operands[-1] = node
                        depths[-1] = depth
                    else:
                        break
                if after == 2:
                    ops.append((7, False, "*", 0))
                    node, depth, i = primary(toks, i, line, nesting, opened)
                    operands.append(node)
                    depths.append(depth)
                    min_prec = 8
                    continue
                if after:
                    ops.append((prec, False, normal[value], 0))
                    min_prec = 8 if prec == 9 else prec + 1
                    i += 1
                    break  # to the next operand
                return operands[0], depths[0], i

    def expr(toks, i, line, nesting, opened):
        then, depth, i = seq(toks, i, line, nesting, opened)
        if toks[i][0] != IF:
            return then, depth, i
        cond, dc, i = seq(toks, i + 1, line, nesting, opened)
        if toks[i][0] != ELSE:
            raise _Bail(toks[i][2])
        if nesting >= NESTING:
            raise _Bail(toks[i][2])
        orelse, do, i = expr(toks, i + 1, line, nesting + 1, opened)
        node = IfExp(cond, then, orelse, span=mkspan(then.span.line, then.span.col, orelse.span.end_line, orelse.span.end_col))
        depth = max(depth, dc, do) + 1
        if depth > MAX_DEPTH:
            raise _Bail(toks[i][2])
        return node, depth, i

    def read(text, s0, e0, typ0, line, line_start, endpos, nl_ok, open_before, after_row, trace):
        """The expression whose first token (already typed by the lexer) is text[s0:e0].
        Returns (node, its depth, tokens read after the first, the next token's start);
        raises _Bail(the offset where it gave up)."""
        ls = line_start - 1  # column = offset - ls
        n_text = len(text)
        # 1. the tokens up to the end of the line, typed as PpmeLexer would type them
        # after the token before (a word whose type is not certain ends the list)
        toks = [(typ0, text[s0:e0], s0 - ls, e0 - ls)]
        prev = typ0
        level = 1 if typ0 == LPAR else 0  # brackets opened since the expression's start
        for m in iter(scanner(text, e0, endpos).match, None):
            kind = m.lastindex
            s, e = m.span(kind)
            value = text[s:e]
            if kind == _WORD:
                both = word_types[prev].get(value) if prev in word_types else False
                if both is None:
                    if value in keywords:
                        break
                    if e < n_text and text[e] == "(":
                        ok = func_ok[prev]
                        if ok is None:
                            break
                        typ = FUNC if ok else NAME
                    else:
                        typ = NAME
                elif both is False:
                    break
                else:
                    typ = both[1] if e < n_text and text[e] == "(" else both[0]
            elif kind == _PUNCT:
                typ = punct[value]
                # a "," or a closing bracket outside the brackets opened here ends the
                # expression: the list stops there (an expression inside brackets the
                # LALR parser opened is read from its start to that bracket only)
                if typ in openers:
                    level += 1
                elif typ in closers or typ == COMMA:
                    if level == 0:
                        toks.append((typ, value, s - ls, e - ls))
                        break
                    if typ != COMMA:
                        level -= 1
            elif kind == _NUMBER:
                if not number_ok.get(prev):
                    break
                typ = NUMBER
            elif kind == _SUPERSCRIPT:
                typ = SUP
            elif kind == _NL:
                toks.append(("_NL", value, s - ls, e - ls))
                break
            else:
                typ = "STRING"
            toks.append((typ, value, s - ls, e - ls))
            prev = typ
        # reading past the list finds no token; the fast path gives up where the list ends
        stop = toks[-1][3]
        toks.append((None, "", stop, stop))
        # 2. the expression
        try:
            node, depth, i = expr(toks, 0, line, 0, open_before)
            typ, value, col, end = toks[i]
            if typ not in after_row or (typ == "_NL" and not nl_ok):
                raise _Bail(col)
        except _Bail as stop:
            raise _Bail(stop.args[0] + ls) from None  # as an offset
        if trace is not None:
            trace.extend((t[0], t[1], line, t[2]) for t in toks[1:i])
        return node, depth, i - 1, col + ls

    return entries, read, analysis


_INF = float("inf")
_NODE_TOKENS = frozenset(("expr", "let!", "assign!"))  # the tokens whose value is an IR node


def _call_node(name: str, args: tuple, sp: ir.Span) -> ir.Expr:
    """``_Lower.call`` without its checks (the fast path leaves a malformed operator to it)."""
    n = len(args)
    if name in ("dot", "cross") and n == 2:
        return ir.BinOp("·" if name == "dot" else "×", args[0], args[1], span=sp)
    if name in ("lap", "grad", "div") and n == 1:
        return ir.Diff(name, args[0], span=sp)
    if name == "diff" and n == 2 and isinstance(args[1], ir.Name) and args[1].id in _AXES:
        return ir.Diff("partial", args[0], args[1].id, span=sp)
    if name in ("lap", "grad", "div", "diff"):
        raise _Bail(sp.col)
    return _Call(name, args, sp)


def _fast_number(value: str, where: int):
    """``_Lower._number`` for the fast path: an out-of-range number is left to it."""
    try:
        if "." in value or "e" in value or "E" in value:
            number = float(value)
            if number == _INF:
                raise _Bail(where)
            return number
        return int(value)
    except (OverflowError, ValueError):
        raise _Bail(where) from None


def _analyse_expression_states(rows, keywords: dict, sigma: set, operand_start: set) -> dict:
    """The table facts the fast path relies on, as plain data (cached with the tables):
    the states where an expression may start, and how the lexer types a word or a
    number after each kind of token inside an expression (see ``_expression_fast_path``)."""
    NAME, FUNC = "NAME", "FUNC"
    # the states inside expressions: reachable from one expecting `expr`
    entries = {}
    for state, row in enumerate(rows):
        if row is not None and type(row.get("expr")) is int:
            starts = frozenset(t for t in operand_start if type(row.get(t)) is int)
            if starts:
                entries[state] = (row["expr"], starts)
    seen = set(entries)
    work = list(entries)
    while work:
        for sym, nxt in rows[work.pop()].items():
            if type(nxt) is int and (sym in sigma or not sym.isupper()) and nxt not in seen:
                seen.add(nxt)
                work.append(nxt)

    def word_type(acc, value, paren):  # PpmeLexer's rule
        typ = keywords.get(value)
        if typ is None or typ not in acc:
            if typ is None or "NAME" in acc or "FUNC" in acc:
                typ = FUNC if paren and "FUNC" in acc else NAME
        return typ

    # decisions per token type read last: FUNC allowed after it (True/False, None: the
    # states disagree), the type of each keyword word (None: they disagree), numbers
    # plain NUMBER (not INT) in all of them
    func_ok, word_types, number_ok = {}, {}, {}
    for p in sigma:
        tops = [rows[x][p] for x in seen if type(rows[x].get(p)) is int]
        accs = [rows[z] for z in tops]
        if not accs:
            continue
        f = {"FUNC" in a for a in accs}
        func_ok[p] = f.pop() if len(f) == 1 else None
        types = {}
        for value in keywords:
            both = {(word_type(a, value, False), word_type(a, value, True)) for a in accs}
            types[value] = both.pop() if len(both) == 1 else None
        word_types[p] = types
        number_ok[p] = not any("INT" in a and "NUMBER" not in a for a in accs)
    return dict(entries=entries, func_ok=func_ok, word_types=word_types, number_ok=number_ok)


# --------------------------------------------------------------------------- statements, fast


def _statement_fast_path(rows: list, keywords: dict, punct: dict, analysis: dict) -> dict:
    """Readers for whole ``let NAME = expr`` and ``target op= expr`` statements, the
    commonest lines of a program. Like the expression fast path they build exactly what
    the LALR parser and ``_Lower`` would build and leave everything else to them: they
    give up (return None) on a type, a unit, ∇ ∂ √, a reduction, a line break inside
    brackets, anything they cannot type with certainty and an error of any kind.

    ``let``: where the lexer types ``let`` as the keyword, the statement up to and with
    its newline becomes one token, ``let!``, carrying the Let node. The parser's table
    learns it (``rows`` is extended in place): where ``let`` is reduced on, so is
    ``let!``; where ``let`` is shifted (always to the same state), ``let!`` goes to an
    extra state, a copy of the state the LALR parser reaches after the statement's
    newline where the ``let`` reduction takes the ready node. So the parser does the same
    reductions, the lexer types the next token in a state accepting the same tokens, and
    an error on the next token expects the same tokens; an error on ``let!`` itself is
    reported on the ``let`` (``_Driver.parse``).

    An assignment starts with a name, which may begin other things: the name is an
    ordinary token, and where the parser has shifted it into the state of a statement's
    first name (always the same state), the rest of the statement becomes one token,
    ``assign!``, which that state shifts to an extra state as above (whose ``assign``
    reduction takes the name and the ready node).

    Returns ``dict(let_read, let_done, assign_read, assign_state)``: the readers, the
    state after ``let!``, the state after a statement's first name; the readers are None
    where the table does not have the expected shape (then those lines go the usual way)."""
    none = dict(let_read=None, let_done=None, assign_read=None, assign_state=None)
    LET, EQUAL = keywords.get("let"), punct.get("=")
    if LET is None or EQUAL is None:  # pragma: no cover - another grammar
        return none
    word_types, func_ok, number_ok = analysis["word_types"], analysis["func_ok"], analysis["number_ok"]
    LPAR, RPAR, COMMA, ATTR = punct["("], punct[")"], punct[","], punct["."]
    MINUS, PLUS, NOT, IF, ELSE = punct["-"], punct["+"], keywords["not"], keywords["if"], keywords["else"]
    NAME, FUNC, NUMBER, SUP = "NAME", "FUNC", "NUMBER", "SUPERSCRIPT"
    infix_types = {punct[v] for v in _INFIX_PREC if v in punct} | {keywords["or"], keywords["and"]}
    prefix_types = {MINUS, PLUS, NOT}
    normal = {op: _UNICODE_CMP.get(op, _POW.get(op, op)) for op in _INFIX_PREC}
    if {punct.get(v, keywords.get(v)) for v in _INFIX_PREC} != infix_types:  # pragma: no cover
        return none
    JUXTAPOSED = (7, False, "*", 8, 7)  # (as an entry of infix_of)
    # every token the reader takes is one the analysis typed words after
    taken = {NAME, FUNC, NUMBER, LPAR, RPAR, COMMA, ATTR, SUP, IF, ELSE} | prefix_types | infix_types
    if not taken <= set(word_types) or not taken <= set(func_ok):  # pragma: no cover
        return none
    terminals = set(keywords.values()) | set(punct.values()) | {"FUNC", "NUMBER", "INT", "STRING", "SUPERSCRIPT"}
    word_types, func_ok, number_ok = dict(word_types), dict(func_ok), dict(number_ok)

    def first_typing(state) -> str | None:
        """A key for word_types, func_ok and number_ok typing the expression's first
        token as PpmeLexer does in ``state``, the state it is read in; None when a token
        the reader takes first would not be accepted there."""
        acc = rows[state]
        if not {NAME, FUNC, NUMBER, LPAR} | prefix_types <= set(acc):
            return None  # pragma: no cover
        key = f"(first in {state})"
        words = {}
        for value, typ in keywords.items():
            pair = []
            for paren in (False, True):
                t = typ  # (PpmeLexer's rule)
                if t not in acc and ("NAME" in acc or "FUNC" in acc):
                    t = FUNC if paren and "FUNC" in acc else NAME
                pair.append(t)
            words[value] = tuple(pair)
        if {t for pair in words.values() for t in pair if t in acc} - {NAME, FUNC, NOT}:
            return None  # pragma: no cover - a keyword that may start the expression
        word_types[key] = words
        func_ok[key] = "FUNC" in acc
        number_ok[key] = not ("INT" in acc and "NUMBER" not in acc)
        return key

    def ends_with_newline(state) -> int | None:
        """The state after ``expr _NL`` from ``state`` (after the expression only a newline)."""
        after = rows[state].get("expr")
        if type(after) is not int or set(rows[after]) != {"_NL"}:
            return None  # pragma: no cover
        done = rows[after]["_NL"]
        return done if type(done) is int else None

    def reduced_by(state, size, origin) -> bool:
        # every action of the state reduces by that rule
        return all(type(a) is tuple and a[:2] == (size, origin) for a in rows[state].values())

    mkspan = _mkspan
    limit = _LET_MAX_CHARS
    no_words: dict = {}
    # the token regex for findall: _TOKEN's alternatives in _TOKEN's order (so the same
    # matches; a newline, the one alternative left out, cannot occur in the range read),
    # grouped as (blanks, word, a "(" right after the word, any other token): a call's
    # name and its "(" are one match
    find_tokens = re.compile(rf"([ \t\f]*+)(?:({_WORD_RE})(\()?|({_NUMBER_RE}|{_PUNCT_RE}|{_STRING_RE}|{_SUPERSCRIPT_RE}))").findall
    match_token = _TOKEN.match
    # the text of a line from a position up to its end, as the readers give it to findall:
    # up to a comment, a "\r" or the newline (a "\r" not before the newline leaves a
    # statement to the LALR parser, as the newline token must follow its last token)
    rest_of_line = re.compile(r"[^\n#\r]*+").match
    END_OF_LINE = ("", "", "", "")
    # The typing tables, keyed by the token read last as ``expression`` knows it: a
    # symbol by its text (no look-up of its terminal per token), the rest by terminal
    symbol_of = {t: v for v, t in punct.items()}
    word_types = {symbol_of.get(k, k): v for k, v in word_types.items()}
    func_ok = {symbol_of.get(k, k): v for k, v in func_ok.items()}
    number_ok = {symbol_of.get(k, k): v for k, v in number_ok.items()}
    # the infix operators by their text (keywords by terminal), as entries of the
    # operator stack: (precedence, False, the operator in the IR, the lowest precedence
    # of an operand after it, the lowest precedence of the operators it ends: ^ is
    # right-associative, the others left)
    infix_of = {}
    for v, p in _INFIX_PREC.items():
        infix_of[v if v in punct else keywords[v]] = (p, False, normal[v], 8 if p == 9 else p + 1, 10 if p == 9 else p)

    def lowest_after(ops) -> int:
        # the lowest precedence an operand (or a prefix operator) may have after the top
        # of the operator stack (1 at the start of a sequence)
        if not ops:
            return 1
        top = ops[-1]
        return top[0] if top[1] else top[3]

    small_powers = {c: v for c, v in _SUPERSCRIPT_DIGITS.items()}  # x², x³: one superscript digit
    special_calls = {"dot", "cross", "lap", "grad", "div", "diff"}  # (other nodes, or errors: _call_node)

    def call(name, args, line, col, end):
        if name in special_calls:
            return _call_node(name, args, mkspan(line, col, line, end))
        return Call(name, args, line, col, end)
    AND, OR = keywords["and"], keywords["or"]
    # keywords a word after "." may be (typed NAME there: `p.x`)
    attr_keywords = {w for w, both in word_types.get(".", {}).items() if both is not None and both[0] == NAME}
    superscript_first = "⁻" + _SUPERSCRIPTS
    digits = "0123456789"
    PAREN, CALL, COND, ORELSE = range(4)
    max_frames = MAX_PAREN_DEPTH - 10  # (brackets and conditionals: fewer brackets than that)
    Name, Num, Attr, BinOp, Unary, Cond, Call = _Name_at, _Num_at, _Attr_at, _BinOp_at, _Unary_at, _IfExp_at, _Call_at
    reduce_operators = _reduce_operators

    def expression(text, line, ls, prev, start, eol):
        """The expression whose text runs from ``start`` to ``eol`` (the end of the line:
        a comment, a "\\r" or the newline; see rest_of_line) on ``line`` (``ls`` + 1 is the
        index of the line's first character); ``prev`` types its first token
        (first_typing). Returns the node or None. The caller checks that the newline
        token follows where its last token ends (``ls`` + its span's end column): then no
        character was skipped.

        One pass over the tokens: each is typed as PpmeLexer would type it (the first in
        the state it is read in, the others from the token before, as
        _expression_fast_path does), then taken by precedence climbing as expr/seq/primary
        there do it, with a stack of the open brackets, calls and conditionals instead of
        recursion, and without a depth table: a short expression cannot reach
        MAX_EXPR_DEPTH, a long one's depth is measured once it is built. Anything it
        does not take, or is not sure of, returns None: the LALR parser reads it."""
        operands: list = []  # of the current sequence
        ops: list = []  # entries of infix_of, JUXTAPOSED, or (precedence, True, operator, column) of a prefix one
        frames: list = []  # (PAREN, operands, ops, column) | (CALL, operands, ops, column, name, args) | (COND, then) | (ORELSE, then, cond)
        want = True  # an operand is expected (else an operator, .name, a superscript or the end)
        attr_ok = False  # the last operand is a primary (it may take .name)
        # The tokens up to the end of the line (before a comment), all at once: findall
        # skips what no token matches, so the positions (the sum of the lengths) are
        # checked at the end (by the caller), where the newline token must follow.
        tokens = iter(find_tokens(text, start, eol))
        col = start - ls  # the column after the last token read (every token is on `line`)
        try:
            for blanks, word, paren, other in tokens:
                s = col + len(blanks)
                if not want:
                    # after an operand: an infix operator, .name, a superscript, a
                    # juxtaposed operand (a primary), or the end of the sequence; the
                    # operators it ends (down to precedence `least`) are reduced first
                    if other:
                        infix = infix_of.get(other)
                        if infix is not None:
                            least = infix[4]
                        elif other == ")" or other == ",":
                            least = 0
                        elif other == ".":
                            if not attr_ok:
                                return None
                            blanks, word, paren, other = next(tokens, END_OF_LINE)
                            if not word or paren or (word in keywords and word not in attr_keywords):
                                return None
                            col = s + 1 + len(blanks) + len(word)
                            node = operands[-1]
                            operands[-1] = Attr(node, word, line, node.span.col, col)
                            prev = NAME
                            continue
                        elif other[0] in superscript_first:
                            e = s + len(other)
                            base = operands[-1]
                            power = small_powers.get(other)
                            if power is None:
                                operands[-1] = _superscript_power(base, other, line, s, e)
                            else:  # (x², the common one, inline)
                                operands[-1] = BinOp("^", base, Num(power, None, line, s, e), line, base.span.col, e)
                            col = e
                            attr_ok = False
                            prev = SUP
                            continue
                        elif other == "(" or other[0] in digits or other[0] == ".":
                            least = 7  # juxtaposition
                        else:
                            return None
                        e = s + len(other)
                    else:
                        infix = None
                        least = 7  # juxtaposition
                        if word in keywords:
                            both = word_types.get(prev, no_words).get(word)
                            if both is None:
                                return None
                            typ = both[1] if paren else both[0]
                            if typ == AND or typ == OR:
                                infix = infix_of[typ]
                                least = infix[4]
                            elif typ == IF or typ == ELSE:
                                least = 0
                            elif typ != NAME and typ != FUNC:
                                return None
                        e = s + len(word)
                    # (each operand reduced here ends where the last token ended: col)
                    if not reduce_operators(ops, operands, least, line, col):
                        return None
                    if infix is not None:
                        ops.append(infix)
                        col = e
                        prev = other or typ
                        want = True
                        continue
                    if least:
                        # juxtaposition: this token starts the next operand, a primary
                        ops.append(JUXTAPOSED)
                    else:
                        # the end of a sequence: what ends it says what it was
                        ender = other or typ
                        node = operands[0]
                        if frames and frames[-1][0] == COND:
                            if ender != ELSE:
                                return None
                            frames[-1] = (ORELSE, frames[-1][1], node)
                        elif ender == IF:  # node is the `then` of a conditional
                            frames.append((COND, node))
                        else:
                            while frames and frames[-1][0] == ORELSE:
                                _kind, then, cond = frames.pop()
                                node = Cond(cond, then, node, line, then.span.col, col)
                            if not frames:
                                return None
                            frame = frames[-1]
                            if frame[0] == PAREN:
                                if ender != ")":
                                    return None
                                frames.pop()
                                operands, ops = frame[1], frame[2]
                                node.span = mkspan(line, frame[3], line, e)  # as _Lower.paren
                                operands.append(node)
                                col = e
                                attr_ok = True
                                prev = ender
                                continue
                            frame[5].append(node)  # a call's argument
                            if ender == ")":
                                frames.pop()
                                operands, ops = frame[1], frame[2]
                                operands.append(call(frame[4], tuple(frame[5]), line, frame[3], e))
                                col = e
                                attr_ok = True
                                prev = ender
                                continue
                            if ender != ",":
                                return None
                        # a new sequence: a condition, an else part or an argument
                        operands, ops = [], []
                        col = e
                        prev = ender
                        want = True
                        continue
                # an operand: a prefix operator or a primary
                if word:
                    col = s + len(word)
                    if word in keywords:
                        both = word_types.get(prev, no_words).get(word)
                        if both is None:
                            return None
                        typ = both[1] if paren else both[0]
                        if typ == NOT and not paren:
                            if lowest_after(ops) > 4:
                                return None
                            ops.append((4, True, word, s))
                            prev = NOT
                            want = True
                            continue
                        if typ != (FUNC if paren else NAME):
                            return None
                    elif paren and func_ok.get(prev) is not True:
                        return None
                    if paren:  # a call: FUNC and its "("
                        if len(frames) > max_frames:
                            return None
                        frames.append((CALL, operands, ops, s, word, []))
                        operands, ops = [], []
                        col += 1
                        prev = "("
                        want = True
                        continue
                    operands.append(Name(word, line, s, col))
                    prev = NAME
                elif other:
                    col = s + len(other)
                    if other == "(":
                        if len(frames) > max_frames:
                            return None
                        frames.append((PAREN, operands, ops, s))
                        operands, ops = [], []
                        prev = other
                        want = True
                        continue
                    if other[0] in digits or (other[0] == "." and other != "."):
                        if not number_ok.get(prev):
                            return None
                        # _Lower._number (an int of too many digits: ValueError, below)
                        if other.isdigit():
                            number = int(other)
                        else:
                            number = float(other)
                            if number == _INF:
                                return None
                        operands.append(Num(number, None, line, s, col))
                        prev = NUMBER
                    elif other == "-" or other == "+":
                        if lowest_after(ops) > 8:
                            return None
                        ops.append((8, True, other, s))
                        prev = other
                        want = True
                        continue
                    elif other == ")" and not operands and not ops and frames and frames[-1][0] == CALL and not frames[-1][5]:
                        # f(): no argument (a new sequence is empty only right after the "(")
                        frame = frames.pop()
                        operands, ops = frame[1], frame[2]
                        operands.append(call(frame[4], (), line, frame[3], col))
                        prev = other
                    else:
                        return None
                else:
                    return None  # (a string)
                attr_ok = True
                want = False
            # the end of the line
            if want:
                return None
            reduce_operators(ops, operands, 0, line, col)  # (every operator has precedence >= 1)
            node = operands[0]
            if frames and frames[-1][0] == COND:
                return None
            while frames and frames[-1][0] == ORELSE:
                _kind, then, cond = frames.pop()
                node = Cond(cond, then, node, line, then.span.col, col)
            if frames:
                return None
            if eol - start > limit and (eol - start > 4000 or not _depth_at_most(node, MAX_EXPR_DEPTH)):
                return None  # (each token is a character at least, and makes 3 nodes at most)
            return node  # (its span ends at col)
        except (_Bail, ValueError):  # a number out of range, a malformed operator: the LALR parser's
            return None

    out = dict(none)
    # ---- let NAME = expr
    after_let = {row[LET] for row in rows if row is not None and type(row.get(LET)) is int}
    t1 = after_let.pop() if len(after_let) == 1 else None
    t2 = rows[t1].get("NAME") if t1 is not None else None
    t3 = rows[t2].get(EQUAL) if type(t2) is int else None
    done = ends_with_newline(t3) if type(t3) is int else None
    let_first = first_typing(t3) if done is not None else None
    if let_first is not None and not set(rows[t1]) & terminals and reduced_by(done, 5, "let"):
        # (after `let` a word is always NAME)
        # `let!` is `let` for the reductions before it, and shifts to the state after
        # the newline, where the `let` reduction takes the ready node (its value)
        let_done = len(rows)
        rows.append({sym: (1, "let", None) for sym in rows[done]})
        for row in rows:
            act = row.get(LET) if row is not None else None
            if act is not None:
                row["let!"] = let_done if type(act) is int else act

        # after `let`, the tokens NAME (any word) and "=" (not "=="), as the lexer reads
        # them (group 2), then the rest of the line (group 3; as rest_of_line)
        let_header = re.compile(rf"()[ \t\f]*+({_WORD_RE})[ \t\f]*+=(?!=)([^\n#\r]*+)").match
        # the same for the next line, with the end of this one, where the next line is a
        # let: the newline token PpmeLexer reads there (one newline and the indentation,
        # group 1, as a `let` follows), then `let`, which it types LET after a let
        # statement (let_next), and the same groups as let_header. One match instead of
        # the newline's, `let`'s, the header's and a search for the end of the line.
        next_let = re.compile(
            rf"[ \t\f]*+\r?\n([\t ]*+)let(?![^\W{_SUPERSCRIPTS}])[ \t\f]*+({_WORD_RE})[ \t\f]*+=(?!=)([^\n#\r]*+)").match
        if LET not in rows[let_done]:  # pragma: no cover - (then `let` is a name there)
            next_let = lambda text, pos: None  # noqa: E731

        def read_let(text, pos, line, line_start, indent, header=None):
            """``NAME = expr`` and its newline, from ``pos`` (just after ``let``) on
            ``line``, whose indentation is ``indent`` (``header``: the next_let match
            that read this line's header with the line before). Returns (the Let's name,
            its expression, the newline's token regex match, None), or where a let
            follows on the next line with the same indentation, (name, expression, None,
            the next_let match of its header); None when the statement is not read."""
            m = let_header(text, pos) if header is None else header
            if m is None:
                return None
            start, eol = m.span(3)
            ls = line_start - 1
            node = expression(text, line, ls, let_first, start, eol)
            if node is None:
                return None
            end = node.span.end_col + ls  # (where its last token ends)
            after = next_let(text, end)
            if after is not None and after.group(1) == indent:
                return m.group(2), node, None, after
            nl = match_token(text, end)
            if nl is None or nl.lastindex != _NL:
                return None  # (a character no token matches was skipped)
            return m.group(2), node, nl, None

        out.update(let_read=read_let, let_done=let_done)

    # ---- target op= expr (target: NAME or NAME.NAME...)
    starts = [row for row in rows[:len(rows)] if row is not None and type(row.get("assign")) is int]
    first = {row.get("NAME") for row in starts}
    after_target = {row.get("target") for row in starts}
    if len(first) != 1 or len(after_target) != 1:
        return out  # pragma: no cover
    t_name, t_target = first.pop(), after_target.pop()
    if type(t_name) is not int or type(t_target) is not int or not reduced_by(t_name, 1, "target"):
        return out  # pragma: no cover
    t_dot = rows[t_target].get(ATTR)
    t_attr = rows[t_dot].get("NAME") if type(t_dot) is int else None
    if type(t_attr) is not int or set(rows[t_dot]) & terminals or not reduced_by(t_attr, 3, "target"):
        return out  # pragma: no cover - (after the dot a word is always NAME)
    op_first = {}  # augop -> first_typing of the expression after it
    done = None
    for op in ("=", "+=", "-=", "*=", "/="):
        t_op = rows[t_target].get(punct.get(op))
        if type(t_op) is not int or not reduced_by(t_op, 1, "augop"):
            return out  # pragma: no cover
        key = first_typing(t_op)
        t_expr = rows[t_target].get("augop")
        d = ends_with_newline(t_expr) if type(t_expr) is int else None
        if key is None or d is None or done not in (None, d):
            return out  # pragma: no cover
        op_first[op] = key
        done = d
    if not reduced_by(done, 4, "assign"):
        return out  # pragma: no cover
    assign_done = len(rows)
    rows.append({sym: (2, "assign", _second) for sym in rows[done]})
    rows[t_name]["assign!"] = assign_done

    def read_assign(match, text, line, line_start, first):
        """The rest of an assignment whose first name is the token ``first`` (the
        lexer's scanner ``match`` is just after it) and its newline. Returns (the Assign,
        the newline's match) or None."""
        ls = line_start - 1
        target = ir.Name(first.value, span=mkspan(first.line, first.column, first.end_line, first.end_column))
        while True:
            m = match()
            if m is None or m.lastindex != _PUNCT:
                return None
            op = m.group(_PUNCT)
            if op != ".":
                break
            m = match()
            if m is None or m.lastindex != _WORD:
                return None
            s, e = m.span(_WORD)
            sp = target.span
            target = ir.Attr(target, text[s:e], span=mkspan(sp.line, sp.col, line, e - ls))
        key = op_first.get(op)
        if key is None:
            return None
        start = m.end()
        node = expression(text, line, ls, key, start, rest_of_line(text, start).end())
        if node is None:
            return None
        nl = match_token(text, node.span.end_col + ls)
        if nl is None or nl.lastindex != _NL:
            return None  # (a character no token matches was skipped)
        sp, vs = target.span, node.span
        return ir.Assign(target, op, node, span=mkspan(sp.line, sp.col, vs.end_line, vs.end_col)), nl

    out.update(assign_read=read_assign, assign_state=t_name)
    return out


def _second(children):
    return children[1]


_LET_MAX_CHARS = 50  # a token has a character at least and makes 3 nodes at most: no deeper than MAX_EXPR_DEPTH


def _depth_at_most(node: ir.Node, limit: int) -> bool:
    """Whether the expression tree is at most ``limit`` levels deep (as _Lower counts
    them, or deeper: a ⁻ superscript's Unary is a level here, not there)."""
    work = [(node, 1)]
    while work:
        n, d = work.pop()
        if d > limit:
            return False
        work.extend((k, d + 1) for k in n._child_list())
    return True


# --------------------------------------------------------------------------- the parser


def _cache_dir() -> str | None:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    d = os.path.join(base, "ppme")
    try:
        os.makedirs(d, exist_ok=True)
        if not os.access(d, os.W_OK):
            return None
    except OSError:
        return None
    return d


def _cache_file() -> str | None:
    d = _cache_dir()
    # lark checks the grammar's hash stored in the file, so a stale cache is rebuilt
    return os.path.join(d, "ppme-grammar.lark-cache") if d else None


# Bump when the layout of the cached tables changes.
_TABLES_FORMAT = 2


def _tables_file(grammar: str) -> str | None:
    d = _cache_dir()
    if d is None:
        return None
    key = zlib.crc32(grammar.encode("utf-8"))
    return os.path.join(d, f"ppme-tables-{_TABLES_FORMAT}-{key:08x}-{len(grammar)}.marshal")


def _load_tables(path: str | None, grammar: str) -> dict | None:
    if path is None:
        return None
    try:
        with open(path, "rb") as fh:
            tables = marshal.load(fh)
    except (OSError, EOFError, ValueError, TypeError):
        return None
    if not isinstance(tables, dict) or tables.get("grammar") != grammar or tables.get("rules") != _rule_methods():
        return None
    return tables


def _rule_methods() -> list[str]:
    """The callbacks ``_Lower`` defines: lark picks a method by a rule's name, so adding
    or removing one changes the callbacks and makes cached tables stale."""
    return sorted(k for k, v in vars(_Lower).items() if callable(v))


def _save_tables(path: str | None, tables: dict) -> None:
    if path is None:
        return
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as fh:
            marshal.dump(tables, fh)
        os.replace(tmp, path)  # atomic: a parallel process reads the old or the new file
    except (OSError, ValueError):  # ValueError: not plain data (not cached then)
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _callback_spec(f, lower):
    """lark's callback for one rule as data: the chain of lark's wrappers around a method
    of ``lower`` or the default tree builder (see ``_callback``, which rebuilds it)."""
    from functools import partial

    from lark import parse_tree_builder as ptb

    if type(f) is ptb.ExpandSingleChild:
        return ("expand1", _callback_spec(f.node_builder, lower))
    if type(f) is ptb.ChildFilterLALR:
        return ("filter", tuple(tuple(x) for x in f.to_include), f.append_none,
                _callback_spec(f.node_builder, lower))
    if type(f) is ptb.ChildFilterLALR_NoPlaceholders:
        return ("filter", tuple((i, e, 0) for i, e in f.to_include), 0,
                _callback_spec(f.node_builder, lower))
    if isinstance(f, partial) and getattr(f.func, "__name__", "") == "default_callback" and len(f.args) == 1:
        return ("tree", str(f.args[0]))
    if getattr(f, "__self__", None) is lower and getattr(lower, f.__name__, None) == f:
        return ("method", f.__name__)
    raise TypeError(f"unknown lark callback {f!r}")


def _callback(spec, lower):
    """The function a ``_callback_spec`` describes; behaves as lark's wrappers do."""
    kind = spec[0]
    if kind == "method":
        return getattr(lower, spec[1])
    if kind == "tree":
        data = spec[1]
        return lambda children: _Tree(data, children)
    if kind == "expand1":
        inner = _callback(spec[1], lower)

        def expand_single_child(children):
            if len(children) == 1:
                return children[0]
            return inner(children)

        return expand_single_child
    if kind == "filter":
        _kind, to_include, append_none, inner_spec = spec
        inner = _callback(inner_spec, lower)
        tree_data = inner_spec[1] if inner_spec[0] == "tree" and type(inner_spec[1]) is str else None
        compiled = _compiled_filter(to_include, append_none, inner, tree_data)
        if compiled is not None:
            return compiled

        def child_filter(children):  # pragma: no cover - a filter _compiled_filter refuses
            # lark's ChildFilterLALR: placeholders (None) for absent optional parts, the
            # children of `_rule`s spliced in
            filtered = []
            for i, to_expand, add_none in to_include:
                if add_none:
                    filtered += [None] * add_none
                if to_expand:
                    if filtered:
                        filtered += children[i].children
                    else:  # left recursion: reuse the list
                        filtered = children[i].children
                else:
                    filtered.append(children[i])
            if append_none:
                filtered += [None] * append_none
            return inner(filtered)

        return child_filter
    raise ValueError(f"unknown callback kind {kind!r}")


def _compiled_filter(to_include, append_none, inner, tree_data=None):
    """lark's child filter for one rule, specialised for the common shapes: it runs once
    per reduction, and the loop over the filter's description in ``child_filter`` costs
    more than the rule's own callback. Same result as that loop; None for another shape
    (then the loop is used).

    - no list spliced in: the kept children, with None for absent optional parts, picked
      by one ``itemgetter`` (index -1 is a None appended to the children);
    - a helper rule's list first (left recursion: lark reuses that list and appends the
      rest to it), then kept children.
    """
    from operator import itemgetter

    if type(append_none) is not int or any(type(i) is not int or type(n) is not int for i, _e, n in to_include):
        return None  # pragma: no cover - not lark's usual description
    build = (lambda children: _Tree(tree_data, children)) if tree_data is not None else inner
    expanded = [k for k, (_i, e, _n) in enumerate(to_include) if e]
    if not expanded:
        picks: list[int] = []
        for i, _e, add_none in to_include:
            picks.extend([-1] * add_none)
            picks.append(i)
        picks.extend([-1] * append_none)
        if len(picks) == 1:
            only = picks[0]
            if only == -1:  # pragma: no cover - lark keeps at least one child
                return None
            return lambda c: inner([c[only]])
        pick = itemgetter(*picks)
        if -1 in picks:
            def child_filter(c):
                c.append(None)
                return inner(list(pick(c)))
        else:
            def child_filter(c):
                return inner(list(pick(c)))
        return child_filter
    first_i, _e, first_none = to_include[0]
    if expanded != [0] or first_none or append_none or any(n for _i, _e, n in to_include):
        return None  # a list in the middle, or placeholders: the loop (rare rules)
    rest = [i for i, _e, _n in to_include[1:]]
    if len(rest) == 1:
        last = rest[0]

        def child_filter(c):
            children = c[first_i].children
            children.append(c[last])
            return build(children)

        if tree_data is not None:  # what it does, for _let_lane
            child_filter.appends = (first_i, last, tree_data)
        return child_filter
    if not rest:  # pragma: no cover - lark expands a lone list itself
        return None
    pick = itemgetter(*rest)

    def child_filter(c):
        children = c[first_i].children
        children += pick(c)
        return build(children)

    return child_filter


def _build_tables(grammar: str, lower: _Lower) -> tuple[dict, bool]:
    """lark's LALR table for the grammar, as plain data. Returns (tables, whether they can
    be cached): a lark callback of an unknown kind is kept as the callable itself."""
    from lark import Lark
    from lark.lexer import Lexer, PatternStr
    from lark.parsers.lalr_analysis import Shift

    literals: dict[str, str | None] = {}

    class _LarkLexer(PpmeLexer, Lexer):
        # lark builds its lexer from the grammar's terminals; only the literals are kept
        __future_interface__ = 2

        def __init__(self, lexer_conf):
            keywords, punct = {}, {}
            for t in lexer_conf.terminals:
                if isinstance(t.pattern, PatternStr):
                    v = t.pattern.value
                    (keywords if v.isidentifier() else punct)[v] = t.name
            PpmeLexer.__init__(self, keywords, punct)

    opts = dict(
        parser="lalr",
        lexer=_LarkLexer,
        transformer=lower,
        keep_all_tokens=True,
        maybe_placeholders=True,
        start=["start", "expr_start"],
    )
    cache = _cache_file()
    try:
        lark = Lark(grammar, cache=cache or False, **opts)
    except Exception:  # an unwritable or corrupt cache: build in memory
        lark = Lark(grammar, **opts)
    for t in lark.terminals:
        literals[str(t.name)] = str(t.pattern.value) if isinstance(t.pattern, PatternStr) else None
    inner = lark.parser.parser.parser
    table = inner.parse_table
    callbacks = inner.callbacks
    cacheable = True
    # rows[state][symbol]: a shift or goto is the next state (an int >= 0); a reduction is
    # -1 - its index in `reductions`. Small ints and shared names keep the file quick to load.
    rows = {}
    reductions: list = []
    index: dict = {}
    for state, actions in table.states.items():
        row = {}
        for sym, (action, arg) in actions.items():
            sym = sys.intern(str(sym))  # lark's names are Tokens (str subclasses): plain data
            if action is Shift:
                row[sym] = arg
            else:
                k = index.get(arg)
                if k is None:
                    cb = callbacks[arg]
                    try:
                        spec = _callback_spec(cb, lower)
                    except Exception:
                        spec, cacheable = ("raw", cb), False
                    k = index[arg] = len(reductions)
                    reductions.append((len(arg.expansion), sys.intern(str(arg.origin.name)), spec))
                row[sym] = -1 - k
        rows[state] = row
    lex = lark.parser.lexer
    tables = dict(
        grammar=grammar,
        rules=_rule_methods(),
        rows=rows,
        reductions=reductions,
        start_states={str(k): v for k, v in table.start_states.items()},
        end_states={str(k): v for k, v in table.end_states.items()},
        keywords={str(k): str(v) for k, v in lex.keywords.items()},
        punct={str(k): str(v) for k, v in lex.punct.items()},
        literals=literals,
    )
    return tables, cacheable


_lock = threading.RLock()
_state: dict = {}


def _get():
    """The parser, built once per process: from the cached tables when they are there and
    for this grammar, else from lark (which then writes them)."""
    st = _state
    if st:
        return st
    grammar = GRAMMAR_PATH.read_text(encoding="utf-8")
    path = _tables_file(grammar)
    lower = _Lower()
    tables = _load_tables(path, grammar)
    driver = None
    cacheable = True
    if tables is not None:
        try:
            driver = _Driver(tables, lower)
        except Exception:  # tables of another version of this module: rebuild them
            driver = None
    if driver is None:
        tables, cacheable = _build_tables(grammar, lower)
        driver = _Driver(tables, lower)
        if cacheable:
            _save_tables(path, tables)
    lexer = PpmeLexer(tables["keywords"], tables["punct"])
    if lexer.use_fast_path(driver.rows, lower, tables) and cacheable:
        _save_tables(path, tables)  # with the fast path's table facts
    driver.let_done = lexer.let_done
    lexer.append_let = driver.append_let
    st.update(lower=lower, lexer=lexer, terms=tables["literals"], driver=driver)
    return st


class _SyntaxStop(Exception):
    """The driver met a token no action accepts (lark's UnexpectedToken, lighter)."""

    def __init__(self, token, expected):
        super().__init__(token)
        self.token = token
        self.expected = expected


class _DriverState:
    """What the lexer sees of the parser: the table and the state stack (as lark's)."""

    __slots__ = ("parse_conf", "state_stack", "value_stack")

    def __init__(self, parse_conf, state_stack, value_stack):
        self.parse_conf = parse_conf
        self.state_stack = state_stack
        self.value_stack = value_stack


class _Driver:
    """A lean LALR(1) loop over lark's parse table and lark's rule callbacks.

    It does what ``lark.parsers.lalr_parser_state.ParserState.feed_token`` does, with
    the table precompiled (a shift is an int, a reduce a (size, goto symbol, callback)
    tuple), so that the per-token overhead stays small: the parser is most of the
    linter's time on a long program.
    """

    def __init__(self, tables: dict, lower: _Lower):
        self.let_done = None  # the state after a `let!` (see _statement_fast_path)
        self.let_lanes: dict = {}  # (the two states under it) -> _let_lane's answer
        self.start_states = tables["start_states"]
        self.end_states = tables["end_states"]
        # rows[state][terminal or rule name]: lark's states are small ints, so a list
        states = tables["rows"]
        reductions = []  # (size, rule name, callback) of each rule
        for size, origin, spec in tables["reductions"]:
            if spec[0] == "raw":
                cb = spec[1]
            elif size == 1 and spec[0] == "expand1":
                cb = None  # `?rule` with one child: the child itself, no call
            else:
                cb = _callback(spec, lower)
            reductions.append((size, origin, cb))
        rows: list = [None] * (max(states) + 1)
        for state, actions in states.items():
            rows[state] = {sym: act if act >= 0 else reductions[-1 - act] for sym, act in actions.items()}
        self.rows = rows

        class _Conf:
            states = rows  # what the lexer looks at: the symbols each state accepts

        self.conf = _Conf

    def parse(self, lexer, text, start):
        rows = self.rows
        end_state = self.end_states[start]
        state_stack = [self.start_states[start]]
        value_stack: list = []
        push_state = state_stack.append
        push_value = value_stack.append
        ps = _DriverState(self.conf, state_stack, value_stack)
        tok = None
        append_let = self.append_let
        for tok in lexer.lex(text, ps):
            typ = tok.type
            if typ == "let!" and append_let(state_stack, value_stack, tok.value) is not None:
                continue
            while True:
                try:  # (a subscript is cheaper than .get; a missing action is rare)
                    act = rows[state_stack[-1]][typ]
                except KeyError:
                    if typ == "let!":  # a statement read whole: the error is on its `let`
                        t = tok
                        tok = Tok("LET", "let", t.line, t.column, t.line, t.column + 3, t.start_pos, t.start_pos + 3)
                    raise _SyntaxStop(tok, {s for s in rows[state_stack[-1]] if s.isupper()}) from None
                if type(act) is int:
                    push_state(act)
                    # (an expression or a statement read whole by the lexer: its node)
                    push_value(tok if typ not in _NODE_TOKENS else tok.value)
                    break
                size, origin, cb = act
                if size == 1:  # the most common: replace the top in place
                    if cb is not None:
                        value_stack[-1] = cb([value_stack[-1]])
                    state_stack[-1] = rows[state_stack[-2]][origin]
                    continue
                if size:
                    args = value_stack[-size:]
                    del value_stack[-size:]
                    del state_stack[-size:]
                    push_value(cb(args))
                else:
                    push_value(cb([]))
                push_state(rows[state_stack[-1]][origin])
        if tok is not None and tok.line is not None:
            end = Tok("$END", "", tok.line, tok.column, tok.end_line, tok.end_column, tok.start_pos, tok.end_pos)
        else:
            end = Tok("$END", "", None, None, None, None, None, None)
        while True:
            act = rows[state_stack[-1]].get("$END")
            if act is None:
                raise _SyntaxStop(end, {s for s in rows[state_stack[-1]] if s.isupper()})
            if type(act) is int:  # pragma: no cover - $END is never shifted
                raise _SyntaxStop(end, set())
            size, origin, cb = act
            if size:
                args = value_stack[-size:]
                del value_stack[-size:]
                del state_stack[-size:]
            else:
                args = []
            value_stack.append(args[0] if cb is None else cb(args))
            state_stack.append(rows[state_stack[-1]][origin])
            if state_stack[-1] == end_state:
                return value_stack[-1]

    def append_let(self, state_stack, value_stack, let: ir.Let) -> list | None:
        """A let statement after another (``let!`` on ``let_done``): where the table
        only adds the one before to the block's list of statements and shifts to
        ``let_done`` again (_let_lane), do just that; returns the list (None: the table's
        way). The stacks are then as before but for the top value, so the lexer adds
        the next lets of a run to that list itself, with no token and no trip through
        the driver's loop."""
        if state_stack[-1] != self.let_done or len(state_stack) < 3:
            return None
        key = (state_stack[-3], state_stack[-2])
        lanes = self.let_lanes
        data = lanes.get(key, lanes)
        if data is lanes:
            data = lanes[key] = _let_lane(self.rows, key[0], key[1], self.let_done)
        if data is None:
            return None
        block = value_stack[-2]
        if type(block) is not _Tree or block.data != data:
            return None
        block.children.append(value_stack[-1])
        value_stack[-1] = let
        return block.children


def _let_lane(rows, below: int, top: int, let_done: int):
    """What the table does with a ``let!`` on the state after another (``let_done``),
    with the states ``below`` and ``top`` under it: when that is reducing the statement
    before to ``stmt`` and adding it to the block's list (a helper rule whose child
    filter appends, see _compiled_filter), then shifting to ``let_done`` again, the name
    of the list's rule; else None. Only these three states are consulted, so the answer
    holds wherever they are the top of the stack."""
    stack = [below, top, let_done]
    data = None
    while True:
        act = rows[stack[-1]].get("let!")
        if act is None:
            return None
        if type(act) is int:
            stack.append(act)
            break
        size, origin, cb = act
        if size == 1 and cb is None:
            nxt = rows[stack[-2]].get(origin)
        elif size == 2 and data is None and len(stack) >= 3 and getattr(cb, "appends", (None,))[:2] == (0, 1):
            data = cb.appends[2]
            del stack[-2:]
            nxt = rows[stack[-1]].get(origin)
            stack.append(None)
        else:
            return None
        if type(nxt) is not int:
            return None
        stack[-1] = nxt
    return data if stack == [below, top, let_done] else None


# names lark gives to terminals, in words for error messages
_TERMINAL_WORDS = {
    "NAME": "a name",
    "FUNC": "a function call",
    "NUMBER": "a number",
    "INT": "an integer",
    "STRING": "a string",
    "SUPERSCRIPT": "a superscript exponent",
    "_NL": "end of line",
    "_INDENT": "an indented block",
    "_DEDENT": "end of block",
    "$END": "end of input",
}
_EXPR_START = {"NAME", "FUNC", "NUMBER", "LPAR", "MINUS", "PLUS", "NOT"}
_DECL_START = {"MODULE", "UNIT", "PARAM", "DOMAIN", "PARTICLES", "NEIGHBOURS", "CONTACT", "EXTERN", "INIT", "TIMELOOP"}


def _word(name: str, terms) -> str:
    if name in _TERMINAL_WORDS:
        return _TERMINAL_WORDS[name]
    literal = terms.get(name)
    if literal is not None:
        return f"'{literal}'"
    return name.lower()


def _expected_words(expected, terms) -> str:
    exp = set(expected)
    words = []
    if exp & _DECL_START == _DECL_START:
        exp -= _DECL_START | {"_NL", "$END"}
        words.append("a declaration (module, unit, param, domain, particles, neighbours, contact, extern, init, timeloop)")
    if {"NAME", "NUMBER", "LPAR"} <= exp:
        # every token that can start an expression
        exp = {e for e in exp if e not in _EXPR_START and not _starts_expr(e, terms)}
        words.append("an expression")
    words.extend(sorted(_word(e, terms) for e in exp))
    if len(words) > 8:
        words = words[:8] + ["..."]
    if len(words) == 1:
        return words[0]
    return "one of " + ", ".join(words)


def _starts_expr(name: str, terms) -> bool:
    return terms.get(name) in ("∇²", "∇·", "∇", "∂", "√")


def _describe(tok) -> str:
    typ = tok.type
    if typ == "$END":
        return "end of input"
    if typ == "_NL":
        return "end of line"
    if typ == "_INDENT":
        return "indentation"
    if typ == "_DEDENT":
        return "end of block"
    v = tok.value
    if len(v) > 30:
        v = v[:27] + "..."
    if typ in ("NAME", "FUNC"):
        return f"name '{v}'"
    if typ == "NUMBER":
        return f"number {v}"
    if typ == "STRING":
        return f"string {v}"
    return f"'{v}'"


def _run(text: str, line0: int, start: str, is_last: bool):
    """Parse one piece of text (the whole file, one item, or an expression) whose first
    line is line ``line0 + 1`` of the file. Returns (result or None, diagnostics, the
    declarations completed before an error)."""
    st = _get()
    lower, lexer = st["lower"], st["lexer"]
    lower.diags = []
    lower.depth = {}
    lexer.line0 = line0
    lexer.top_level = start == "start"
    lexer.parser_state = None
    try:
        result = st["driver"].parse(lexer, text, start)
        return result, lower.diags, ()
    except _Abort as e:
        return None, lower.diags + [e.diag], _finished_items(lexer)
    except _SyntaxStop as e:
        return None, lower.diags + [_syntax_diag(e, text, line0, lexer, st["terms"], is_last)], _finished_items(lexer)
    except Exception as e:  # a bug in the parser must not become a traceback for the user
        line = line0 + 1
        msg = f"internal parser error ({type(e).__name__}: {e}); please report it"
        return None, lower.diags + [R.SyntaxError_(ir.Span(line, 1, line, 1), message=msg)], ()
    finally:
        lower.depth = {}
        lexer.parser_state = None


def _finished_items(lexer) -> tuple:
    """The declarations lark had completed when the parse stopped (on its value stack)."""
    ps = lexer.parser_state
    if ps is None:
        return ()
    for v in ps.value_stack:
        if isinstance(v, _Tree) and v.data == "__start_star_0":
            return tuple(v.children)
    return ()


def _end_span(line0: int, lexer: PpmeLexer) -> ir.Span:
    """Where "end of input" is: just after the last token."""
    t = lexer.last_real
    if t is not None:
        line, col = t.end_line, t.end_column
    else:
        line, col = line0 + 1, 1
    return ir.Span(line, col, line, col)


def _syntax_diag(e, text, line0, lexer, terms, is_last) -> Diagnostic:
    tok = e.token
    expected = _expected_words(e.expected, terms)
    typ = tok.type
    layout = typ in ("_NL", "_INDENT", "_DEDENT")
    # only newlines, comments and dedents are left: the item (or the file) ended early
    at_end = typ == "$END" or tok.line is None or (layout and tok.end_pos >= len(text))
    if at_end:
        if lexer.open_stack:
            opener = lexer.open_stack[-1]
            closer = "]" if opener.type == "LSQB" else ")"
            return R.UnclosedBracket(_tok_span(opener), bracket=opener.value, closer=closer)
        sp = _end_span(line0, lexer)
        if is_last:
            return R.UnexpectedEOF(sp, expected=expected)
        if "_INDENT" in e.expected:
            return R.BadIndentation(sp, detail="expected an indented block")
        return R.SyntaxError_(sp, message=f"the item ends here, incomplete; expected {expected}")
    if typ in ("_INDENT", "_DEDENT"):
        sp = _after_nl(tok)
        if typ == "_INDENT":
            return R.BadIndentation(sp, detail=f"unexpected indentation; expected {expected}")
        if "_INDENT" in e.expected:
            return R.BadIndentation(sp, detail="expected an indented block")
        return R.SyntaxError_(sp, message=f"unexpected end of block; expected {expected}")
    if typ == "_NL":
        sp = ir.Span(tok.line, tok.column, tok.line, tok.column + 1)
        if "_INDENT" in e.expected:
            return R.BadIndentation(sp, detail="expected an indented block")
        return R.SyntaxError_(sp, message=f"unexpected end of line; expected {expected}")
    return R.SyntaxError_(_tok_span(tok), message=f"unexpected {_describe(tok)}; expected {expected}")


def _items(lines: list[str]):
    """(first line index, last line index + 1) of each top-level item: an item starts at a
    line whose first character is not blank and not a comment."""
    starts = [i for i, ln in enumerate(lines) if ln and ln[0] not in " \t\f\r#"]
    # code before the first item (an indented line at the top of the file) is its own piece
    first = starts[0] if starts else len(lines)
    for i in range(first):
        s = lines[i].strip(" \t\f\r")
        if s and not s.startswith("#"):
            starts.insert(0, i)
            break
    return [(a, starts[k + 1] if k + 1 < len(starts) else len(lines)) for k, a in enumerate(starts)]


def parse(text: str) -> tuple[ir.Program | None, list[Diagnostic]]:
    """Parse a whole program. Never raises on bad input."""
    with _lock:
        # The cyclic collector would walk the growing IR again and again while it is built
        # (every node is freed by reference counting anyway): about a quarter of the time.
        gc_was_on = gc.isenabled()
        gc.disable()
        try:
            return _parse_locked(text)
        finally:
            if gc_was_on:
                gc.enable()


def _parse_locked(text: str):
    src = text if text.endswith("\n") else text + "\n"
    decls, diags, finished = _run(src, 0, "start", True)
    if decls is not None:
        prog = ir.Program(tuple(decls), span=_program_span(text))
        return prog, diags
    # Error recovery: keep the items parsed before the error and parse each later
    # top-level item on its own, so one bad item does not hide errors in the others.
    lines = text.split("\n")
    pieces = _items(lines)
    # Resume at the first piece after the items lark finished before the error.
    done_line = max((d.span.end_line for d in finished), default=0)
    resume = next((k for k, (a, _b) in enumerate(pieces) if a + 1 > done_line), len(pieces))
    resume_line = pieces[resume][0] + 1 if resume < len(pieces) else len(lines) + 1
    all_decls = [d for d in finished if d.span.end_line < resume_line]
    if resume == len(pieces) - 1 and len(all_decls) == len(finished):
        # the error is in the last item, which the whole parse read from a fresh item
        # start just as a parse of the item alone would: its diagnostics are final
        a, b = pieces[resume]
        if diags and lines[a].split(":")[0].split(" ")[0] in ("init", "timeloop"):
            diags = diags + _more_block_errors(lines, a + 1, b, diags[-1].span.line)
            diags.sort(key=Diagnostic.sort_key)
        prog = ir.Program(tuple(all_decls), span=_program_span(text))
        prog.ann["parse_errors"] = sum(1 for d in diags if d.severity == "error")
        return prog, diags
    # diags[-1] stopped the parse; the others are non-fatal ones found before it
    all_diags: list[Diagnostic] = [d for d in diags[:-1] if d.span.line < resume_line]
    for k in range(resume, len(pieces)):
        a, b = pieces[k]
        chunk_lines = lines[a:b]
        chunk = "\n".join(chunk_lines) + "\n"
        decls, diags, _ = _run(chunk, a, "start", k == len(pieces) - 1)
        all_diags.extend(diags)
        if decls:
            all_decls.extend(decls)
        elif diags and chunk_lines[0].split(":")[0].split(" ")[0] in ("init", "timeloop"):
            all_diags.extend(_more_block_errors(lines, a + 1, b, diags[-1].span.line))
    all_diags.sort(key=Diagnostic.sort_key)
    prog = ir.Program(tuple(all_decls), span=_program_span(text))
    prog.ann["parse_errors"] = sum(1 for d in all_diags if d.severity == "error")
    return prog, all_diags


def _indent_of(line: str) -> int | None:
    """Indentation in columns (tab = 8), None for a blank or comment-only line."""
    body = line.lstrip(" \t")
    if not body.strip(" \t\f\r") or body.startswith("#"):
        return None
    head = line[: len(line) - len(body)]
    return head.count(" ") + 8 * head.count("\t")


def _more_block_errors(lines: list[str], a: int, b: int, error_line: int) -> list[Diagnostic]:
    """More errors in a block that failed to parse: lines[a:b] are its body, and the
    parse stopped at ``error_line``. Each statement after the one holding the error is
    parsed on its own (inside a stand-in ``init:`` header on the line before it), and the
    statement holding the error is searched the same way, level by level."""
    out: list[Diagnostic] = []
    work = [(a, b, error_line)]
    while work:
        a, b, error_line = work.pop()
        indents = [(i, _indent_of(lines[i])) for i in range(a, b)]
        indents = [(i, n) for i, n in indents if n is not None]
        if not indents:
            continue
        level = indents[0][1]
        # statement starts: lines at the block's indentation (elif/else continue an if)
        starts = [
            i for i, n in indents
            if n == level and not lines[i].lstrip(" \t").startswith(("elif", "else"))
        ]
        if not starts or level == 0:
            continue
        bounds = list(zip(starts, starts[1:] + [b]))
        for s_a, s_b in bounds:
            if s_b <= error_line - 1:
                continue  # before the error: parsed fine
            if s_a <= error_line - 1 < s_b:
                # the statement with the error: look inside its block, after its first line
                work.append((s_a + 1, s_b, error_line))
                continue
            text = "init:\n" + "\n".join(lines[s_a:s_b]) + "\n"
            _decls, diags, _ = _run(text, s_a - 1, "start", False)
            out.extend(d for d in diags if d.span.line > s_a)  # never the stand-in header
    return out


def _program_span(text: str) -> ir.Span:
    # (the number of lines and the length of the last, without splitting the text)
    return ir.Span(1, 1, text.count("\n") + 1, len(text) - text.rfind("\n"))


def parse_expr(text: str) -> tuple[ir.Expr | None, list[Diagnostic]]:
    """Parse a single expression (one line, or several inside brackets)."""
    with _lock:
        src = text if text.endswith("\n") else text + "\n"
        try:
            expr, diags, _ = _run(src, 0, "expr_start", True)
        except RecursionError:  # pragma: no cover
            return None, []
        return expr, diags
