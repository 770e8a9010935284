"""The types pass: scalar / vector / integer / boolean and the T family of diagnostics."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from ppme_analysis import ir
from ppme_analysis import types as T
from ppme_analysis.builtins import BUILTINS

from .support import position_of as at, typed as run, typed_codes as codes, typed_findings as findings

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

SCENE2 = """\
param dt: [s] = 1
param k: [1/s] = 0.5
domain box = [0, 1] x [0, 1] [m] periodic
particles c on grid(8, 8) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
    n: integer = 0
    v: vector [m/s] = 0
"""

SCENE3 = """\
param dt: [s] = 1
domain box = [0, 1] x [0, 1] x [0, 1] [m] periodic
particles a on grid(4, 4, 4) in box:
    U: scalar [1] = 1
    v: vector [m/s] = 0
    f: vector [N] = 0
"""


def program(body: str, scene: str = SCENE2) -> str:
    return scene + textwrap.dedent(body).lstrip("\n")


def past(src: str, needle: str, k: int, nth: int = 0) -> tuple[int, int]:
    """The position ``k`` columns after the start of ``needle``."""
    line, col = at(src, needle, nth)
    return line, col + k


def local_types(src: str) -> dict[str, T.Type]:
    """The type of each `let` local, as the pass inferred it."""
    ctx = run(src)
    return {n.name: n.ann["symbol"].type for n in ctx.program.walk() if isinstance(n, ir.Let)}


def in_loop(body: str, scene: str = SCENE2) -> str:
    """``body`` inside ``init: foreach p in <first set>:``."""
    first = "c" if scene is SCENE2 else "a"
    return program("init:\n    foreach p in " + first + ":\n" + textwrap.indent(textwrap.dedent(body).strip("\n"), " " * 8) + "\n", scene)


# --------------------------------------------------------------------------- the examples


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_examples_fully_typed(name):
    ctx = run((EXAMPLES / f"{name}.ppme").read_text())
    assert ctx.diagnostics == []
    untyped = [n for n in ctx.program.walk() if isinstance(n, ir.Expr) and "type" not in n.ann]
    assert untyped == []


def test_dem_local_types():
    types = local_types((EXAMPLES / "dem_avalanche.ppme").read_text())
    v3 = T.vector(3)
    for name in ("rij", "n", "vij", "vn", "vt", "Fn", "Ft"):
        assert types[name] == v3, name
    for name in ("r", "δ", "hertz", "fn", "ft"):
        assert types[name] == T.SCALAR_T, name


def test_lj_types():
    ctx = run((EXAMPLES / "lennard_jones.ppme").read_text())
    table = ctx.facts["resolve"]
    assert table.globals.symbols["a"].type == T.SCALAR_T
    assert table.properties["atoms"]["v"].type == T.vector(3)
    types = local_types((EXAMPLES / "lennard_jones.ppme").read_text())
    assert types["vcm"] == T.vector(3)  # the mean of vectors
    assert types["t"] == T.SCALAR_T and types["r2"] == T.SCALAR_T  # rij · rij
    counts = [n for n in ctx.program.walk() if isinstance(n, ir.Reduction) and n.op == "count"]
    assert counts and all(n.ann["type"] == T.INTEGER_T for n in counts)


def test_gray_scott_equation_types():
    ctx = run((EXAMPLES / "gray_scott.ppme").read_text())
    eqs = [n for n in ctx.program.walk() if isinstance(n, ir.Equation)]
    assert [e.target for e in eqs] == ["U", "V"]
    assert all(e.rhs.ann["type"] == T.SCALAR_T for e in eqs)
    laps = [n for n in ctx.program.walk() if isinstance(n, ir.Diff)]
    assert len(laps) == 2 and all(n.ann["type"] == T.SCALAR_T for n in laps)


# --------------------------------------------------------------------------- inference


def test_arithmetic_result_types():
    src = in_loop("""
        let i = 2 + 3
        let s = 2 / 4
        let p2 = 2 ^ 3
        let v2 = 2 p.v
        let dv = p.v / 2
        let d = p.v · p.v
        let cz = p.v × p.v
        let x = p.v.x
        let b = p.U < 1 and not (p.U > 2)
        let m = max(1, 2)
        let ms = max(1, 2.5)
        let f = floor(2.5)
        let a = abs(-3)
        let u = normalize(p.v)
        let e = p.v if p.U > 0 else 0
        let g = diff(p.U, x)
    """)
    assert findings(src) == []
    t = local_types(src)
    v2 = T.vector(2)
    assert t == {
        "i": T.INTEGER_T, "s": T.SCALAR_T, "p2": T.INTEGER_T, "v2": v2, "dv": v2, "d": T.SCALAR_T,
        "cz": T.SCALAR_T,  # the cross product of 2-D vectors is the scalar z-component
        "x": T.SCALAR_T, "b": T.BOOLEAN_T, "m": T.INTEGER_T, "ms": T.SCALAR_T, "f": T.INTEGER_T,
        "a": T.INTEGER_T, "u": v2, "e": v2, "g": T.SCALAR_T,
    }


def test_cross_product_in_3d_and_gradient():
    src = program("""
        timeloop step dt for 1:
            euler a:
                let c3 = v × f
                let gU = ∇U
                let lv = ∇²v
                let dv = ∇·v
                ∂v/∂t = c3 + gU + lv
        """, SCENE3)
    assert findings(src) == []
    t = local_types(src)
    assert t["c3"] == T.vector(3) and t["gU"] == T.vector(3) and t["lv"] == T.vector(3)
    assert t["dv"] == T.SCALAR_T


def test_kindless_declarations_take_the_value_kind():
    src = """\
domain box = [0, 1] x [0, 1] x [0, 1] periodic
param g: [m/s^2] = 9.81 vec(0, 0, -1)
param mu: [1] = 1
particles s on grid(2, 2, 2) in box:
    w: [1/s] = vec(0, 0, 1)
    e: [J] = 0
"""
    ctx = run(src)
    assert ctx.diagnostics == []
    table = ctx.facts["resolve"]
    assert table.globals.symbols["g"].type == T.vector(3)
    assert table.globals.symbols["mu"].type == T.SCALAR_T  # not an integer: no kind stated
    assert table.properties["s"]["w"].type == T.vector(3)
    assert table.properties["s"]["e"].type == T.SCALAR_T


def test_precision_is_kept():
    src = """\
domain box = [0, 1] x [0, 1] periodic
particles s on grid(2, 2) in box:
    h: scalar single [m] = 1
"""
    table = run(src).facts["resolve"]
    assert table.properties["s"]["h"].type == T.Type(T.SCALAR, precision="single")


# --------------------------------------------------------------------------- T001 / T002


def test_vector_plus_scalar():
    src = in_loop("""
        let a = p.v + 1
        let b = p.U - p.v
        p.v += 2
    """)
    assert findings(src) == [("T001", *at(src, "p.v + 1")), ("T001", *at(src, "p.U - p.v")),
                             ("T001", *at(src, "p.v += 2"))]


def test_comparing_vectors():
    src = in_loop("""
        if p.v < p.v:
            p.U = 1
        let b = p.v == 0
    """)
    assert findings(src) == [("T002", *at(src, "p.v < p.v")), ("T002", *at(src, "p.v == 0"))]


# --------------------------------------------------------------------------- T003


def test_invalid_operands():
    src = in_loop("""
        let a = p.v * p.v
        let b = 1 / p.v
        let c2 = p.v ^ 2
        let d = p.U · p.U
        let e = p.U × p.v
        let f = (1 < 2) + 1
        let g = -(1 < 2)
        p.v *= p.v
    """)
    assert codes(src) == ["T003"] * 8
    assert "'·' (dot)" in run(src).diagnostics[0].message


def test_reductions_of_vectors_and_booleans():
    src = program("""
        timeloop step dt for 1:
            output "o":
                m = max(p.v for p in c)
                s = sum(p.v for p in c)
                b = sum(p.U > 0 for p in c)
        """)
    assert findings(src) == [("T003", *at(src, "max(p.v")), ("T003", *at(src, "sum(p.U"))]


# --------------------------------------------------------------------------- T004


def test_wrong_argument_types():
    src = in_loop("""
        let a = norm(p.U)
        let b = sqrt(p.v)
        let c2 = dot(p.U, p.U)
        let d = removed(p)
    """)
    ds = run(src).diagnostics
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [
        ("T004", *at(src, "p.U)")),
        ("T004", *at(src, "p.v)")),
        ("T003", *at(src, "dot(p.U")),  # dot(a, b) is the operator ·
        ("N015", *at(src, "p)")),
    ]
    assert "norm() expects a vector as argument 1, got a scalar" in ds[0].message


def test_extern_calls():
    src = program("""
        extern drag(v: vector [m/s], s: scalar) -> vector [N] from "lib.drag"
        extern count_of(n: integer) -> integer from "lib.cnt"
        init:
            foreach p in c:
                p.v = drag(p.v, 1)
                p.n = count_of(p.n)
                p.v = drag(p.U, 1)
                p.n = count_of(p.U)
                p.v = drag(p.v)
                p.U = drag(p.v, 1)
        """)
    assert findings(src) == [
        ("T004", *at(src, "p.U, 1")),
        ("T004", *at(src, "p.U)")),
        ("T009", *at(src, "drag(p.v)")),
        ("T006", *at(src, "drag(p.v, 1)", nth=1)),
    ]


# --------------------------------------------------------------------------- T005


def test_conditions_must_be_boolean():
    src = in_loop("""
        if p.v:
            p.U = 1
        if p.U:
            p.U = 2
        let a = 1 if p.U else 2
        let b = p.U > 0 and p.U
        let c2 = not p.U
    """)
    assert findings(src) == [
        ("T005", *at(src, "p.v:")),
        ("T005", *at(src, "p.U:")),
        ("T005", *at(src, "p.U else")),
        ("T005", *at(src, "p.U\n", nth=0)),
        ("T005", *at(src, "p.U\n", nth=1)),
    ]


# --------------------------------------------------------------------------- T006


def test_stores_must_match():
    src = in_loop("""
        p.U = p.v
        p.v = 1
        p.n = 2.5
        p.n = p.U
        let x: vector = 3
        p.n /= 2
    """)
    assert findings(src) == [
        ("T006", *at(src, "p.v\n")),
        ("T006", *past(src, "p.v = 1", 6)),
        ("T006", *at(src, "2.5")),
        ("T006", *at(src, "p.U\n")),
        ("T006", *at(src, "3\n")),
        ("T006", *at(src, "p.n /=")),
    ]


def test_zero_stands_for_the_zero_vector_and_integers_widen():
    src = program("""
        contact h: vector [m] = 0 on nb
        init:
            foreach p in c:
                p.v = 0
                p.v += 0
                p.v = 0 [m/s]
                p.U = p.n
                p.U = 3
                p.n = max(p.n, 2)
                let z: vector = 0
        timeloop step dt for 1:
            euler c:
                ∂v/∂t = 0
                ∂U/∂t = 1
        """, SCENE2 + "neighbours nb of c cutoff 0.1 [m]\n")
    assert findings(src) == []


def test_equation_and_initialiser_mismatch():
    src = program("""
        particles d on grid(2, 2) in box:
            Q: scalar = vec(1, 2)
            r: vector = 2
        timeloop step dt for 1:
            euler c:
                ∂v/∂t = U
                ∂U/∂t = v
        """)
    assert findings(src) == [
        ("T006", *at(src, "vec(1, 2)")),
        ("T006", *at(src, "2\n")),
        ("T006", *past(src, "= U", 2)),
        ("T006", *past(src, "= v\n", 2)),
    ]


def test_scene_quantities():
    src = program("""
        particles d on grid(2.5, 2) in box:
            Q: scalar = 1
        timeloop step vec(1, 1) for 10.5:
            every 2.5 steps:
                print c (U) to "u"
            output "o":
                flag = 1 < 2
        """)
    assert findings(src) == [
        ("T006", *at(src, "2.5, 2")),
        ("T006", *at(src, "vec(1, 1)")),
        ("T006", *at(src, "10.5")),
        ("T006", *at(src, "2.5 steps")),
        ("T006", *at(src, "1 < 2")),
    ]


# --------------------------------------------------------------------------- T007 / T008


def test_vec_must_have_the_domain_dimension():
    src = program("""
        param g: vector = vec(0, 0, -9.81)
        param h: vector = vec(0, -9.81)
        """)
    assert findings(src) == [("T007", *at(src, "vec(0, 0"))]
    src3 = program("""
        param g: vector = vec(0, -9.81)
        """, SCENE3)
    assert findings(src3) == [("T007", *at(src3, "vec(0, -"))]


def test_vec_of_any_dimension_when_domains_differ():
    src = """\
domain flat = [0, 1] x [0, 1] periodic
domain cube = [0, 1] x [0, 1] x [0, 1] periodic
param g2 = vec(0, 1)
param g3 = vec(0, 0, 1)
particles s on grid(2, 2) in flat:
    v: vector = 0
particles t on grid(2, 2, 2) in cube:
    v: vector = 0
init:
    foreach p in s:
        p.v = g2
        p.v = g3
"""
    assert findings(src) == [("T007", *at(src, "g3\n"))]
    table = run(src).facts["resolve"]
    assert table.dim is None
    assert table.properties["s"]["v"].type == T.vector(2)
    assert table.properties["t"]["v"].type == T.vector(3)


def test_components():
    src = in_loop("""
        let z = p.v.z
        let r = p.U.x
        let w = p.v.w
        let y = p.pos.y
    """)
    assert findings(src) == [("T008", *at(src, "z\n")), ("T008", *at(src, "x\n")), ("T008", *at(src, "w\n"))]
    assert findings(in_loop("let z = p.v.z\n", SCENE3)) == []


# --------------------------------------------------------------------------- T009


@pytest.mark.parametrize("call, ok", [
    ("atan2(1)", False), ("atan2(1, 2)", True), ("sqrt(1, 2)", False), ("max(1)", False),
    ("max(1, 2, 3, 4)", True), ("random(1)", False), ("fma(1, 2, 3)", True), ("hypot(1)", False),
])
def test_argument_counts(call, ok):
    src = program(f"init:\n    let a = {call}\n")
    assert findings(src) == ([] if ok else [("T009", *at(src, call))])


def test_every_builtin_function_accepts_its_arity():
    # a call with min_args arguments of the right kinds types cleanly, one more fails
    for name, b in BUILTINS.items():
        if b.kind != "function" or b.result == "vec":
            continue
        args = {"real": "p.U", "vector": "p.v", "set": "c"}
        good = ", ".join(args[b.arg_kind(i)] for i in range(b.min_args))
        src = in_loop(f"let a = {name}({good})\n")
        assert findings(src) == [], name
        if b.max_args is not None:
            bad = ", ".join(args[b.arg_kind(i)] for i in range(b.max_args + 1))
            src = in_loop(f"let a = {name}({bad})\n")
            assert codes(src) == ["T009"], name


# --------------------------------------------------------------------------- T010


def test_differential_operands():
    src = program("""
        timeloop step dt for 1:
            euler c:
                let s = 1
                ∂U/∂t = ∇·U
                ∂v/∂t = ∇v
                ∂V/∂t = ∇²s
                ∂n/∂t = ∂U/∂z
        """)
    assert findings(src) == [
        ("T010", *at(src, "∇·U")),
        ("T010", *at(src, "∇v")),
        ("T010", *past(src, "∇²s", 2)),
        ("T010", *at(src, "∂U/∂z")),
    ]


# --------------------------------------------------------------------------- one finding each


def test_an_untyped_value_gives_no_further_findings():
    src = in_loop("""
        let a = p.v + 1
        let b = a * 2 + p.v
        p.U = b
        if a < b:
            p.U = norm(a)
    """)
    assert findings(src) == [("T001", *at(src, "p.v + 1"))]


def test_undefined_name_gives_no_type_error():
    src = in_loop("""
        p.U = zz + p.v
        p.U = norm(qq)
    """)
    assert codes(src) == ["N001", "N001"]


def test_builtin_table_covers_the_language():
    # the builtins LANGUAGE.md lists, each with its arity
    spec = {
        "sqrt": 1, "cbrt": 1, "exp": 1, "expm1": 1, "log": 1, "log1p": 1, "log2": 1, "log10": 1,
        "pow": 2, "hypot": 2, "fma": 3, "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1,
        "atan": 1, "atan2": 2, "sinh": 1, "cosh": 1, "tanh": 1, "abs": 1, "fabs": 1, "min": 2,
        "max": 2, "floor": 1, "ceil": 1, "vec": 2, "dot": 2, "cross": 2, "norm": 1,
        "normalize": 1, "random": 0, "gauss": 0, "removed": 1,
    }
    for name, n in spec.items():
        b = BUILTINS[name]
        assert b.kind == "function" and b.min_args == n, name
    assert {n for n, b in BUILTINS.items() if b.init_only} == {"random", "gauss"}
    assert BUILTINS["time"].kind == "name" and BUILTINS["step"].kind == "name"
    # the record is open for the units pass
    assert hasattr(BUILTINS["sqrt"], "units") and isinstance(BUILTINS["sqrt"].extra, dict)


def test_user_unit_values_are_typed():
    src = program("unit cell = 0.5 [m]\n")
    ctx = run(src)
    (u,) = [d for d in ctx.program.decls if isinstance(d, ir.UnitDef)]
    assert u.value.ann["type"] == T.SCALAR_T


def test_type_rules_are_documented():
    from ppme_analysis.diagnostics import RULES

    family = sorted(c for c in RULES if c[0] == "T")
    assert family == [f"T{i:03d}" for i in range(1, 11)]
    for code in family:
        assert "Bad" in RULES[code].doc and "Fixed" in RULES[code].doc, code


def test_params_declared_after_their_use_are_typed():
    src = """\
domain box = [0, L] x [0, L] periodic
particles s on grid(2, 2) in box:
    v: vector = g
param L = 2
param g = vec(0, -1)
"""
    ctx = run(src)
    assert ctx.diagnostics == []
    dom = ctx.program.decls[0]
    assert dom.axes[0].hi.ann["type"] == T.SCALAR_T
    assert ctx.facts["resolve"].properties["s"]["v"].type == T.vector(2)


# --------------------------------------------------------------------------- a second method


from hypothesis import given, settings, strategies as st  # noqa: E402

_LEAVES = {"s": "S", "v": "V", "2": "I", "i": "I"}


def _reference(tree):
    """An independent typer for the generated expressions: (kind or None, codes)."""
    if isinstance(tree, str):
        return _LEAVES[tree], []
    op, *args = tree
    results = [_reference(a) for a in args]
    codes = [c for _, cs in results for c in cs]
    kinds = [k for k, _ in results]
    if None in kinds:
        return None, codes
    num = lambda k: k in "SI"  # noqa: E731
    if op == "neg":
        return kinds[0], codes
    if op == "norm":
        return ("S", codes) if kinds[0] == "V" else (None, codes + ["T004"])
    if op == "sqrt":
        return ("S", codes) if num(kinds[0]) else (None, codes + ["T004"])
    a, b = kinds
    if op in "+-":
        if num(a) and num(b):
            return ("I" if a == b == "I" else "S"), codes
        if a == b == "V":
            return "V", codes
        return None, codes + ["T001"]
    if op == "*":
        if a == b == "V":
            return None, codes + ["T003"]
        if "V" in (a, b):
            return "V", codes
        return ("I" if a == b == "I" else "S"), codes
    if op == "/":
        if b == "V":
            return None, codes + ["T003"]
        return ("V" if a == "V" else "S"), codes
    # · and × of 2-D vectors are scalars
    return ("S", codes) if a == b == "V" else (None, codes + ["T003"])


def _source(tree) -> str:
    if isinstance(tree, str):
        return tree
    op, *args = tree
    if op == "neg":
        return f"(-{_source(args[0])})"
    if op in ("norm", "sqrt"):
        return f"{op}({_source(args[0])})"
    return f"({_source(args[0])} {op} {_source(args[1])})"


_trees = st.recursive(
    st.sampled_from(sorted(_LEAVES)),
    lambda sub: st.one_of(
        st.tuples(st.sampled_from(["+", "-", "*", "/", "·", "×"]), sub, sub),
        st.tuples(st.sampled_from(["neg", "norm", "sqrt"]), sub),
    ),
    max_leaves=10,
)
_KIND_OF = {"S": T.SCALAR_T, "I": T.INTEGER_T, "V": T.vector(2)}


@settings(max_examples=150, deadline=None)
@given(_trees)
def test_expression_types_agree_with_a_reference_typer(tree):
    src = in_loop(f"""
        let s = p.U
        let v = p.v
        let i = p.n
        let r = {_source(tree)}
    """)
    ctx = run(src)
    kind, want = _reference(tree)
    assert sorted(d.code for d in ctx.diagnostics) == sorted(want)
    r = next(n for n in ctx.program.walk() if isinstance(n, ir.Let) and n.name == "r")
    assert r.ann["symbol"].type == (_KIND_OF[kind] if kind else None)


def test_neighbour_property_types_must_agree_across_sets():
    src = """\
domain box = [0, 1] x [0, 1] periodic
particles c on grid(2, 2) in box:
    h: scalar = 1
particles w on grid(2, 2) in box:
    h: vector = 0
neighbours nb of c, w cutoff 0.5
init:
    foreach p in c:
        foreach q in neighbours(p, nb):
            p.h += q.h
"""
    ds = run(src).diagnostics
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [("T006", *past(src, "q.h", 2))]
    assert "'c'" in ds[0].message and "'w'" in ds[0].message


@pytest.mark.parametrize("module", ["resolve", "types"])
@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_iterative_walk_gives_what_the_recursive_one_gives(module, name, monkeypatch):
    """Expressions deeper than the parser makes are walked by ``expr_iterative``; forced
    onto every expression it must give the same symbols, types and diagnostics."""
    import importlib

    src = (EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8")

    def walked():
        ctx = run(src)
        anns = [(type(n).__name__, n.span, repr(n.ann.get("symbol")), repr(n.ann.get("type")))
                for n in ctx.program.walk()]
        return anns, [(d.code, d.span, d.message) for d in ctx.diagnostics]

    recursive = walked()
    monkeypatch.setattr(importlib.import_module(f"ppme_analysis.passes.{module}"), "_MAX_RECURSION", -1)
    assert walked() == recursive
