"""The parser's speed-ups build exactly what the plain forms build (no timing here).

The parser takes shortcuts on its hot path: spans and expression nodes made without the
dataclass constructors, lark's child filters specialised by shape, a token regex with its
alternatives reordered and unnamed, operator reduction inlined in the precedence climb,
and the expression fast path (whole expressions read by the lexer). Each is checked here
against an independent reference: the constructors themselves, lark's own
``ChildFilterLALR``, the token regex in its original named-group form, spans written out
by hand, and the LALR parser with the fast path turned off.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import random
import re
from pathlib import Path

import pytest

from ppme_analysis import ir
from ppme_analysis.syntax import parser as ps

ROOT = Path(__file__).resolve().parents[1]
TEXTS = [p.read_bytes().decode("utf-8", "replace").replace("\x00", " ")
         for p in sorted((ROOT / "examples").glob("**/*.ppme"))]


def _dump(x):
    """Everything of an IR value, spans and ann included (dataclass equality skips them)."""
    if isinstance(x, ir.Node):
        return (type(x).__name__, [(k, _dump(v)) for k, v in vars(x).items()])
    if isinstance(x, ir.Span):
        return ("Span", x.line, x.col, x.end_line, x.end_col)
    if isinstance(x, (tuple, list)):
        return (type(x).__name__, [_dump(y) for y in x])
    if isinstance(x, dict):
        return ("dict", [(k, _dump(v)) for k, v in x.items()])
    return (type(x).__name__, repr(x))


# --------------------------------------------------------------------------- spans and nodes


def test_fast_span_is_a_real_frozen_span():
    sp = ps._mkspan(3, 5, 4, 9)
    ref = ir.Span(3, 5, 4, 9)
    assert type(sp) is ir.Span
    assert (sp.line, sp.col, sp.end_line, sp.end_col) == (3, 5, 4, 9)
    assert sp == ref and hash(sp) == hash(ref) and repr(sp) == repr(ref)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sp.line = 1
    assert pickle.loads(pickle.dumps(sp)) == ref
    assert copy.deepcopy(sp) == ref
    assert sp.contains(4, 8) and not sp.contains(4, 9)


@pytest.mark.parametrize("make, cls", [
    (ps._Name, ir.Name), (ps._Num, ir.Num), (ps._Attr, ir.Attr), (ps._BinOp, ir.BinOp),
    (ps._Unary, ir.Unary), (ps._Call, ir.Call), (ps._Let, ir.Let),
])
def test_node_factories_build_what_the_constructors_build(make, cls):
    content = [f.name for f in dataclasses.fields(cls) if f.name not in ("span", "ann")]
    values = [f"v{k}" for k in range(len(content))]
    sp = ir.Span(1, 2, 1, 7)
    fast = make(*values, sp)
    real = cls(*values, span=sp)
    assert type(fast) is cls
    assert list(vars(fast).items()) == list(vars(real).items())  # same attributes, same order
    assert fast == real and fast.span is sp
    assert fast.ann == {} and fast.ann is not make(*values, sp).ann  # a fresh dict per node


# --------------------------------------------------------------------------- child filters


def _filter_specs():
    st = ps._get()
    grammar = ps.GRAMMAR_PATH.read_text(encoding="utf-8")
    tables = ps._load_tables(ps._tables_file(grammar), grammar)
    if tables is None:  # no cache (an unwritable home): build them
        tables, _ = ps._build_tables(grammar, st["lower"])
    out = []

    def walk(spec):
        if spec[0] == "filter":
            out.append(spec)
            walk(spec[3])
        elif spec[0] == "expand1":
            walk(spec[1])

    for _size, _origin, spec in tables["reductions"]:
        walk(spec)
    return out


def test_specialised_child_filters_agree_with_lark():
    from lark.parse_tree_builder import ChildFilterLALR

    rng = random.Random(7)
    specs = _filter_specs()
    assert len(specs) > 30
    specialised = 0
    for _kind, to_include, append_none, inner_spec in specs:
        tree_data = inner_spec[1] if inner_spec[0] == "tree" else None
        fast = ps._compiled_filter(to_include, append_none, list, tree_data)
        if fast is None:
            continue  # the general loop, which is lark's own algorithm
        specialised += 1
        reference = ChildFilterLALR([tuple(x) for x in to_include], append_none, list)
        for _ in range(5):
            n = max(i for i, _e, _n in to_include) + 1

            def children():
                kids = []
                for k in range(n):
                    if any(i == k and e for i, e, _n in to_include):
                        kids.append(ps._Tree("helper", [f"h{k}.{j}" for j in range(rng.randint(1, 4))]))
                    else:
                        kids.append(f"c{k}")
                return kids

            state = rng.getstate()
            got = fast(children())
            rng.setstate(state)
            want = reference(children())
            if tree_data is not None:
                assert isinstance(got, ps._Tree) and got.data == tree_data
                got = got.children
            assert list(got) == list(want), (to_include, append_none)
    assert specialised > 30


# --------------------------------------------------------------------------- the token regex

_S = ps._SUPERSCRIPTS
# the token regex as it was first written: named groups, in the grammar's order
_REFERENCE_TOKEN = re.compile(r"[ \t\f]*(?:" + "|".join([
    r"(?P<NL>(?:(?:#[^\n]*)?\r?\n[\t ]*)+)",
    r"(?P<NUMBER>(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)",
    rf"(?P<WORD>(?:[^\W\d{_S}]|_)[^\W{_S}]*)",
    r'(?P<STRING>"(?:[^"\\\n]|\\.)*")',
    rf"(?P<SUPERSCRIPT>⁻?[{_S}]+)",
    r"(?P<PUNCT>\*\*|\+=|-=|\*=|/=|<=|>=|==|!=|->|∇²|∇·|[-+*/^<>=()\[\],:.·×≤≥≠∇∂√])",
]) + ")")


def _scan(pattern, text, named):
    out, pos = [], 0
    while pos < len(text):
        m = pattern.match(text, pos)
        if m is None:
            out.append(("stop", pos))
            pos += 1
            continue
        kind = m.lastgroup if named else ps._TOKEN_KINDS[m.lastindex]
        out.append((kind, m.start(m.lastindex), m.end()))
        pos = m.end()
    return out


def test_token_regex_agrees_with_its_named_group_form():
    rng = random.Random(3)
    odd = ["ω", "αβ", "a_ω", "x²", "V⁻¹", "٣", "a٣b", ".5", "a.5", "1.e3", "é", "_1", "ſ", "ǅ", "Ⅻ", "𝑥", "x₁", "\r\n", "#c\n", '"s\\"t"']
    texts = list(TEXTS)
    for _ in range(300):
        base = rng.choice(TEXTS)
        i = rng.randrange(len(base))
        texts.append(base[max(0, i - 200):i] + rng.choice(odd) + base[i:i + 200])
    for text in texts:
        assert _scan(ps._TOKEN, text, False) == _scan(_REFERENCE_TOKEN, text, True)


# --------------------------------------------------------------------------- spans by hand


def test_expression_spans_by_hand():
    e, d = ps.parse_expr("-a² + f(x, 2) p.U")
    assert d == []
    # + : from "-" to the end of p.U
    assert (e.op, e.span) == ("+", ir.Span(1, 1, 1, 18))
    neg, prod = e.left, e.right
    assert (neg.op, neg.span) == ("-", ir.Span(1, 1, 1, 4))
    assert (neg.operand.op, neg.operand.span) == ("^", ir.Span(1, 2, 1, 4))
    assert neg.operand.right == ir.Num(2) and neg.operand.right.span == ir.Span(1, 3, 1, 4)
    assert (prod.op, prod.span) == ("*", ir.Span(1, 7, 1, 18))
    call, attr = prod.left, prod.right
    assert (call.func, call.span) == ("f", ir.Span(1, 7, 1, 14))
    assert [a.span for a in call.args] == [ir.Span(1, 9, 1, 10), ir.Span(1, 12, 1, 13)]
    assert (attr.attr, attr.span, attr.value.span) == ("U", ir.Span(1, 15, 1, 18), ir.Span(1, 15, 1, 16))


def test_let_span_runs_from_the_keyword_to_the_value():
    prog, d = ps.parse("init:\n    let a: scalar = 1 + b   # note\n")
    assert d == []
    let = prog.decls[0].body[0]
    assert let == ir.Let("a", ir.TypeSpec("scalar"), ir.BinOp("+", ir.Num(1), ir.Name("b")))
    assert let.span == ir.Span(2, 5, 2, 26)


def test_expression_depth_limit_still_applies_through_every_shortcut():
    # operators (climb), attributes and calls each add a level
    for deep in ("1" + " + 1" * 200, "p" + ".x" * 200, "f(" * 99 + "1" + ")" * 99 + " + a" * 60):
        e, d = ps.parse_expr(deep)
        assert e is None and [x.code for x in d] == ["P004"], deep[:40]


def test_parse_twice_gives_identical_ir_with_spans():
    # the parser keeps state between calls (depth table, lexer): nothing may leak
    for text in TEXTS:
        a, da = ps.parse(text)
        b, db = ps.parse(text)
        assert _dump(a) == _dump(b) and da == db


# --------------------------------------------------------------------------- the expression fast path

_ATOMS = ["a", "b", "p.U", "q.x.y", "1", "2.5", "1e3", "0.5 [m]", "f(a)", "g(a, b)", "h()", "sqrt(a)",
          "dot(a, b)", "lap(U)", "lap(U, V)", "diff(U, x)", "(a)", "(a + b)", "∇²U", "∇U", "∇·V", "√a",
          "∂U/∂x", "x", "if", "in", "not", "for", "steps", "sum(p.m for p in c)", "count(p in c)",
          '"s"', "a²", "b⁻¹", "2.x", "f (a)", "p.f(a)", "1" * 400, "9" * 400 + ".0e999"]
_OPS = ["+", "-", "*", "/", "^", "**", "·", "×", "<", "≤", "==", "and", "or", " ", "²", "if", "else",
        "not", ",", ")", "(", "[", ".", "for", "in", "steps", "=", ":", "∇²", "√", "\n", "@"]


def _random_expression(rng, depth=0):
    parts = []
    for i in range(rng.randint(1, 7)):
        r = rng.random()
        if r < 0.15 and depth < 3:
            parts.append(rng.choice(["(", "f(", "sqrt(", "∇²(", "g(a, "]) + _random_expression(rng, depth + 1) + ")")
        elif r < 0.22 and depth < 3:
            parts.append(" if ".join([_random_expression(rng, depth + 1)] * 2) + " else " + _random_expression(rng, depth + 1))
        elif r < 0.3:
            parts.append(rng.choice(["-", "+", "not ", "- -"]) + rng.choice(_ATOMS))
        else:
            parts.append(rng.choice(_ATOMS))
        if rng.random() < 0.9:
            parts.append(rng.choice(_OPS[:15]))
        else:
            parts.append(rng.choice(_OPS))
    return (" " if rng.random() < 0.5 else "").join(parts[:-1])


_CONTEXTS = ["init:\n    let q = {}\n", "init:\n    let q = {}\n    let r = q\n        let s = 1\n", "init:\n    let q = {}\nparam z = 1\n",
             "init:\n    let q = {}  # c\n\n    let r = 1\n", "param a = {}\n", "init:\n    foreach p in c:\n        p.U += {}\n        let z = 1\n",
             'timeloop step {} for 10:\n    every 3 steps:\n        print c (U) to "x"\n',
             "domain box = [0, {}] x [0, 1] [m] periodic\n", "init:\n    if {}:\n        let a = ({}\n)\n"]


def _with_and_without_fast_path(parse, text):
    # (plain: the expression fast path and the statement fast paths all off)
    lexer = ps._get()["lexer"]
    fast = parse(text)
    entries, lexer.fast_entries = lexer.fast_entries, {}
    let_read, lexer.let_read = lexer.let_read, None
    assign_read, lexer.assign_read = lexer.assign_read, None
    try:
        plain = parse(text)
    finally:
        lexer.fast_entries = entries
        lexer.let_read = let_read
        lexer.assign_read = assign_read
    return fast, plain


def test_fast_path_builds_what_the_lalr_parser_builds():
    # the same IR (spans, ann) and the same diagnostics with the expression fast path on
    # and off, on the examples, on every example cut short, and on random expressions
    # (most of them wrong) in several contexts
    rng = random.Random(5)
    texts = list(TEXTS) + [t[:k] for t in TEXTS[:3] for k in range(0, len(t), 97)]
    for _ in range(700):
        e = _random_expression(rng)
        texts.append(rng.choice(_CONTEXTS).replace("{}", e))
        fast, plain = _with_and_without_fast_path(ps.parse_expr, e)
        assert _dump(fast[0]) == _dump(plain[0]) and fast[1] == plain[1], e
    for text in texts:
        fast, plain = _with_and_without_fast_path(ps.parse, text)
        assert _dump(fast[0]) == _dump(plain[0]), text
        assert [(d.code, d.span, d.message) for d in fast[1]] == [(d.code, d.span, d.message) for d in plain[1]], text


def test_fast_path_reads_most_expressions_of_the_examples():
    lexer = ps._get()["lexer"]
    read = lexer.fast_read
    outcomes = []

    def counting(*args):
        try:
            result = read(*args)
        except ps._Bail:
            outcomes.append(False)
            raise
        outcomes.append(True)
        return result

    lexer.fast_read = counting
    try:
        for name in ("gray_scott", "lennard_jones", "dem_avalanche"):
            ps.parse((ROOT / "examples" / f"{name}.ppme").read_text(encoding="utf-8"))
    finally:
        lexer.fast_read = read
    # (the others: units, reductions, a keyword after a name such as `skin`)
    assert len(outcomes) > 100 and sum(outcomes) > 0.7 * len(outcomes)


# --------------------------------------------------------------------------- the statement fast paths


def _counting_reads(kind="let"):
    lexer = ps._get()["lexer"]
    read = getattr(lexer, f"{kind}_read")
    outcomes = []

    def counting(*args):
        result = read(*args)
        outcomes.append(result is not None)
        return result

    return lexer, read, counting, outcomes


def _bench_program(lines: int) -> str:
    import importlib.util

    spec = importlib.util.spec_from_file_location("_lint_speed", ROOT / "bench" / "lint_speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generated_program(lines)


def test_let_fast_path_reads_most_let_statements():
    lexer, read, counting, outcomes = _counting_reads()
    assert read is not None
    lexer.let_read = counting
    try:
        for name in ("gray_scott", "lennard_jones", "dem_avalanche"):
            ps.parse((ROOT / "examples" / f"{name}.ppme").read_text(encoding="utf-8"))
        n_examples = len(outcomes)
        program, diags = ps.parse(_bench_program(400))
    finally:
        lexer.let_read = read
    assert diags == []
    lets = sum(1 for n in program.walk() if isinstance(n, ir.Let))
    # every let of the generated program (its expressions are all plain); most of the
    # examples' (the others: a type, a unit, a reduction)
    assert sum(outcomes[n_examples:]) == len(outcomes) - n_examples == lets > 300
    assert n_examples > 12 and sum(outcomes[:n_examples]) > 0.7 * n_examples


def test_assign_fast_path_reads_most_assignments():
    lexer, read, counting, outcomes = _counting_reads("assign")
    assert read is not None
    lexer.assign_read = counting
    try:
        assigns = 0
        for name in ("gray_scott", "lennard_jones", "dem_avalanche"):
            program, diags = ps.parse((ROOT / "examples" / f"{name}.ppme").read_text(encoding="utf-8"))
            assigns += sum(1 for n in program.walk() if isinstance(n, ir.Assign))
    finally:
        lexer.assign_read = read
    # (the others: a unit, a reduction, ∇²)
    assert len(outcomes) == assigns > 10 and sum(outcomes) > 0.6 * assigns


_LET_PARTS = ["a", "b", "p.U", "p.x.y", "1", "2.5", "1e3", ".5", "0.5 [m]", "f(a)", "g(a, b)", "h()", "h(,)",
              "f(a,)", "sqrt(a)", "dot(a, b)", "cross(a, b, c)", "lap(U)", "lap(U, V)", "diff(U, x)", "diff(U, t)",
              "(a)", "((a + b))", "( a )", "∇²U", "√a", "x", "if", "else", "not", "in", "for", "steps", "on",
              "let", "print", "a²", "b⁻¹", "a²³", "2.x", "f (a)", "p.f(a)", "p.", "a..b", "9" * 5000, "1e999",
              "a < b", "a < b < c", "a == b", "a ≤ b", "not a", "- -a", "-a²", "a ^ -b", "a ** b ** c",
              "a * not b", "a and not b", "a or b and c", "x if y else z", "x if y", "x if y else z if w else v",
              "(x if y else z).u", "a b c", "a (b)", "a -b", "2 a", "a · b × c", '"s"', "[", "]", ")", "(",
              ",", "=", ":", "∂a/∂x", "sum(p.m for p in c)", "count(p in c)", "a # note", "@", "\t a"]
_LET_OPS = [" + ", " - ", " * ", " / ", "^", "**", " · ", " × ", " < ", " == ", " and ", " or ", " ", "", "²",
            " if ", " else ", ", "]
_LET_CONTEXTS = [
    "init:\n    let q = {}\n",
    "init:\n    let q = {}\n    let r = {}\n    let s = q r\n",
    "init:\n    let q = {}\n        let r = {}\n",
    "init:\n    foreach p in c:\n        let q = {}\n    let r = {}\nparam z = 1\n",
    "init:\n    let q = {}  # c\n\n    # c\n    let r = {}\n",
    "init:\n    if a:\n        let q = {}\n    else:\n        let r = {}\n",
    "init:\r\n    let q = {}\r\n    let r = {}\r\n",
    "init:\n    let q = {}\n  let r = {}\n",
    "init:\n    let q = {}\n    let r = {}",
    "init:\n    let q = {}\n    let let = 1\n    let q: scalar = {}\n",
    "let q = {}\n",
    "init:\n    let q = ({}\n    )\n    let r = {}\n",
    "init:\n\tlet q = {}\n        let r = {}\n",
    "init:\n    foreach p in c:\n        p.U = {}\n        p.V.x += {}\n        let r = p.U\n",
    "init:\n    q = {}\n    q -= {}\n    q *= q\n    q /= 2\n",
    "init:\n    q . x = {}\n    q.x.y = {}\n    q = = 1\n",
    "init:\n    q = {}\n  q = {}\n",
    "init:\n    q = {}\n    q += {}",
    "init:\n    q.in = {}\n    let = {}\n    if = 1\n",
    "init:\n    foreach p in c:\n        q = {}\n    output \"x\":\n        a = {}\n",
    "q = {}\n",
    "init:\n    q() = {}\n    q(a) = 1\n    q.f(a) = {}\n",
]


def test_let_fast_path_builds_what_the_lalr_parser_builds():
    # random let statements (many of them wrong) in blocks, in runs, before errors and
    # bad indentation: the same IR (spans, ann) and diagnostics as with every fast path off
    rng = random.Random(11)
    lexer, read, counting, outcomes = _counting_reads()
    _lexer, assign_read, assign_counting, assign_outcomes = _counting_reads("assign")
    lexer.let_read = counting
    lexer.assign_read = assign_counting
    try:
        for _ in range(2500):
            parts = [rng.choice(_LET_PARTS)]
            for _k in range(rng.randint(0, 5)):
                parts += [rng.choice(_LET_OPS), rng.choice(_LET_PARTS)]
            context = rng.choice(_LET_CONTEXTS)
            text = context.replace("{}", "".join(parts), 1).replace("{}", rng.choice(_LET_PARTS))
            fast, plain = _with_and_without_fast_path(ps.parse, text)
            assert _dump(fast[0]) == _dump(plain[0]), text
            assert [(d.code, d.span, d.message) for d in fast[1]] == [(d.code, d.span, d.message) for d in plain[1]], text
    finally:
        lexer.let_read = read
        lexer.assign_read = assign_read
    # both ways were taken often
    assert sum(outcomes) > 1000 and len(outcomes) - sum(outcomes) > 1000
    assert sum(assign_outcomes) > 300 and len(assign_outcomes) - sum(assign_outcomes) > 300


def test_let_fast_path_keeps_the_depth_limit():
    # short expressions cannot reach it; a long one is measured (and then read by the
    # LALR parser, which reports it)
    for expr in ("1" + " + 1" * 200, "p" + ".x" * 200, "f(" * 99 + "1" + ")" * 99 + " + a" * 60, "-a⁻¹" * 60,
                 "a" + " + a" * 140, "(" * 30 + "a" + ")" * 30 + " + b" * 20):
        text = f"init:\n    let q = {expr}\n    let r = 1\n"
        fast, plain = _with_and_without_fast_path(ps.parse, text)
        assert _dump(fast[0]) == _dump(plain[0]) and fast[1] == plain[1], expr[:40]
    prog, diags = ps.parse("init:\n    let q = " + "1 + " * 200 + "1\n")
    assert [d.code for d in diags] == ["P004"]
    prog, diags = ps.parse("init:\n    let q = " + "a + " * 100 + "a\n")  # long, 101 levels: read
    assert diags == [] and prog.decls[0].body[0].span == ir.Span(2, 5, 2, 414)


def test_let_fast_path_error_on_the_let_itself():
    # a `let` where the parser cannot take one (after reductions): reported on the `let`,
    # as without the fast path
    for text in ("domain d = [0, 1] [m]\nlet q = 1\n", "init:\n    let q = 1\n    p.U = 2 let r = 1\n",
                 "param a = 1\n    let q = 1\n", "init:\n    let q = 1\nlet r = 2\n    let s = 3\n"):
        fast, plain = _with_and_without_fast_path(ps.parse, text)
        assert _dump(fast[0]) == _dump(plain[0]), text
        assert [(d.code, d.span, d.message) for d in fast[1]] == [(d.code, d.span, d.message) for d in plain[1]], text
        assert fast[1], text
