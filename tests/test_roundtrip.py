"""``parse(to_source(p)) == p`` for generated programs (ASCII and Unicode printing) and
for the examples; and the printer's parenthesisation is minimal where it matters."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from ppme_analysis import ir
from ppme_analysis.syntax.parser import parse, parse_expr
from ppme_analysis.syntax.printer import expr_to_source, stmt_to_source, to_source, unit_to_source

from .strategies import exprs, programs

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.ppme"))

_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@_SETTINGS
@given(programs())
def test_generated_programs_round_trip(program):
    for unicode in (False, True):
        text = to_source(program, unicode=unicode)
        back, diags = parse(text)
        assert diags == [], (text, [(d.code, d.span, d.message) for d in diags])
        assert back == program, text
        if not unicode:
            # ASCII printing uses no notation outside ASCII except in names and strings
            code = re.sub(r'"(?:[^"\\\n]|\\.)*"', '""', text)
            assert not any(c in code for c in "∇∂·×√²≤≥≠⁻"), code


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(exprs(16))
def test_generated_expressions_round_trip(expr):
    for unicode in (False, True):
        text = expr_to_source(expr, unicode=unicode)
        back, diags = parse_expr(text)
        assert diags == [] and back == expr, text


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
@pytest.mark.parametrize("unicode", [False, True])
def test_examples_round_trip(path, unicode):
    program, diags = parse(path.read_text(encoding="utf-8"))
    assert diags == []
    text = to_source(program, unicode=unicode)
    back, diags = parse(text)
    assert diags == [] and back == program
    # printing is a fixed point after one round
    assert to_source(back, unicode=unicode) == text


@pytest.mark.parametrize(
    "src, ascii_text, unicode_text",
    [
        ("a + b * c", "a + b * c", "a + b * c"),
        ("(a + b) * c", "(a + b) * c", "(a + b) * c"),
        ("a - (b - c)", "a - (b - c)", "a - (b - c)"),
        ("(a - b) - c", "a - b - c", "a - b - c"),
        ("-x^2", "-x^2", "-x²"),
        ("(-x)^2", "(-x)^2", "(-x)²"),
        ("x^-1", "x^-1", "x⁻¹"),
        ("x^-0", "x^-0", "x^-0"),  # not x⁻⁰: that reads back as x^0
        ("x^y^z", "x^y^z", "x^y^z"),
        ("(x^y)^z", "(x^y)^z", "(x^y)^z"),
        ("2 R", "2 * R", "2 * R"),
        ("∇²U", "lap(U)", "∇²U"),
        ("∇²(a + b)", "lap(a + b)", "∇²(a + b)"),
        ("(∇²p).U", "lap(p).U", "(∇²p).U"),
        ("∂U/∂x", "diff(U, x)", "∂U/∂x"),
        ("a · b", "dot(a, b)", "a · b"),
        ("a × (b × c)", "cross(a, cross(b, c))", "a × (b × c)"),
        ("√x", "sqrt(x)", "√x"),
        ("a <= b", "a <= b", "a ≤ b"),
        ("not (a and b)", "not (a and b)", "not (a and b)"),
        ("not a < b", "not a < b", "not a < b"),
        ("(a < b) == c", "(a < b) == c", "(a < b) == c"),
        ("(a if b else c) + 1", "(a if b else c) + 1", "(a if b else c) + 1"),
        ("a if b else c if d else e", "a if b else c if d else e", "a if b else c if d else e"),
        ("(2).x", "(2).x", "(2).x"),
        ("0.5 [m/s^2]", "0.5 [m/s^2]", "0.5 [m/s²]"),
        ("sum(p.v for p in c)", "sum(p.v for p in c)", "sum(p.v for p in c)"),
        ("count(p in c)", "count(p in c)", "count(p in c)"),
        ("1e-4", "0.0001", "0.0001"),
        ("1e300", "1e+300", "1e+300"),
        ("100000000000000000000000", "100000000000000000000000", "100000000000000000000000"),
    ],
)
def test_minimal_parentheses(src, ascii_text, unicode_text):
    e, d = parse_expr(src)
    assert d == []
    assert expr_to_source(e) == ascii_text
    assert expr_to_source(e, unicode=True) == unicode_text


def test_numbers_print_to_the_same_value():
    for v in (0.1, 1 / 3, 5e-324, 1.7976931348623157e308, 2.0, 123456789.123456789, 10**30):
        e, d = parse_expr(expr_to_source(ir.Num(v)))
        assert d == [] and e.value == v and type(e.value) is type(v)


@pytest.mark.parametrize(
    "unit, text",
    [
        (ir.Unit(()), "[1]"),
        (ir.Unit((("kg", 1), ("m", 2), ("s", -2))), "[kg m^2/s^2]"),
        (ir.Unit((("s", -1),)), "[1/s]"),
        (ir.Unit((("m", 1),), 1e-3), "[0.001 m]"),
        (ir.Unit((("m", ir.Fraction(1, 2)),)), "[m^(1/2)]"),
        (ir.Unit((("m", ir.Fraction(-1, 2)),)), "[1/m^(1/2)]"),
    ],
)
def test_unit_printing(unit, text):
    assert unit_to_source(unit) == text


def test_statement_printing_with_elif():
    src = "init:\n    if a:\n        x = 1\n    elif b:\n        x = 2\n    else:\n        x = 3\n"
    program, d = parse(src)
    assert d == []
    assert stmt_to_source(program.decls[0].body[0]) == "if a:\n    x = 1\nelif b:\n    x = 2\nelse:\n    x = 3\n"
    assert to_source(program) == src


def test_deep_expression_prints_without_recursion():
    e = ir.Name("x")
    for _ in range(5000):
        e = ir.BinOp("+", ir.Num(1), e)
    text = expr_to_source(e)
    assert text.count("(") == 4999 and text.endswith("x" + ")" * 4999)


def test_strategies_cover_every_node_kind():
    """Other tests reuse tests/strategies.py for 'any program': it must produce every kind
    of IR node (found by walking generated programs)."""
    seen: set[type] = set()

    # derandomized: a fixed set of examples, so the coverage found does not vary by run
    @settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(programs())
    def collect(program):
        seen.update(type(n) for n in program.walk())

    collect()
    abstract = {ir.Node, ir.Expr, ir.Stmt, ir.Decl}
    kinds = {c for c in vars(ir).values() if isinstance(c, type) and issubclass(c, ir.Node) and c not in abstract}
    assert kinds - seen == set()
