"""Hypothesis strategies for valid ppme IR (``ppme_analysis.ir``), every node kind.

``programs()`` gives whole programs, ``exprs()`` expressions, ``stmts()`` statements,
``decls()`` declarations. The trees are syntactically valid (each prints with
``ppme_analysis.syntax.printer`` and parses back to itself), not necessarily meaningful
(names need not resolve, units need not agree): for parser, printer and robustness tests.
For meaningful scenes, start from ``examples/*.ppme``.
"""

from __future__ import annotations

import math
from fractions import Fraction

from hypothesis import strategies as st

from ppme_analysis import ir

# Names, including Greek ones and words that are keywords elsewhere (contextual keywords
# must still work as names where a name is expected). Words that are keywords where an
# expression or a statement may start (not, let, if, ...) are not names there.
NAME_POOL = (
    "a", "b", "c", "U", "V", "rate", "dt", "γn", "δ", "ω", "μ", "meff", "x1", "p_2", "_t",
    "box", "x", "y", "step", "grid", "on", "of", "scalar", "sc", "F", "k", "Δt", "été",
)
SET_POOL = ("c", "grains", "walls", "atoms", "box", "in", "x")
FUNC_POOL = ("sqrt", "exp", "norm", "vec", "sin", "min", "max", "random", "removed", "drag", "f2", "λ")
UNIT_POOL = ("m", "s", "kg", "N", "J", "K", "deg", "mm", "ns", "kelvin", "x")

names = st.sampled_from(NAME_POOL)
set_names = st.sampled_from(SET_POOL)
axes_names = st.sampled_from(ir.AXES)

_str_chars = st.characters(blacklist_categories=("Cs", "Cc")) | st.sampled_from('"\\\n\t\r')
strings = st.text(_str_chars, max_size=12)


def _nonneg_float(x: float) -> bool:
    return math.isfinite(x) and math.copysign(1.0, x) > 0


numbers = st.one_of(
    st.integers(min_value=0, max_value=10**6),
    st.integers(min_value=0, max_value=10**40),
    st.floats(min_value=0.0, max_value=1e300, allow_nan=False, allow_infinity=False).filter(_nonneg_float),
    st.sampled_from([0.5, 1e-4, 2.5, 1e-300, 5e-324, 1e16, 0.1]),
)

exponents = st.one_of(
    st.integers(min_value=-4, max_value=4).map(Fraction),
    st.builds(Fraction, st.integers(-5, 5), st.integers(2, 4)),
)

units = st.builds(
    ir.Unit,
    st.lists(st.tuples(st.sampled_from(UNIT_POOL), exponents), max_size=4).map(tuple),
    st.one_of(st.just(1.0), st.just(1), numbers),
)

typespecs = st.builds(
    ir.TypeSpec,
    st.one_of(st.none(), st.sampled_from(ir.KINDS)),
    st.one_of(st.none(), st.sampled_from(("single", "double"))),
    st.one_of(st.none(), units),
).filter(lambda t: t.kind or t.precision or t.unit)

num_nodes = st.builds(ir.Num, numbers, st.one_of(st.none(), st.none(), units))
name_nodes = st.builds(ir.Name, names)

BIN_OPS = ir.ARITH_OPS + ir.COMPARE_OPS + ir.BOOL_OPS + ir.VECTOR_OPS


def _extend(children):
    args = st.lists(children, max_size=3).map(tuple)
    return st.one_of(
        st.builds(ir.BinOp, st.sampled_from(BIN_OPS), children, children),
        st.builds(ir.Unary, st.sampled_from(("-", "+", "not")), children),
        st.builds(ir.Attr, children, st.sampled_from(NAME_POOL + ir.AXES)),
        st.builds(ir.Call, st.sampled_from(FUNC_POOL), args),
        st.builds(ir.Diff, st.sampled_from(("lap", "grad", "div")), children),
        st.builds(ir.Diff, st.just("partial"), children, axes_names),
        st.builds(ir.Reduction, st.sampled_from(("sum", "mean", "min", "max")), children, names, set_names),
        st.builds(ir.Reduction, st.just("count"), st.none(), names, set_names),
        st.builds(ir.IfExp, children, children, children),
        # x² and x⁻¹ (superscripts in unicode printing)
        st.builds(
            ir.BinOp,
            st.just("^"),
            children,
            st.one_of(
                st.builds(ir.Num, st.integers(0, 12)),
                st.builds(ir.Unary, st.just("-"), st.builds(ir.Num, st.integers(1, 12))),
            ),
        ),
    )


def exprs(max_leaves: int = 12):
    return st.recursive(st.one_of(num_nodes, name_nodes), _extend, max_leaves=max_leaves)


small_exprs = exprs(6)

targets = st.one_of(name_nodes, st.builds(ir.Attr, st.builds(ir.Name, names), st.sampled_from(NAME_POOL)))


def _simple_stmts():
    return st.one_of(
        st.builds(ir.Let, names, st.one_of(st.none(), typespecs), small_exprs),
        st.builds(ir.Assign, targets, st.sampled_from(("=", "+=", "-=", "*=", "/=")), small_exprs),
        st.builds(ir.Equation, names, small_exprs),
        st.builds(ir.Print, set_names, st.lists(names, max_size=3).map(tuple), strings),
        st.builds(
            ir.Output,
            strings,
            st.lists(st.builds(ir.Column, names, small_exprs), min_size=1, max_size=3).map(tuple),
        ),
    )


def _compound(children):
    body = st.lists(children, min_size=1, max_size=3).map(tuple)
    return st.one_of(
        st.builds(ir.If, small_exprs, body, st.one_of(st.just(()), body)),
        st.builds(ir.Foreach, names, set_names, st.none(), st.none(), body),
        st.builds(ir.Foreach, names, st.none(), names, st.one_of(st.none(), names), body),
        st.builds(ir.Integrate, st.sampled_from(ir.INTEGRATORS), set_names, body),
        st.builds(ir.Every, small_exprs, body),
    )


_STMTS = st.recursive(_simple_stmts(), _compound, max_leaves=8)


def stmts():
    return _STMTS


bodies = st.lists(_STMTS, min_size=1, max_size=4).map(tuple)

intervals = st.builds(ir.Interval, small_exprs, small_exprs)


@st.composite
def domains(draw):
    n = draw(st.integers(1, 3))
    axes = tuple(draw(intervals) for _ in range(n))
    form = draw(st.sampled_from(("none", "all", "block")))
    if form == "none":
        bcs = (None,) * n
    elif form == "all":
        bcs = (draw(st.sampled_from(ir.BOUNDARIES)),) * n
    else:
        bcs = tuple(draw(st.one_of(st.none(), st.sampled_from(ir.BOUNDARIES))) for _ in range(n))
        if all(b is None for b in bcs):
            bcs = ("wall",) + bcs[1:]
    return ir.Domain(draw(names), axes, draw(st.one_of(st.none(), units)), bcs)


layouts = st.one_of(
    st.builds(ir.Layout, st.just("grid"), st.lists(small_exprs, min_size=1, max_size=3).map(tuple)),
    st.builds(
        lambda lat, a: ir.Layout("lattice", (a,), lattice=lat),
        st.sampled_from(ir.LATTICES),
        small_exprs,
    ),
    st.builds(
        lambda axes, unit, h: ir.Layout("box", (h,), region=ir.Region(tuple(axes), unit)),
        st.lists(intervals, min_size=1, max_size=3),
        st.one_of(st.none(), units),
        small_exprs,
    ),
)

properties = st.builds(
    ir.Property, names, typespecs, st.one_of(st.none(), small_exprs), st.one_of(st.none(), strings)
)

opt_strings = st.one_of(st.none(), strings)


def decls():
    return _DECLS


_DECLS = st.one_of(
        st.builds(ir.UnitDef, names, st.builds(ir.Num, numbers, st.one_of(st.none(), units))),
        st.builds(ir.Param, names, st.one_of(st.none(), typespecs), st.one_of(st.none(), small_exprs), opt_strings),
        domains(),
        st.builds(
            ir.ParticleSet,
            names,
            st.lists(layouts, min_size=1, max_size=2).map(tuple),
            set_names,
            st.booleans(),
            st.lists(properties, max_size=3).map(tuple),
            opt_strings,
        ),
        st.builds(
            ir.Neighbours, names, st.lists(set_names, min_size=1, max_size=3).map(tuple), small_exprs,
            st.one_of(st.none(), small_exprs),
        ),
        st.builds(ir.Contact, names, typespecs, st.one_of(st.none(), small_exprs), names, doc=opt_strings),
        st.builds(
            ir.Extern,
            st.sampled_from(FUNC_POOL),
            st.lists(st.builds(ir.ExternParam, names, typespecs), max_size=3).map(tuple),
            typespecs,
            strings,
        ),
        st.builds(ir.Init, bodies),
        st.builds(lambda dt, n, body: ir.Timeloop(dt, steps=n, body=body), small_exprs, small_exprs, bodies),
        st.builds(lambda dt, t, body: ir.Timeloop(dt, until=t, body=body), small_exprs, small_exprs, bodies),
)


@st.composite
def programs(draw, max_decls: int = 6):
    out = []
    if draw(st.booleans()):
        out.append(ir.ModuleDecl(draw(names), draw(opt_strings)))
    out.extend(draw(st.lists(_DECLS, max_size=max_decls)))
    return ir.Program(tuple(out))
