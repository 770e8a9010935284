"""The parser: what each construct lowers to, spans, error messages and recovery, and
hostile input (every test states the IR or diagnostic it expects, built by hand)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest

from ppme_analysis import ir
from ppme_analysis.ir import Attr, BinOp, Call, Diff, IfExp, Name, Num, Reduction, Unary, Unit
from ppme_analysis.passes.parse import decode_source
from ppme_analysis.pipeline import check
from ppme_analysis.syntax.parser import parse, parse_expr

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.ppme"))


def N(i):
    return Name(i)


def B(op, a, b):
    return BinOp(op, a, b)


def E(src):
    e, d = parse_expr(src)
    assert d == [], [x.message for x in d]
    return e


def P(src):
    p, d = parse(src)
    assert d == [], [(x.code, x.span, x.message) for x in d]
    return p


def text_at(src: str, span: ir.Span) -> str:
    """The source text a span covers (1-based lines and columns, end exclusive)."""
    lines = src.split("\n")
    if span.line == span.end_line:
        return lines[span.line - 1][span.col - 1 : span.end_col - 1]
    parts = [lines[span.line - 1][span.col - 1 :]]
    parts += lines[span.line : span.end_line - 1]
    parts.append(lines[span.end_line - 1][: span.end_col - 1])
    return "\n".join(parts)


def codes(src) -> list[tuple[str, int, int]]:
    ctx = check(src, stop_after="parse")
    return [(d.code, d.span.line, d.span.col) for d in ctx.diagnostics]


# --------------------------------------------------------------------------- the examples


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_parse_clean(path):
    program, diags = parse(path.read_text(encoding="utf-8"))
    assert diags == []
    assert program.module is not None and program.module.name == path.stem


def test_gray_scott_lowers_to_the_expected_ir():
    p = P((ROOT / "examples" / "gray_scott.ppme").read_text(encoding="utf-8"))
    kinds = [type(d).__name__ for d in p.decls]
    assert kinds == ["ModuleDecl"] + ["Param"] * 6 + ["Domain", "ParticleSet", "Init", "Timeloop"]
    du = p.decls[1]
    assert du == ir.Param("Du", ir.TypeSpec(None, None, Unit((("m", 2), ("s", -1)))), Num(2e-5), "diffusion coefficient of U")
    dom = p.of(ir.Domain)[0]
    assert dom == ir.Domain(
        "box", (ir.Interval(Num(0), Num(2.5)), ir.Interval(Num(0), Num(2.5))), Unit((("m", 1),)), ("periodic", "periodic")
    )
    c = p.of(ir.ParticleSet)[0]
    assert c.layouts == (ir.Layout("grid", (Num(256), Num(256))),)
    assert c.props[0] == ir.Property("U", ir.TypeSpec("scalar", None, Unit(())), Num(1), "concentration of U")
    tl = p.of(ir.Timeloop)[0]
    assert tl.dt == N("dt") and tl.steps == Num(5000) and tl.until is None
    rk4 = tl.body[0]
    assert isinstance(rk4, ir.Integrate) and rk4.method == "rk4" and rk4.set == "c"
    # ∂U/∂t = Du ∇²U - rate U V² + F (1 - U)
    rhs = B(
        "+",
        B("-", B("*", N("Du"), Diff("lap", N("U"))), B("*", B("*", N("rate"), N("U")), B("^", N("V"), Num(2)))),
        B("*", N("F"), B("-", Num(1), N("U"))),
    )
    assert rk4.body[0] == ir.Equation("U", rhs)
    every = tl.body[1]
    assert every.interval == Num(100)
    assert every.body[0] == ir.Print("c", ("U", "V"), "gs")
    assert every.body[1].columns[0] == ir.Column("mean_U", Reduction("mean", Attr(N("p"), "U"), "p", "c"))
    init = p.of(ir.Init)[0]
    loop = init.body[0]
    assert isinstance(loop, ir.Foreach) and loop.var == "p" and loop.set == "c"
    cond = loop.body[0].cond
    assert cond.op == "and" and cond.left.op == "<"
    assert cond.left.left == Call("abs", (B("-", Attr(Attr(N("p"), "pos"), "x"), Num(1.25, Unit((("m", 1),)))),))


def test_dem_avalanche_key_constructs():
    p = P((ROOT / "examples" / "dem_avalanche.ppme").read_text(encoding="utf-8"))
    dom = p.of(ir.Domain)[0]
    assert dom.boundaries == ("open", "periodic", "open") and len(dom.axes) == 3
    walls = p.of(ir.ParticleSet)[1]
    assert walls.immobile and len(walls.layouts) == 3 and walls.layouts[0].kind == "box"
    assert walls.layouts[0].region.unit == Unit((("m", 1),))
    assert walls.layouts[0].args == (B("*", Num(2), N("R")),)
    nb = p.of(ir.Neighbours)[0]
    assert nb == ir.Neighbours("nb", ("grains", "walls"), B("*", Num(2), N("R")), B("*", Num(0.4), N("R")))
    ct = p.of(ir.Contact)[0]
    assert ct == ir.Contact("ut", ir.TypeSpec("vector", None, Unit((("m", 1),))), Num(0), "nb", doc="tangential elastic displacement")
    inertia = [d for d in p.of(ir.Param) if d.name == "I"][0]
    # 2/5 m R² = ((2/5) m) R^2
    assert inertia.value == B("*", B("*", B("/", Num(2), Num(5)), N("m")), B("^", N("R"), Num(2)))
    assert inertia.type.unit == Unit((("kg", 1), ("m", 2)))
    loop = p.of(ir.Timeloop)[0].body[0]
    pair = loop.body[2]
    assert pair.neighbours_of == "p" and pair.nlist == "nb" and pair.set is None
    leap = p.of(ir.Timeloop)[0].body[1]
    assert [e.target for e in leap.body] == ["v", "pos", "ω"]


# --------------------------------------------------------------------------- expressions


@pytest.mark.parametrize(
    "src, expected",
    [
        ("a + b * c", B("+", N("a"), B("*", N("b"), N("c")))),
        ("a - b - c", B("-", B("-", N("a"), N("b")), N("c"))),
        ("a -b", B("-", N("a"), N("b"))),  # a juxtaposed factor never starts with a sign
        ("a (-b)", B("*", N("a"), Unary("-", N("b")))),
        ("-x^2", Unary("-", B("^", N("x"), Num(2)))),
        ("-x²", Unary("-", B("^", N("x"), Num(2)))),
        ("x^y^z", B("^", N("x"), B("^", N("y"), N("z")))),
        ("x^-1", B("^", N("x"), Unary("-", Num(1)))),
        ("x⁻¹", B("^", N("x"), Unary("-", Num(1)))),
        ("x²³", B("^", N("x"), Num(23))),
        ("(x²)³", B("^", B("^", N("x"), Num(2)), Num(3))),
        ("rate U V²", B("*", B("*", N("rate"), N("U")), B("^", N("V"), Num(2)))),
        ("1/2 m v²", B("*", B("*", B("/", Num(1), Num(2)), N("m")), B("^", N("v"), Num(2)))),
        ("R n × Ft", B("×", B("*", N("R"), N("n")), N("Ft"))),
        ("F (1 - U)", B("*", N("F"), B("-", Num(1), N("U")))),
        ("F(1 - U)", Call("F", (B("-", Num(1), N("U")),))),
        ("-a b", B("*", Unary("-", N("a")), N("b"))),
        ("a * -b", B("*", N("a"), Unary("-", N("b")))),
        ("not a < b and c", B("and", Unary("not", B("<", N("a"), N("b"))), N("c"))),
        ("a or b and c", B("or", N("a"), B("and", N("b"), N("c")))),
        ("a ≤ b", B("<=", N("a"), N("b"))),
        ("a ≥ b", B(">=", N("a"), N("b"))),
        ("a ≠ b", B("!=", N("a"), N("b"))),
        ("a if c else b", IfExp(N("c"), N("a"), N("b"))),
        ("a if c else b if d else e", IfExp(N("c"), N("a"), IfExp(N("d"), N("b"), N("e")))),
        ("p.pos.x", Attr(Attr(N("p"), "pos"), "x")),
        ("2 p.v", B("*", Num(2), Attr(N("p"), "v"))),
        ("0.5 [m]", Num(0.5, Unit((("m", 1),)))),
        ("9.81 [m/s^2] g", B("*", Num(9.81, Unit((("m", 1), ("s", -2)))), N("g"))),
        ("∇²U", Diff("lap", N("U"))),
        ("∇²p.U", Diff("lap", Attr(N("p"), "U"))),
        ("∇U", Diff("grad", N("U"))),
        ("∇·v", Diff("div", N("v"))),
        ("∂U/∂x", Diff("partial", N("U"), "x")),
        ("∂U/∂x / 2", B("/", Diff("partial", N("U"), "x"), Num(2))),
        ("√x", Call("sqrt", (N("x"),))),
        ("√x²", B("^", Call("sqrt", (N("x"),)), Num(2))),
        ("a · b", B("·", N("a"), N("b"))),
        ("(vij · n) n", B("*", B("·", N("vij"), N("n")), N("n"))),
        ("sum(0.5 m for p in c)", Reduction("sum", B("*", Num(0.5), N("m")), "p", "c")),
        ("count(p in atoms)", Reduction("count", None, "p", "atoms")),
        ("min(a, b)", Call("min", (N("a"), N("b")))),
        ("random()", Call("random", ())),
        ("1e-4", Num(1e-4)),
        (".5", Num(0.5)),
        ("2", Num(2)),
        ("2.0", Num(2.0)),
        ("γn meff", B("*", N("γn"), N("meff"))),
        ("step + x", B("+", N("step"), N("x"))),  # contextual keywords are names here
        ("box in", B("*", N("box"), N("in"))),
    ],
)
def test_expression_lowering(src, expected):
    assert E(src) == expected


def test_number_types_are_kept():
    assert type(E("2").value) is int and type(E("2.0").value) is float and type(E("1e3").value) is float


@pytest.mark.parametrize(
    "ascii_src, unicode_src",
    [
        ("lap(U)", "∇²U"),
        ("grad(U)", "∇U"),
        ("div(v)", "∇·v"),
        ("diff(U, x)", "∂U/∂x"),
        ("dot(a, b)", "a · b"),
        ("cross(a, b)", "a × b"),
        ("x^2", "x²"),
        ("x**2", "x²"),
        ("sqrt(x)", "√x"),
        ("a <= b", "a ≤ b"),
        ("a >= b", "a ≥ b"),
        ("a != b", "a ≠ b"),
    ],
)
def test_ascii_and_unicode_spellings_are_the_same_ir(ascii_src, unicode_src):
    assert E(ascii_src) == E(unicode_src)


def test_ascii_equation_is_the_unicode_one():
    a = P("init:\n    euler c:\n        d(U)/dt = -U\n")
    u = P("init:\n    euler c:\n        ∂U/∂t = -U\n")
    assert a == u
    assert a.decls[0].body[0].body[0] == ir.Equation("U", Unary("-", N("U")))


# --------------------------------------------------------------------------- units


@pytest.mark.parametrize(
    "src, terms, scale",
    [
        ("[1]", (), 1),
        ("[m]", (("m", 1),), 1),
        ("[m/s^2]", (("m", 1), ("s", -2)), 1),
        ("[kg m^2/s^2]", (("kg", 1), ("m", 2), ("s", -2)), 1),
        ("[kg m**2]", (("kg", 1), ("m", 2)), 1),
        ("[N m]", (("N", 1), ("m", 1)), 1),
        ("[N·m]", (("N", 1), ("m", 1)), 1),
        ("[N*m]", (("N", 1), ("m", 1)), 1),
        ("[m²/s]", (("m", 2), ("s", -1)), 1),
        ("[J/(kg K)]", (("J", 1), ("kg", -1), ("K", -1)), 1),
        ("[1/s]", (("s", -1),), 1),
        ("[m^(1/2)]", (("m", Fraction(1, 2)),), 1),
        ("[m^(-1/2)]", (("m", Fraction(-1, 2)),), 1),
        ("[m^-1]", (("m", -1),), 1),
        ("[m⁻¹]", (("m", -1),), 1),
        ("[1e-3 m]", (("m", 1),), 1e-3),
        ("[(m/s)^2]", (("m", 2), ("s", -2)), 1),
        ("[m/s s]", (("m", 1), ("s", -1), ("s", 1)), 1),  # / divides by the next factor only
        ("[x]", (("x", 1),), 1),
    ],
)
def test_units(src, terms, scale):
    p = P(f"param a: {src}\n")
    unit = p.decls[0].type.unit
    assert unit.terms == tuple((n, Fraction(e)) for n, e in terms)
    assert unit.scale == scale
    assert all(isinstance(e, Fraction) for _, e in unit.terms)


def test_typespecs():
    p = P("param a: vector single [m/s]\nparam b: integer\nparam c: double\nparam d: scalar\n")
    assert [d.type for d in p.decls] == [
        ir.TypeSpec("vector", "single", Unit((("m", 1), ("s", -1)))),
        ir.TypeSpec("integer"),
        ir.TypeSpec(None, "double"),
        ir.TypeSpec("scalar"),
    ]


# --------------------------------------------------------------------------- declarations and statements


def test_declarations():
    src = (
        'unit lj_sigma = 3.4e-10 [m]\n'
        'param n: integer = 3 "count"\n'
        'param q\n'
        'domain d = [0, 1] [m] wall\n'
        'domain e = [0, 1] x [0, 2]:\n'
        '    y: periodic\n'
        'particles atoms on lattice(fcc, a) in box\n'
        'particles g on grid(4, 4) + box([0, 1] x [0, 1], 0.5) in d immobile "grains":\n'
        '    v: vector [m/s] = 0 "velocity"\n'
        'neighbours nb of atoms cutoff rc\n'
        'contact ut: vector [m] on nb\n'
        'extern drag(v: vector [m/s], r: [m]) -> vector [N] from "mylib.forces"\n'
        'extern noise() -> scalar from "m"\n'
        'timeloop step dt until 10 [s]:\n'
        '    every 10 steps:\n'
        '        print atoms () to "x"\n'
    )
    p = P(src)
    d = p.decls
    assert d[0] == ir.UnitDef("lj_sigma", Num(3.4e-10, Unit((("m", 1),))))
    assert d[1] == ir.Param("n", ir.TypeSpec("integer"), Num(3), "count")
    assert d[2] == ir.Param("q")
    assert d[3] == ir.Domain("d", (ir.Interval(Num(0), Num(1)),), Unit((("m", 1),)), ("wall",))
    assert d[4].boundaries == (None, "periodic")
    assert d[5] == ir.ParticleSet("atoms", (ir.Layout("lattice", (N("a"),), lattice="fcc"),), "box")
    g = d[6]
    assert g.immobile and g.doc == "grains" and g.domain == "d"
    assert g.layouts[1] == ir.Layout(
        "box", (Num(0.5),), region=ir.Region((ir.Interval(Num(0), Num(1)), ir.Interval(Num(0), Num(1))))
    )
    assert g.props == (ir.Property("v", ir.TypeSpec("vector", None, Unit((("m", 1), ("s", -1)))), Num(0), "velocity"),)
    assert d[7] == ir.Neighbours("nb", ("atoms",), N("rc"))
    assert d[8] == ir.Contact("ut", ir.TypeSpec("vector", None, Unit((("m", 1),))), None, "nb")
    assert d[9].params[1] == ir.ExternParam("r", ir.TypeSpec(None, None, Unit((("m", 1),))))
    assert d[9].result == ir.TypeSpec("vector", None, Unit((("N", 1),))) and d[9].module == "mylib.forces"
    assert d[10].params == ()
    assert d[11].until == Num(10, Unit((("s", 1),))) and d[11].steps is None
    assert d[11].body[0].body[0] == ir.Print("atoms", (), "x")


def test_statements():
    src = (
        "init:\n"
        "    let a: vector [m] = 1\n"
        "    let b = 2\n"
        "    p.F += a\n"
        "    x -= 1\n"
        "    x *= 2\n"
        "    x /= 2\n"
        "    if a > 0:\n"
        "        x = 1\n"
        "    elif a < 0:\n"
        "        x = 2\n"
        "    else:\n"
        "        x = 3\n"
        "    foreach q in neighbours(p):\n"
        "        x = q.v\n"
        '    output "o":\n'
        "        col = a\n"
    )
    body = P(src).decls[0].body
    assert body[0] == ir.Let("a", ir.TypeSpec("vector", None, Unit((("m", 1),))), Num(1))
    assert body[1] == ir.Let("b", None, Num(2))
    assert body[2] == ir.Assign(Attr(N("p"), "F"), "+=", N("a"))
    assert [s.op for s in body[3:6]] == ["-=", "*=", "/="]
    x = lambda v: (ir.Assign(N("x"), "=", Num(v)),)  # noqa: E731
    assert body[6] == ir.If(
        B(">", N("a"), Num(0)), x(1), (ir.If(B("<", N("a"), Num(0)), x(2), x(3)),)
    )
    assert body[7] == ir.Foreach("q", neighbours_of="p", body=(ir.Assign(N("x"), "=", Attr(N("q"), "v")),))
    assert body[8] == ir.Output("o", (ir.Column("col", N("a")),))


def test_contextual_keywords_as_names():
    p = P(
        "param box = 1\n"
        "param x = box\n"
        "domain in = [0, x] periodic\n"
        "particles step on grid(2) in in\n"
        "init:\n"
        "    foreach x in step:\n"
        "        let on = x.x + step\n"
    )
    assert p.decls[2].name == "in" and p.decls[3].domain == "in" and p.decls[3].name == "step"
    let = p.decls[4].body[0].body[0]
    assert let == ir.Let("on", None, B("+", Attr(N("x"), "x"), N("step")))


def test_comments_blank_lines_and_brackets_across_lines():
    p = P(
        "# header\n\n"
        "param a = (1 +   # a comment inside brackets\n"
        "    2)\n"
        "init:\n"
        "    # a comment line in a block\n"
        "\n"
        "    let b = 1  # noqa: N001\n"
    )
    assert p.decls[0].value == B("+", Num(1), Num(2))
    assert p.decls[1].body == (ir.Let("b", None, Num(1)),)


def test_crlf_line_ends_and_tabs():
    p = P("init:\r\n\tlet a = 1\r\n\tlet b = 2\r\n")
    assert len(p.decls[0].body) == 2


def test_strings_with_escapes():
    p = P('module m "a \\"quoted\\" word\\n"\n')
    assert p.decls[0].doc == 'a "quoted" word\n'


# --------------------------------------------------------------------------- spans


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_every_node_has_a_span_on_the_right_text(path):
    src = path.read_text(encoding="utf-8")
    program = P(src)
    nodes = list(program.walk())
    assert len(nodes) > 100
    for node in nodes:
        sp = node.span
        assert sp is not ir.NOSPAN and sp.line >= 1 and sp.col >= 1, node
        assert (sp.line, sp.col) <= (sp.end_line, sp.end_col), node
        text = text_at(src, sp)
        if isinstance(node, Name):
            assert text.strip("()") == node.id
        elif isinstance(node, Num) and node.unit is None:
            assert float(text.strip("()").translate(str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹", "0123456789"))) == node.value
        elif isinstance(node, ir.Param):
            assert text.startswith(f"param {node.name}")
        elif isinstance(node, ir.Diff) and node.op == "lap":
            assert text in ("∇²U", "∇²V")
        # children lie inside their parent
        for child in node.children():
            cs = child.span
            assert (sp.line, sp.col) <= (cs.line, cs.col) and (cs.end_line, cs.end_col) <= (sp.end_line, sp.end_col), (node, child)


def test_spans_of_specific_nodes():
    src = "param kn: [N/m] = 7.849 \"doc\"\ntimeloop step dt for 5:\n    rk4 c:\n        ∂U/∂t = Du ∇²U - rate U V²\n"
    p = P(src)
    param = p.decls[0]
    assert param.span == ir.Span(1, 1, 1, 30)
    assert text_at(src, param.type.span) == "[N/m]"
    assert text_at(src, param.value.span) == "7.849"
    eq = p.decls[1].body[0].body[0]
    assert text_at(src, eq.span) == "∂U/∂t = Du ∇²U - rate U V²"
    rhs = eq.rhs
    assert text_at(src, rhs.left.right.span) == "∇²U"
    assert text_at(src, rhs.right.span) == "rate U V²"
    assert text_at(src, rhs.right.right.span) == "V²"
    assert text_at(src, p.decls[1].span).startswith("timeloop") and p.decls[1].span.end_line == 4
    e, _ = parse_expr("(F + k) V")
    assert e.span == ir.Span(1, 1, 1, 10) and e.left.span == ir.Span(1, 1, 1, 8)


def test_columns_count_code_points():
    src = "param γn = 3.401 δ\n"
    p = P(src)
    assert p.decls[0].value.right.span == ir.Span(1, 18, 1, 19)


# --------------------------------------------------------------------------- errors


def test_syntax_error_says_where_and_what_was_expected():
    ctx = check("param dt: [s] = = 1e-4\n", stop_after="parse")
    [d] = ctx.diagnostics
    assert (d.code, d.span.line, d.span.col) == ("P001", 1, 17)
    assert "unexpected '='" in d.message and "expected an expression" in d.message


def test_two_bad_items_give_two_diagnostics_and_good_items_are_kept():
    src = "param a = = 1\nparam ok = 2\ndomain d = [0, 1 periodic\nparam b = 3 )\n"
    ctx = check(src, stop_after="parse")
    assert [(d.code, d.span.line) for d in ctx.diagnostics] == [("P001", 1), ("P008", 3), ("P001", 4)]
    assert [d.name for d in ctx.program.decls] == ["ok"]


def test_several_errors_inside_one_block_are_all_reported():
    src = (
        "timeloop step dt for 10:\n"
        "    foreach p in c:\n"
        "        let x = = 1\n"       # 3: the parse of the item stops here
        "        let y = 2\n"
        "        let z = * 3\n"       # 5: same loop, later statement
        "        if x:\n"
        "            p.U = 1 +\n"     # 7: inside a nested block
        "        else:\n"
        "            p.U = 2\n"
        "    every 10 steps:\n"
        '        print c (U) to "a" "b"\n'  # 11: a later statement of the item
        "    euler c:\n"
        "        ∂U/∂t = -U\n"
    )
    assert codes(src) == [("P001", 3, 17), ("P001", 5, 17), ("P001", 7, 22), ("P001", 11, 28)]


def test_bad_dedent_then_more_errors():
    src = "init:\n    foreach p in c:\n        p.U = 1\n      p.U = 2\n    let a = ]\n"
    assert codes(src) == [("P009", 4, 7), ("P001", 5, 13)]


def test_error_inside_a_block_is_positioned_absolutely():
    src = "param a = 1\n\ninit:\n    let b = 1\n    let c = * 2\n"
    assert codes(src) == [("P001", 5, 13)]


@pytest.mark.parametrize(
    "src, expected",
    [
        ("timeloop step dt for 10:\n", [("P002", 1, 25)]),
        ("param a = (1 + 2\n", [("P008", 1, 11)]),
        ("param a = f(1, (2\nparam b = 1\n", [("P008", 1, 16)]),
        ("init:\nlet a = 1\n", [("P009", 1, 6), ("P001", 2, 1)]),
        ("init:\n    let a = 1\n      let b = 2\n", [("P009", 3, 7)]),
        ("init:\n    let a = 1\n  let b = 2\n", [("P009", 3, 3)]),
        ("  param a = 1\n", [("P009", 1, 3)]),
        ("param cost = $5\n", [("P003", 1, 14)]),
        ('module m "unfinished\n', [("P015", 1, 10)]),
        ("param k = total(x for p in c)\n", [("P010", 1, 11)]),
        ("init:\n    euler c:\n        ∂U/∂x = 1\n", [("P011", 3, 9)]),
        ("init:\n    euler c:\n        e(U)/dt = 1\n", [("P011", 3, 9)]),
        ("param a = diff(U, w)\n", [("P012", 1, 11)]),
        ("param a = lap(U, V)\n", [("P012", 1, 11)]),
        ("init:\n    foreach q in pairs(p):\n        x = 1\n", [("P012", 2, 18)]),
        ("param big = 1e999\n", [("P013", 1, 13)]),
        ("param a: [m^(1/0)]\n", [("P013", 1, 13)]),
        ("domain d = [0, 1] x [0, 1]:\n    z: open\n", [("P014", 2, 5)]),
        ("domain d = [0, 1]:\n    x: open\n    x: wall\n", [("P014", 3, 5)]),
        ("param a = x < y < z\n", [("P001", 1, 17)]),
        ("param a = x * not y\n", [("P001", 1, 15)]),
        ("timeloop stepdt for 1:\n    x = 1\n", [("P001", 1, 10)]),
        ("parameter a = 1\n", [("P001", 1, 1)]),
    ],
)
def test_error_codes_and_positions(src, expected):
    assert codes(src) == expected


def test_messages_are_readable():
    def msg(src):
        return [d.message for d in check(src, stop_after="parse").diagnostics]

    assert msg("param a = (1 + 2\n") == ["'(' is never closed; expected ')'"]
    assert msg("timeloop step dt for 10:\n") == ["unexpected end of file; expected an indented block"]
    [m] = msg("foo = 1\n")
    assert m.startswith("unexpected name 'foo'; expected a declaration (module, unit, param")
    [m] = msg("timeloop stepdt for 1:\n    x = 1\n")
    assert m == "unexpected name 'stepdt'; expected 'step'"
    [m] = msg("param cost = $5\n")
    assert "'$'" in m and "U+0024" in m


def test_form_errors_drop_only_their_item():
    ctx = check("param a = diff(U, w)\nparam b = 1e999\nparam c = 1\n", stop_after="parse")
    assert [d.code for d in ctx.diagnostics] == ["P012", "P013"]
    assert [d.name for d in ctx.program.decls] == ["c"]


# --------------------------------------------------------------------------- hostile input


def _assert_clean_diagnostics(ctx, text):
    lines = text.split("\n")
    for d in ctx.diagnostics:
        assert d.code and d.code[0] == "P" and d.name and d.message, d
        assert "internal parser error" not in d.message, d.message
        sp = d.span
        assert 1 <= sp.line <= max(len(lines), 1), d
        assert sp.col >= 1 and (sp.line, sp.col) <= (sp.end_line, sp.end_col), d


@pytest.mark.parametrize(
    "data, code",
    [
        (b"(" * 100_000, "P001"),
        (b"param a = " + b"(" * 100_000, "P004"),
        (b"param a = " + b"1+" * 200_000, "P016"),
        (b"param a = " + b"1+" * 2000 + b"1\n", "P004"),
        (b"param a = " + b"-" * 1000 + b"1\n", "P004"),
        (b"param a = x" + b"^x" * 1000 + b"\n", "P004"),
        (b"param a = " + b"\xe2\x88\x87\xc2\xb2" * 1000 + b"U\n", "P004"),  # ∇²∇²∇²...U
        (b"param a = " + b"-" * 100_000 + b"1\n", "P016"),
        (b"param a = (1" + b"\n    + 1" * 100_000 + b")\n", "P016"),
        (b"init:\n" + b"".join(b"    " * k + b"if a:\n" for k in range(1, 80)) + b"    " * 80 + b"x = 1\n", "P004"),
        (b"param \xe9 = 1\n", "P005"),
        (b"param a = 1\x00\n", "P006"),
    ],
)
def test_hostile_inputs_give_diagnostics(data, code):
    ctx = check(data, stop_after="parse")
    text, _ = decode_source(data)
    _assert_clean_diagnostics(ctx, text)
    assert code in [d.code for d in ctx.diagnostics]


def test_deep_but_legal_nesting_parses():
    depth = 90
    p = P("param a = " + "(" * depth + "1" + ")" * depth + "\n")
    assert p.decls[0].value == Num(1)
    e = E(" + ".join(["1"] * 140))
    assert isinstance(e, BinOp)


def test_latin1_file_positions():
    data = "param a = 1\nparam café = 2\n".encode("latin-1")
    ctx = check(data, stop_after="parse")
    [d] = ctx.diagnostics
    assert (d.code, d.span.line, d.span.col) == ("P005", 2, 10)
    assert "0xE9" in d.message
    assert [x.name for x in ctx.program.decls] == ["a"]


def test_decode_source():
    assert decode_source(b"\xef\xbb\xbfparam a = 1\n") == ("param a = 1\n", [])
    assert decode_source("\ufeffx") == ("x", [])
    text, diags = decode_source(b"ab\ncd\x00e")
    assert text == "ab\ncd e" and [(d.code, d.span.line, d.span.col) for d in diags] == [("P006", 2, 3)]
    text, diags = decode_source(b"a\xff\xfeb")
    assert text == "a\ufffd\ufffdb" and [(d.span.col) for d in diags] == [2, 3]
    text, diags = decode_source(b"\x80" * 1000)
    assert len(diags) == 10 and text == "\ufffd" * 1000
    text, diags = decode_source(b"x" * 5_000_001)
    assert text == "" and [d.code for d in diags] == ["P007"]


def test_too_large_file_is_not_parsed():
    ctx = check(b"param a = 1\n" * 500_000, stop_after="parse")
    assert [d.code for d in ctx.diagnostics] == ["P007"] and ctx.program is None


def test_random_bytes_never_raise():
    import random

    rng = random.Random(1234)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        ctx = check(data, stop_after="parse")
        _assert_clean_diagnostics(ctx, decode_source(data)[0])


def _pieces(src: str) -> list[str]:
    """The top-level items of a program: each starts at a line beginning in column 1."""
    lines = src.split("\n")
    starts = [i for i, ln in enumerate(lines) if ln and ln[0] not in " \t#"]
    return ["\n".join(lines[a:b]) for a, b in zip(starts, starts[1:] + [len(lines)])]


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_every_prefix_of_each_example(path):
    """A program cut at any character gives diagnostics (or parses), never an exception.

    A cut inside item k is items 1..k-1 (whole) followed by a prefix of item k, and the
    parser keeps the finished items and re-parses from item k on its own. So the file is
    cut at every line end, and every item at every character; for the smallest example
    the whole file is also cut at every character. (Cutting each larger file at every
    character costs minutes, quadratic in its length.)"""
    src = path.read_text(encoding="utf-8")
    cuts = [src[:k] for k in range(len(src) + 1)] if len(src) < 1500 else []
    cuts += [src[: m.end()] for m in re.finditer("\n", src)]
    for piece in _pieces(src):
        cuts += [piece[:k] for k in range(len(piece) + 1)]
    failures = 0
    for text in cuts:
        ctx = check(text, stop_after="parse")
        _assert_clean_diagnostics(ctx, text)
        failures += bool(ctx.diagnostics)
    assert failures > len(cuts) // 2  # most cuts are errors, some land between items


def test_parse_expr_reports_errors():
    e, d = parse_expr("1 +")
    assert e is None and [x.code for x in d] == ["P002"]
    e, d = parse_expr("a b c")
    assert e == B("*", B("*", N("a"), N("b")), N("c")) and d == []


# --------------------------------------------------------------------------- start-up


def test_cold_start_does_not_import_heavy_modules(tmp_path):
    code = (
        "import sys\n"
        "from ppme_analysis.pipeline import check\n"
        f"check(open({str(ROOT / 'examples' / 'dem_avalanche.ppme')!r}, 'rb').read(), stop_after='parse')\n"
        "print(','.join(m for m in ('sympy', 'numba', 'pint', 'numpy') if m in sys.modules))\n"
    )
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    for _ in range(2):  # first run writes the grammar cache, second reads it
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        assert out.stdout.strip() == ""
    assert list((tmp_path / "ppme").glob("*.lark-cache"))


def test_unwritable_cache_dir_falls_back(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    code = "from ppme_analysis.syntax.parser import parse; p, d = parse('param a = 1\\n'); print(len(p.decls), d)"
    env = dict(os.environ, XDG_CACHE_HOME=str(blocker), HOME=str(blocker))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "1 []"


# --------------------------------------------------------------------------- the lexer against the grammar


def _reference_tokens(text: str):
    """Tokens of lark's own contextual lexer with lark's Indenter, from the grammar file
    alone (no custom lexer): the reference the fast lexer must agree with."""
    from lark import Lark, Token
    from lark.indenter import Indenter

    from ppme_analysis.syntax.parser import GRAMMAR_PATH

    class _Ind(Indenter):
        NL_type = "_NL"
        OPEN_PAREN_types = ["LPAR", "LSQB"]
        CLOSE_PAREN_types = ["RPAR", "RSQB"]
        INDENT_type = "_INDENT"
        DEDENT_type = "_DEDENT"
        tab_len = 8

    global _REFERENCE
    try:
        ref = _REFERENCE
    except NameError:
        ref = _REFERENCE = Lark(
            GRAMMAR_PATH.read_text(encoding="utf-8"), parser="lalr", lexer="contextual", postlex=_Ind(),
            keep_all_tokens=True, maybe_placeholders=True, start="start",
        )
    tree = ref.parse(text)
    return [(t.type, str(t), t.line, t.column) for t in tree.scan_values(lambda v: isinstance(v, Token))
            if t.type not in ("_INDENT", "_DEDENT")]


def _fast_tokens(text: str):
    from ppme_analysis.syntax import parser as ps

    st = ps._get()
    seen = []
    lexer = st["lexer"]
    # every token the parser reads, from the lexer and from the expression fast path
    # (which reads whole expressions itself), in order; layout tokens are not recorded
    lexer.trace = seen
    try:
        program, diags = ps.parse(text)
    finally:
        lexer.trace = None
    assert diags == []
    return seen


def test_fast_lexer_agrees_with_the_grammar_on_the_examples():
    for path in EXAMPLES:
        text = path.read_text(encoding="utf-8")
        assert _fast_tokens(text) == _reference_tokens(text + "\n" if not text.endswith("\n") else text), path.name


def test_fast_lexer_agrees_with_the_grammar_on_generated_programs():
    from hypothesis import HealthCheck, given, settings

    from ppme_analysis.syntax.printer import to_source

    from .strategies import programs

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    @given(programs(max_decls=4))
    def check_one(program):
        for unicode in (False, True):
            text = to_source(program, unicode=unicode)
            assert _fast_tokens(text) == _reference_tokens(text), text

    check_one()
