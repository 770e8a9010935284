"""The resolve pass: names, scopes and the N family of diagnostics.

Each test is a small program run through the real pipeline (parse -> resolve -> types),
pyflakes style: the findings are compared as (code, line, column), where the expected
position is found in the source text by the test itself.
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

from ppme_analysis import ir
from ppme_analysis import symbols as S

from .support import position_of as at, typed as run, typed_codes as codes, typed_findings as findings

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# A small 2-D scene every test extends: a mobile set c, an immobile set w, one neighbour
# list over both, a contact variable.
SCENE = """\
param dt: [s] = 1
param k: [1/s] = 0.5
domain box = [0, 1] x [0, 1] [m] periodic
particles c on grid(8, 8) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
    v: vector [m/s] = 0
particles w on grid(2, 2) in box immobile:
    U: scalar [1] = 1
neighbours nb of c, w cutoff 0.1 [m]
contact ut: vector [m] = 0 on nb
"""


def program(body: str, scene: str = SCENE) -> str:
    return scene + textwrap.dedent(body).lstrip("\n")


def diag(src: str, code: str):
    ds = [d for d in run(src).diagnostics if d.code == code]
    assert len(ds) == 1, [(d.code, d.message) for d in run(src).diagnostics]
    return ds[0]


# --------------------------------------------------------------------------- clean programs


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_examples_resolve_clean(name):
    ctx = run((EXAMPLES / f"{name}.ppme").read_text())
    assert [(d.code, d.span.line, d.message) for d in ctx.diagnostics] == []
    # every name and every property access knows its symbol
    for node in ctx.program.walk():
        if isinstance(node, ir.Name):
            assert isinstance(node.ann.get("symbol"), S.Symbol), node
        if isinstance(node, ir.Attr) and isinstance(node.value, ir.Name):
            assert node.ann["symbol"].kind == S.PROPERTY, node
        if isinstance(node, (ir.Foreach, ir.Reduction)):
            assert node.ann["symbol"].kind == S.PARTICLE_VAR


def test_scene_alone_is_clean():
    assert findings(SCENE) == []


def test_dem_symbol_table():
    src = (EXAMPLES / "dem_avalanche.ppme").read_text()
    ctx = run(src)
    table = ctx.facts["resolve"]
    assert isinstance(table, S.SymbolTable)
    assert table.dim == 3
    kinds = {s.name: s.kind for s in table.globals.symbols.values()}
    assert kinds["kn"] == S.PARAM and kinds["grains"] == S.SET and kinds["nb"] == S.NLIST
    assert kinds["box"] == S.DOMAIN and kinds["ut"] == S.CONTACT
    assert table.globals.symbols["ut"].owner == "nb"
    # q ranges over both sets of the list: only what both declare may follow `q.`
    assert table.properties_of(["grains", "walls"]) == ["pos", "id", "v", "ω"]
    loops = [n for n in ctx.program.walk() if isinstance(n, ir.Foreach)]
    p_loop, q_loop = loops[0], loops[1]
    assert p_loop.ann["symbol"].sets == ("grains",)
    assert q_loop.ann["symbol"].sets == ("grains", "walls")
    assert q_loop.ann["nlist"].name == "nb"
    # q.v reads the v of both sets
    qv = next(n for n in ctx.program.walk()
              if isinstance(n, ir.Attr) and isinstance(n.value, ir.Name) and n.value.id == "q" and n.attr == "v")
    assert [s.owner for s in qv.ann["symbols"]] == ["grains", "walls"]
    # the declaration spans point at the names
    kn = table.globals.symbols["kn"]
    assert (kn.span.line, kn.span.col) == at(src, "kn:")
    # every use of the param R is recorded: count them in the source outside comments/strings
    # (superscripts are word characters to the regex module: `R²` is R then a power)
    code_lines = [re.sub(r'"[^"]*"|[⁰¹²³⁴⁵⁶⁷⁸⁹⁻]', " ", ln.split("#")[0]) for ln in src.splitlines()]
    uses = sum(len(re.findall(r"(?<!\w)R(?!\w)", ln)) for ln in code_lines)
    r = table.globals.symbols["R"]
    assert len(r.refs) == uses - 1  # minus its declaration


def test_symbol_at_position():
    src = program("""
        init:
            foreach p in c:
                p.U = k
        """)
    table = run(src).facts["resolve"]
    line, col = at(src, "p.U", offset=2)
    sym = table.symbol_at(line, col)
    assert sym.kind == S.PROPERTY and sym.owner == "c" and sym.name == "U"
    line, col = at(src, "= k", offset=2)
    assert table.symbol_at(line, col) is table.globals.symbols["k"]


# --------------------------------------------------------------------------- N001


def test_undefined_name_with_suggestion_and_fix():
    src = program("""
        timeloop step dtt for 10:
            euler c:
                ∂U/∂t = -k U
        """)
    d = diag(src, "N001")
    assert (d.span.line, d.span.col) == at(src, "dtt")
    assert d.span.end_col - d.span.col == 3
    assert "did you mean 'dt'?" in d.message
    (fix,) = d.fixes
    assert fix.edits[0].new_text == "dt" and not fix.safe


def test_undefined_name_without_close_match():
    src = program("""
        init:
            let a = zzzz + 1
        """)
    d = diag(src, "N001")
    assert "did you mean" not in d.message and d.fixes == ()
    assert findings(src) == [("N001", *at(src, "zzzz"))]


def test_undefined_sets_and_lists():
    src = program("""
        neighbours nb2 of cc cutoff 0.1 [m]
        init:
            foreach p in cs:
                p.U = 1
        timeloop step dt for 1:
            euler cx:
                ∂U/∂t = -k U
            print cy (U) to "x"
        """)
    assert findings(src) == [
        ("N001", *at(src, "cc cutoff")),
        ("N001", *at(src, "cs:")),
        ("N001", *at(src, "cx")),
        ("N001", *at(src, "cy")),
    ]
    assert all("particle set" in d.message and "'c'" in d.message for d in run(src).diagnostics)


def test_undefined_function_suggests_builtin():
    src = program("""
        init:
            let a = sqrtt(2)
        """)
    d = diag(src, "N001")
    assert "function 'sqrtt'" in d.message and "'sqrt'" in d.message
    assert (d.span.line, d.span.col, d.span.end_col - d.span.col) == (*at(src, "sqrtt"), 5)


def test_unknown_nlist_name_in_loop():
    src = program("""
        init:
            foreach p in c:
                foreach q in neighbours(p, nbb):
                    let a = 1
        """)
    assert findings(src) == [("N001", *at(src, "nbb"))]


# --------------------------------------------------------------------------- N002


def test_duplicate_globals():
    src = program("""
        param dt: [s] = 2
        param c = 1
        """)
    ds = run(src).diagnostics
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [
        ("N002", *at(src, "dt", nth=1)),
        ("N002", *at(src, "c = 1")),
    ]
    assert "first defined at line 1" in ds[0].message
    assert "as a particle set" in ds[1].message


def test_duplicate_property_and_builtin_property():
    src = """\
domain box = [0, 1] x [0, 1] periodic
particles c on grid(4, 4) in box:
    U: scalar [1] = 1
    U: scalar [1] = 0
    id: integer = 0
"""
    assert findings(src) == [("N002", 4, 5), ("N002", 5, 5)]


def test_duplicate_local_in_one_block_but_shadowing_is_allowed():
    src = program("""
        init:
            let a = 1
            let a = 2
            foreach p in c:
                let a = 3
                let p = 4
        """)
    assert findings(src) == [("N002", *at(src, "a = 2")), ("N002", *at(src, "p = 4"))]


def test_duplicate_columns_equations_extern_params_units():
    src = program("""
        unit u1 = 2 [m]
        unit u1 = 3 [m]
        extern f(x: scalar, x: scalar) -> scalar from "lib.f"
        timeloop step dt for 1:
            euler c:
                ∂U/∂t = -k U
                ∂U/∂t = -k V
            output "o":
                a = 1
                a = 2
        """)
    assert findings(src) == [
        ("N002", *at(src, "u1", nth=1)),
        ("N002", *at(src, "x: scalar)")),
        ("N002", *at(src, "U/∂t", nth=1)),
        ("N002", *at(src, "a = 2")),
    ]


# --------------------------------------------------------------------------- N003


def test_local_used_before_let():
    src = program("""
        init:
            foreach p in c:
                p.U = s
                let s = 2
        """)
    d = diag(src, "N003")
    assert (d.span.line, d.span.col) == at(src, "= s", offset=2)
    assert f"line {at(src, 'let s')[0]}" in d.message


def test_let_using_its_own_name_and_later_outer_let():
    src = program("""
        init:
            let t = t + 1
            foreach p in c:
                p.U = later
            let later = 1
        """)
    assert findings(src) == [("N003", *at(src, "t + 1")), ("N003", *at(src, "later"))]


def test_param_forward_reference():
    src = program("""
        param a = b
        param b = 1
        """)
    assert findings(src) == [("N003", *at(src, "= b", offset=2))]


def test_declarations_in_any_order_are_fine():
    # a set may be declared after the neighbour list that names it, a domain after its set
    src = """\
param dt: [s] = 1
neighbours nb of c cutoff 0.1
particles c on grid(4, 4) in box:
    U: scalar [1] = 1
domain box = [0, 1] x [0, 1] periodic
"""
    assert findings(src) == []


# --------------------------------------------------------------------------- N004 / N005


def test_assignment_to_read_only_names():
    src = program("""
        init:
            k = 2
            time = 1
            foreach p in c:
                p = 1
                p.id = 3
        """)
    assert findings(src) == [
        ("N004", *at(src, "k = 2")),
        ("N004", *at(src, "time")),
        ("N004", *at(src, "p = 1")),
        ("N004", *at(src, "id = 3")),
    ]
    assert "parameter 'k'" in run(src).diagnostics[0].message


def test_equation_on_id_is_read_only():
    src = program("""
        timeloop step dt for 1:
            euler c:
                ∂id/∂t = 1
        """)
    assert findings(src) == [("N004", *at(src, "id/"))]


def test_immobile_positions():
    src = program("""
        init:
            foreach p in w:
                p.pos = 0
            foreach p in c:
                p.pos = 0
        timeloop step dt for 1:
            euler w:
                ∂pos/∂t = 0
            euler c:
                ∂pos/∂t = v
        """)
    assert findings(src) == [("N005", *at(src, "pos = 0")), ("N005", *at(src, "pos/∂t"))]
    assert "'w'" in run(src).diagnostics[0].message


def test_neighbour_may_not_move_immobile_positions():
    src = program("""
        init:
            foreach p in c:
                foreach q in neighbours(p, nb):
                    q.pos.x = 0
        """)
    assert findings(src) == [("N005", *at(src, "pos.x"))]


# --------------------------------------------------------------------------- N006 / N007


def test_neighbour_property_must_exist_on_every_set():
    src = program("""
        init:
            foreach p in c:
                foreach q in neighbours(p, nb):
                    let a = q.V + q.U
        """)
    d = diag(src, "N006")
    assert (d.span.line, d.span.col) == at(src, "V + q", )
    assert "'w'" in d.message and "'q' ranges over 'c' and 'w'" in d.message


def test_property_of_another_set():
    src = program("""
        init:
            foreach p in w:
                p.V = 1
        """)
    d = diag(src, "N006")
    assert (d.span.line, d.span.col) == at(src, "V = 1")
    assert "property of 'c'" in d.message


def test_unknown_property_suggestion_and_component_hint():
    src = program("""
        init:
            foreach p in c:
                p.Uu = 1
                let a = p.x
        timeloop step dt for 1:
            print c (U, W) to "o"
            euler c:
                ∂Q/∂t = 1
        """)
    ds = run(src).diagnostics
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [
        ("N007", *at(src, "Uu")),
        ("N007", *at(src, "x\n")),
        ("N007", *at(src, "W)")),
        ("N007", *at(src, "Q/")),
    ]
    assert "did you mean 'U'?" in ds[0].message
    assert "p.pos.x" in ds[1].message


# --------------------------------------------------------------------------- N008


def test_bare_property_outside_integrator():
    src = program("""
        init:
            V = 1
            let a = v
        """)
    assert findings(src) == [("N008", *at(src, "V = 1")), ("N008", *at(src, "= v", offset=2))]


def test_bare_property_inside_foreach_inside_integrator():
    src = program("""
        timeloop step dt for 1:
            rk4 c:
                foreach p in c:
                    p.U = V
                ∂V/∂t = -k V
        """)
    d = diag(src, "N008")
    assert (d.span.line, d.span.col) == at(src, "= V", offset=2)
    assert "p.V" in d.message


def test_bare_properties_in_integrator_and_initialisers():
    src = """\
domain box = [0, 1] x [0, 1] periodic
particles c on grid(4, 4) in box:
    U: scalar [1] = pos.x
    V: scalar [1] = 2 U
param k = 1
timeloop step 1 for 1:
    euler c:
        let s = U V
        ∂U/∂t = -k s
"""
    assert findings(src) == []


# --------------------------------------------------------------------------- N009 - N011


def test_neighbours_of_a_set_or_param():
    src = program("""
        init:
            foreach q in neighbours(c, nb):
                let a = 1
            foreach q in neighbours(k):
                let b = 1
        """)
    assert findings(src) == [("N009", *at(src, "c, nb")), ("N009", *at(src, "k)"))]


def test_no_neighbour_list_for_the_set():
    src = program("""
        init:
            foreach p in w:
                foreach q in neighbours(p):
                    let a = 1
            foreach p in w:
                foreach q in neighbours(p, nb):
                    let b = 1
        """)
    ds = run(src).diagnostics
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [
        ("N010", *at(src, "p)")),
        ("N010", *at(src, "nb)")),
    ]
    assert "first set" in ds[1].message


def test_ambiguous_neighbour_list_and_named_one():
    src = program("""
        neighbours far of c cutoff 0.2 [m]
        init:
            foreach p in c:
                foreach q in neighbours(p):
                    let a = 1
                foreach q in neighbours(p, far):
                    let b = q.V
        """)
    d = diag(src, "N011")
    assert (d.span.line, d.span.col) == at(src, "p):")
    assert "nb, far" in d.message
    assert findings(src) == [("N011", *at(src, "p):"))]


def test_implicit_single_list():
    src = program("""
        init:
            foreach p in c:
                foreach q in neighbours(p):
                    ut = 0
        """)
    assert findings(src) == []


# --------------------------------------------------------------------------- N012


def test_contact_outside_its_neighbour_loop():
    src = program("""
        neighbours far of c cutoff 0.2 [m]
        init:
            foreach p in c:
                ut = 0
                foreach q in neighbours(p, far):
                    let a = ut
                foreach q in neighbours(p, nb):
                    ut = 0
        """)
    assert findings(src) == [("N012", *at(src, "ut = 0")), ("N012", *at(src, "= ut", offset=2))]


# --------------------------------------------------------------------------- N013 / N014


def test_equations_outside_integrator():
    src = program("""
        init:
            ∂U/∂t = 1
        timeloop step dt for 1:
            ∂U/∂t = 2
            euler c:
                foreach p in c:
                    ∂U/∂t = 3
        """)
    assert findings(src) == [
        ("N013", *at(src, "U/∂t = 1")),
        ("N013", *at(src, "U/∂t = 2")),
        ("N013", *at(src, "U/∂t = 3")),
    ]


def test_equation_on_non_property():
    src = program("""
        timeloop step dt for 1:
            euler c:
                ∂k/∂t = 1
                ∂time/∂t = 1
        """)
    assert findings(src) == [("N014", *at(src, "k/∂t")), ("N014", *at(src, "time/"))]
    assert "parameter" in run(src).diagnostics[0].message


# --------------------------------------------------------------------------- N015 - N017


def test_wrong_kind_of_name():
    src = program("""
        unit lj = 2 [m]
        init:
            foreach p in k:
                let a = 1
            let n = c + 1
            let u = lj
            foreach p in c:
                let b = p
        particles d on grid(2, 2) in k:
            Q: scalar = 1
        """)
    assert findings(src) == [
        ("N015", *at(src, "in k:", offset=3)),
        ("N015", *at(src, "c + 1")),
        ("N015", *at(src, "lj\n")),
        ("N015", *at(src, "p\n")),
        ("N015", *at(src, "k:\n    Q")),
    ]


def test_not_callable_and_function_as_value():
    src = program("""
        extern f(x: scalar) -> scalar from "lib.f"
        init:
            let a = k(2)
            let b = sqrt
            let c2 = f
        """)
    assert findings(src) == [
        ("N016", *at(src, "k(2)")),
        ("N017", *at(src, "sqrt")),
        ("N017", *at(src, "f\n")),
    ]


def test_program_names_shadow_builtins():
    src = program("""
        param max: [1] = 3
        param time: [s] = 2
        init:
            let a = max(1, 2)
            let b = time + 1 [s]
        """)
    assert findings(src) == [("N016", *at(src, "max(1"))]


# --------------------------------------------------------------------------- N018


def test_random_only_while_setting_up():
    src = program("""
        particles d on grid(2, 2) in box:
            Q: scalar = random()
        param noise = gauss()
        init:
            foreach p in c:
                p.U = random()
        timeloop step dt for 1:
            foreach p in c:
                p.U += gauss()
        """)
    assert findings(src) == [("N018", *at(src, "gauss()")), ("N018", *at(src, "gauss()", nth=1))]


# --------------------------------------------------------------------------- N019


@pytest.mark.parametrize(
    "module, ok",
    [("mylib.forces", True), ("forces", True), ("_x.y2", True), ("my-lib.forces", False),
     ("mylib/forces.py", False), ("mylib.", False), ("class.x", False), ("", False), ("a..b", False)],
)
def test_extern_module_names(module, ok):
    src = program(f"""
        extern drag(v: vector [m/s]) -> vector [N] from "{module}"
        """)
    assert codes(src) == ([] if ok else ["N019"])


def test_extern_module_fix_suggestion():
    src = program("""
        extern drag(v: vector [m/s]) -> vector [N] from "my-lib/forces.py"
        """)
    d = diag(src, "N019")
    assert '"my_lib.forces"' in d.message
    assert (d.span.line, d.span.col) == at(src, '"my-lib')


# --------------------------------------------------------------------------- one finding per mistake


def test_unknown_set_gives_one_finding():
    src = program("""
        init:
            foreach p in cc:
                p.U = p.Q
        timeloop step dt for 1:
            euler cc:
                ∂U/∂t = -k U + Z
        """)
    assert findings(src) == [("N001", *at(src, "cc")), ("N001", *at(src, "cc:", nth=1))]


def test_deeply_nested_expression():
    depth = 90  # below the parser's limit of nesting
    src = program("init:\n    let a = " + "(" * depth + "k" + ")" * depth + " + zz\n")
    assert findings(src) == [("N001", *at(src, "zz"))]


def test_stray_equation_gives_one_finding():
    # the right side reads like the integrator block it belongs in: no N008 for V
    src = program("""
        timeloop step dt for 1:
            ∂V/∂t = -k V
        """)
    ctx = run(src)
    assert [(d.code, d.span.line, d.span.col) for d in ctx.diagnostics] == [("N013", *at(src, "V/∂t"))]
    assert "euler c:" in ctx.diagnostics[0].message
    # U is a property of both c and w: which block was meant is unknown, so stay silent
    src = program("""
        timeloop step dt for 1:
            ∂U/∂t = -k U
        """)
    assert findings(src) == [("N013", *at(src, "U/∂t"))]


def test_calls_know_what_they_call():
    src = program("""
        extern f(x: scalar) -> scalar from "lib.f"
        init:
            let a = sqrt(f(2))
        """)
    calls = {n.func: n.ann["symbol"] for n in run(src).program.walk() if isinstance(n, ir.Call)}
    assert calls["sqrt"].kind == S.BUILTIN and calls["sqrt"].builtin.name == "sqrt"
    assert calls["f"].kind == S.EXTERN and isinstance(calls["f"].node, ir.Extern)


def test_rules_are_documented():
    from ppme_analysis.diagnostics import RULES

    family = sorted(c for c in RULES if c[0] == "N")
    assert family == [f"N{i:03d}" for i in range(1, 20)]
    for code in family:
        r = RULES[code]
        assert re.fullmatch(r"[a-z]+(-[a-z]+)*", r.name), code
        assert "Bad" in r.doc and "Fixed" in r.doc, code
    assert len({RULES[c].name for c in family}) == len(family)


def test_scope_at_position():
    src = program("""
        init:
            let a = 1
            foreach p in c:
                let b = a
                p.U = b
        """)
    table = run(src).facts["resolve"]
    inner = table.scope_at(*at(src, "p.U"))
    assert set(inner.symbols) == {"p", "b"}
    assert "a" in inner.visible_names() and "k" in inner.visible_names()
    assert table.scope_at(1, 1) is table.globals


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_every_line_prefix_resolves_without_exception(name):
    # a half-typed file (the language server's normal case): findings, never a traceback,
    # and every finding of these passes has a real position
    lines = (EXAMPLES / f"{name}.ppme").read_text().splitlines(keepends=True)
    for n in range(len(lines) + 1):
        ctx = run("".join(lines[:n]))
        for d in ctx.diagnostics:
            if d.code[0] in "NT":
                assert 1 <= d.span.line <= n and d.span.col >= 1, (n, d)


def test_ascii_spelling_positions():
    src = program("""
        particles e on grid(2, 2) in box:
            d: scalar = 1
        timeloop step dt for 1:
            euler e:
                d(d)/dt = -d
                d(d)/dt = 1
                d(U)/dt = lap(Q)
        """)
    assert findings(src) == [
        ("N002", *at(src, "d(d)/dt = 1", offset=2)),
        ("N007", *at(src, "d(U)", offset=2)),
        ("N001", *at(src, "Q)")),
    ]


# --------------------------------------------------------------------------- name spans

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ppme_analysis.passes.resolve import SourceIndex  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(
    before=st.sampled_from(["", " ", "    ", "x", "_", "é"]),
    keyword=st.sampled_from(["let", "foreach"]),
    blanks=st.sampled_from(["", " ", "  ", "\t", " \t"]),
    written=st.sampled_from(["a", "a1", "ab", "γn", "_t", "δ", "1a"]),
    word=st.sampled_from(["a", "a1", "ab", "γn", "_t", "δ"]),
    after=st.sampled_from(["", " = 1", "= 2", "x", "_", "1", " in c:", "\r"]),
    cut=st.integers(min_value=0, max_value=3),
    next_line=st.booleans(),
)
def test_name_after_keyword_is_what_the_general_search_finds(
        before, keyword, blanks, written, word, after, cut, next_line):
    # find_after_keyword and find take shortcuts for the usual layouts (`let a = ...`):
    # wherever they answer, the answer is the general search's (a whole word after the
    # keyword)
    line = before + keyword + blanks + written + after
    text = "param x: [1] = 1\n" + line + ("\nlet a = 2" if next_line else "")
    start = len(before) + 1
    end_col = max(start, len(line) + 1 - cut)
    spans = [ir.Span(2, start, 2, end_col), ir.Span(2, start, 3, 4)]
    for span in spans:
        index = SourceIndex(text)
        assert index.find_after_keyword(span, keyword, word) == index.search(span, word, after=(keyword,))
        assert index.find(span, word, after=(keyword,)) == index.search(span, word, after=(keyword,))


@settings(max_examples=300, deadline=None)
@given(
    before=st.sampled_from(["", "  ", "x", "(", "é"]),
    words=st.lists(st.sampled_from(["foreach", "p", "q", "in", "c", "neighbours", "(", "γn", "p_1"]),
                   min_size=1, max_size=5),
    seps=st.sampled_from([" ", "  ", "\t", ", "]),
    after=st.sampled_from(["", ":", "x", " (p, nb):", "_"]),
    nth=st.integers(min_value=0, max_value=1),
    cut=st.integers(min_value=0, max_value=4),
)
def test_finding_a_word_after_words_is_what_the_search_finds(before, words, seps, after, nth, cut):
    # find() answers the usual layout (the words one blank apart at the node's start)
    # without searching: wherever it does, the answer is the word-by-word search's
    line = before + seps.join(words) + after
    text = "param x: [1] = 1\n" + line + "\nlet a = 2\n"
    start = len(before) + 1
    for span in (ir.Span(2, start, 2, max(start, len(line) + 1 - cut)), ir.Span(2, start, 3, 4),
                 ir.Span(2, start, 2, start)):
        index = SourceIndex(text)
        *lead, word = words
        assert index.find(span, word, after=tuple(lead), nth=nth) == \
            index.search(span, word, after=tuple(lead), nth=nth)


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_refs_are_every_use_of_the_name(name):
    # Symbol.refs (made from resolve's log of uses when first read): every span of a
    # symbol's refs holds its name in the source, and every Name, p.U and call the tree
    # annotates with the symbol is among them
    text = (EXAMPLES / f"{name}.ppme").read_text()
    lines = text.splitlines()
    ctx = run(text)
    expected: dict[int, set] = {}
    symbols = {}

    def use(sym, line, col, end_col):
        symbols[id(sym)] = sym
        expected.setdefault(id(sym), set()).add((line, col, line, end_col))

    for node in ctx.program.walk():
        sp = node.span
        if isinstance(node, ir.Name) and "symbol" in node.ann:
            use(node.ann["symbol"], sp.line, sp.col, sp.end_col)
        elif isinstance(node, ir.Attr) and "symbols" in node.ann:
            for prop in node.ann["symbols"]:
                use(prop, sp.end_line, sp.end_col - len(node.attr), sp.end_col)
        elif isinstance(node, ir.Call) and "symbol" in node.ann:
            use(node.ann["symbol"], sp.line, sp.col, sp.col + len(node.func))
    assert len(symbols) > 10
    for key, sym in symbols.items():
        refs = {(r.line, r.col, r.end_line, r.end_col) for r in sym.refs}
        assert expected[key] <= refs, sym
        for line, col, _, end_col in refs:
            assert lines[line - 1][col - 1:end_col - 1] == sym.name, (sym, line, col)
        # and the declaration's own span (a local's is found when first read)
        if sym.node is not None:
            sp = sym.span
            assert lines[sp.line - 1][sp.col - 1:sp.end_col - 1] == sym.name, sym
