"""The shortcuts of resolve and types give what the general paths give.

resolve keeps, per block, what names were found to mean (``_Look``) and reads a let's
name position off its line; types takes plain numbers by identity and sqrt(x)-like calls
without the general checks. Each is compared here with the slow path it replaces, on
programs written to hit the cases where a kept answer would go stale (a let shadowing a
param, a builtin or a loop variable later in the block, nested blocks, duplicates).
"""

from __future__ import annotations

import glob
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppme_analysis import ir, pipeline
from ppme_analysis import symbols as S
from ppme_analysis import types as T
from ppme_analysis.passes import resolve as R
from ppme_analysis.passes.resolve import SourceIndex

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

HEAD = """param k: [1/s] = 1
param dt: [s] = 1
domain box = [0, 2.5] x [0, 2.5] [m] periodic
particles c on grid(8, 8) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
timeloop step dt for 10:
"""

# each a block where a name's meaning changes part-way, or is read before its let
SHADOWING = [
    "    foreach p in c:\n        let a = k dt\n        let k = 2\n        let b = k + a\n        p.U = b\n",
    "    foreach p in c:\n        let a = sqrt(p.U)\n        let sqrt = 2\n        let b = sqrt(a)\n        p.U = b\n",
    "    foreach p in c:\n        let a = p.U\n        let p = 3\n        let b = p.V + a\n        p.U = b\n",
    "    foreach p in c:\n        let a = p.U\n        if a > 0:\n            let b = p.V\n            let p = 1\n            let d = p.U + b\n            p.U = d\n        p.V = a\n",
    "    foreach p in c:\n        let a = b + 1\n        let b = 2\n        let a = b\n        p.U = a\n",
    "    foreach p in c:\n        let x = sum(p.U for p in c) + p.V\n        let y = count(q in c) + x\n        p.U = y\n",
    "    rk4 c:\n        let w = U + k\n        let U = 2\n        ∂V/∂t = U + w\n        ∂U/∂t = -U\n",
    "    foreach p in c:\n        let m = min(p.U, p.V) + abs(p.U) + max(1, 2, 3)\n        let e = exp(-m²) + random()\n        p.U = e + m\n",
]


def _digest(ctx) -> list:
    """Everything resolve and types left, symbols named by their first appearance."""
    names: dict[int, int] = {}

    def ref(sym):
        return names.setdefault(id(sym), len(names)) if sym is not None else None

    def val(v):
        if isinstance(v, S.Symbol):
            return ("symbol", ref(v), v.name, v.kind, repr(v.type), v.span, list(v.refs))
        if isinstance(v, tuple):
            return tuple(val(x) for x in v)
        return repr(v)

    out = [(d.code, d.message, d.span) for d in ctx.diagnostics]
    if ctx.program is not None:
        for node in ctx.program.walk():
            out.append((type(node).__name__, node.span, [(k, val(v)) for k, v in node.ann.items()]))
    return out


class _Forgetful(dict):
    """A dict that keeps nothing: every name goes the general way (find())."""

    def __setitem__(self, key, value):
        pass


class _UncachedLook(R._Look):
    __slots__ = ()

    def __init__(self, w):
        super().__init__(w)
        self.plain = _Forgetful()
        self.loop_vars = _Forgetful()
        self.functions = _Forgetful()


def _programs():
    texts = [HEAD + body for body in SHADOWING]
    for path in sorted(glob.glob(os.path.join(ROOT, "examples", "**", "*.ppme"), recursive=True)):
        with open(path, encoding="utf-8", errors="replace") as fh:
            texts.append(fh.read())
    return texts


@pytest.mark.parametrize("text", _programs())
def test_kept_answers_are_what_find_gives(text, monkeypatch):
    fast = _digest(pipeline.check(text, "a.ppme", stop_after="types"))
    monkeypatch.setattr(R, "_Look", _UncachedLook)
    slow = _digest(pipeline.check(text, "a.ppme", stop_after="types"))
    assert fast == slow


def test_shadowing_programs_report_what_they_should():
    # the kept answers change where the block declares the name (independent expectations)
    codes = [sorted({d.code for d in pipeline.check(HEAD + b, "a.ppme", stop_after="types").diagnostics
                     if d.severity == "error"}) for b in SHADOWING]
    assert codes[0] == []
    assert codes[1] == ["N016"]  # sqrt(a) after `let sqrt = 2`: not a function
    assert codes[2] == ["N002"]  # `let p` in the body of foreach p: a duplicate, p stays the particle
    assert codes[3] == ["T008"]  # p.U after `let p = 1` in a nested block: p is a number there
    assert codes[4] == ["N002", "N003"]  # b before its let; a declared twice
    # k: the param, then (after `let k = 2`) the local
    ctx = pipeline.check(HEAD + SHADOWING[0], "a.ppme", stop_after="resolve")
    ks = [n.ann["symbol"].kind for n in ctx.program.walk() if isinstance(n, ir.Name) and n.id == "k"]
    assert ks == [S.PARAM, S.LOCAL]


def test_new_symbol_is_the_constructed_symbol():
    node = ir.Let(name="a")
    span = ir.Span(3, 5, 3, 6)
    for args, kw in [(("a", S.LOCAL, node, None, span), {}), (("sqrt", S.BUILTIN), {"type": T.FUNCTION_T}),
                     (("q", S.PARTICLE_VAR, node, T.particle(("c",)), span, None, ("c",)), {})]:
        made = S.new_symbol(*args, **kw)
        real = S.Symbol(*args, **kw)
        assert type(made) is S.Symbol
        assert list(vars(made).items()) == list(vars(real).items())
        assert made.refs == [] and made.refs is not real.refs


def test_from_spec_gives_the_shared_plain_types():
    assert T.from_spec(ir.TypeSpec(kind="scalar"), 2) is T.SCALAR_T
    assert T.from_spec(ir.TypeSpec(kind="integer"), 2) is T.INTEGER_T
    assert T.from_spec(None, 3) is T.SCALAR_T
    single = T.from_spec(ir.TypeSpec(kind="scalar", precision="single"), 2)
    assert single == T.Type("scalar", precision="single") and single is not T.SCALAR_T
    assert T.from_spec(ir.TypeSpec(kind="vector"), 3) == T.Type("vector", 3)


@settings(max_examples=300, deadline=None)
@given(
    indent=st.sampled_from(["        ", "\t\t", "    \t    "]),
    blanks=st.sampled_from([" ", "  ", "\t", " \t"]),
    name=st.sampled_from(["a", "a1", "γn", "_t", "δ", "letx"]),
    typed=st.sampled_from(["", ": scalar", ":vector", " : [m]"]),
    eq=st.sampled_from([" = ", "=", " =", "= "]),
)
def test_let_name_span_is_what_the_search_finds(indent, blanks, name, typed, eq):
    # the let's name position read off its line is the general search's answer
    text = HEAD + "    foreach p in c:\n" + f"{indent}let{blanks}{name}{typed}{eq}p.U + 1\n" + f"{indent}p.U = {name}\n"
    ctx = pipeline.check(text, "a.ppme", stop_after="resolve")
    lets = [n for n in ctx.program.walk() if isinstance(n, ir.Let)] if ctx.program is not None else []
    index = SourceIndex(text)
    for let in lets:
        sym = let.ann.get("symbol")
        assert sym is not None
        assert sym.span == index.search(let.span, let.name, after=("let",))
