"""Pass ``types``: scalar, vector, integer and boolean (the T family of diagnostics).

Puts a ``ppme_analysis.types.Type`` in ``ann["type"]`` of every expression it can type and
fills in the types of locals and of params and properties declared without a kind. An
expression whose parts cannot be typed (an undefined name, an earlier type error) gets no
type and no further finding, so one mistake gives one finding.

Rules of the language:
- integers widen to scalars; ``/`` of two integers is a scalar;
- ``+``/``-`` need two numbers or two vectors of one dimension; a number times or over a
  vector is a vector; vector times vector is written ``·`` (scalar) or ``×`` (vector in 3-D,
  the scalar z-component in 2-D); no powers of vectors;
- comparisons take numbers and give booleans; conditions (``if``, ``a if c else b``,
  ``and``/``or``/``not``) must be booleans;
- a vector has one component per axis of its domain; ``v.x``/``v.y``/``v.z`` are scalars;
- stores (``let x: T``, ``=``, initial values, equations) must match the target's type,
  except that the literal ``0`` stands for the zero vector.
"""

from __future__ import annotations

from .. import builtins as B
from .. import ir
from .. import symbols as S
from .. import types as T
from ..diagnostics import Rule
from . import Context, Pass
from .liveness import no_gc
from .resolve import _EXPR_CHILDREN, attr_span

# --------------------------------------------------------------------------- rules


class VectorScalarMix(Rule):
    code = "T001"
    name = "vector-scalar-mix"
    template = "cannot {operation}{hint}"
    doc = """Adding or subtracting a vector and a number: a scalar has no direction to add
along. Usually a factor is missing (a unit vector) or a norm was meant.

Bad:
```
let rij = p.pos - q.pos
let d = rij - 2 R
```

Fixed:
```
let d = norm(rij) - 2 R
```
"""


class VectorComparison(Rule):
    code = "T002"
    name = "vector-comparison"
    template = "cannot compare {left} and {right} with '{op}'; compare lengths (norm) or components"
    doc = """Vectors are not ordered, and `==` of floating-point vectors is rarely meant.

Bad:
```
if rij < rc:
```

Fixed:
```
if norm(rij) < rc:
```
"""


class InvalidOperand(Rule):
    code = "T003"
    name = "invalid-operand"
    template = "{message}"
    doc = """An operator applied to values it is not defined for: the product of two vectors
written `*` (write `·` or `×`), a vector divided by a vector, a power of a vector, `·`/`×`
of numbers, arithmetic on booleans, `min`/`max` reductions of vectors.

Bad:
```
let e = 0.5 m p.v * p.v
```

Fixed:
```
let e = 0.5 m p.v · p.v
```
"""


class WrongArgumentType(Rule):
    code = "T004"
    name = "wrong-argument-type"
    template = "{func}() expects {expected} as argument {index}, got {got}{hint}"
    doc = """A builtin or extern function called with an argument of the wrong kind: `norm`
of a scalar, `sqrt` of a vector, `removed` of something that is not a particle set, an extern
declared with a vector parameter given a scalar.

Bad:
```
let r = norm(r2)
```

Fixed:
```
let r = sqrt(r2)
```
"""


class NonBooleanCondition(Rule):
    code = "T005"
    name = "non-boolean-condition"
    template = "{what} must be a boolean (a comparison), got {got}"
    doc = """Conditions of `if`, of `a if c else b`, and the operands of `and`, `or`, `not`
must be booleans: a number or a vector has no truth value in ppme.

Bad:
```
if rij:
```

Fixed:
```
if norm(rij) > 0:
```
"""


class TypeMismatch(Rule):
    code = "T006"
    name = "type-mismatch"
    template = "{message}"
    doc = """A value stored where another type is declared: a vector assigned to a scalar
property, a scalar to a vector (the literal `0`, the zero vector, is allowed), a scalar to an
integer, an equation whose right side differs from its property, a time step that is not a
scalar, a count (`for N`, `every N steps`, `grid(...)`) that is not an integer.

Bad:
```
particles c on grid(16, 16) in box:
    U: scalar [1] = vec(1, 0)
```

Fixed:
```
    U: scalar [1] = 1
```
"""


class WrongVectorDimension(Rule):
    code = "T007"
    name = "wrong-vector-dimension"
    template = "{message}"
    doc = """A vector with a number of components other than the scene's: `vec(a, b, c)` in a
2-D domain, or two vectors of different dimension combined.

Bad:
```
domain box = [0, 1] x [0, 1] periodic
param g: vector = vec(0, 0, -9.81)
```

Fixed:
```
param g: vector = vec(0, -9.81)
```
"""


class UnknownComponent(Rule):
    code = "T008"
    name = "unknown-component"
    template = "{message}"
    doc = """`.x`, `.y`, `.z` select components of a vector: `.z` does not exist in 2-D,
other names are not components, and numbers have none.

Bad:
```
let r = norm(rij)
let rx = r.x
```

Fixed:
```
let rx = rij.x
```
"""


class WrongArgumentCount(Rule):
    code = "T009"
    name = "wrong-argument-count"
    template = "{func}() takes {expected}, got {got}"
    doc = """A builtin or extern function called with too many or too few arguments.

Bad:
```
let a = atan2(y)
```

Fixed:
```
let a = atan2(y, x)
```
"""


class InvalidDifferentialOperand(Rule):
    code = "T010"
    name = "invalid-differential-operand"
    template = "{message}"
    doc = """A differential operator applied to something it is not defined for. ∇², ∇, ∇·
and ∂/∂x act on properties (fields sampled on the particles), not on locals or params; ∇
takes a scalar field, ∇· a vector field, ∂/∂z needs a third axis.

Bad:
```
euler c:
    ∂U/∂t = ∇·U
```

Fixed:
```
euler c:
    ∂U/∂t = ∇²U
```
"""


# --------------------------------------------------------------------------- the pass

_BinOp, _Name, _Num, _Attr, _Expr = ir.BinOp, ir.Name, ir.Num, ir.Attr, ir.Expr
_SCALAR, _INTEGER, _SCALAR_T, _INTEGER_T = T.SCALAR, T.INTEGER, T.SCALAR_T, T.INTEGER_T
_MAX_RECURSION = 200  # deeper expressions are typed by Typer.expr_iterative
_REAL_ARGS = (B.REAL,)
_Call, _Unary, _BOOLEAN_T, _COMPARE_OPS = ir.Call, ir.Unary, T.BOOLEAN_T, ir.COMPARE_OPS
_IfExp = ir.IfExp
_Let = ir.Let
_VALUE_KINDS = frozenset(T.VALUE_KINDS)

DIFF_WORDS = {"lap": "∇²", "grad": "∇", "div": "∇·", "partial": "∂/∂"}


class TypesPass(Pass):
    name = "types"
    requires = ("resolve",)
    provides = "ann['type'] on every expression; types of locals and kind-less declarations"

    def apply(self, ctx: Context) -> None:
        if ctx.program is None or "resolve" not in ctx.facts:
            return
        with no_gc():  # collections would walk the whole IR many times over
            Typer(ctx, ctx.facts["resolve"]).run()


class Typer:
    def __init__(self, ctx: Context, table: S.SymbolTable) -> None:
        self.ctx = ctx
        self.table = table
        self.dim = table.dim
        # builtin symbol -> (fewest, most arguments, result type or None for "same") for
        # the builtins of real arguments whose result needs no further check (sqrt, min),
        # False for every other callee; filled as calls are met
        self._real_calls: dict[S.Symbol, tuple | bool] = {}

    def report(self, rule: type[Rule], span: ir.Span, **args) -> None:
        self.ctx.report(rule(span, **args))

    # ------------------------------------------------------------------ declarations
    def run(self) -> None:
        # params first (each may only use earlier ones): every other declaration may use
        # any param, wherever it is declared
        for d in self.ctx.program.decls:
            if isinstance(d, ir.Param):
                self.param(d)
        for d in self.ctx.program.decls:
            if isinstance(d, ir.Domain):
                for iv in d.axes:
                    self.expect_real(iv.lo, "a domain bound")
                    self.expect_real(iv.hi, "a domain bound")
            elif isinstance(d, ir.ParticleSet):
                self.particle_set(d)
            elif isinstance(d, ir.Neighbours):
                self.expect_real(d.cutoff, "a cut-off")
                if d.skin is not None:
                    self.expect_real(d.skin, "a skin")
            elif isinstance(d, ir.Contact):
                sym = d.ann.get("symbol")
                if d.init is not None:
                    t = self.expr(d.init)
                    if sym is not None:
                        self.store(sym.type, d.init, t, f"contact variable '{d.name}'")
            elif isinstance(d, ir.UnitDef):
                self.expect_real(d.value, "a unit's value")
            elif isinstance(d, ir.Init):
                self.stmts(d.body)
            elif isinstance(d, ir.Timeloop):
                self.expect_real(d.dt, "the time step")
                if d.steps is not None:
                    self.expect_count(d.steps, "the number of steps")
                if d.until is not None:
                    self.expect_real(d.until, "the end time")
                self.stmts(d.body)

    def param(self, d: ir.Param) -> None:
        sym = d.ann.get("symbol")
        t = self.expr(d.value) if d.value is not None else None
        if sym is None:
            return
        if sym.type is None:
            # no kind stated: the kind of the value (its precision from the typespec)
            if t is not None and t.is_value:
                # `param mu: [1] = 1` is a scalar: integers only where the kind says so
                kind = T.SCALAR if t.kind == T.INTEGER else t.kind
                prec = d.type.precision if d.type is not None else None
                sym.type = T.make(kind, t.dim, precision=prec)
        elif d.value is not None:
            self.store(sym.type, d.value, t, f"param '{d.name}'")

    def particle_set(self, d: ir.ParticleSet) -> None:
        for lay in d.layouts:
            if lay.kind == "grid":
                for a in lay.args:
                    self.expect_count(a, "a grid count")
            else:
                for a in lay.args:
                    self.expect_real(a, "a spacing" if lay.kind == "box" else "a lattice constant")
            if lay.region is not None:
                for iv in lay.region.axes:
                    self.expect_real(iv.lo, "a region bound")
                    self.expect_real(iv.hi, "a region bound")
        props = self.table.properties.get(d.name, {})
        for p in d.props:
            sym = p.ann.get("symbol")
            if p.init is None:
                continue
            t = self.expr(p.init)
            if sym is None or props.get(p.name) is not sym:
                continue
            if sym.type is None:
                if t is None:
                    continue
                if t.kind in (T.SCALAR, T.INTEGER) or T.is_zero_literal(p.init):
                    sym.type = T.make(T.SCALAR, precision=p.type.precision if p.type else None)
                elif t.kind == T.VECTOR:
                    sym.type = T.Type(T.VECTOR, t.dim, precision=p.type.precision if p.type else None)
                else:
                    self.report(TypeMismatch, p.init.span,
                                message=f"property '{p.name}' cannot hold {t.describe()}")
            else:
                self.store(sym.type, p.init, t, f"property '{p.name}'")

    def expect_real(self, e: ir.Expr | None, what: str) -> None:
        t = self.expr(e)
        if t is not None and t.is_value and not t.is_numeric:
            self.report(TypeMismatch, e.span, message=f"{what} must be a scalar, got {t.describe()}")

    def expect_count(self, e: ir.Expr | None, what: str) -> None:
        t = self.expr(e)
        if t is None or not t.is_value:
            return
        if not t.is_numeric:
            self.report(TypeMismatch, e.span, message=f"{what} must be an integer, got {t.describe()}")
        elif isinstance(e, ir.Num) and isinstance(e.value, float) and not e.value.is_integer():
            self.report(TypeMismatch, e.span, message=f"{what} must be an integer, got {e.value!r}")

    def store(self, target: T.Type | None, value: ir.Expr, t: T.Type | None, what: str) -> None:
        """Check that a value of type ``t`` may be stored in ``what`` of type ``target``."""
        if target is None or t is None or not t.is_value or not target.is_value:
            return
        if T.assignable(target, t, T.is_zero_literal(value)):
            return
        if target.is_vector and t.is_vector:
            self.report(WrongVectorDimension, value.span,
                        message=f"{what} is {target.describe()}, the value {t.describe()}")
            return
        hint = ""
        if target.kind == T.INTEGER and t.kind == T.SCALAR:
            hint = " (use floor() or ceil() to round)"
        elif target.kind == T.SCALAR and t.is_vector:
            hint = " (norm() gives its length)"
        elif target.is_vector and t.is_numeric:
            hint = " (only the literal 0 stands for the zero vector)"
        self.report(TypeMismatch, value.span,
                    message=f"{what} is {target.describe()}, but the value is {t.describe()}{hint}")

    # ------------------------------------------------------------------ statements
    def stmts(self, body) -> None:
        for s in body:
            if isinstance(s, _Let):  # (most statements: here, without stmt()'s dispatch)
                # the local's type: checked against its declaration, or taken from its value
                t = self._expr(s.value, 0) if s.value is not None else None
                sym = s.ann.get("symbol")
                if sym is None or sym.node is not s:
                    continue
                if sym.type is not None:  # declared: let x: vector = ...
                    self.store(sym.type, s.value, t, f"local '{s.name}'")
                elif t is not None and t.kind in _VALUE_KINDS:  # (t.is_value, without the property call)
                    sym.type = t
            else:
                self.stmt(s)

    def stmt(self, s: ir.Stmt) -> None:
        if isinstance(s, ir.Let):
            self.stmts((s,))  # (a let is typed there)
        elif isinstance(s, ir.Assign):
            self.assign(s)
        elif isinstance(s, ir.If):
            self.condition(s.cond, "the condition of if")
            self.stmts(s.body)
            self.stmts(s.orelse)
        elif isinstance(s, (ir.Foreach, ir.Integrate)):
            self.stmts(s.body)
        elif isinstance(s, ir.Equation):
            t = self.expr(s.rhs)
            sym = s.ann.get("symbol")
            if sym is not None:
                self.store(sym.type, s.rhs, t, f"∂{s.target}/∂t")
        elif isinstance(s, ir.Every):
            self.expect_count(s.interval, "the interval of every")
            self.stmts(s.body)
        elif isinstance(s, ir.Output):
            for c in s.columns:
                t = self.expr(c.value)
                if t is not None and t.is_boolean:
                    self.report(TypeMismatch, c.value.span,
                                message=f"column '{c.name}' must be a number or a vector, got a boolean")

    def condition(self, e: ir.Expr, what: str) -> None:
        t = self.expr(e)
        if t is not None and t.is_value and not t.is_boolean:
            self.report(NonBooleanCondition, e.span, what=what, got=t.describe())

    def assign(self, s: ir.Assign) -> None:
        vt = self.expr(s.value)
        tt = self.expr(s.target)
        if vt is None or tt is None or not vt.is_value or not tt.is_value:
            return
        what = _target_words(s.target)
        if s.op == "=":
            self.store(tt, s.value, vt, what)
            return
        zero = T.is_zero_literal(s.value)
        if tt.is_boolean or vt.is_boolean:
            self.report(InvalidOperand, s.span, message=f"'{s.op}' is not defined for booleans")
        elif s.op in ("+=", "-="):
            if tt.is_vector != vt.is_vector and not (tt.is_vector and zero):
                self.report(VectorScalarMix, s.span, operation=_mix_words(s.op[0], tt, vt, s.op), hint="")
            elif tt.is_vector and not T.same_shape(tt, vt) and not zero:
                self.report(WrongVectorDimension, s.value.span,
                            message=f"{what} is {tt.describe()}, the value {vt.describe()}")
            elif tt.kind == T.INTEGER and vt.kind != T.INTEGER:
                self.store(tt, s.value, vt, what)
        else:  # *=, /=
            if vt.is_vector:
                self.report(InvalidOperand, s.span,
                            message=f"'{s.op}' by a vector is not defined; use · or × for products of vectors")
            elif tt.kind == T.INTEGER and (s.op == "/=" or vt.kind != T.INTEGER):
                self.report(TypeMismatch, s.span,
                            message=f"{what} is an integer; '{s.op}' by {vt.describe()} gives a scalar")

    # ------------------------------------------------------------------ expressions
    def expr(self, e: ir.Expr | None) -> T.Type | None:
        """Type ``e`` and everything in it, bottom-up; returns ``e``'s type."""
        if e is None:
            return None
        return self._expr(e, 0)

    def _expr(self, n, depth: int) -> T.Type | None:
        # Recursive, bottom-up, visiting children last to first as expr_iterative does (so
        # reports come in the same order); a call per inner node is much cheaper than an
        # explicit stack of (node, visited) pairs. Leaves (names, numbers, p.U) are typed
        # inline in their parent's loop: most nodes are leaves, and a call for each would
        # cost more than typing it. The parser bounds the depth; a deeper hand-built tree
        # goes to expr_iterative. Returns what ann["type"] now holds.
        c = type(n)  # (type(): an attribute load at a site of many classes is slower)
        if depth > _MAX_RECURSION and not (c is _Name or c is _Num or (c is _Attr and n.value.__class__ is _Name)):
            return self.expr_iterative(n)
        if c is _BinOp:  # the most common inner nodes first
            kids = (n.right, n.left)
        elif c is _Call:
            kids = n.args
            if len(kids) > 1:
                kids = kids[::-1]
        elif c is _Unary:
            kids = (n.operand,)
        elif c is _Name or c is _Num or (c is _Attr and n.value.__class__ is _Name):
            kids = (n,)  # a leaf at the top: the loop below types it
        else:
            get = _EXPR_CHILDREN.get(c)
            kids = get(n) if get is not None else tuple(n.children())
            if len(kids) > 1:
                kids = kids[::-1]
        a = b = None  # the types of the last two children typed (left and right of a BinOp)
        for k in kids:
            kc = type(k)
            if kc is _Name:
                ann = k.ann
                sym = ann.get("symbol")
                t = sym.type if sym is not None and "misused" not in ann else None
                if t is not None:
                    ann["type"] = t
                else:
                    t = ann.get("type")
            elif kc is _Num:  # (what num() gives)
                v = k.value
                t = _SCALAR_T if type(v) is float else _INTEGER_T if (
                    k.unit is None and isinstance(v, int) and type(v) is not bool) else _SCALAR_T
                k.ann["type"] = t
            elif kc is _Attr:
                base = k.value
                if base.__class__ is not _Name:
                    t = self._expr(k, depth + 1)
                else:  # p.U: the particle p, then the property
                    ann = base.ann
                    sym = ann.get("symbol")
                    if sym is not None and "misused" not in ann:
                        t = sym.type
                        if t is not None:
                            ann["type"] = t
                    ann = k.ann
                    prop = ann.get("symbol")
                    syms = ann.get("symbols")
                    if prop is not None and (not syms or (len(syms) == 1 and syms[0] is prop)):
                        t = prop.type  # p.U of one set: the property's type
                    else:
                        t = self.attr(k)
                    if t is not None:
                        ann["type"] = t
                    else:
                        t = ann.get("type")
            elif kc is _BinOp or isinstance(k, _Expr):
                t = self._expr(k, depth + 1)
            else:
                continue
            b = a
            a = t
        if c is _BinOp:
            # two plain real numbers (the shared SCALAR_T, INTEGER_T: declarations without a
            # precision get them): binop's result without its checks, none of which can fail
            if (a is _SCALAR_T or a is _INTEGER_T) and (b is _SCALAR_T or b is _INTEGER_T):
                op = n.op
                if op == "*" or op == "+" or op == "-":
                    t = _INTEGER_T if a is _INTEGER_T and b is _INTEGER_T else _SCALAR_T
                elif op == "/":
                    t = _SCALAR_T
                elif op == "^":
                    right = n.right
                    t = _INTEGER_T if a is _INTEGER_T and isinstance(right, ir.Num) and isinstance(
                        right.value, int) else _SCALAR_T
                elif op in _COMPARE_OPS:
                    t = _BOOLEAN_T
                else:
                    t = self.binop(n)
            else:
                t = self.binop(n)
        elif c is _Call:
            t = self.call(n)
        elif c is _Unary:
            # -x of a plain number: that number's type (what unary() gives)
            t = a if (a is _SCALAR_T or a is _INTEGER_T) and n.op != "not" else self.unary(n)
        elif c is _Name or c is _Num or c is _Attr and n.value.__class__ is _Name:
            return a  # a leaf at the top, typed in the loop
        elif c is _IfExp and a is _BOOLEAN_T and (b is _SCALAR_T or b is _INTEGER_T) and isinstance(
                n.cond, _Expr) and isinstance(n.then, _Expr) and isinstance(n.orelse, _Expr):
            # `x if c else y` of plain numbers (a, b: the condition's and then's types, typed
            # last): what ifexp() gives
            o = n.orelse.ann.get("type")
            if o is _SCALAR_T or o is _INTEGER_T:
                t = _INTEGER_T if b is _INTEGER_T and o is _INTEGER_T else _SCALAR_T
            else:
                t = self.ifexp(n)
        else:
            rule = self._type_rules
            if rule is None:
                rule = self._rules()
            f = rule.get(c)
            if f is not None:
                t = f(n)
            elif isinstance(n, _Expr):
                t = self.type_of(n)
            else:
                return n.ann.get("type")
        if t is not None:
            n.ann["type"] = t
            return t
        return n.ann.get("type")

    def _rules(self) -> dict:
        self._type_rules = {
            ir.Num: self.num, ir.Name: self.name, ir.Attr: self.attr, ir.Unary: self.unary,
            ir.BinOp: self.binop, ir.Call: self.call, ir.Diff: self.diff,
            ir.Reduction: self.reduction, ir.IfExp: self.ifexp,
        }
        return self._type_rules

    def expr_iterative(self, e: ir.Expr | None) -> T.Type | None:
        """``expr`` with an explicit stack, for any depth."""
        if e is None:
            return None
        kids_of = _EXPR_CHILDREN
        Expr = ir.Expr
        rule = self._type_rules
        if rule is None:
            rule = self._type_rules = {
                ir.Num: self.num, ir.Name: self.name, ir.Attr: self.attr, ir.Unary: self.unary,
                ir.BinOp: self.binop, ir.Call: self.call, ir.Diff: self.diff,
                ir.Reduction: self.reduction, ir.IfExp: self.ifexp,
            }
        stack: list[tuple[ir.Node, bool]] = [(e, False)]
        while stack:
            n, ready = stack.pop()
            if not ready:
                stack.append((n, True))
                get = kids_of.get(type(n))
                for c in (get(n) if get is not None else n.children()):
                    if isinstance(c, Expr):
                        stack.append((c, False))
                continue
            f = rule.get(type(n))  # by exact type: one dict look-up, not a chain of isinstance
            if f is not None:
                t = f(n)
            elif isinstance(n, Expr):
                t = self.type_of(n)
            else:
                continue
            if t is not None:
                n.ann["type"] = t
        return e.ann.get("type")

    _type_rules = None

    @staticmethod
    def num(n: ir.Num) -> T.Type:
        if isinstance(n.value, int) and not isinstance(n.value, bool) and n.unit is None:
            return T.INTEGER_T
        return T.SCALAR_T

    @staticmethod
    def name(n: ir.Name) -> T.Type | None:
        ann = n.ann
        sym = ann.get("symbol")
        if sym is None or ann.get("misused"):
            return None
        return sym.type

    def type_of(self, n: ir.Expr) -> T.Type | None:
        if isinstance(n, ir.Num):
            if isinstance(n.value, int) and not isinstance(n.value, bool) and n.unit is None:
                return T.INTEGER_T
            return T.SCALAR_T
        if isinstance(n, ir.Name):
            sym = n.ann.get("symbol")
            if sym is None or n.ann.get("misused"):
                return None
            return sym.type
        if isinstance(n, ir.Attr):
            return self.attr(n)
        if isinstance(n, ir.Unary):
            return self.unary(n)
        if isinstance(n, ir.BinOp):
            return self.binop(n)
        if isinstance(n, ir.Call):
            return self.call(n)
        if isinstance(n, ir.Diff):
            return self.diff(n)
        if isinstance(n, ir.Reduction):
            return self.reduction(n)
        if isinstance(n, ir.IfExp):
            return self.ifexp(n)
        return None

    @staticmethod
    def value_type(e: ir.Expr | None) -> T.Type | None:
        t = e.ann.get("type") if e is not None else None
        return t if t is not None and t.kind in _VALUE_KINDS else None  # (t.is_value)

    def attr(self, n: ir.Attr) -> T.Type | None:
        prop = n.ann.get("symbol")
        if prop is not None:
            syms = n.ann.get("symbols") or (prop,)
            types = [s.type for s in syms]
            if any(t is None for t in types):
                return None
            # q in a neighbour loop ranges over several sets: they must agree on the type
            odd = next((s for s, t in zip(syms, types) if not T.same_shape(t, types[0])), None)
            if odd is not None:
                self.report(TypeMismatch, attr_span(n),
                            message=f"property '{n.attr}' is {types[0].describe()} on '{syms[0].owner}' but "
                                    f"{odd.type.describe()} on '{odd.owner}', and '{n.value.id}' ranges over both"
                            if isinstance(n.value, ir.Name) else f"property '{n.attr}' differs between sets")
                return None
            return types[0]
        base = n.value
        if isinstance(base, ir.Name):
            bs = base.ann.get("symbol")
            if bs is None or bs.kind in (S.PARTICLE_VAR, S.SET) or base.ann.get("misused"):
                return None  # a property access resolve could not resolve (reported there)
        vt = self.value_type(base)
        if vt is None:
            return None
        span = attr_span(n)
        if not vt.is_vector:
            self.report(UnknownComponent, span,
                        message=f"'.{n.attr}': {vt.describe()} has no components")
            return None
        if n.attr not in ir.AXES:
            self.report(UnknownComponent, span,
                        message=f"'{n.attr}' is not a component of a vector (x, y, z)")
            return None
        if vt.dim is not None and ir.AXES.index(n.attr) >= vt.dim:
            self.report(UnknownComponent, span,
                        message=f"a {vt.dim}-component vector has no component '{n.attr}'")
            return None
        return T.SCALAR_T

    def unary(self, n: ir.Unary) -> T.Type | None:
        t = self.value_type(n.operand)
        if t is None:
            return None
        if n.op == "not":
            if not t.is_boolean:
                self.report(NonBooleanCondition, n.operand.span, what="the operand of not", got=t.describe())
                return None
            return T.BOOLEAN_T
        if t.is_boolean:
            self.report(InvalidOperand, n.span, message=f"unary '{n.op}' is not defined for booleans")
            return None
        return t.without_precision()

    def binop(self, n: ir.BinOp) -> T.Type | None:
        a, b = self.value_type(n.left), self.value_type(n.right)
        if a is None or b is None:
            return None
        op = n.op
        if op in ir.BOOL_OPS:
            for side, t in ((n.left, a), (n.right, b)):
                if not t.is_boolean:
                    self.report(NonBooleanCondition, side.span, what=f"an operand of '{op}'", got=t.describe())
                    return None
            return T.BOOLEAN_T
        if op in ir.COMPARE_OPS:
            if a.is_vector or b.is_vector:
                self.report(VectorComparison, n.span, left=a.describe(), right=b.describe(), op=op)
                return None
            if a.is_boolean or b.is_boolean:
                if a.is_boolean and b.is_boolean and op in ("==", "!="):
                    return T.BOOLEAN_T
                self.report(InvalidOperand, n.span,
                            message=f"cannot compare {a.describe()} and {b.describe()} with '{op}'")
                return None
            return T.BOOLEAN_T
        if a.is_boolean or b.is_boolean:
            self.report(InvalidOperand, n.span,
                        message=f"'{op}' is not defined for booleans (got {a.describe()} and {b.describe()})")
            return None
        if op in ("+", "-"):
            if a.is_vector and b.is_vector:
                return self.same_dim(n, a, b, "add" if op == "+" else "subtract")
            if a.is_vector or b.is_vector:
                self.report(VectorScalarMix, n.span, operation=_mix_words(op, a, b),
                            hint="; norm() gives the length of a vector")
                return None
            return T.join_numeric(a, b)
        if op == "*":
            if a.is_vector and b.is_vector:
                self.report(InvalidOperand, n.span,
                            message="the product of two vectors is written '·' (dot) or '×' (cross), not '*'")
                return None
            if a.is_vector or b.is_vector:
                return (a if a.is_vector else b).without_precision()
            return T.join_numeric(a, b)
        if op == "/":
            if b.is_vector:
                self.report(InvalidOperand, n.span, message=f"cannot divide {a.describe()} by a vector")
                return None
            return a.without_precision() if a.is_vector else T.SCALAR_T
        if op == "^":
            if a.is_vector or b.is_vector:
                self.report(InvalidOperand, n.span,
                            message="powers of vectors are not defined; write v · v or norm(v)^n")
                return None
            if a.kind == T.INTEGER and isinstance(n.right, ir.Num) and isinstance(n.right.value, int):
                return T.INTEGER_T
            return T.SCALAR_T
        if op in ir.VECTOR_OPS:
            word = "dot" if op == "·" else "cross"
            if not (a.is_vector and b.is_vector):
                self.report(InvalidOperand, n.span,
                            message=f"the {word} product '{op}' needs two vectors, got {a.describe()} and {b.describe()}"
                                    + ("; multiply numbers with '*'" if not a.is_vector and not b.is_vector else ""))
                return None
            v = self.same_dim(n, a, b, f"take the {word} product of")
            if v is None:
                return None
            if op == "·":
                return T.SCALAR_T
            return T.SCALAR_T if v.dim == 2 else T.vector(v.dim)
        return None

    def same_dim(self, n: ir.Expr, a: T.Type, b: T.Type, verb: str) -> T.Type | None:
        if not T.same_shape(a, b):
            self.report(WrongVectorDimension, n.span, message=f"cannot {verb} {a.describe()} and {b.describe()}")
            return None
        return T.vector(T.join_dims(a, b))

    def call(self, n: ir.Call) -> T.Type | None:
        ann = n.ann
        sym = ann.get("symbol")
        if sym is None or ann.get("misused"):
            return None
        rule = self._real_calls.get(sym)
        if rule is None:
            rule = self._real_calls[sym] = self._real_call_rule(sym)
        if rule:  # sqrt(x), min(a, b): the usual call, its result without the general checks
            fewest, most, result = rule
            args = n.args
            if fewest <= len(args) and (most is None or len(args) <= most):
                integers = True
                for a in args:
                    t = a.ann.get("type")
                    if t is None:
                        break
                    kind = t.kind
                    if kind == _SCALAR:
                        integers = False
                    elif kind != _INTEGER:
                        break
                else:  # every argument a real number
                    if result is not None:
                        return result
                    return _INTEGER_T if integers and args else _SCALAR_T  # "same"
        if sym.kind == S.EXTERN:
            return self.extern_call(n, sym)
        b: B.Builtin = sym.builtin
        if b is None or b.kind != B.FUNCTION:
            return None
        if not b.accepts(len(n.args)):
            self.report(WrongArgumentCount, n.span, func=n.func, expected=b.arity_text(), got=len(n.args))
            return None
        if b.result == "vec" and self.dim is not None and len(n.args) != self.dim:
            self.report(WrongVectorDimension, n.span,
                        message=f"vec() has {len(n.args)} components but the domain has {self.dim} axes")
            return None
        if b.args == _REAL_ARGS:  # sqrt(x), min(a, b): every argument a real number
            types = []
            for a in n.args:
                t = a.ann.get("type")
                if t is None or not (t.kind == _SCALAR or t.kind == _INTEGER):
                    break
                types.append(t)
            else:
                return b.result_type(types, self.dim)
        types: list[T.Type] = []
        ok = True
        for i, a in enumerate(n.args):
            kind = b.arg_kind(i)
            if kind == B.SET:
                s = a.ann.get("symbol")
                if isinstance(a, ir.Name) and s is not None and s.kind == S.SET:
                    a.ann["type"] = T.SET_T
                    continue
                if isinstance(a, ir.Name) and (s is None or a.ann.get("misused")):
                    ok = False  # an unknown set or another kind of name: reported by resolve
                    continue
                t = a.ann.get("type")
                self.report(WrongArgumentType, a.span, func=n.func, expected="a particle set", index=i + 1,
                            got=t.describe() if t is not None else "an expression", hint="")
                ok = False
                continue
            t = self.value_type(a)
            if t is None:
                ok = False
                continue
            want_vector = kind == B.VECTOR
            if t.is_vector != want_vector or t.is_boolean:
                hint = ""
                if n.func == "norm" and not t.is_vector:
                    hint = "; abs() gives the magnitude of a scalar"
                elif not want_vector and t.is_vector:
                    hint = "; norm() gives the length of a vector"
                self.report(WrongArgumentType, a.span, func=n.func,
                            expected="a vector" if want_vector else "a scalar", index=i + 1,
                            got=t.describe(), hint=hint)
                ok = False
                continue
            types.append(t)
        if not ok:
            return None
        vdims = {t.dim for t in types if t.is_vector and t.dim is not None}
        if len(vdims) > 1:
            self.report(WrongVectorDimension, n.span,
                        message=f"{n.func}() of vectors of different dimensions ({', '.join(map(str, sorted(vdims)))})")
            return None
        return b.result_type(types, self.dim)

    @staticmethod
    def _real_call_rule(sym: S.Symbol) -> tuple | bool:
        """call()'s shortcut for calls of ``sym`` (see ``_real_calls``): what
        result_type() gives for real arguments, where the general path checks nothing
        more (no vec(): its count is checked against the domain)."""
        b = sym.builtin
        if sym.kind != S.BUILTIN or b is None or b.kind != B.FUNCTION or b.args != _REAL_ARGS:
            return False
        if b.result == "scalar":
            return (b.min_args, b.max_args, T.SCALAR_T)
        if b.result == "integer":
            return (b.min_args, b.max_args, T.INTEGER_T)
        if b.result == "same":
            return (b.min_args, b.max_args, None)
        return False

    def extern_call(self, n: ir.Call, sym: S.Symbol) -> T.Type | None:
        d: ir.Extern = sym.node
        if len(n.args) != len(d.params):
            k = len(d.params)
            self.report(WrongArgumentCount, n.span, func=n.func,
                        expected=f"{k} argument{'s' * (k != 1)}", got=len(n.args))
            return None
        ok = True
        for i, (a, p) in enumerate(zip(n.args, d.params)):
            t = self.value_type(a)
            if t is None:
                ok = False
                continue
            want = T.from_spec(p.type, self.dim)
            if not T.assignable(want, t, T.is_zero_literal(a) and want.is_vector):
                self.report(WrongArgumentType, a.span, func=n.func, expected=want.describe(), index=i + 1,
                            got=t.describe(), hint=f" (parameter '{p.name}')")
                ok = False
        if not ok:
            return None
        return T.from_spec(d.result, self.dim)

    def diff(self, n: ir.Diff) -> T.Type | None:
        t = self.value_type(n.operand)
        if t is None:
            return None
        word = DIFF_WORDS.get(n.op, n.op) + ((n.axis or "") if n.op == "partial" else "")
        sym = n.operand.ann.get("symbol")
        if sym is None or sym.kind != S.PROPERTY:
            what = sym.kind_word if sym is not None else "an expression"
            self.report(InvalidDifferentialOperand, n.operand.span,
                        message=f"{word} applies to a property of a particle set (a field), not to {_article(what)}")
            return None
        pos = self.table.property(sym.owner or "", "pos")
        dim = pos.type.dim if pos is not None and pos.type is not None else self.dim
        if n.op == "lap":
            return T.vector(t.dim) if t.is_vector else T.SCALAR_T
        if n.op == "grad":
            if t.is_vector:
                self.report(InvalidDifferentialOperand, n.span,
                            message=f"∇ of the vector field '{sym.name}' is a tensor, which ppme has no type for; "
                                    "take ∇ of its components or ∇· for the divergence")
                return None
            return T.vector(dim)
        if n.op == "div":
            if not t.is_vector:
                self.report(InvalidDifferentialOperand, n.span,
                            message=f"∇· (divergence) needs a vector field, '{sym.name}' is {t.describe()}; "
                                    "∇² is the Laplacian of a scalar")
                return None
            return T.SCALAR_T
        if n.op == "partial":
            if n.axis not in ir.AXES or (dim is not None and ir.AXES.index(n.axis) >= dim):
                self.report(InvalidDifferentialOperand, n.span,
                            message=f"∂/∂{n.axis}: the domain of '{sym.owner}' has no axis '{n.axis}'")
                return None
            return T.vector(t.dim) if t.is_vector else T.SCALAR_T
        return None

    def reduction(self, n: ir.Reduction) -> T.Type | None:
        if n.op == "count":
            return T.INTEGER_T
        t = self.value_type(n.expr)
        if t is None:
            return None
        if t.is_boolean:
            self.report(InvalidOperand, n.span, message=f"{n.op}() of booleans; count(p in SET) counts particles")
            return None
        if n.op in ("min", "max") and t.is_vector:
            self.report(InvalidOperand, n.span,
                        message=f"{n.op}() of vectors is not defined; reduce a scalar such as norm(...)")
            return None
        if t.is_vector:
            return T.vector(t.dim)
        if n.op == "mean":
            return T.SCALAR_T
        return T.INTEGER_T if t.kind == T.INTEGER else T.SCALAR_T

    def ifexp(self, n: ir.IfExp) -> T.Type | None:
        c = self.value_type(n.cond)
        a, b = self.value_type(n.then), self.value_type(n.orelse)
        if c is not None and not c.is_boolean:
            self.report(NonBooleanCondition, n.cond.span, what="the condition of an if-expression", got=c.describe())
            return None
        if c is None or a is None or b is None:
            return None
        if a.is_numeric and b.is_numeric:
            return T.join_numeric(a, b)
        if a.is_vector and (b.is_vector or T.is_zero_literal(n.orelse)) and T.same_shape(a, b if b.is_vector else a):
            return T.vector(T.join_dims(a, b) if b.is_vector else a.dim)
        if b.is_vector and T.is_zero_literal(n.then):
            return T.vector(b.dim)
        if a.is_boolean and b.is_boolean:
            return T.BOOLEAN_T
        self.report(TypeMismatch, n.span,
                    message=f"the branches of the if-expression differ: {a.describe()} and {b.describe()}")
        return None


def _mix_words(op: str, left: T.Type, right: T.Type, spelled: str | None = None) -> str:
    """'add a scalar to a 2-component vector', 'subtract a vector from a scalar'."""
    how = f" with '{spelled}'" if spelled else ""
    if op == "+":
        return f"add {right.describe()} to {left.describe()}{how}"
    return f"subtract {right.describe()} from {left.describe()}{how}"


def _article(w: str) -> str:
    return w if w.startswith(("a ", "an ")) else ("an " if w[0] in "aeiou" else "a ") + w


def _target_words(t: ir.Expr) -> str:
    if isinstance(t, ir.Name):
        sym = t.ann.get("symbol")
        return f"{sym.kind_word if sym else 'variable'} '{t.id}'"
    if isinstance(t, ir.Attr):
        if t.ann.get("symbol") is not None:
            return f"property '{t.attr}'"
        return f"component '{t.attr}'"
    return "the target"
