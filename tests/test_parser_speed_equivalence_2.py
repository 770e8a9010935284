"""The statement fast path's run of lets (no timing here).

Where a let statement is followed directly by another let at the same indentation, the
let reader reads the newline, the next line's ``let`` and its header in one regex match
with the end of the line before (``next_let`` in ``_statement_fast_path``), and the lexer
hands that match back for the next line instead of reading the newline token, the
``let`` and the header again. Checked here against the LALR parser with every fast path
off (the same IR with spans, the same diagnostics) on runs of lets separated every way a
newline token can be written, and against spans written out by hand.
"""

from __future__ import annotations

import random

from ppme_analysis import ir
from ppme_analysis.syntax import parser as ps

from .test_parser_speed_equivalence import _LET_OPS, _LET_PARTS, _bench_program, _dump, _with_and_without_fast_path

# what may end a let's line: one newline (the shortcut), or a newline token the shortcut
# does not cover (a comment, blank lines, CRLF, blanks before the newline, a lone "\r")
_ENDS = ["\n", "\n", "\n", "\n", "\r\n", "  \n", "\t\n", "\f\n", "  # c\n", "#c\n", "\n\n", "\n   \n",
         "\n# x\n", "\r\n\r\n", "\r", " \r \n", "\r\r\n"]
# indentations: some of the same width written differently (a tab is 8 columns)
_INDENTS = ["    ", "    ", "    ", "\t", "        ", "  ", " \t", "\t    ", "    \f"]
_HEADS = ["let a{k} = ", "let a{k} = ", "let a{k} = ", "let a{k}= ", "let  a{k}\t=\t", "let a{k} == ",
          "let a{k}: scalar = ", "let a{k} =", "leta{k} = ", "let² = ", "let_ = ", "let let = ", "let é = ",
          "a{k} = ", "p.U += ", "let a{k} = (", "let (a{k}) = ", "let a{k} = = ", "let\fa{k} = "]
_PLAIN = ["a", "p.U + p.V", "(a - p.V) / 2", "sqrt(a² + 1) - p.U p.V", "a if a > 0 else -a",
          "exp(-a²) + min(a, p.V)", "a * 0.5 + p.U", "1", "f()", "2.x", "a⁻¹", "not a and b", "x if y else z",
          "1 [m]", "∇²U", "a @ b"]


def _expression(rng) -> str:
    if rng.random() < 0.6:
        return rng.choice(_PLAIN)
    parts = [rng.choice(_LET_PARTS)]
    for _ in range(rng.randint(0, 3)):
        parts += [rng.choice(_LET_OPS), rng.choice(_LET_PARTS)]
    return "".join(parts)


def _program(rng) -> str:
    """A block of lets, mostly well-formed runs, with the odd other statement, dedent,
    other indentation, and line end of every kind."""
    regular = rng.random() < 0.5  # (mostly runs the shortcut takes)
    indent = rng.choice(_INDENTS[:6])
    out = rng.choice(["init:", "timeloop step dt for 10:", "init:\n    foreach p in c:"])
    if "foreach" in out:
        indent = "    " + indent if indent.startswith(" ") else "        "
    for k in range(rng.randint(1, 12)):
        r = rng.random()
        ind = indent
        if r < (0.03 if regular else 0.15):
            ind = rng.choice(_INDENTS)
        head = rng.choice(_HEADS[:5] if regular else _HEADS)
        line = ind + head.format(k=k) + _expression(rng)
        if rng.random() < 0.08:
            line = ind + rng.choice(["p.U = 1", "if a:", 'print c (U) to "x"', "foreach q in c:"])
        out += rng.choice(_ENDS[:6] if regular else _ENDS) + line
    if rng.random() < 0.9:
        out += rng.choice(_ENDS)
    if rng.random() < 0.2:
        out += "param z = 1\n"
    return out


def _reads_with_header():
    lexer = ps._get()["lexer"]
    read = lexer.let_read
    calls = []

    def counting(*args):
        result = read(*args)
        calls.append((len(args) > 5 and args[5] is not None, result is not None))
        return result

    return lexer, read, counting, calls


def test_let_runs_build_what_the_lalr_parser_builds():
    rng = random.Random(23)
    lexer, read, counting, calls = _reads_with_header()
    lexer.let_read = counting
    try:
        for _ in range(1200):
            text = _program(rng)
            fast, plain = _with_and_without_fast_path(ps.parse, text)
            assert _dump(fast[0]) == _dump(plain[0]), text
            assert [(d.code, d.span, d.message) for d in fast[1]] == [(d.code, d.span, d.message) for d in plain[1]], text
    finally:
        lexer.let_read = read
    # the shortcut was taken often, and a statement after it was left to the LALR
    # parser often (then the lexer reads it from its `let`)
    with_header = [ok for header, ok in calls if header]
    assert sum(with_header) > 300 and len(with_header) - sum(with_header) > 100
    assert sum(ok for header, ok in calls if not header) > 1000


def test_let_run_spans_by_hand():
    # one newline (the shortcut), CRLF, a comment, a blank line: each Let from its `let`
    # to the end of its value, on its own line
    text = "init:\n    let a = 1\n    let bb = a + 2\r\n    let c = bb  # c\n\n    let d = (c)\n    let e = d\n"
    prog, diags = ps.parse(text)
    assert diags == []
    body = prog.decls[0].body
    assert [(s.name, s.span) for s in body] == [
        ("a", ir.Span(2, 5, 2, 14)),
        ("bb", ir.Span(3, 5, 3, 19)),
        ("c", ir.Span(4, 5, 4, 15)),
        ("d", ir.Span(6, 5, 6, 16)),
        ("e", ir.Span(7, 5, 7, 14)),
    ]
    assert body[1].value.span == ir.Span(3, 14, 3, 19) and body[1].value.right.span == ir.Span(3, 18, 3, 19)
    assert body[3].value.span == ir.Span(6, 13, 6, 16)  # (the parentheses' span)


def test_let_after_a_run_left_to_the_lalr_parser():
    # the line after a run that the reader does not take (a unit, a type, a lone "\r"):
    # the same as without any fast path, and its diagnostics where they belong
    for second in ("let b = 2 [m]", "let b: scalar = 2", "let b = a\r+ 1", "let b = (a", "let b = a @ c", "let b == a"):
        text = f"init:\n    let a = 1\n    {second}\n    let c = 3\n"
        fast, plain = _with_and_without_fast_path(ps.parse, text)
        assert _dump(fast[0]) == _dump(plain[0]), text
        assert [(d.code, d.span, d.message) for d in fast[1]] == [(d.code, d.span, d.message) for d in plain[1]], text
    prog, diags = ps.parse("init:\n    let a = 1\n    let b = a @ c\n    let c = 3\n")
    assert [(d.code, d.span.line, d.span.col) for d in diags] == [("P003", 3, 15)]  # (invalid character "@")


def test_bench_program_runs_take_the_shortcut():
    # every let of the generated program after the first of its block is read with the
    # header the reader matched on the line before
    lexer, read, counting, calls = _reads_with_header()
    lexer.let_read = counting
    try:
        program, diags = ps.parse(_bench_program(400))
    finally:
        lexer.let_read = read
    assert diags == []
    lets = sum(1 for n in program.walk() if isinstance(n, ir.Let))
    blocks = sum(1 for n in program.walk() if isinstance(n, ir.Foreach))
    assert all(ok for _header, ok in calls) and len(calls) == lets
    assert sum(header for header, _ok in calls) == lets - blocks > 300
