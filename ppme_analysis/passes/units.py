"""Pass ``units``: physical dimensions (the U family of diagnostics).

Every expression gets ``ann["dim"]`` (a ``ppme_analysis.dims.Dim``, SI, scale 1; absent
where it cannot be known: an undefined name, an undetermined param, and on names that are
not quantities: loop variables, set names). Every number literal with a unit gets
``ann["si_factor"]``: its value times the factor is its SI value (``30 [deg]`` → π/180).
Every resolved ``ir.Unit`` gets ``ann["si_factor"]`` and ``ann["dim"]`` too; a bare literal
that is a whole initial value (``param R: [mm] = 60``) is in the declared unit, whose
``TypeSpec.unit.ann["si_factor"]`` (and ``facts["units"]["si_factors"]``) gives the scale
(the literal itself has no si_factor, so no consumer scales it twice); domain and region
bounds likewise use ``Domain.unit``/``Region.unit``. ``ctx.facts["units"]`` holds
the SI dims of every param, property, contact and local (see ``_facts``).

``ctx.facts["units"]`` is a dict: ``params`` {name: Dim}, ``properties`` {set: {prop: Dim}}
(with ``pos`` and ``id``), ``contacts`` {name: Dim}, ``locals`` {(name, line, col): Dim},
``domains`` {name: length Dim}, ``time`` (the scene's time dimension, ``[s]`` or ``[1]``),
``outputs`` {file: {column: Dim}}, ``externs`` {name: ([arg Dims], result Dim)},
``user_units`` {name: Dim with its SI scale}, and ``si_factors`` {"params": {name: f},
"properties": {set: {prop: f}}, "contacts": {name: f}}: the SI factor of each declared
unit (1 for SI units). A Dim is None where the unit could not be determined.
Builtins get their unit rule in ``builtins.BUILTINS[name].units`` (see ``UNIT_RULES``).

How it works. Seeds are the declared units (params, properties, contacts, extern
signatures, domains, literals with units) and the built-in quantities: ``pos`` is a length
in its domain's unit (dimensionless when the domain has none and its bounds say nothing),
``time`` and a timeloop's step are times (``[s]``, or ``[1]`` in a scene whose units are all
dimensionless, like a Lennard-Jones scene in reduced units), ``∂U/∂t`` is U over time,
``∇²`` divides by a length squared, ``∇`` and ``∂/∂x`` by a length. Bare literals are
dimensionless, except that ``0`` fits any unit and that a bare literal that is the whole
initial value of a declaration is in the declared unit (``param kn: [N/m] = 7.849``).

Every unannotated param, property and contact is an unknown; a local is the unit of its
value. An expression's unit is then a product of a known dimension and powers of unknowns,
and every place where two units must agree is an equation between exponent vectors. The
equations are solved by propagation to a fixpoint (an equation with one unknown left
determines it; ``sqrt`` halves exponents, ``x^(1/3)`` thirds them, exactly, in Fractions),
then by Gaussian elimination for what is left (several unknowns per equation); then every
check is evaluated with the solution, so a mismatch always shows two known
units. Inference and checks run on interned exponent vectors; pint is only asked for unit
names, through a cache (``ppme_analysis.unitdb``), so a warm lint never imports it.
"""

from __future__ import annotations

import gc
import re
from collections import Counter
from fractions import Fraction

from .. import builtins as B
from .. import ir
from ..diagnostics import ERROR, INFO, WARNING, Fix, Rule, TextEdit
from ..dims import DIMENSIONLESS, TIME, Dim
from ..unitdb import UnitScope, default_db
from . import Context, Pass

# --------------------------------------------------------------------------- rules


class UnitMismatch(Rule):
    code = "U001"
    name = "unit-mismatch"
    severity = ERROR
    template = "{a} is {da} but {b} is {db}{hint}"
    doc = """Operands that must have the same unit do not.

Both sides of `+`, `-`, of a comparison, the arguments of `min`, `max`, `hypot`, `atan2`
and `vec`, and the two branches of an if-expression must have the same dimension. The
message shows both sides and, when one is the other times a param (or `dt`), suggests it.

Bad:
```
param kn: [N/m] = 7.849
param γn: [kg/s] = 3.401
...
let Fn = hertz (kn δ n - γn meff vn)
```
`γn meff vn is [kg^2 m/s^2] but kn δ n is [kg m/s^2]; divide by m or meff?`

Fixed: `param γn: [1/s] = 3.401` (a rate: the force is `γn meff vn`).
"""


class AssignmentUnitMismatch(Rule):
    code = "U002"
    name = "assignment-unit-mismatch"
    severity = ERROR
    template = "{a} is {da} but {b} is {db}{hint}"
    doc = """A value does not have the unit of what it is stored in.

Checked for `=`, `+=`, `-=`, `let x: [unit] = ...`, and the initial values of params,
properties and contact variables. (A bare number that is a whole initial value is in the
declared unit: `param R: [m] = 0.06` is fine.)

Bad:
```
param vmax: [m/s] = 2
param dt: [s] = 1e-3
...
        ut += vt
```
`vt is [m/s] but ut is [m]; multiply by dt?`

Fixed: `ut += vt dt`.
"""


class EquationUnitMismatch(Rule):
    code = "U003"
    name = "equation-unit-mismatch"
    severity = ERROR
    template = "{a} is {da} but {b} is {db}{hint}"
    doc = """A term of the right side of `∂U/∂t = ...` does not have U's unit over time.

Bad (Gray-Scott without the reaction rate):
```
param rate: [1/s] = 1
...
        ∂U/∂t = Du ∇²U - U V² + F (1 - U)
```
`U V² is [1] but ∂U/∂t is [1/s]; multiply by rate?`

Fixed: `∂U/∂t = Du ∇²U - rate U V² + F (1 - U)`.
"""


class DimensionalArgument(Rule):
    code = "U004"
    name = "dimensional-argument"
    severity = ERROR
    template = "{func} needs a dimensionless argument, but {a} is {da}"
    doc = """exp, log, sin, cos and the other transcendental functions take dimensionless
arguments. Angles are dimensionless (`30 [deg]` is π/6).

Bad: `let damping = exp(-t)` with `t` in `[s]`.

Fixed: `let damping = exp(-t / tau)` with `param tau: [s]`.
"""


class DimensionalExponent(Rule):
    code = "U005"
    name = "dimensional-exponent"
    severity = ERROR
    template = "the exponent {a} must be dimensionless, but is {da}"
    doc = """An exponent must be a dimensionless number.

Bad: `let y = x^(2 [m])`.

Fixed: `let y = x^2`.
"""


class VariableExponent(Rule):
    code = "U006"
    name = "variable-exponent"
    severity = ERROR
    template = "{b} is {db}, so its exponent must be a constant number, not {a}"
    doc = """A quantity with a unit can only be raised to a constant power: the unit of
`x^n` depends on the value of n.

Bad: `let e = r^k` with `r` in `[m]` and `k` a local.

Fixed: make the base dimensionless, `(r / r0)^k`, or use a constant exponent.
"""


class ExternArgumentUnit(Rule):
    code = "U007"
    name = "extern-argument-unit"
    severity = ERROR
    template = "{a} is {da} but {func} declares {param} as {db}{hint}"
    doc = """An argument of an extern function does not have the declared unit.

Bad:
```
extern drag(v: vector [m/s]) -> vector [N] from "mylib.forces"
...
        p.F += drag(p.pos)
```
`p.pos is [m] but drag declares v as [m/s]`

Fixed: `p.F += drag(p.v)`.
"""


class OutputWithoutUnit(Rule):
    code = "U008"
    name = "output-without-unit"
    severity = WARNING
    template = "cannot determine the unit of output column {column}"
    doc = """Every output column gets a unit (written next to the CSV header); any unit
is fine, but it must be known.

Bad: `zero = 0` (a bare 0 fits any unit).

Fixed: `zero = 0 [J]`.
"""


class NotALength(Rule):
    code = "U009"
    name = "not-a-length"
    severity = ERROR
    template = "{what} must be a length {db}, but {a} is {da}"
    doc = """Neighbour cut-offs and skins, lattice constants, box spacings and domain bounds are
lengths in the domain's unit.

Bad: `neighbours nb of grains cutoff 2 m` with `param m: [kg]`.

Fixed: `neighbours nb of grains cutoff 2 R`.
"""


class NotATime(Rule):
    code = "U010"
    name = "not-a-time"
    severity = ERROR
    template = "{what} must be a time {db}, but {a} is {da}"
    doc = """A timeloop's step and its `until` are times (`[s]`; `[1]` in a scene whose units
are all dimensionless, i.e. in reduced units).

Bad: `timeloop step 1e-4 for 100:` in a scene with units.

Fixed: `timeloop step 1e-4 [s] for 100:` or `param dt: [s] = 1e-4`.
"""


class NotDimensionless(Rule):
    code = "U011"
    name = "not-dimensionless"
    severity = ERROR
    template = "{what} must be dimensionless, but {a} is {da}"
    doc = """Step counts (`every N steps`, `for N`), grid point counts and the factor of `*=`
and `/=` must be dimensionless numbers.

Bad: `every dt steps:`.

Fixed: `every 100 steps:`.
"""


class UnknownUnit(Rule):
    code = "U012"
    name = "unknown-unit"
    severity = ERROR
    template = "{reason}"
    doc = """A unit name that neither pint nor the program's `unit` definitions know, an
offset unit (degC, degF: not a multiple of an SI unit), or a `unit` definition that
depends on itself.

Bad: `param L: [meters_] = 2`.

Fixed: `param L: [m] = 2`.
"""


class UnitUndetermined(Rule):
    code = "U013"
    name = "unit-undetermined"
    severity = WARNING
    template = "cannot determine the unit of {kind} {id}; annotate it"
    doc = """An unannotated param, property or contact variable whose unit nothing in the
program determines.

Bad (the param is only written to an output, which accepts any unit):
```
param amplitude = 0.01
...
        output "noise":
            level = amplitude
```
`cannot determine the unit of param amplitude; annotate it`

Fixed: `param amplitude: [1] = 0.01`.

Unannotated integer quantities are dimensionless unless the program says otherwise, and
params nothing uses are left to the liveness pass (L002).
"""


class UnitInferred(Rule):
    code = "U014"
    name = "unit-inferred"
    severity = INFO
    template = "{kind} {id} is {dim} (inferred); annotate it"
    doc = """The unit of an unannotated param, property or contact variable, as the program
determines it. The fix inserts the annotation.

Bad:
```
param kn: [N/m] = 7.849
param γn = 3.401
...
let Fn = hertz (kn δ n - γn meff vn)
```
`param γn is [1/s] (inferred); annotate it`

Fixed: `param γn: [1/s] = 3.401`.
"""


# --------------------------------------------------------------------------- unit rules of builtins

# How each builtin function acts on dimensions. The units pass owns this column of the
# builtins table (``builtins.BUILTINS[name].units``).
DIMENSIONLESS_FUNCS = (
    "exp expm1 log log1p log2 log10 sin cos tan asin acos atan sinh cosh tanh"
).split()
UNIT_RULES: dict[str, str] = {f: "dimensionless" for f in DIMENSIONLESS_FUNCS}
UNIT_RULES.update(
    {
        "sqrt": "root2",  # halves every exponent
        "cbrt": "root3",
        "pow": "pow",  # like x^n
        "hypot": "same",
        "min": "same",
        "max": "same",
        "vec": "same",
        "abs": "same",
        "fabs": "same",
        "floor": "same",
        "ceil": "same",
        "norm": "same",
        "atan2": "same->1",  # both arguments alike, the angle dimensionless
        "fma": "fma",  # x·y + z
        "dot": "product",
        "cross": "product",
        "normalize": "->1",  # the unit vector: any argument, dimensionless
        "random": "->1",
        "gauss": "->1",
        "removed": "count",  # its argument is a set
    }
)
for _name, _rule in UNIT_RULES.items():
    if _name in B.BUILTINS:
        B.BUILTINS[_name].units = _rule
for _name, _rule in (("time", "time"), ("step", "->1"), ("pi", "->1")):
    if _name in B.BUILTINS:
        B.BUILTINS[_name].units = _rule


# --------------------------------------------------------------------------- terms

# The unit of an expression while constraints are collected: a Dim (known), ANY (the
# literal 0: fits any unit), ERR (unknown after an earlier error: never checked), or a
# Sym: a known Dim times a product of unknowns raised to Fraction powers.


class _Marker:
    __slots__ = ("name",)

    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return self.name


ANY = _Marker("ANY")
ERR = _Marker("ERR")
_ONE = Fraction(1)
_TWO, _HALF, _THIRD = Fraction(2), Fraction(1, 2), Fraction(1, 3)
_LITERAL_FRACTIONS: dict = {}  # (type, value) of a number literal -> its exact Fraction
_MISSING = object()


class Sym:
    __slots__ = ("dim", "vars")

    def __init__(self, dim: Dim, vars: tuple[tuple[int, Fraction], ...]):
        self.dim = dim
        self.vars = vars  # sorted (var id, exponent), no zero exponents

    def __repr__(self):
        return f"Sym({self.dim}, {self.vars})"


def _make(dim: Dim, coefs: dict) -> object:
    items = tuple(sorted((v, c) for v, c in coefs.items() if c))
    return Sym(dim, items) if items else dim


def t_mul(a, b, sign: int = 1):
    """a · b (sign 1) or a / b (sign -1)."""
    ca, cb = a.__class__, b.__class__
    if ca is Dim and cb is Dim:
        return a * b if sign == 1 else a / b
    if a is ERR or b is ERR:
        return ERR
    if a is ANY or b is ANY:
        return ANY
    da = a if ca is Dim else a.dim
    db = b if cb is Dim else b.dim
    coefs: dict = {}
    if ca is Sym:
        for v, c in a.vars:
            coefs[v] = c
    if cb is Sym:
        for v, c in b.vars:
            coefs[v] = coefs.get(v, 0) + sign * c
    return _make(da * db if sign == 1 else da / db, coefs)


def t_pow(a, n: Fraction):
    if a.__class__ is Dim:
        return a**n
    if a is ERR or a is ANY:
        return a
    return _make(a.dim**n, {v: c * n for v, c in a.vars})


class Var:
    """An unknown unit: an unannotated param, property, contact, a domain's length, or a
    local initialised with 0."""

    __slots__ = ("kind", "name", "node", "default", "report", "solution", "used")

    def __init__(self, kind, name, node, default=None, report=True):
        self.kind = kind
        self.name = name
        self.node = node
        self.default = default  # given silently when nothing determines it
        self.report = report  # info when inferred, warning when undetermined
        self.solution: Dim | None = None
        self.used = False


class Check:
    """One place where two units must agree, evaluated after solving."""

    __slots__ = ("code", "node", "a", "b", "b_label", "b_node", "args", "hint")

    def __init__(self, code, node, a, b, b_label=None, b_node=None, args=None, hint=True):
        self.code = code
        self.node = node  # the offending expression (span, and the text of side a)
        self.a = a
        self.b = b
        self.b_label = b_label  # text of side b, or None to print b_node
        self.b_node = b_node
        self.args = args or {}
        self.hint = hint


class _Expect:
    """What a statement-level expression must be: its leaves are checked one by one."""

    __slots__ = ("term", "label", "code", "args", "label_node")

    def __init__(self, term, label, code, args=None, label_node=None):
        self.term = term
        self.label = label  # the text of the target, or None to print label_node
        self.code = code
        self.args = args or {}
        # (a node's text is only needed when a check fails: most assignments pass)
        self.label_node = label_node


# --------------------------------------------------------------------------- source text


def _printer():
    global _PRINT
    if _PRINT is None:
        try:
            from ..syntax.printer import expr_to_source  # type: ignore

            def _print(e):
                try:
                    return expr_to_source(e, unicode=True)
                except Exception:  # a printer bug must not stop the analysis
                    return _fallback_source(e)

            _PRINT = _print
        except ImportError:
            _PRINT = _fallback_source
    return _PRINT


_PRINT = None

_PREC = {"or": 2, "and": 3, "<": 5, "<=": 5, ">": 5, ">=": 5, "==": 5, "!=": 5,
         "+": 6, "-": 6, "*": 7, "/": 7, "·": 7, "×": 7, "^": 9}
_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def _num_text(v) -> str:
    return repr(v)


def _unit_text(u: ir.Unit) -> str:
    parts = []
    if u.scale != 1:
        parts.append(_num_text(u.scale))
    for name, e in u.terms:
        if e == 1:
            parts.append(name)
        elif Fraction(e).denominator == 1:
            parts.append(f"{name}^{Fraction(e).numerator}")
        else:
            parts.append(f"{name}^({Fraction(e)})")
    return "[" + (" ".join(parts) or "1") + "]"


def _fallback_source(e) -> str:
    """A short Unicode rendering of an expression, for messages (until the real printer)."""

    def go(e, outer: int) -> str:
        if isinstance(e, ir.Num):
            s = _num_text(e.value)
            return s + " " + _unit_text(e.unit) if e.unit is not None else s
        if isinstance(e, ir.Name):
            return e.id
        if isinstance(e, ir.Attr):
            return f"{go(e.value, 10)}.{e.attr}"
        if isinstance(e, ir.Unary):
            s = ("not " if e.op == "not" else e.op) + go(e.operand, 8)
            return f"({s})" if outer > 8 else s
        if isinstance(e, ir.BinOp):
            p = _PREC.get(e.op, 7)
            if e.op == "^" and isinstance(e.right, ir.Num) and e.right.unit is None and isinstance(e.right.value, int):
                return go(e.left, 10) + str(e.right.value).translate(_SUPERSCRIPT)
            left = go(e.left, p)
            right = go(e.right, p + 1 if e.op != "^" else p)
            if e.op == "*":
                s = f"{left} {right}"
            elif e.op == "^":
                s = f"{left}^{right}"
            else:
                s = f"{left} {e.op} {right}"
            return f"({s})" if p < outer else s
        if isinstance(e, ir.Call):
            return f"{e.func}({', '.join(go(a, 0) for a in e.args)})"
        if isinstance(e, ir.Diff):
            x = go(e.operand, 10)
            return {"lap": f"∇²{x}", "grad": f"∇{x}", "div": f"∇·{x}"}.get(e.op, f"∂{x}/∂{e.axis}")
        if isinstance(e, ir.Reduction):
            if e.op == "count":
                return f"count({e.var} in {e.set})"
            return f"{e.op}({go(e.expr, 0)} for {e.var} in {e.set})"
        if isinstance(e, ir.IfExp):
            s = f"{go(e.then, 2)} if {go(e.cond, 2)} else {go(e.orelse, 1)}"
            return f"({s})" if outer > 1 else s
        return "…"

    try:
        s = go(e, 0)
    except RecursionError:
        return "…"
    return s if len(s) <= 80 else s[:77] + "…"


# --------------------------------------------------------------------------- the pass


def _bare_literal(e) -> bool:
    """A number without a unit, possibly negated, or a vec() of such: the whole initial
    value of a declaration is then read in the declared unit."""
    while isinstance(e, ir.Unary) and e.op in ("-", "+"):
        e = e.operand
    if isinstance(e, ir.Num):
        return e.unit is None
    if isinstance(e, ir.Call) and e.func == "vec" and e.args:
        return all(_bare_literal(a) for a in e.args)
    return False


def _same_dim(nodes, tget) -> bool:
    first = None
    for n in nodes:
        t = tget(n)
        if t.__class__ is not Dim or (first is not None and t is not first):
            return False
        first = t
    return True


def _is_sum(e) -> bool:
    return isinstance(e, ir.BinOp) and (e.op == "+" or e.op == "-")


def _sum_leaves(e) -> list:
    """The terms of a chain of + and - (through unary signs), in source order."""
    leaves = []
    stack = [e]
    BinOp, Unary = ir.BinOp, ir.Unary
    while stack:
        n = stack.pop()
        if isinstance(n, BinOp) and (n.op == "+" or n.op == "-"):
            stack.append(n.right)
            stack.append(n.left)
        elif isinstance(n, Unary) and n.op in ("-", "+") and _is_sum(n.operand):
            stack.append(n.operand)
        else:
            leaves.append(n)
    return leaves


def _product_factors(e) -> list:
    out = []
    stack = [e]
    while stack:
        n = stack.pop()
        if isinstance(n, ir.BinOp) and n.op == "*":
            stack.append(n.right)
            stack.append(n.left)
        elif isinstance(n, ir.Unary) and n.op in ("-", "+"):
            stack.append(n.operand)
        else:
            out.append(n)
    return out


_COMPONENTS = ("x", "y", "z")
_Name, _Num, _BinOp, _Unary, _IfExp, _Reduction, _Attr, _Call = (
    ir.Name, ir.Num, ir.BinOp, ir.Unary, ir.IfExp, ir.Reduction, ir.Attr, ir.Call)
_Let = ir.Let
_SUM_OPS = frozenset(("+", "-"))  # (one set look-up is cheaper than two comparisons)
_PRODUCT_OPS = frozenset(("*", "·", "×"))
_MAX_RECURSION = 200  # deeper subtrees are evaluated by _Inference._walk


class UnitsPass(Pass):
    name = "units"
    requires = ("parse",)
    provides = "ann['dim'] on every Expr, ann['si_factor'] on Num and Unit; facts['units']"

    def apply(self, ctx: Context) -> None:
        program = ctx.program
        if program is None:
            return
        inf = _Inference(ctx)
        # The pass allocates many small objects and no cycles; a full collection would
        # walk the whole IR again and again, so the collector waits until the end.
        gc_was_on = gc.isenabled()
        gc.disable()
        try:
            inf.run(program)
        except RecursionError:
            # statements nested beyond Python's stack: the parser reports the nesting
            if not inf.reporting:
                # the lets' dims are a result of _report (_let writes them early): none
                for s in inf.let_nodes:
                    s.ann.pop("dim", None)
            ctx.facts.setdefault("units", {})
        finally:
            try:
                inf.db.save()
            finally:
                # drop the pass's working tables (a dict per evaluated node and the like)
                # while the collector is still off: freed by reference counting, they are
                # not walked by the collection that follows the pass
                inf.__dict__.clear()
                if gc_was_on:
                    gc.enable()


class _Inference:
    def __init__(self, ctx: Context):
        self.ctx = ctx
        self.db = default_db()
        self.scope = UnitScope(self.db)
        self.resolved = "resolve" in ctx.facts
        self.vars: list[Var] = []
        self.checks: list[Check] = []
        self.terms: dict[int, object] = {}  # id(expr) -> term
        self.pending_nodes: list = []  # evaluated exprs whose term is not a plain Dim yet
        # Symbol -> term. Keyed by the symbol itself (a Symbol hashes by identity, in C), so
        # a hit compares keys by identity and reads no other object; with id() keys every
        # hit also compared the int stored in the entry, a cold object (~3 % of the pass)
        self._symcache: dict = {}
        self.params: dict[str, object] = {}
        self.param_nodes: dict[str, ir.Param] = {}
        self.props: dict[tuple[str, str], object] = {}
        self.prop_nodes: dict[tuple[str, str], ir.Property] = {}
        self.contacts: dict[str, object] = {}
        self.contact_nodes: dict[str, ir.Contact] = {}
        self.externs: dict[str, ir.Extern] = {}
        self.extern_dims: dict[str, tuple[list, object]] = {}
        self.domain_len: dict[str, object] = {}
        self.set_domain: dict[str, str] = {}
        self.nlists: dict[str, ir.Neighbours] = {}
        self.lets: dict[int, object] = {}  # id(Let) -> term of the local
        self.let_nodes: list[ir.Let] = []
        # {(name, line, col): Dim or None} of every let (facts["units"]["locals"]), and the
        # (let, key) pairs whose term is not a Dim until solved
        self.local_dims: dict = {}
        self.open_lets: list = []
        self.reporting = False  # whether _report has begun
        self.outputs: dict[str, dict[str, object]] = {}
        self.sets: dict[str, ir.ParticleSet] = {}
        self.time: Dim = TIME
        # statement context
        self.local_scopes: list[dict[str, object]] = [{}]
        self.particle_vars: list[dict[str, tuple[str, ...]]] = [{}]
        self.integrating: str | None = None
        self._factor_index = None
        self._lines: list[str] | None = None
        self._udims: dict[int, Dim | None] = {}
        self._unit_nodes: list = []  # keeps the ids of _udims alive
        self._lists: tuple = ([], [], [])  # what _eval collects while it walks (see there)
        self._mixes = 0  # how many + and - met two units or an unknown (see _ev)
        self._propcache: dict = {}  # property Symbol -> term of p.U (keyed as _symcache)

    # ------------------------------------------------------------------ entry

    def run(self, program: ir.Program) -> None:
        decls = program.decls
        self._user_units(program)
        dimensional = self._seed(program)
        self.time = TIME if dimensional else DIMENSIONLESS
        for d in decls:
            self._decl_values(d)
        self._solve()
        self._apply_defaults()
        self._report(program)

    # ------------------------------------------------------------------ units as written

    def _user_units(self, program: ir.Program) -> None:
        defs = program.of(ir.UnitDef)
        pending = [u for u in defs if u.value is not None]
        names = {u.name for u in pending}
        while pending:
            progress = False
            rest = []
            for u in pending:
                unit = u.value.unit
                deps = [n for n, _ in unit.terms] if unit is not None else []
                if any(n in names and n not in self.scope.user and n != u.name for n in deps):
                    rest.append(u)
                    continue
                if u.name in deps:
                    self._report_unknown(u, f"unit '{u.name}' is defined in terms of itself")
                    names.discard(u.name)
                    progress = True
                    continue
                d = self._unit(unit) if unit is not None else DIMENSIONLESS
                if d is not None:
                    value = float(u.value.value)
                    self.scope.user[u.name] = d.with_scale(d.scale * value)
                    u.value.ann["si_factor"] = d.scale
                    u.value.ann["dim"] = d.base
                    u.ann["dim"] = self.scope.user[u.name]
                names.discard(u.name)
                progress = True
            pending = rest
            if not progress:
                for u in pending:
                    self._report_unknown(u, f"unit '{u.name}' is defined in terms of itself")
                    names.discard(u.name)
                break

    def _report_unknown(self, node, reason: str) -> None:
        self.ctx.report(UnknownUnit(node.span, reason=reason))

    def _unit(self, unit: ir.Unit | None) -> Dim | None:
        """The Dim (with scale) of a unit as written; reports unknown names once per node."""
        if unit is None:
            return None
        key = id(unit)
        if key in self._udims:
            return self._udims[key]
        d, errors = self.scope.resolve(unit)
        for _name, reason in errors:
            self._report_unknown(unit, reason)
        self._udims[key] = d
        self._unit_nodes.append(unit)
        if d is None:
            return None
        unit.ann["si_factor"] = d.scale
        unit.ann["dim"] = d.base
        return d

    def _typespec_dim(self, ts: ir.TypeSpec | None):
        """The declared SI dim of a typespec; None when it has no unit, ERR when the unit
        cannot be resolved."""
        if ts is None or ts.unit is None:
            return None
        d = self._unit(ts.unit)
        return ERR if d is None else d

    # ------------------------------------------------------------------ seeds

    def _new_var(self, kind, name, node, default=None, report=True) -> Sym:
        v = Var(kind, name, node, default, report)
        self.vars.append(v)
        return Sym(DIMENSIONLESS, ((len(self.vars) - 1, _ONE),))

    def _seed(self, program: ir.Program) -> bool:
        """Declared units of every global; returns whether the scene has any unit that is
        not dimensionless (else it is in reduced units and time is [1])."""
        dimensional = False
        for d in program.decls:
            if isinstance(d, ir.Param):
                self.param_nodes.setdefault(d.name, d)
                t = self._typespec_dim(d.type)
                if t is None:
                    kind = d.type.kind if d.type is not None else None
                    t = self._new_var("param", d.name, d, DIMENSIONLESS if kind == ir.INTEGER else None)
                self.params.setdefault(d.name, t.base if isinstance(t, Dim) else t)
            elif isinstance(d, ir.Domain):
                u = self._unit(d.unit)
                if d.unit is not None:
                    self.domain_len[d.name] = u.base if u is not None else ERR
                else:
                    self.domain_len[d.name] = self._new_var("domain", d.name, d, DIMENSIONLESS, report=False)
            elif isinstance(d, ir.ParticleSet):
                self.sets.setdefault(d.name, d)
                self.set_domain[d.name] = d.domain
                for p in d.props:
                    key = (d.name, p.name)
                    t = self._typespec_dim(p.type)
                    if t is None:
                        kind = p.type.kind if p.type is not None else None
                        t = self._new_var("property", f"{d.name}.{p.name}", p,
                                          DIMENSIONLESS if kind == ir.INTEGER else None)
                    self.props.setdefault(key, t.base if isinstance(t, Dim) else t)
                    self.prop_nodes.setdefault(key, p)
            elif isinstance(d, ir.Neighbours):
                self.nlists.setdefault(d.name, d)
            elif isinstance(d, ir.Contact):
                t = self._typespec_dim(d.type)
                if t is None:
                    kind = d.type.kind if d.type is not None else None
                    t = self._new_var("contact", d.name, d, DIMENSIONLESS if kind == ir.INTEGER else None)
                self.contacts.setdefault(d.name, t.base if isinstance(t, Dim) else t)
                self.contact_nodes.setdefault(d.name, d)
            elif isinstance(d, ir.Extern):
                self.externs.setdefault(d.name, d)
                args = []
                for a in d.params:
                    t = self._typespec_dim(a.type)
                    args.append(DIMENSIONLESS if t is None else (t.base if isinstance(t, Dim) else t))
                r = self._typespec_dim(d.result)
                self.extern_dims.setdefault(
                    d.name, (args, DIMENSIONLESS if r is None else (r.base if isinstance(r, Dim) else r)))
        # built-in properties of every set
        for name, s in self.sets.items():
            length = self.domain_len.get(s.domain, ERR)
            self.props.setdefault((name, "pos"), length)
            self.props.setdefault((name, "id"), DIMENSIONLESS)
        # Whether the scene has units: any declared unit that is not dimensionless (the
        # declarations suffice; walking every statement would cost a pass of its own).
        for unit in self._declared_units(program):
            u = self._unit(unit)
            if u is not None and not u.dimensionless:
                dimensional = True
                break
        return dimensional

    @staticmethod
    def _declared_units(program: ir.Program):
        for d in program.decls:
            ts = None
            if isinstance(d, (ir.Param, ir.Contact)):
                ts = d.type
            elif isinstance(d, ir.Domain):
                if d.unit is not None:
                    yield d.unit
            elif isinstance(d, ir.UnitDef):
                if d.value is not None and d.value.unit is not None:
                    yield d.value.unit
            elif isinstance(d, ir.ParticleSet):
                for p in d.props:
                    if p.type is not None and p.type.unit is not None:
                        yield p.type.unit
                for lay in d.layouts:
                    if lay.region is not None and lay.region.unit is not None:
                        yield lay.region.unit
            elif isinstance(d, ir.Extern):
                for a in d.params:
                    if a.type is not None and a.type.unit is not None:
                        yield a.type.unit
                ts = d.result
            elif isinstance(d, ir.Timeloop):
                for e in (d.dt, d.until):
                    if isinstance(e, ir.Num) and e.unit is not None:
                        yield e.unit
            if ts is not None and ts.unit is not None:
                yield ts.unit

    def _length_of_set(self, set_name: str | None):
        if set_name is None or set_name not in self.set_domain:
            if len(self.domain_len) == 1:
                return next(iter(self.domain_len.values()))
            return ERR
        return self.domain_len.get(self.set_domain[set_name], ERR)

    # ------------------------------------------------------------------ declarations

    def _decl_values(self, d) -> None:
        if isinstance(d, ir.Param):
            if d.value is not None and self.param_nodes.get(d.name) is d:
                self._initial(d.value, self.params[d.name], d.name, d.type)
        elif isinstance(d, ir.Domain):
            length = self.domain_len.get(d.name, ERR)
            for iv in d.axes:
                for bound in (iv.lo, iv.hi):
                    self._bound(bound, length, f"a bound of domain {d.name}")
        elif isinstance(d, ir.ParticleSet):
            length = self.domain_len.get(d.domain, ERR)
            for lay in d.layouts:
                self._layout(lay, length, d.name)
            self.integrating = d.name  # property initialisers see their set's properties
            try:
                for p in d.props:
                    if p.init is not None and self.prop_nodes.get((d.name, p.name)) is p:
                        self._initial(p.init, self.props[(d.name, p.name)], p.name, p.type)
            finally:
                self.integrating = None
        elif isinstance(d, ir.Neighbours):
            length = self._length_of_set(d.sets[0] if d.sets else None)
            self._expect(d.cutoff, length, "the neighbour cut-off", "U009", {"what": "the cut-off"})
            if d.skin is not None:
                self._expect(d.skin, length, "the skin", "U009", {"what": "the skin"})
        elif isinstance(d, ir.Contact):
            if d.init is not None and self.contact_nodes.get(d.name) is d:
                self._initial(d.init, self.contacts[d.name], d.name, d.type)
        elif isinstance(d, ir.Init):
            self._block(d.body)
        elif isinstance(d, ir.Timeloop):
            self._expect(d.dt, self.time, "the time step", "U010", {"what": "the time step"})
            if d.steps is not None:
                self._expect(d.steps, DIMENSIONLESS, "the step count", "U011",
                             {"what": "the number of steps"})
            if d.until is not None:
                self._expect(d.until, self.time, "the end time", "U010", {"what": "the end time"})
            self._block(d.body)

    def _initial(self, value: ir.Expr, target, label: str, ts: ir.TypeSpec | None) -> None:
        """The initial value of a declaration: a bare literal is in the declared unit."""
        if _bare_literal(value):
            if ts is not None and ts.unit is not None:
                self._unit(ts.unit)  # its si_factor: the scale of the literal
            self._eval(value)
            for n in value.walk():  # the literal, its signs, its vec(): the declared unit
                self._set_term(n, target)
            return
        self._expect(value, target, label, "U002")

    def _set_term(self, n, t) -> None:
        # (see _t: a Dim term lives in ann["dim"] only)
        if t.__class__ is Dim:
            self.terms.pop(id(n), None)
            n.ann["dim"] = t
        else:
            self.terms[id(n)] = t
            n.ann.pop("dim", None)
            self.pending_nodes.append(n)

    def _bound(self, bound: ir.Expr, length, what: str) -> None:
        if _bare_literal(bound):
            self._eval(bound)
            for n in bound.walk():
                self._set_term(n, length)
            return
        self._expect(bound, length, what, "U009", {"what": what})

    def _layout(self, lay: ir.Layout, length, set_name: str) -> None:
        if lay.kind == "grid":
            for a in lay.args:
                self._expect(a, DIMENSIONLESS, "a grid count", "U011", {"what": "a grid count"})
            return
        if lay.kind == "lattice":
            for a in lay.args:
                self._expect(a, length, "the lattice constant", "U009", {"what": "the lattice constant"})
            return
        region_len = length
        if lay.region is not None:
            if lay.region.unit is not None:
                u = self._unit(lay.region.unit)
                region_len = u.base if u is not None else ERR
                if u is not None:
                    args = {"what": f"the unit {_unit_text(lay.region.unit)} of the box region", "atext": "it"}
                    self.checks.append(Check("U009", lay.region, u.base, length, args=args, hint=False))
            for iv in lay.region.axes:
                for bound in (iv.lo, iv.hi):
                    self._bound(bound, region_len, "a bound of the box region")
        for a in lay.args:
            self._expect(a, length, "the box spacing", "U009", {"what": "the box spacing"})

    # ------------------------------------------------------------------ statements

    def _lookup_local(self, name: str):
        for scope in reversed(self.local_scopes):
            t = scope.get(name)
            if t is not None:
                return t
        return None

    def _particle_sets(self, name: str):
        for scope in reversed(self.particle_vars):
            s = scope.get(name)
            if s is not None:
                return s
        return None

    def _block(self, body) -> None:
        self.local_scopes.append({})
        self.particle_vars.append({})
        try:
            self._body(body)
        finally:
            self.local_scopes.pop()
            self.particle_vars.pop()

    def _body(self, body) -> None:
        """_stmt of each statement of a block whose scopes are pushed, with the let
        without a declared type (most statements) inline: what _let does for it."""
        ev = self._ev
        sums, ifs, direct = self._lists  # (empty between statements: see _eval)
        for s in body:
            if type(s) is _Let and s.type is None and s.value is not None:
                term = ev(s.value, None, False, 0)  # _eval(s.value), inline
                if sums or ifs or direct:
                    self._finish_checks(sums, ifs, direct)
                    sums.clear()
                    ifs.clear()
                    direct.clear()
                if term is ANY:  # let x = 0: what x later meets says its unit
                    term = self._new_var("local", s.name, s, DIMENSIONLESS, report=False)
                    self._set_term(s.value, term)
                self._record_let(s, term)
            else:
                self._stmt(s)

    def _stmt(self, s) -> None:
        if isinstance(s, ir.Let):
            self._let(s)
        elif isinstance(s, ir.Assign):
            self._assign(s)
        elif isinstance(s, ir.If):
            self._eval(s.cond)
            self._block(s.body)
            self._block(s.orelse)
        elif isinstance(s, ir.Foreach):
            if s.set is not None:
                sets = (s.set,)
            else:
                sets = self._neighbour_sets(s)
            self.local_scopes.append({})
            self.particle_vars.append({s.var: sets})
            try:
                self._body(s.body)
            finally:
                self.local_scopes.pop()
                self.particle_vars.pop()
        elif isinstance(s, ir.Integrate):
            outer = self.integrating
            self.integrating = s.set
            try:
                self._block(s.body)
            finally:
                self.integrating = outer
        elif isinstance(s, ir.Equation):
            self._equation(s)
        elif isinstance(s, ir.Every):
            self._expect(s.interval, DIMENSIONLESS, "the interval", "U011",
                         {"what": "the interval of every … steps"})
            self._block(s.body)
        elif isinstance(s, ir.Output):
            cols = self.outputs.setdefault(s.to, {})
            for c in s.columns:
                if c.value is None:
                    continue
                t = self._eval(c.value)
                cols[c.name] = (t, c)
        elif isinstance(s, ir.Print):
            # the properties printed need a unit: an undetermined one is reported (U013)
            for prop in s.props:
                self._mark_used(self.props.get((s.set, prop), ERR))

    def _neighbour_sets(self, s: ir.Foreach) -> tuple[str, ...]:
        nl = None
        if s.nlist is not None:
            nl = self.nlists.get(s.nlist)
        else:
            own = self._particle_sets(s.neighbours_of or "") or ()
            for cand in self.nlists.values():
                if not own or (cand.sets and cand.sets[0] in own):
                    nl = cand
                    break
        sym = s.ann.get("symbol")
        if sym is not None and getattr(sym, "sets", None):
            return tuple(sym.sets)
        return tuple(nl.sets) if nl is not None else ()

    def _let(self, s: ir.Let) -> None:
        declared = self._typespec_dim(s.type) if s.type is not None else None
        if declared is not None and declared is not ERR:
            declared = declared.base if isinstance(declared, Dim) else declared
            if s.value is not None:
                self._initial(s.value, declared, s.name, s.type)
            term = declared
        elif s.value is not None:
            term = self._eval(s.value)
            if term is ANY:  # let x = 0: what x later meets says its unit
                term = self._new_var("local", s.name, s, DIMENSIONLESS, report=False)
                self._set_term(s.value, term)
        else:
            term = ERR
        self._record_let(s, term)

    def _record_let(self, s: ir.Let, term) -> None:
        """The let's term, recorded for its local. Its dim and its entry in
        facts["units"]["locals"] are written now, while the node is at hand (a Dim is
        final); another term is a placeholder that keeps the let's place in the dict,
        substituted by _report after solving."""
        self.lets[id(s)] = term
        self.let_nodes.append(s)
        sp = s.span
        key = (s.name, sp.line, sp.col)
        self.local_dims[key] = term
        if type(term) is Dim:
            s.ann["dim"] = term
        else:
            self.open_lets.append((s, key))
        self.local_scopes[-1][s.name] = term
        sym = s.ann.get("symbol")
        if sym is not None and sym.kind == "local" and sym.node is s:
            # from here on every read of this local has the let's term (_symbol_term)
            self._symcache[sym] = term

    def _target_label(self, e) -> str:
        return self._text(e)

    def _assign(self, s: ir.Assign) -> None:
        target = self._eval(s.target)
        if s.value is None:
            return
        if s.op in ("*=", "/="):
            self._expect(s.value, DIMENSIONLESS, "the factor", "U011",
                         {"what": f"the factor of {self._target_label(s.target)} {s.op}"})
            return
        self._expect(s.value, target, None, "U002", label_node=s.target)  # (_target_label)

    def _equation(self, s: ir.Equation) -> None:
        target = ERR
        sym = s.ann.get("symbol")
        if sym is not None and getattr(sym, "owner", None):
            target = self.props.get((sym.owner, s.target), ERR)
        elif self.integrating is not None:
            target = self.props.get((self.integrating, s.target), ERR)
        self._mark_used(target)
        want = t_mul(target, self.time, -1)
        self._expect(s.rhs, want, f"∂{s.target}/∂t", "U003")

    # ------------------------------------------------------------------ expressions

    def _expect(self, e: ir.Expr, term, label: str | None, code: str, args=None, label_node=None) -> None:
        self._eval(e, _Expect(term, label, code, args, label_node))

    def _eval(self, root: ir.Expr, expect: _Expect | None = None):
        """The term of every node of ``root`` (post-order), and the checks of its sums and
        if-expressions. ``expect`` (a statement's target) is compared with each term of a
        top-level sum rather than the terms with each other, so the message names the
        target: ``U V² is [1] but ∂U/∂t is [1/s]``."""
        # self._lists: (sum root, expectation or None) pairs; if-expressions without an
        # expectation; (node, expectation) pairs of non-sum expressions with a target.
        # One set of lists for the whole pass, emptied after each expression (_eval does
        # not nest; a new set is made if it ever did).
        lists = self._lists
        if lists[0] or lists[1] or lists[2]:  # left by an aborted walk (or a nested one)
            outer = lists
            lists = self._lists = ([], [], [])
            try:
                r = self._ev(root, expect, False, 0)
            finally:
                self._lists = outer
        else:
            r = self._ev(root, expect, False, 0)
        sums, ifs, direct = lists
        if sums or ifs or direct:
            self._finish_checks(sums, ifs, direct)
            sums.clear()
            ifs.clear()
            direct.clear()
        return r

    def _ev(self, node, exp, in_sum: bool, depth: int):
        """The term of ``node`` (after those of its children): the recursive form of
        ``_walk``, visiting and recording in the same order. Leaves (names, numbers, p.U)
        are evaluated inline in their parent's loop: most nodes are leaves, and a call
        for each would cost more than its term. The parser bounds the depth; a deeper
        hand-built subtree goes to ``_walk``.

        ``exp`` is only ever given outside sums (a term of a sum is checked as part of
        the sum). The entries for _finish_checks are only made where a check could fail
        or constrain an unknown (most expressions are unit-consistent and leave none): a
        sum or an if-expression notes where its entry goes (pre-order, the order
        _finish_checks reads) and inserts it there after its children only when needed;
        a direct check (the node's term against ``exp``) is appended once the term is
        known (such nodes never nest, so the order is the same). A branch that hands
        ``exp`` on (a sum, a sign, an if-expression) clears it, so that the node itself
        gets no direct check."""
        c = type(node)
        if c is _BinOp:  # the usual node: first
            if depth > _MAX_RECURSION:
                return self._deep(node, exp, in_sum)
            op = node.op
            if op in _SUM_OPS:
                if not in_sum:
                    # A sum: _finish_checks compares its terms (_sum_leaves). self._mixes
                    # counts the + and - that met two different units (or an unknown);
                    # when none of this sum's did, every term has the sum's unit and the
                    # check could only pass: no entry.
                    sum_index = len(self._lists[0])
                    mixes = self._mixes
                    sum_exp = exp
                    exp = None
                kid_in_sum = True
            else:
                kid_in_sum = False
            kids = (node.left, node.right)
        elif c is _Name or c is _Num:  # a leaf at the top of a statement's expression
            r = self._leaf(node)
            if exp is not None and (r is not exp.term or type(r) is not Dim):
                self._lists[2].append((node, exp))
            return r
        elif depth > _MAX_RECURSION:
            return self._deep(node, exp, in_sum)
        elif c is _Unary and (node.op == "-" or node.op == "+"):
            if exp is None:
                # the operand in the loop below (a leaf inline): it has the sign's unit
                kids = (node.operand,)
                kid_in_sum = in_sum
            else:  # the expectation passes to the operand
                kids = None
                r = self._ev(node.operand, exp, False, depth + 1)
                exp = None
        elif c is _IfExp:
            kid_in_sum = False
            if exp is None:  # the branches must agree
                if_index = len(self._lists[1])
                kids = (node.cond, node.then, node.orelse)
            else:  # each branch against the expectation
                kids = None
                self._ev(node.cond, None, False, depth + 1)
                self._ev(node.then, exp, False, depth + 1)
                self._ev(node.orelse, exp, False, depth + 1)
                r = self._rule(node)
                exp = None
        elif c is _Attr and (sym := node.ann.get("symbol")) is not None and sym.kind == "property":
            kids = None
            r = self._property_term(node, sym)  # p.U: the property's unit, p is not a quantity
        else:
            kid_in_sum = False
            if c is _Reduction:
                self.particle_vars.append({node.var: (node.set,)})
            if c is _Call and node.func != "removed":  # _kids of the usual call, inline
                kids = node.args
            else:
                kids = self._kids(node)
        if kids is not None:
            symcache = self._symcache
            b = None  # a, b: the terms of the last two children (left and right of a BinOp)
            for k in kids:
                kc = type(k)
                if kc is _Name:
                    # (None is no key: a name without a symbol misses too)
                    r = symcache.get(sym := k.ann.get("symbol"))
                    if r is None:
                        r = self._name_term(k, sym)
                elif kc is _Num and k.unit is None:
                    if k.value != 0:  # a bare number: dimensionless, written here
                        k.ann["dim"] = DIMENSIONLESS
                        a = b
                        b = DIMENSIONLESS
                        continue
                    r = ANY
                elif kc is _Attr and (sym := k.ann.get("symbol")) is not None and sym.kind == "property":
                    # _property_term's cached p.U inline (most property reads). resolve puts
                    # a property's symbol on an Attr only when the base is a Name it resolved
                    # to a particle variable (Resolver.attr and its inline copy in _expr), so
                    # the base p is not read again here: p's node and ann stay untouched
                    # (~4 % of the pass, whose cost is mostly in reading cold nodes). The
                    # first read of each property goes through _property_term's full checks.
                    r = self._propcache.get(sym) if k.attr == sym.name else None
                    if r is None:
                        r = self._property_term(k, sym)
                else:
                    a = b
                    b = self._ev(k, None, kid_in_sum, depth + 1)
                    continue
                if type(r) is Dim:
                    k.ann["dim"] = r
                else:
                    self.terms[id(k)] = r  # (ids are stable: the program keeps every node alive)
                    self.pending_nodes.append(k)
                a = b
                b = r
            if c is _BinOp:
                if kid_in_sum:  # + or -
                    if type(a) is Dim and type(b) is Dim:
                        r = a  # (the sum check compares the terms)
                        if a is not b:
                            self._mixes += 1
                    else:
                        r = self._binop(node, a, b)
                        self._mixes += 1
                    if not in_sum and (self._mixes != mixes or (
                            sum_exp is not None and (r is not sum_exp.term or type(r) is not Dim))):
                        self._lists[0].insert(sum_index, (node, sum_exp))
                elif type(a) is Dim and type(b) is Dim:
                    # (the Dims' memo tables first: see dims.Dim)
                    if op in _PRODUCT_OPS:
                        r = a._mul.get(b)
                        if r is None:
                            r = a * b
                    elif op == "/":
                        r = a._div.get(b)
                        if r is None:
                            r = a / b
                    elif (op == "^" and b is DIMENSIONLESS and type(e := node.right) is _Num
                            and e.unit is None and type(e.value) is int):
                        # x², x^3: what _power gives for an integer literal
                        r = a._pow.get(e.value)
                        if r is None:
                            r = a ** e.value
                    else:
                        r = self._binop(node, a, b)
                else:
                    r = self._binop(node, a, b)
            elif c is _Unary:  # - or +: the operand's term (b), what _rule gives
                r = b
            elif c is _IfExp:  # a, b: the terms of the branches
                r = b if a is ANY else a
                if a is not b or type(a) is not Dim:
                    self._lists[1].insert(if_index, node)
            elif c is _Call and kids is node.args:
                # the arguments' terms are the last ones of the loop (no _t per argument)
                n_args = len(kids)
                r = self._call(node, (b,) if n_args == 1 else (a, b) if n_args == 2 else None)
            else:
                r = self._rule(node)
                if c is _Reduction:
                    self.particle_vars.pop()
        if type(r) is Dim:
            node.ann["dim"] = r
        else:
            self.terms[id(node)] = r
            self.pending_nodes.append(node)
        if exp is not None and (r is not exp.term or type(r) is not Dim):
            self._lists[2].append((node, exp))
        return r

    def _deep(self, node, exp, in_sum: bool):
        """A subtree deeper than _MAX_RECURSION: _walk evaluates it."""
        if in_sum:
            self._mixes += 1  # _walk does not track it: the sum is checked in full
        return self._walk(node, exp, in_sum, *self._lists)

    def _leaf(self, node):
        """The term of a name or a number, recorded."""
        if type(node) is _Name:
            sym = node.ann.get("symbol")
            r = self._symcache.get(sym) if sym is not None else None
            if r is None:
                r = self._name_term(node, sym)
        else:
            r = (ANY if node.value == 0 else DIMENSIONLESS) if node.unit is None else self._rule(node)
        if type(r) is Dim:
            node.ann["dim"] = r
        else:
            self.terms[id(node)] = r
            self.pending_nodes.append(node)
        return r

    def _property_term(self, node: ir.Attr, sym):
        """``_attr`` of ``p.U`` whose symbol is the property ``sym``: for a loop variable p,
        the unit of ``(sym.owner, U)``, the same for every such read (so it is cached)."""
        base = node.value
        if node.attr == sym.name and base.__class__ is _Name:
            bsym = base.ann.get("symbol")
            if bsym is not None and bsym.kind == "particle-var":
                r = self._propcache.get(sym)
                if r is not None:
                    return r
                if sym.owner:
                    r = self.props.get((sym.owner, node.attr))
                    if r is not None:
                        self._mark_used(r)
                        self._propcache[sym] = r
                        return r
        return self._attr(node)

    def _name_term(self, node, sym):
        """The term of a name that is not in the symbol cache yet (or a local)."""
        if sym is not None and sym.kind == "local":
            if sym.node is not None:
                # a local after its let: the let's term (what _symbol_term gives)
                r = self.lets.get(id(sym.node))
                if r is not None:
                    return r
            return self._name(node)
        r = self._name(node)
        if sym is not None:
            self._symcache[sym] = r
        return r

    def _walk(self, root, expect, root_in_sum: bool, sums: list, ifs: list, direct: list):
        """``_ev`` without recursion (for any depth): the terms of ``root``'s subtree, and
        its sums, if-expressions and direct checks appended to the lists given."""
        terms = self.terms
        rule = self._rule
        stack = [(root, False, expect, root_in_sum)]
        BinOp, Unary, IfExp, Reduction = ir.BinOp, ir.Unary, ir.IfExp, ir.Reduction
        Num, Name = ir.Num, ir.Name
        pending = self.pending_nodes
        symcache = self._symcache
        tget = self._t
        Attr = ir.Attr
        # Only subtrees deeper than the parser makes come here (_ev is the fast path).
        while stack:
            node, done, exp, in_sum = stack.pop()
            c = node.__class__
            if done:
                if c is BinOp:
                    r = self._binop(node, tget(node.left), tget(node.right))
                elif c is Unary and node.op != "not":
                    r = tget(node.operand)
                else:
                    r = rule(node)
                    if c is Reduction:
                        self.particle_vars.pop()
            elif c is Name:  # leaves: no second visit
                sym = node.ann.get("symbol")
                r = symcache.get(sym) if sym is not None else None
                if r is None:
                    r = self._name(node)
                    if sym is not None and sym.kind != "local":
                        symcache[sym] = r
            elif c is Num:
                r = rule(node)
            else:
                stack.append((node, True, None, False))
                if c is BinOp:
                    op = node.op
                    if op == "+" or op == "-":
                        if not in_sum:
                            sums.append((node, exp))
                        stack.append((node.right, False, None, True))
                        stack.append((node.left, False, None, True))
                        continue
                    if exp is not None and not in_sum:
                        direct.append((node, exp))
                    stack.append((node.right, False, None, False))
                    stack.append((node.left, False, None, False))
                    continue
                if c is Unary and (node.op == "-" or node.op == "+"):
                    stack.append((node.operand, False, exp, in_sum))
                    continue
                if c is IfExp:
                    if in_sum:
                        exp = None  # a term of a sum: checked as a whole against the sum
                    if exp is None:
                        ifs.append(node)
                    stack.append((node.orelse, False, exp, False))
                    stack.append((node.then, False, exp, False))
                    stack.append((node.cond, False, None, False))
                    continue
                if exp is not None and not in_sum:
                    direct.append((node, exp))
                if c is Reduction:
                    self.particle_vars.append({node.var: (node.set,)})
                elif c is Attr:
                    sym = node.ann.get("symbol")
                    if sym is not None and sym.kind == "property":
                        continue  # p.U: the property's unit, p itself is not a quantity
                for k in reversed(self._kids(node)):
                    stack.append((k, False, None, False))
                continue
            if r.__class__ is Dim:
                node.ann["dim"] = r
            else:
                terms[id(node)] = r  # (ids are stable: the program keeps every node alive)
                pending.append(node)
            if exp is not None and not in_sum:
                direct.append((node, exp))
        return tget(root)

    def _finish_checks(self, sums: list, ifs: list, direct: list) -> None:
        # Checks whose sides are already the same Dim can neither fail nor determine an
        # unknown: most of them, so they are not even recorded.
        if not sums and not ifs and not direct:
            return
        tget = self._t
        checks = self.checks
        for node, exp in sums:
            leaves = _sum_leaves(node)
            if exp is not None:
                want = exp.term
                for leaf in leaves:
                    t = tget(leaf)
                    if t is not want or t.__class__ is not Dim:
                        checks.append(Check(exp.code, leaf, t, want, b_label=exp.label,
                                            b_node=exp.label_node, args=exp.args))
            elif not _same_dim(leaves, tget):
                checks.append(Check("U001", leaves, None, None))
        for node in ifs:
            pair = [node.then, node.orelse]
            if not _same_dim(pair, tget):
                checks.append(Check("U001", pair, None, None))
        for node, exp in direct:
            t = tget(node)
            if t is not exp.term or t.__class__ is not Dim:
                checks.append(Check(exp.code, node, t, exp.term, b_label=exp.label,
                                    b_node=exp.label_node, args=exp.args))

    def _kids(self, n) -> tuple:
        c = n.__class__
        if c is ir.Num or c is ir.Name:
            return ()
        if c is ir.BinOp:
            return (n.left, n.right)
        if c is ir.Attr:
            if isinstance(n.value, ir.Name) and self._is_particle(n.value):
                return ()
            return (n.value,)
        if c is ir.Unary:
            return (n.operand,)
        if c is ir.Call:
            if n.func == "removed" and n.func not in self.externs:
                return ()
            return n.args
        if c is ir.Diff:
            return (n.operand,) if n.operand is not None else ()
        if c is ir.Reduction:
            return (n.expr,) if n.expr is not None else ()
        if c is ir.IfExp:
            return (n.cond, n.then, n.orelse)
        return tuple(x for x in n.children() if isinstance(x, ir.Expr))

    def _is_particle(self, name: ir.Name) -> bool:
        sym = name.ann.get("symbol")
        if sym is not None:
            return getattr(sym, "kind", None) == "particle-var"
        return self._particle_sets(name.id) is not None

    def _t(self, n):
        # The term of an evaluated node: a Dim is kept in ann["dim"] only (most terms;
        # no table entry per node), any other term in self.terms.
        t = self.terms.get(id(n))
        return t if t is not None else n.ann.get("dim", ERR)

    def _rule(self, n):
        c = n.__class__
        if c is ir.Num:
            if n.unit is not None:
                u = self._unit(n.unit)
                if u is None:
                    return ERR
                n.ann["si_factor"] = u.scale
                return u.base
            return ANY if n.value == 0 else DIMENSIONLESS
        if c is ir.Name:
            return self._name(n)
        if c is ir.BinOp:
            return self._binop(n, self._t(n.left), self._t(n.right))
        if c is ir.Attr:
            return self._attr(n)
        if c is ir.Unary:
            if n.op == "not":
                return DIMENSIONLESS
            return self._t(n.operand)
        if c is ir.Call:
            return self._call(n)
        if c is ir.Diff:
            t = self._t(n.operand)
            length = self._diff_length(n)
            return t_mul(t, t_pow(length, _TWO) if n.op == "lap" else length, -1)
        if c is ir.Reduction:
            if n.op == "count" or n.expr is None:
                return DIMENSIONLESS
            return self._t(n.expr)
        if c is ir.IfExp:
            a, b = self._t(n.then), self._t(n.orelse)
            return b if a is ANY else a
        return ERR

    def _diff_length(self, n: ir.Diff):
        op = n.operand
        set_name = None
        sym = op.ann.get("symbol") if op is not None else None
        if sym is not None and getattr(sym, "owner", None):
            set_name = sym.owner
        elif isinstance(op, ir.Attr) and isinstance(op.value, ir.Name):
            sets = self._particle_sets(op.value.id)
            set_name = sets[0] if sets else None
        elif self.integrating is not None:
            set_name = self.integrating
        return self._length_of_set(set_name)

    def _name(self, n: ir.Name):
        sym = n.ann.get("symbol")
        if sym is not None:
            t = self._symbol_term(sym, n)
            if t is not None:
                return t
        elif self.resolved:
            return ERR  # resolve reported it: one mistake, one finding
        name = n.id
        t = self._lookup_local(name)
        if t is not None:
            return t
        if self.integrating is not None:
            t = self.props.get((self.integrating, name))
            if t is not None:
                self._mark_used(t)
                return t
        t = self.contacts.get(name)
        if t is not None:
            self._mark_used(t)
            return t
        t = self.params.get(name)
        if t is not None:
            self._mark_used(t)
            return t
        return self._builtin_name(name)

    def _builtin_name(self, name: str):
        if name == "time" or name == "dt":
            return self.time
        if name in ("step", "pi", "π"):
            return DIMENSIONLESS
        return ERR

    def _mark_used(self, t) -> None:
        if t.__class__ is Sym and len(t.vars) == 1:
            self.vars[t.vars[0][0]].used = True

    def _symbol_term(self, sym, n):
        kind = getattr(sym, "kind", None)
        if kind == "param":
            t = self.params.get(sym.name)
            if t is not None:
                self._mark_used(t)
            return t
        if kind == "local":
            node = getattr(sym, "node", None)
            t = self.lets.get(id(node)) if node is not None else None
            return t if t is not None else self._lookup_local(sym.name)
        if kind == "property":
            t = self.props.get((sym.owner, sym.name), ERR)
            self._mark_used(t)
            return t
        if kind == "contact":
            t = self.contacts.get(sym.name, ERR)
            self._mark_used(t)
            return t
        if kind == "builtin":
            return self._builtin_name(sym.name)
        return ERR

    def _attr(self, n: ir.Attr):
        base = n.value
        if isinstance(base, ir.Name) and self._is_particle(base):
            sym = n.ann.get("symbol")
            if sym is not None and getattr(sym, "owner", None):
                t = self.props.get((sym.owner, n.attr))
                if t is not None:
                    self._mark_used(t)
                    return t
            if self.resolved and sym is None:
                return ERR
            sets = self._particle_sets(base.id)
            if sets is None and sym is not None:
                sets = tuple(getattr(base.ann.get("symbol"), "sets", ()) or ())
            for s in sets or ():
                t = self.props.get((s, n.attr))
                if t is not None:
                    self._mark_used(t)
                    return t
            return ERR
        if n.attr in _COMPONENTS:
            return self._t(base)
        return ERR

    def _binop(self, n: ir.BinOp, a, b):
        op = n.op
        if op == "*" or op == "·" or op == "×":
            return t_mul(a, b)
        if op == "/":
            return t_mul(a, b, -1)
        if op == "+" or op == "-":
            return b if a is ANY else a
        if op == "^":
            return self._power(n, n.left, n.right, a, b)
        if op in ir.COMPARE_OPS:
            if b is ANY and a.__class__ is Dim and isinstance(n.right, ir.Num):
                # ``x > 0``: the 0 has x's unit. The check would only carry that to
                # _report (it can neither fail nor constrain an unknown): done now.
                zero = n.right
                if self.terms.pop(id(zero), None) is not None:
                    pending = self.pending_nodes
                    if pending and pending[-1] is zero:
                        pending.pop()  # (else _report's loop rewrites the same Dim)
                zero.ann["dim"] = a
                return DIMENSIONLESS
            if a is not b or a.__class__ is not Dim:
                self.checks.append(Check("U001", n.right, b, a, b_node=n.left))
            return DIMENSIONLESS
        return DIMENSIONLESS  # and, or

    def _power(self, n, base, exponent, a, b):
        if b is not DIMENSIONLESS:
            self.checks.append(Check("U005", exponent, b, DIMENSIONLESS, hint=False))
        k = self._constant(exponent)
        if k is not None:
            if k.denominator == 1:
                k = k.numerator  # ints hash and multiply faster than Fractions
            return t_pow(a, k)
        self.checks.append(Check("U006", exponent, a, DIMENSIONLESS, b_node=base, hint=False))
        return DIMENSIONLESS

    def _constant(self, e, depth: int = 0) -> Fraction | None:
        """The exact value of a constant exponent: numbers, signs, + - * /, and params whose
        values are such constants."""
        if depth > 50:
            return None
        if isinstance(e, ir.Num):
            if e.unit is not None:
                return None
            v = e.value
            if isinstance(v, bool):
                return None
            # Fractions are immutable: one per literal value (building one is slow)
            key = (v.__class__, v)
            f = _LITERAL_FRACTIONS.get(key, _MISSING)
            if f is _MISSING:
                if isinstance(v, int):
                    f = Fraction(v)
                else:
                    try:
                        f = Fraction(repr(float(v))).limit_denominator(10**6)
                    except (ValueError, OverflowError):
                        f = None
                if len(_LITERAL_FRACTIONS) < 10_000:
                    _LITERAL_FRACTIONS[key] = f
            return f
        if isinstance(e, ir.Unary) and e.op in ("-", "+"):
            v = self._constant(e.operand, depth + 1)
            return None if v is None else (-v if e.op == "-" else v)
        if isinstance(e, ir.BinOp) and e.op in ("+", "-", "*", "/"):
            x = self._constant(e.left, depth + 1)
            y = self._constant(e.right, depth + 1)
            if x is None or y is None:
                return None
            if e.op == "+":
                return x + y
            if e.op == "-":
                return x - y
            if e.op == "*":
                return x * y
            return None if y == 0 else x / y
        if isinstance(e, ir.Name):
            p = self.param_nodes.get(e.id)
            sym = e.ann.get("symbol")
            if p is not None and p.value is not None and (sym is None or getattr(sym, "kind", "") == "param"):
                if self._lookup_local(e.id) is None:
                    return self._constant(p.value, depth + 1)
        return None

    def _call(self, n: ir.Call, args=None):
        """``args``: the terms of ``n.args`` when the caller has them."""
        if args is None:
            args = [self._t(a) for a in n.args]
        func = n.func
        ext = self.externs.get(func)
        if ext is not None:
            decl_args, result = self.extern_dims[func]
            for i, (a, node) in enumerate(zip(args, n.args)):
                if i < len(decl_args):
                    pname = ext.params[i].name
                    self.checks.append(Check("U007", node, a, decl_args[i],
                                             args={"func": func, "param": pname}))
            return result
        rule = UNIT_RULES.get(func)
        if rule is None:
            return ERR
        if rule == "dimensionless":
            for a, node in zip(args, n.args):
                if a is not DIMENSIONLESS:
                    self.checks.append(Check("U004", node, a, DIMENSIONLESS, args={"func": func}, hint=False))
            return DIMENSIONLESS
        if rule == "root2" or rule == "root3":
            if not args:
                return ERR
            a = args[0]
            if a.__class__ is Dim:
                return a.root(2 if rule == "root2" else 3)
            return t_pow(a, _HALF if rule == "root2" else _THIRD)
        if rule == "same" or rule == "same->1":
            a = args[0] if args else None
            if a.__class__ is Dim and args.count(a) == len(args):
                # the usual case, one Dim throughout: what the loop below gives, no check
                return a if rule == "same" else DIMENSIONLESS
            first = None
            zeros = []
            for a, node in zip(args, n.args):
                if a is ANY:
                    zeros.append(node)  # a 0 argument takes the others' unit
                    continue
                if first is None:
                    first = (a, node)
                elif a is not first[0] or a.__class__ is not Dim:
                    self.checks.append(Check("U001", node, a, first[0], b_node=first[1]))
            if first is not None:
                for node in zeros:
                    self.checks.append(Check("U001", node, ANY, first[0]))
            if rule == "same->1":
                return DIMENSIONLESS
            return first[0] if first is not None else (ANY if args else ERR)
        if rule == "pow":
            if len(args) != 2:
                return ERR
            return self._power(n, n.args[0], n.args[1], args[0], args[1])
        if rule == "fma":
            if len(args) != 3:
                return ERR
            prod = t_mul(args[0], args[1])
            self.checks.append(Check("U001", n.args[2], args[2], prod, b_label=None,
                                     b_node=ir.BinOp("*", n.args[0], n.args[1])))
            return prod
        if rule == "product":
            if len(args) != 2:
                return ERR
            return t_mul(args[0], args[1])
        if rule == "->1" or rule == "count":
            return DIMENSIONLESS
        return ERR

    # ------------------------------------------------------------------ solving

    def _subst(self, t):
        """The Dim of a term under the current solution, or None."""
        if t.__class__ is Dim:
            return t
        if t.__class__ is not Sym:
            return None
        d = t.dim
        for v, c in t.vars:
            s = self.vars[v].solution
            if s is None:
                return None
            d = d * (s if c == 1 else s**c)
        return d

    def _equations(self):
        """(a, b) pairs of every check that constrain an unknown."""
        for ch in self.checks:
            if ch.a is None:  # a group: each leaf against the first leaf with a unit
                anchor = None
                for leaf in ch.node:
                    t = self._t(leaf)
                    if t is ANY or t is ERR:
                        continue
                    if anchor is None:
                        anchor = t
                    elif t.__class__ is Sym or anchor.__class__ is Sym:
                        yield t, anchor
                continue
            a, b = ch.a, ch.b
            if a.__class__ is Sym or b.__class__ is Sym:
                yield a, b

    def _solve(self) -> None:
        pending = []
        for a, b in self._equations():
            if a is ANY or b is ANY or a is ERR or b is ERR:
                continue
            pending.append(t_mul(a, b, -1))
        self._pending = pending
        self._propagate()

    def _propagate(self) -> None:
        pending = self._pending
        changed = True
        while changed and pending:
            changed = False
            rest = []
            for eq in pending:
                if eq.__class__ is not Sym:
                    continue
                known = eq.dim
                unsolved = None
                many = False
                for v, c in eq.vars:
                    s = self.vars[v].solution
                    if s is None:
                        if unsolved is None:
                            unsolved = (v, c)
                        else:
                            many = True
                            break
                    else:
                        known = known * (s if c == 1 else s**c)
                if many:
                    rest.append(eq)
                    continue
                if unsolved is None:
                    continue  # fully known: a check, evaluated in _report
                v, c = unsolved
                # known · v^c = 1
                self.vars[v].solution = known ** (-1 / c)
                changed = True
            pending = rest
        self._pending = pending

    def _eliminate(self) -> None:
        """What propagation leaves: equations with several unknowns each (``a b = [m/s]``,
        ``a / b = [N]``). Gaussian elimination over the exponents, exactly, determines
        every unknown the system fixes; the rest stay undetermined."""
        pending = self._pending
        if not pending:
            return
        rows = []
        unknowns: dict[int, int] = {}
        for eq in pending:
            known = eq.dim
            coefs: dict[int, Fraction] = {}
            for v, c in eq.vars:
                s = self.vars[v].solution
                if s is None:
                    coefs[v] = coefs.get(v, 0) + c
                    unknowns.setdefault(v, len(unknowns))
                else:
                    known = known * (s if c == 1 else s**c)
            if coefs:
                # Σ c·x_v = -known (per base dimension)
                rows.append(([coefs.get(v, Fraction(0)) for v in unknowns], [-e for e in known.exps]))
        if not rows or len(unknowns) > 200:  # far beyond any real scene: stay linear-time
            return
        n = len(unknowns)
        matrix = [list(a) + [Fraction(0)] * (n - len(a)) for a, _ in rows]
        rhs = [list(b) for _, b in rows]
        pivots = []
        r = 0
        for col in range(n):
            pivot = next((i for i in range(r, len(matrix)) if matrix[i][col] != 0), None)
            if pivot is None:
                continue
            matrix[r], matrix[pivot] = matrix[pivot], matrix[r]
            rhs[r], rhs[pivot] = rhs[pivot], rhs[r]
            p = matrix[r][col]
            matrix[r] = [x / p for x in matrix[r]]
            rhs[r] = [x / p for x in rhs[r]]
            for i in range(len(matrix)):
                if i != r and matrix[i][col] != 0:
                    f = matrix[i][col]
                    matrix[i] = [x - f * y for x, y in zip(matrix[i], matrix[r])]
                    rhs[i] = [x - f * y for x, y in zip(rhs[i], rhs[r])]
            pivots.append((r, col))
            r += 1
        by_index = {i: v for v, i in unknowns.items()}
        solved = False
        for row, col in pivots:
            if all(matrix[row][j] == 0 for j in range(n) if j != col):
                self.vars[by_index[col]].solution = Dim(tuple(rhs[row]))
                solved = True
        if solved:
            self._propagate()

    def _apply_defaults(self) -> None:
        self._eliminate()
        again = False
        for v in self.vars:
            if v.solution is None and v.default is not None:
                v.solution = v.default
                again = True
        if again:
            self._propagate()
            self._eliminate()

    # ------------------------------------------------------------------ results

    def _report(self, program: ir.Program) -> None:
        self.reporting = True
        ctx = self.ctx
        subst = self._subst
        # dims on every evaluated expression
        terms = self.terms
        term = self._t
        for node in self.pending_nodes:  # the others got their Dim while evaluated
            t = term(node)
            d = t if t.__class__ is Dim else subst(t)
            if d is not None:
                node.ann["dim"] = d
            else:
                node.ann.pop("dim", None)
        # zeros take the unit of what they meet; a literal initialising a declaration has
        # the declared unit (set above through terms)
        for ch in self.checks:
            if ch.a is None:
                self._report_group(ch)
                continue
            if ch.a is ANY and isinstance(ch.node, ir.Num):
                d = subst(ch.b)
                if d is not None:
                    ch.node.ann["dim"] = d
                continue
            da, db = subst(ch.a), subst(ch.b)
            if da is None or db is None or da is db:
                continue
            self._report_check(ch, da, db)
        lets = self.lets
        local_dims = self.local_dims  # facts["units"]["locals"], filled by _let and _body
        if len(lets) == len(self.let_nodes):  # every let evaluated once (a parsed program)
            for s, key in self.open_lets:  # those whose term was not a Dim yet
                t = lets[id(s)]
                d = subst(t)
                if d is not None:
                    s.ann["dim"] = d
                if local_dims[key] is t:  # (else a later let at the same place wrote it)
                    local_dims[key] = d
        else:  # a statement evaluated twice (a hand-built IR that shares it): from scratch
            local_dims.clear()
            for s in self.let_nodes:
                t = lets.get(id(s), ERR)
                d = t if t.__class__ is Dim else subst(t)
                if d is not None:
                    s.ann["dim"] = d
                else:
                    s.ann.pop("dim", None)
                sp = s.span
                local_dims[(s.name, sp.line, sp.col)] = d
        # unknowns: inferred (info, with a fix) or undetermined (warning)
        for v in self.vars:
            if not v.report:
                continue
            what = {"param": "param", "property": "property", "contact": "contact"}.get(v.kind)
            if what is None:
                continue
            node = v.node
            if v.solution is not None:
                node.ann["dim"] = v.solution
                if v.default is not None and v.solution is v.default:
                    continue  # an integer counter: dimensionless goes without saying
                fix = self._annotation_fix(v)
                ctx.report(UnitInferred(self._name_span(v), kind=what, id=v.name, dim=str(v.solution),
                                        fixes=[fix] if fix else []))
            elif v.used:  # one never read is the liveness pass's finding
                ctx.report(UnitUndetermined(self._name_span(v), kind=what, id=v.name))
        for p in program.of(ir.Param):
            d = subst(self.params.get(p.name, ERR))
            if d is not None:
                p.ann["dim"] = d
        for (s, name), node in self.prop_nodes.items():
            d = subst(self.props.get((s, name), ERR))
            if d is not None:
                node.ann["dim"] = d
        for name, node in self.contact_nodes.items():
            d = subst(self.contacts.get(name, ERR))
            if d is not None:
                node.ann["dim"] = d
        for to, cols in self.outputs.items():
            for cname, (t, col) in cols.items():
                d = subst(t)
                if d is None and t is ANY:
                    ctx.report(OutputWithoutUnit(col.span, column=cname))
        ctx.facts["units"] = self._facts(program)

    def _report_group(self, ch: Check) -> None:
        first = None
        for leaf in ch.node:  # the usual case: every term already the same Dim
            t = self._t(leaf)
            if t.__class__ is not Dim or (first is not None and t is not first):
                break
            first = t
        else:
            return
        known = []
        zeros = []
        for leaf in ch.node:
            t = self._t(leaf)
            if t is ANY:
                if isinstance(leaf, ir.Num):
                    zeros.append(leaf)
                continue
            d = self._subst(t)
            if d is not None:
                known.append((leaf, d))
        if not known:
            return
        counts = Counter(d for _, d in known)
        best = max(counts.values())
        ref_dim = next(d for _, d in known if counts[d] == best)
        ref_node = next(leaf for leaf, d in known if d is ref_dim)
        for leaf in zeros:  # a 0 among the terms has their unit
            leaf.ann["dim"] = ref_dim
        for leaf, d in known:
            if d is not ref_dim:
                self._report_check(Check("U001", leaf, None, None, b_node=ref_node), d, ref_dim)

    def _source_lines(self) -> list[str]:
        # split as the parser counts lines: at "\n" only (a "\r" before it is the break)
        if self._lines is None:
            self._lines = [ln[:-1] if ln.endswith("\r") else ln for ln in self.ctx.source.split("\n")]
        return self._lines

    def _text(self, node) -> str:
        """What the program says for ``node``: its source text when it sits on one line
        (``U V²`` as written), else the printer's rendering."""
        sp = node.span
        if sp.line and sp.line == sp.end_line and sp.end_col > sp.col:
            lines = self._source_lines()
            if sp.line <= len(lines):
                text = lines[sp.line - 1][sp.col - 1 : sp.end_col - 1].strip()
                if text:
                    return text if len(text) <= 80 else text[:77] + "…"
        return _printer()(node)

    def _report_check(self, ch: Check, da: Dim, db: Dim) -> None:
        p = self._text
        a_text = p(ch.node) if isinstance(ch.node, ir.Expr) else ch.args.get("atext", "…")
        if ch.b_label is not None:
            b_text = ch.b_label
        elif ch.b_node is not None:
            b_text = p(ch.b_node)
        else:
            b_text = "…"
        hint = self._hint(ch, da, db) if ch.hint else ""
        args = dict(ch.args)
        args.pop("atext", None)
        rule = _RULES[ch.code]
        fields = {"a": a_text, "da": str(da), "b": b_text, "db": str(db), "hint": hint}
        fields.update(args)
        data = {"unit": str(da), "expected_unit": str(db)}
        span = ch.node.span if hasattr(ch.node, "span") else ir.NOSPAN
        self.ctx.report(rule(span, data=data, **fields))

    # ------------------------------------------------------------------ hints

    def _hint(self, ch: Check, got: Dim, want: Dim) -> str:
        ratio = want / got
        if ratio.dimensionless:
            return ""
        mul = [n for n, t in self.params.items() if self._subst(t) is ratio]
        div = [n for n, t in self.params.items() if self._subst(t) is ratio.inverse()]
        if "dt" not in self.params and ratio is self.time:
            mul.insert(0, "dt")
        if not mul and not div:
            return ""
        # prefer a factor the program uses with the same expression elsewhere
        if isinstance(ch.node, ir.Expr) and len(mul) + len(div) > 1:
            seen = self._factor_uses(ch.node)
            mul = [n for n in mul if n in seen] or mul
            div = [n for n in div if n in seen] or div
            if any(n in seen for n in mul):
                div = [n for n in div if n in seen]
            elif any(n in seen for n in div):
                mul = []
        if mul:
            return "; multiply by " + _either(mul) + "?"
        return "; divide by " + _either(div) + "?"

    def _factor_uses(self, node: ir.Expr) -> set[str]:
        """Names that multiply an expression equal to ``node`` elsewhere in the program."""
        p = _printer()
        mine = Counter(p(f) for f in _product_factors(node))
        if self._factor_index is None:
            index = []
            for n in self.ctx.program.walk():
                if isinstance(n, ir.BinOp) and n.op == "*":
                    index.append(Counter(p(f) for f in _product_factors(n)))
            self._factor_index = index
        found = set()
        for counts in self._factor_index:
            extra = counts - mine
            if sum(extra.values()) == 1 and not (mine - counts):
                found.add(next(iter(extra)))
        return found

    # ------------------------------------------------------------------ fixes and spans

    def _name_span(self, v: Var) -> ir.Span:
        node = v.node
        span = node.span
        name = getattr(node, "name", v.name)
        if not span.line:
            return span
        lines = self._source_lines()
        if span.line - 1 >= len(lines):
            return span
        line = lines[span.line - 1]
        m = re.compile(r"(?<![\w])" + re.escape(name) + r"(?![\w])").search(line, max(span.col - 1, 0))
        if m is None:
            return span
        return ir.Span(span.line, m.start() + 1, span.line, m.end() + 1)

    def _annotation_fix(self, v: Var) -> Fix | None:
        node = v.node
        unit = str(v.solution)
        ts = getattr(node, "type", None)
        if ts is not None and ts.span.line:
            at = ir.Span(ts.span.end_line, ts.span.end_col, ts.span.end_line, ts.span.end_col)
            return Fix(f"annotate {v.name} as {unit}", (TextEdit(at, " " + unit),))
        if ts is not None:
            return None  # a typespec without a position: no safe place to insert
        name_span = self._name_span(v)
        if name_span is node.span or not name_span.line:
            return None
        at = ir.Span(name_span.line, name_span.end_col, name_span.line, name_span.end_col)
        return Fix(f"annotate {v.name} as {unit}", (TextEdit(at, ": " + unit),))

    # ------------------------------------------------------------------ facts

    def _facts(self, program: ir.Program) -> dict:
        s = self._subst
        props: dict[str, dict[str, Dim | None]] = {}
        factors: dict[str, dict] = {"params": {}, "properties": {}, "contacts": {}}
        for (set_name, prop), t in self.props.items():
            props.setdefault(set_name, {})[prop] = s(t)
        for name, node in self.param_nodes.items():
            factors["params"][name] = _declared_factor(node.type)
        for (set_name, prop), node in self.prop_nodes.items():
            factors["properties"].setdefault(set_name, {})[prop] = _declared_factor(node.type)
        for name, node in self.contact_nodes.items():
            factors["contacts"][name] = _declared_factor(node.type)
        return {
            "params": {n: s(t) for n, t in self.params.items()},
            "properties": props,
            "contacts": {n: s(t) for n, t in self.contacts.items()},
            "locals": self.local_dims,
            "domains": {n: s(t) for n, t in self.domain_len.items()},
            "time": self.time,
            "outputs": {to: {c: s(t) for c, (t, _) in cols.items()} for to, cols in self.outputs.items()},
            "externs": {n: ([s(a) for a in args], s(r)) for n, (args, r) in self.extern_dims.items()},
            "user_units": dict(self.scope.user),
            "si_factors": factors,
        }


def _declared_factor(ts) -> float:
    if ts is None or ts.unit is None:
        return 1.0
    return float(ts.unit.ann.get("si_factor", 1.0))


def _either(names: list[str]) -> str:
    names = names[:3]
    if len(names) == 1:
        return names[0]
    return ", ".join(names[:-1]) + " or " + names[-1]


_RULES = {
    r.code: r
    for r in (
        UnitMismatch, AssignmentUnitMismatch, EquationUnitMismatch, DimensionalArgument,
        DimensionalExponent, VariableExponent, ExternArgumentUnit, OutputWithoutUnit,
        NotALength, NotATime, NotDimensionless, UnknownUnit, UnitUndetermined, UnitInferred,
    )
}
