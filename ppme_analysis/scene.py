"""What a scene fixes, in SI: parameter values, domains, particle counts and spacings,
neighbour cut-offs, the time step, and the ranges of every scalar input.

A *scene* is one concrete program with its values. The stability pass checks time steps
against it; the accuracy pass samples expressions over its ranges. Nothing here runs the
program: values come from declarations, initial values and the ``init`` block only.

Use::

    from ppme_analysis import scene
    sc = scene.evaluate(ctx)            # or scene.evaluate(program); cached on the program
    sc.params["Du"]                     # 2e-05 (SI float; vectors are tuples of floats)
    sc.sets["c"].count, sc.sets["c"].h  # 65536, 0.009765625
    sc.dt, sc.steps                     # 1.0, 5000
    sc.ranges("c")["U"]                 # Range(0.495, 1.0): initial values of U over set c
    sc.value(expr, env)                 # a point value of an IR expression
    sc.interval(expr, env)              # a Range (or tuple of Ranges for a vector)
    sc.local_ranges(loop)               # ranges of a loop's locals: δ ∈ [0, 2R] in the DEM

Ranges describe the *initial* state (declared initial values, then the ``init`` blocks);
positions range over their domain, ``random()`` over [0, 1], ``gauss()`` and anything the
scene cannot bound over (-inf, inf).

Values are SI when the units pass has run (it sets ``ann["si_factor"]`` on literals with
units); without it a literal counts as its written number (angles in ``deg`` and the
program's own ``unit`` definitions are still converted, by a small table). Only
``math`` is used: the linter's start-up must not pay for sympy, numba or pint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from . import ir

Value = Any  # float | bool | tuple[float, ...] in point mode; Range | tuple[Range, ...]


class SceneError(Exception):
    """An expression whose value the scene does not fix (a name with no value, a
    differential operator, a division by zero ...)."""


# What evaluating a half-written or absurd program may raise: each means "no value here".
# RecursionError: an expression nested deeper than Python's stack (a generated file).
_EVAL_ERRORS = (SceneError, ArithmeticError, ValueError, TypeError, IndexError, KeyError,
                AttributeError, RecursionError)


# --------------------------------------------------------------------------- intervals


INF = math.inf


def _mul0(a: float, b: float) -> float:
    # 0 · ∞ counts as 0 in interval products: the zero end is an attained value.
    if a == 0 or b == 0:
        return 0.0
    return a * b


@dataclass(frozen=True)
class Range:
    """A closed interval [lo, hi] of reals (ends may be ±inf)."""

    lo: float
    hi: float

    @staticmethod
    def point(x: float) -> "Range":
        return Range(float(x), float(x))

    @staticmethod
    def hull_of(items: Iterable["Range"]) -> "Range":
        items = list(items)
        return Range(min(r.lo for r in items), max(r.hi for r in items))

    @property
    def width(self) -> float:
        return self.hi - self.lo

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lo) and math.isfinite(self.hi)

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi

    def hull(self, other: "Range") -> "Range":
        return Range(min(self.lo, other.lo), max(self.hi, other.hi))

    def __add__(self, o: "Range") -> "Range":
        return Range(self.lo + o.lo, self.hi + o.hi)

    def __sub__(self, o: "Range") -> "Range":
        return Range(self.lo - o.hi, self.hi - o.lo)

    def __neg__(self) -> "Range":
        return Range(-self.hi, -self.lo)

    def __mul__(self, o: "Range") -> "Range":
        ps = [_mul0(a, b) for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        return Range(min(ps), max(ps))

    def __truediv__(self, o: "Range") -> "Range":
        if o.lo <= 0 <= o.hi:
            if o.lo == o.hi == 0:
                raise SceneError("division by zero")
            if o.lo == 0:
                return self * Range(1 / o.hi, INF)
            if o.hi == 0:
                return self * Range(-INF, 1 / o.lo)
            return Range(-INF, INF)
        return self * Range(1 / o.hi, 1 / o.lo)

    def ipow(self, n: int) -> "Range":
        if n == 0:
            return Range(1.0, 1.0)
        if n < 0:
            return Range(1.0, 1.0) / self.ipow(-n)
        a, b = _pow_safe(self.lo, n), _pow_safe(self.hi, n)
        if n % 2 == 1:
            return Range(a, b)
        if self.lo <= 0 <= self.hi:
            return Range(0.0, max(a, b))
        return Range(min(a, b), max(a, b))

    def fpow(self, p: float) -> "Range":
        """x^p for a non-integer exponent: defined for x ≥ 0."""
        if self.hi < 0:
            raise SceneError("fractional power of a negative number")
        lo = max(self.lo, 0.0)
        if p > 0:
            return Range(lo**p, _pow_safe(self.hi, p))
        a = INF if lo == 0 else lo**p
        b = INF if self.hi == 0 else self.hi**p
        return Range(min(a, b), max(a, b))

    def __repr__(self) -> str:
        return f"Range({self.lo:g}, {self.hi:g})"


def _pow_safe(x: float, p: float) -> float:
    try:
        return x**p
    except OverflowError:
        return INF if x > 0 or p % 2 == 0 else -INF


def _monotone(f: Callable[[float], float], r: Range, increasing: bool = True) -> Range:
    a, b = _apply(f, r.lo), _apply(f, r.hi)
    return Range(a, b) if increasing else Range(b, a)


def _apply(f, x):
    try:
        return f(x)
    except OverflowError:
        return INF
    except ValueError:
        raise SceneError(f"{f.__name__} outside its domain") from None


def _sin_range(r: Range) -> Range:
    if not r.bounded or r.width >= 2 * math.pi:
        return Range(-1.0, 1.0)
    vals = [math.sin(r.lo), math.sin(r.hi)]
    # the extrema inside: sin = 1 at π/2 + 2kπ, -1 at -π/2 + 2kπ
    k = math.ceil((r.lo - math.pi / 2) / (2 * math.pi))
    if math.pi / 2 + 2 * k * math.pi <= r.hi:
        vals.append(1.0)
    k = math.ceil((r.lo + math.pi / 2) / (2 * math.pi))
    if -math.pi / 2 + 2 * k * math.pi <= r.hi:
        vals.append(-1.0)
    return Range(min(vals), max(vals))


# --------------------------------------------------------------------------- the two algebras


class _PointAlgebra:
    """Plain floats (the scene's values)."""

    interval = False

    def const(self, x: float) -> float:
        return float(x)

    def add(self, a, b):
        return a + b

    def sub(self, a, b):
        return a - b

    def mul(self, a, b):
        return a * b

    def div(self, a, b):
        if b == 0:
            raise SceneError("division by zero")
        return a / b

    def neg(self, a):
        return -a

    def pow(self, a, b):
        try:
            r = a**b
        except ZeroDivisionError:
            raise SceneError("division by zero") from None
        except OverflowError:
            return INF
        if isinstance(r, complex):
            raise SceneError("fractional power of a negative number")
        return float(r)

    def compare(self, op, a, b):
        return {
            "<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b,
        }[op]

    def func(self, name: str, args: list):
        f = _POINT_FUNCS.get(name)
        if f is None:
            raise SceneError(f"no value for {name}()")
        try:
            return float(f(*args))
        except (ValueError, ZeroDivisionError):
            raise SceneError(f"{name}() outside its domain") from None
        except OverflowError:
            return INF

    def random(self):
        raise SceneError("random() has no single value")

    def gauss(self):
        raise SceneError("gauss() has no single value")

    def hull(self, a, b):
        raise SceneError("a conditional value has no single value")

    def unknown(self, why: str):
        raise SceneError(why)


_POINT_FUNCS: dict[str, Callable] = {
    "sqrt": math.sqrt, "cbrt": lambda x: math.copysign(abs(x) ** (1 / 3), x),
    "exp": math.exp, "expm1": math.expm1, "log": math.log, "log1p": math.log1p,
    "log2": math.log2, "log10": math.log10, "pow": math.pow, "hypot": math.hypot,
    "fma": lambda a, b, c: a * b + c, "sin": math.sin, "cos": math.cos, "tan": math.tan,
    "asin": math.asin, "acos": math.acos, "atan": math.atan, "atan2": math.atan2,
    "sinh": math.sinh, "cosh": math.cosh, "tanh": math.tanh, "abs": abs, "fabs": abs,
    "min": min, "max": max, "floor": math.floor, "ceil": math.ceil,
}


class _IntervalAlgebra:
    """Ranges: what every value of an expression may be."""

    interval = True

    def const(self, x: float) -> Range:
        return Range.point(x)

    def add(self, a, b):
        return a + b

    def sub(self, a, b):
        return a - b

    def mul(self, a, b):
        return a * b

    def div(self, a, b):
        return a / b

    def neg(self, a):
        return -a

    def pow(self, a: Range, b: Range) -> Range:
        if b.lo == b.hi:
            p = b.lo
            if p == int(p):
                return a.ipow(int(p))
            return a.fpow(p)
        if a.lo > 0:  # x^y = exp(y log x), monotone in each argument
            vals = [_pow_safe(x, y) for x in (a.lo, a.hi) for y in (b.lo, b.hi)]
            return Range(min(vals), max(vals))
        return Range(-INF, INF)

    def compare(self, op, a, b):
        return None  # undecided: an interval comparison is rarely certain

    def func(self, name: str, args: list) -> Range:
        r = args[0] if args else None
        if name == "sqrt":
            if r.hi < 0:
                raise SceneError("sqrt of a negative number")
            return _monotone(math.sqrt, Range(max(r.lo, 0.0), r.hi))
        if name == "cbrt":
            return _monotone(_POINT_FUNCS["cbrt"], r)
        if name in ("exp", "expm1", "atan", "sinh", "tanh", "floor", "ceil"):
            return _monotone(_POINT_FUNCS[name], r)
        if name in ("log", "log2", "log10", "log1p"):
            edge = -1.0 if name == "log1p" else 0.0
            if r.hi <= edge:
                raise SceneError(f"{name} of a number ≤ {edge:g}")
            lo = -INF if r.lo <= edge else _POINT_FUNCS[name](r.lo)
            return Range(lo, _POINT_FUNCS[name](r.hi) if math.isfinite(r.hi) else INF)
        if name in ("asin", "acos"):
            c = Range(max(r.lo, -1.0), min(r.hi, 1.0))
            if c.lo > c.hi:
                raise SceneError(f"{name} outside [-1, 1]")
            return _monotone(_POINT_FUNCS[name], c, increasing=name == "asin")
        if name == "sin":
            return _sin_range(r)
        if name == "cos":
            return _sin_range(r + Range.point(math.pi / 2))
        if name == "tan":
            if r.bounded and math.floor(r.lo / math.pi - 0.5) == math.floor(r.hi / math.pi - 0.5):
                return _monotone(math.tan, r)
            return Range(-INF, INF)
        if name == "cosh":
            a = _abs(r)
            return Range(_apply(math.cosh, a.lo), _apply(math.cosh, a.hi))
        if name in ("abs", "fabs"):
            return _abs(r)
        if name == "min":
            return Range(min(a.lo for a in args), min(a.hi for a in args))
        if name == "max":
            return Range(max(a.lo for a in args), max(a.hi for a in args))
        if name == "hypot":
            return self.func("sqrt", [args[0].ipow(2) + args[1].ipow(2)])
        if name == "pow":
            return self.pow(args[0], args[1])
        if name == "fma":
            return args[0] * args[1] + args[2]
        if name == "atan2":
            return Range(-math.pi, math.pi)
        raise SceneError(f"no range for {name}()")

    def random(self):
        return Range(0.0, 1.0)

    def gauss(self):
        return Range(-INF, INF)

    def hull(self, a, b):
        return _hull_values(a, b)

    def unknown(self, why: str):
        return Range(-INF, INF)


def _abs(r: Range) -> Range:
    if r.lo >= 0:
        return r
    if r.hi <= 0:
        return -r
    return Range(0.0, max(-r.lo, r.hi))


def _hull_values(a, b):
    if isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b):
        return tuple(x.hull(y) for x, y in zip(a, b))
    if isinstance(a, Range) and isinstance(b, Range):
        return a.hull(b)
    if isinstance(a, tuple) and isinstance(b, Range):
        return tuple(x.hull(b) for x in a)
    if isinstance(b, tuple) and isinstance(a, Range):
        return tuple(a.hull(y) for y in b)
    raise SceneError("incompatible values")


POINT = _PointAlgebra()
INTERVAL = _IntervalAlgebra()


# --------------------------------------------------------------------------- units


# The fallback when the units pass has not annotated a literal: SI coherent names count 1,
# plus the few non-coherent names scenes use (angles, mass and length prefixes).
_UNIT_FACTORS = {
    "deg": math.pi / 180, "degree": math.pi / 180, "degrees": math.pi / 180,
    "rad": 1.0, "radian": 1.0, "turn": 2 * math.pi,
    "g": 1e-3, "gram": 1e-3, "mg": 1e-6, "ug": 1e-9, "µg": 1e-9, "t": 1e3,
    "mm": 1e-3, "cm": 1e-2, "km": 1e3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9, "pm": 1e-12,
    "angstrom": 1e-10, "Å": 1e-10,
    "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9, "ps": 1e-12, "fs": 1e-15,
    "min": 60.0, "h": 3600.0, "hour": 3600.0, "day": 86400.0,
    "kN": 1e3, "mN": 1e-3, "kJ": 1e3, "kPa": 1e3, "MPa": 1e6, "GPa": 1e9, "bar": 1e5,
    "L": 1e-3, "l": 1e-3, "mL": 1e-6, "eV": 1.602176634e-19, "kcal": 4184.0, "cal": 4.184,
}


def unit_factor(unit: ir.Unit | None, user_units: dict[str, float] | None = None) -> float:
    """The SI factor of a unit as written: the units pass's ``ann["si_factor"]`` when it
    set one, else the scale times the fallback table (unknown names count 1)."""
    if unit is None:
        return 1.0
    f = unit.ann.get("si_factor")
    if f is not None:
        return float(f)
    dim = unit.ann.get("dim")  # a dims.Dim from the units pass carries its SI scale
    if getattr(dim, "scale", None) is not None:
        return float(dim.scale)
    factor = float(unit.scale)
    for name, exp in unit.terms:
        base = (user_units or {}).get(name, _UNIT_FACTORS.get(name, 1.0))
        factor *= base ** float(exp)
    return factor


# --------------------------------------------------------------------------- evaluation


_VECTOR_COMPONENTS = {"x": 0, "y": 1, "z": 2}
_REDUCTIONS = ("sum", "mean", "min", "max", "count")


class Evaluator:
    """Evaluates IR expressions and statements over a scene.

    ``env`` maps local names to values and ``"p.U"`` to the property U of the particle
    bound to loop variable p. Names not in ``env`` are params (evaluated on demand).
    """

    def __init__(self, scene: "Scene", algebra, env: dict[str, Value] | None = None):
        self.scene = scene
        self.alg = algebra
        self.env: dict[str, Value] = dict(env or {})

    # expressions -------------------------------------------------------------
    def eval(self, e: ir.Expr) -> Value:
        m = getattr(self, "_e_" + type(e).__name__, None)
        if m is None:
            raise SceneError(f"cannot evaluate {type(e).__name__}")
        return m(e)

    def _e_Num(self, e: ir.Num):
        f = e.ann.get("si_factor")
        if f is None:
            f = unit_factor(e.unit, self.scene.user_units)
        return self.alg.const(float(e.value) * float(f))

    def _e_Name(self, e: ir.Name):
        if e.id in self.env:
            return self.env[e.id]
        if e.id in self.scene._param_nodes:
            v = self.scene._param_value(e.id)
            return _lift(self.alg, v)
        if e.id in ("π", "pi") and e.id not in self.scene._param_nodes:
            return self.alg.const(math.pi)
        return self.alg.unknown(f"{e.id} has no value in the scene")

    def _e_Attr(self, e: ir.Attr):
        if isinstance(e.value, ir.Name):
            key = f"{e.value.id}.{e.attr}"
            if key in self.env:
                return self.env[key]
        if e.attr in _VECTOR_COMPONENTS:
            v = self.eval(e.value)
            if isinstance(v, tuple):
                i = _VECTOR_COMPONENTS[e.attr]
                if i < len(v):
                    return v[i]
        return self.alg.unknown(f"{ir_text(e)} has no value in the scene")

    def _e_Unary(self, e: ir.Unary):
        v = self.eval(e.operand)
        if e.op == "not":
            if self.alg.interval:
                return None
            return not v
        if e.op == "+":
            return v
        return _map(self.alg.neg, v)

    def _e_BinOp(self, e: ir.BinOp):
        op = e.op
        if op in ir.BOOL_OPS:
            a = self.eval(e.left)
            if not self.alg.interval:
                if op == "and":
                    return bool(a) and bool(self.eval(e.right))
                return bool(a) or bool(self.eval(e.right))
            return None
        a, b = self.eval(e.left), self.eval(e.right)
        if op in ir.COMPARE_OPS:
            if isinstance(a, tuple) or isinstance(b, tuple):
                raise SceneError("comparison of vectors")
            return self.alg.compare(op, a, b)
        alg = self.alg
        # `x·x` and `x x` are squares: an interval of them is never negative
        same = e.left == e.right
        if op == "·":
            return _dot(alg, a, b, same)
        if op == "×":
            return _cross(alg, a, b)
        if op in ("+", "-"):
            f = alg.add if op == "+" else alg.sub
            if isinstance(a, tuple) and isinstance(b, tuple):
                if len(a) != len(b):
                    raise SceneError("vectors of different lengths")
                return tuple(f(x, y) for x, y in zip(a, b))
            if isinstance(a, tuple) or isinstance(b, tuple):
                # `v = 0` style: a scalar zero added to a vector is the zero vector
                s, v = (b, a) if isinstance(a, tuple) else (a, b)
                return tuple(f(x, s) if v is a else f(s, x) for x in v)
            return f(a, b)
        if op == "*":
            if isinstance(a, tuple) and isinstance(b, tuple):
                raise SceneError("product of two vectors (use · or ×)")
            if isinstance(a, tuple):
                return tuple(alg.mul(x, b) for x in a)
            if isinstance(b, tuple):
                return tuple(alg.mul(a, x) for x in b)
            if same and alg.interval:
                return a.ipow(2)
            return alg.mul(a, b)
        if op == "/":
            if isinstance(b, tuple):
                raise SceneError("division by a vector")
            if isinstance(a, tuple):
                return tuple(alg.div(x, b) for x in a)
            return alg.div(a, b)
        if op == "^":
            if isinstance(b, tuple):
                raise SceneError("vector exponent")
            if isinstance(a, tuple):
                return tuple(alg.pow(x, b) for x in a)
            return alg.pow(a, b)
        raise SceneError(f"operator {op}")

    def _e_Call(self, e: ir.Call):
        alg = self.alg
        name = e.func
        if name == "random" and not e.args:
            return alg.random()
        if name == "gauss" and not e.args:
            return alg.gauss()
        if name == "removed":
            s = self.scene.sets.get(e.args[0].id if e.args and isinstance(e.args[0], ir.Name) else "")
            if alg.interval and s is not None and s.count is not None:
                return Range(0.0, float(s.count))
            return alg.unknown("removed() depends on the run")
        args = [self.eval(a) for a in e.args]
        if name == "vec":
            if not 2 <= len(args) <= 3 or any(isinstance(a, tuple) for a in args):
                raise SceneError("vec() takes 2 or 3 scalars")
            return tuple(args)
        if name == "dot":
            return _dot(alg, *args, same=len(e.args) == 2 and e.args[0] == e.args[1])
        if name == "cross":
            return _cross(alg, *args)
        if name == "norm":
            return alg.func("sqrt", [_dot(alg, args[0], args[0], True)])
        if name == "normalize":
            if alg.interval:
                return tuple(Range(-1.0, 1.0) for _ in args[0])  # a unit vector
            n = alg.func("sqrt", [_dot(alg, args[0], args[0], True)])
            return tuple(alg.div(x, n) for x in args[0])
        if name in ("abs", "fabs", "min", "max") and any(isinstance(a, tuple) for a in args):
            if len(args) == 1:
                return tuple(alg.func(name, [x]) for x in args[0])
            raise SceneError(f"{name}() of vectors")
        if any(isinstance(a, tuple) for a in args):
            raise SceneError(f"{name}() of a vector")
        if name in self.scene._param_nodes:
            raise SceneError(f"{name} is not a function")
        return alg.func(name, args)

    def _e_Diff(self, e: ir.Diff):
        return self.alg.unknown("a differential operator has no value in the scene")

    def _e_IfExp(self, e: ir.IfExp):
        c = self.eval(e.cond)
        if c is None:  # undecided (interval mode)
            return self.alg.hull(self.eval(e.then), self.eval(e.orelse))
        return self.eval(e.then) if c else self.eval(e.orelse)

    def _e_Reduction(self, e: ir.Reduction):
        if not self.alg.interval:
            raise SceneError("a reduction has no value before the run")
        s = self.scene.sets.get(e.set)
        if s is None:
            return self.alg.unknown(f"no set {e.set}")
        n = float(s.count) if s.count is not None else INF
        if e.op == "count":
            return Range(n, n) if s.count is not None else Range(0.0, INF)
        inner = Evaluator(self.scene, self.alg, self.env)
        inner.env.update(self.scene._particle_env(s, e.var))
        v = inner.eval(e.expr)
        if e.op == "sum":
            # n terms, each inside r: the sum lies in [n·lo, n·hi]
            count = Range(n, n) if s.count is not None else Range(0.0, INF)
            return _map(lambda r: r * count, v)
        return v  # mean, min and max of values in a range lie in that range

    # statements --------------------------------------------------------------
    def exec(self, stmts: Iterable[ir.Stmt]) -> None:
        """Run statements in point mode (no loops): lets, assignments, ifs."""
        for s in stmts:
            if isinstance(s, ir.Let):
                self.env[s.name] = self.eval(s.value)
            elif isinstance(s, ir.Assign):
                key = _target_key(s.target)
                if key is None:
                    raise SceneError("assignment to an unsupported target")
                v = self.eval(s.value)
                if s.op != "=":
                    if key not in self.env:
                        raise SceneError(f"{key} has no value")
                    v = _compound(self.alg, s.op, self.env[key], v)
                self.env[key] = v
            elif isinstance(s, ir.If):
                c = self.eval(s.cond)
                if c is None:
                    raise SceneError("undecided condition")
                self.exec(s.body if c else s.orelse)
            else:
                raise SceneError(f"cannot run {type(s).__name__}")


def _target_key(t: ir.Expr) -> str | None:
    if isinstance(t, ir.Name):
        return t.id
    if isinstance(t, ir.Attr) and isinstance(t.value, ir.Name):
        return f"{t.value.id}.{t.attr}"
    return None


def _compound(alg, op: str, old, v):
    f = {"+=": alg.add, "-=": alg.sub, "*=": alg.mul, "/=": alg.div}[op]
    if isinstance(old, tuple) and isinstance(v, tuple):
        return tuple(f(a, b) for a, b in zip(old, v))
    if isinstance(old, tuple):
        return tuple(f(a, v) for a in old)
    if isinstance(v, tuple):
        if op in ("+=", "-="):
            return tuple(f(old, b) for b in v)
        raise SceneError("scalar times a vector assigned to a scalar")
    return f(old, v)


def _map(f, v):
    return tuple(f(x) for x in v) if isinstance(v, tuple) else f(v)


def _lift(alg, v):
    if isinstance(v, tuple):
        return tuple(alg.const(x) for x in v)
    return alg.const(v)


def _dot(alg, a, b, same: bool = False):
    if not (isinstance(a, tuple) and isinstance(b, tuple)) or len(a) != len(b):
        raise SceneError("dot product needs two vectors of one length")
    if same and alg.interval:
        terms = [x.ipow(2) for x in a]
    else:
        terms = [alg.mul(x, y) for x, y in zip(a, b)]
    acc = terms[0]
    for t in terms[1:]:
        acc = alg.add(acc, t)
    return acc


def _cross(alg, a, b):
    if not (isinstance(a, tuple) and isinstance(b, tuple)) or len(a) != 3 or len(b) != 3:
        raise SceneError("cross product needs two 3-vectors")
    m, s = alg.mul, alg.sub
    return (s(m(a[1], b[2]), m(a[2], b[1])), s(m(a[2], b[0]), m(a[0], b[2])),
            s(m(a[0], b[1]), m(a[1], b[0])))


def ir_text(e: ir.Node) -> str:
    """A short source-like rendering of an expression, for messages."""
    if isinstance(e, ir.Num):
        return f"{e.value:g}" if isinstance(e.value, float) else str(e.value)
    if isinstance(e, ir.Name):
        return e.id
    if isinstance(e, ir.Attr):
        return f"{ir_text(e.value)}.{e.attr}"
    if isinstance(e, ir.Unary):
        return f"-{ir_text(e.operand)}" if e.op == "-" else f"{e.op} {ir_text(e.operand)}"
    if isinstance(e, ir.BinOp):
        op = " " if e.op == "*" else f" {e.op} "
        return f"({ir_text(e.left)}{op}{ir_text(e.right)})"
    if isinstance(e, ir.Call):
        return f"{e.func}({', '.join(ir_text(a) for a in e.args)})"
    if isinstance(e, ir.Diff):
        return {"lap": "∇²", "grad": "∇", "div": "∇·"}.get(e.op, "∂") + ir_text(e.operand)
    return type(e).__name__


# --------------------------------------------------------------------------- the scene


@dataclass
class DomainInfo:
    """A domain's extents in SI and its boundary on every axis (``open`` when unstated)."""

    name: str
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    boundaries: tuple[str, ...]
    span: ir.Span = ir.NOSPAN

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def extents(self) -> tuple[float, ...]:
        return tuple(h - lo for lo, h in zip(self.lo, self.hi))

    @property
    def periodic_axes(self) -> tuple[int, ...]:
        return tuple(i for i, b in enumerate(self.boundaries) if b == "periodic")


@dataclass
class LayoutInfo:
    """One layout of a set: its kind, the particles it places and their spacing per axis."""

    kind: str
    count: int | None
    spacing: tuple[float, ...] | None  # per axis (grid: L/n; lattice: a; box: spacing)
    lattice: str | None = None
    nearest: float | None = None  # nearest-neighbour distance (lattice)


@dataclass
class PropInfo:
    name: str
    kind: str  # scalar | vector | integer
    range: Any = None  # Range, or a tuple of Ranges for a vector; None when unknown


@dataclass
class SetInfo:
    name: str
    domain: str
    dim: int | None
    layouts: list[LayoutInfo]
    immobile: bool
    props: dict[str, PropInfo]
    span: ir.Span = ir.NOSPAN

    @property
    def count(self) -> int | None:
        counts = [lay.count for lay in self.layouts]
        return sum(counts) if counts and None not in counts else None

    @property
    def spacing(self) -> tuple[float, ...] | None:
        """Spacing per axis: the smallest over the layouts (the most restrictive)."""
        sp = [lay.spacing for lay in self.layouts if lay.spacing]
        if not sp:
            return None
        return tuple(min(s[i] for s in sp) for i in range(min(len(s) for s in sp)))

    @property
    def h(self) -> float | None:
        """The particle spacing h: the smallest spacing over axes and layouts."""
        sp = self.spacing
        return min(sp) if sp else None


@dataclass
class NeighbourInfo:
    name: str
    sets: tuple[str, ...]
    cutoff: float | None
    skin: float | None  # None: no skin given (a list without skin)
    span: ir.Span = ir.NOSPAN


@dataclass
class Scene:
    """The values one program fixes. Build it with :func:`evaluate`."""

    program: ir.Program = field(repr=False)
    params: dict[str, float | tuple[float, ...]] = field(default_factory=dict)
    unknown: dict[str, str] = field(default_factory=dict)  # param -> why it has no value
    user_units: dict[str, float] = field(default_factory=dict)
    domains: dict[str, DomainInfo] = field(default_factory=dict)
    sets: dict[str, SetInfo] = field(default_factory=dict)
    neighbours: dict[str, NeighbourInfo] = field(default_factory=dict)
    dt: float | None = None
    steps: int | None = None
    until: float | None = None
    dimensional: bool = True  # False for a scene in reduced units (dt declared [1])
    _param_nodes: dict[str, ir.Param] = field(default_factory=dict, repr=False)
    _busy: set = field(default_factory=set, repr=False)

    # values ------------------------------------------------------------------
    @property
    def dim(self) -> int | None:
        """The dimension d of the scene: of its first domain."""
        for d in self.domains.values():
            return d.dim
        return None

    def value(self, expr: ir.Expr, env: dict[str, Value] | None = None) -> Value:
        """The point value of ``expr`` (SI floats, tuples for vectors); raises SceneError."""
        return Evaluator(self, POINT, env).eval(expr)

    def try_value(self, expr: ir.Expr | None, env=None) -> Value | None:
        if expr is None:
            return None
        try:
            return self.value(expr, env)
        except _EVAL_ERRORS:
            return None

    def interval(self, expr: ir.Expr, env: dict[str, Value] | None = None) -> Value:
        """A Range holding every value of ``expr`` at the initial state (a tuple of
        Ranges for a vector). ``env`` maps locals / ``"p.U"`` to Ranges. Names the scene
        does not fix give (-inf, inf); raises SceneError only for nonsense."""
        return Evaluator(self, INTERVAL, env).eval(expr)

    def ranges(self, set: str | None = None) -> dict[str, Range]:
        """Ranges of every scalar input: each param (a point, or the hull of a vector's
        components) and each property's initial values, keyed ``"set.prop"``; with
        ``set`` given, that set's properties also under their bare names (as integrator
        blocks write them). A vector property's range is the hull of its components."""
        out: dict[str, Range] = {}
        for name, v in self.params.items():
            out[name] = _as_range(Range.point(v) if not isinstance(v, tuple) else
                                  tuple(Range.point(x) for x in v))
        for s in self.sets.values():
            for p in s.props.values():
                if p.range is None:
                    continue
                r = _as_range(p.range)
                out[f"{s.name}.{p.name}"] = r
                if s.name == set:
                    out[p.name] = r
        return out

    def local_ranges(self, block: ir.Stmt, env: dict[str, Value] | None = None) -> dict[str, Value]:
        """Ranges of the locals of a block at the initial state, by interval propagation.

        ``block`` is a ``foreach p in set`` loop, a neighbour loop ``foreach q in
        neighbours(p, nb)`` (p's properties are taken over p's set), or an integrator block
        (bare property names). In a neighbour loop the pair is within reach of the list
        (cut-off + skin): the separation ``p.pos - q.pos`` has components in ±reach, its
        norm lies in [0, reach] and its square in [0, reach²]. Inside ``if x < c`` (or
        ``x > c``) the local x is narrowed, so the overlap ``δ = 2R - r`` under
        ``if δ > 0`` is [0, 2R]. A local assigned in several places gets the hull. Keys
        are local names; values Ranges (tuples of Ranges for vectors)."""
        env = dict(env or {})
        if isinstance(block, ir.Integrate):
            s = self.sets.get(block.set)
            if s is not None:
                for p in s.props.values():
                    env[p.name] = p.range if p.range is not None else _unbounded(p, s)
        elif isinstance(block, ir.Foreach):
            if block.set is not None and block.set in self.sets:
                env.update(self._particle_env(self.sets[block.set], block.var))
            elif block.neighbours_of:
                nb = self.neighbours.get(block.nlist or "") or (
                    next(iter(self.neighbours.values())) if len(self.neighbours) == 1 else None)
                sets = [self.sets[n] for n in (nb.sets if nb else ()) if n in self.sets]
                if sets and f"{block.neighbours_of}.pos" not in env:
                    env.update(self._particle_env(sets[0], block.neighbours_of))
                if sets:
                    env.update(_hull_env([self._particle_env(x, block.var) for x in sets]))
                reach = (nb.cutoff or 0.0) + (nb.skin or 0.0) if nb and nb.cutoff else None
                return _pair_block(self, block, env, reach)
        else:
            return {}
        out: dict[str, Value] = {}
        _block_ranges(self, block.body, env, out, None)
        return out

    def unit(self, kind: str) -> str:
        """The SI unit text of a kind of quantity for messages; '' in reduced units."""
        if not self.dimensional:
            return ""
        return {"time": " s", "length": " m", "diffusivity": " m²/s", "mass": " kg",
                "stiffness": " N/m", "speed": " m/s", "acceleration": " m/s²",
                "rate": " 1/s"}.get(kind, "")

    # internals -----------------------------------------------------------------
    def _param_value(self, name: str):
        if name in self.params:
            return self.params[name]
        if name in self.unknown:
            raise SceneError(self.unknown[name])
        node = self._param_nodes[name]
        if node.value is None:
            self.unknown[name] = f"{name} has no value"
            raise SceneError(self.unknown[name])
        if name in self._busy:
            raise SceneError(f"{name} is defined in terms of itself")
        self._busy.add(name)
        try:
            v = self.value(node.value)
            # a bare number is in the declared unit: `param R: [mm] = 60` is 0.06 m
            if node.type is not None and node.type.unit is not None and _unscaled_literal(node.value):
                f = unit_factor(node.type.unit, self.user_units)
                v = tuple(x * f for x in v) if isinstance(v, tuple) else v * f
        except _EVAL_ERRORS as ex:
            self.unknown[name] = str(ex) or f"{name} has no value"
            raise SceneError(self.unknown[name]) from None
        finally:
            self._busy.discard(name)
        if isinstance(v, bool):
            v = float(v)
        self.params[name] = v
        return v

    def _particle_env(self, s: SetInfo, var: str) -> dict[str, Value]:
        env: dict[str, Value] = {}
        for p in s.props.values():
            env[f"{var}.{p.name}"] = p.range if p.range is not None else Range(-INF, INF)
        return env


def _unbounded(p: PropInfo, s: SetInfo):
    if p.kind == ir.VECTOR:
        return tuple(Range(-INF, INF) for _ in range(s.dim or 3))
    return Range(-INF, INF)


def _hull_env(envs: list[dict]) -> dict:
    """The property ranges of a neighbour over several sets: the hull per property."""
    out: dict = {}
    for env in envs:
        for k, v in env.items():
            out[k] = v if k not in out else _hull_values(out[k], v)
    return out


class _Pair:
    """Recognises the pair geometry of a neighbour loop: separation, distance, its square."""

    def __init__(self, p: str, q: str):
        self.p, self.q = p, q
        self.kind: dict[str, str] = {}  # local name -> "sep" | "r" | "r2"

    def classify(self, e: ir.Expr) -> str | None:
        if isinstance(e, ir.Name):
            return self.kind.get(e.id)
        if isinstance(e, ir.BinOp) and e.op == "-":
            a, b = e.left, e.right
            if (isinstance(a, ir.Attr) and isinstance(b, ir.Attr) and a.attr == b.attr == "pos"
                    and isinstance(a.value, ir.Name) and isinstance(b.value, ir.Name)
                    and {a.value.id, b.value.id} == {self.p, self.q}):
                return "sep"
        if isinstance(e, ir.Call) and len(e.args) == 1:
            k = self.classify(e.args[0])
            if e.func == "norm" and k == "sep" or e.func == "sqrt" and k == "r2":
                return "r"
        dots = (e.op == "·" and (e.left, e.right)) if isinstance(e, ir.BinOp) else (
            e.func == "dot" and len(e.args) == 2 and tuple(e.args)) if isinstance(e, ir.Call) else None
        if dots and all(self.classify(x) == "sep" for x in dots):
            return "r2"
        if (isinstance(e, ir.BinOp) and e.op == "^" and isinstance(e.right, ir.Num)
                and e.right.value == 2 and self.classify(e.left) == "r"):
            return "r2"
        if isinstance(e, ir.BinOp) and e.op == "/" and self.classify(e.left) == "sep" \
                and self.classify(e.right) == "r":
            return "normal"
        if isinstance(e, ir.Call) and e.func == "normalize" and len(e.args) == 1 \
                and self.classify(e.args[0]) == "sep":
            return "normal"
        return None


def _pair_block(sc: Scene, loop: ir.Foreach, env: dict, reach: float | None) -> dict:
    pair = _Pair(loop.neighbours_of or "", loop.var)
    out: dict[str, Value] = {}
    _block_ranges(sc, loop.body, env, out, (pair, reach))
    return out


def _narrow(sc: Scene, cond: ir.Expr, env: dict, positive: bool) -> dict:
    """The env inside ``if cond`` (positive) or its else branch: a local compared with a
    bound gets the bound."""
    if not (isinstance(cond, ir.BinOp) and cond.op in ("<", "<=", ">", ">=")):
        return env
    op = cond.op
    if not positive:
        op = {"<": ">=", "<=": ">", ">": "<=", ">=": "<"}[op]
    for var, other, upper in ((cond.left, cond.right, op in ("<", "<=")),
                              (cond.right, cond.left, op in (">", ">="))):
        if isinstance(var, ir.Name) and var.id in env and isinstance(env[var.id], Range):
            try:
                b = sc.interval(other, env)
            except _EVAL_ERRORS:
                continue
            if not isinstance(b, Range):
                continue
            r = env[var.id]
            nr = Range(r.lo, min(r.hi, b.hi)) if upper else Range(max(r.lo, b.lo), r.hi)
            if nr.lo <= nr.hi:
                env = {**env, var.id: nr}
    return env


def _block_ranges(sc: Scene, stmts, env: dict, out: dict, pair) -> None:
    for st in stmts:
        try:
            if isinstance(st, ir.Let):
                v = None
                if pair is not None:
                    kind = pair[0].classify(st.value)
                    reach = pair[1]
                    if kind is not None:
                        pair[0].kind[st.name] = kind
                        if reach is not None:
                            d = len(env.get(f"{pair[0].p}.pos", ())) or 3
                            v = {"sep": tuple(Range(-reach, reach) for _ in range(d)),
                                 "r": Range(0.0, reach), "r2": Range(0.0, reach * reach),
                                 "normal": tuple(Range(-1.0, 1.0) for _ in range(d))}[kind]
                if v is None:
                    v = sc.interval(st.value, env)
                env[st.name] = v
                out[st.name] = v if st.name not in out else _hull_values(out[st.name], v)
            elif isinstance(st, ir.If):
                for body, positive in ((st.body, True), (st.orelse, False)):
                    inner = _narrow(sc, st.cond, dict(env), positive)
                    for k, v in inner.items():
                        # a local the test narrows is reported as its body reads it
                        # (the overlap δ under `if δ > 0`), when the body is not empty
                        if body and k in out and v is not env.get(k):
                            out[k] = v
                    _block_ranges(sc, body, inner, out, pair)
            elif isinstance(st, ir.Foreach) and st.set in sc.sets:
                inner = dict(env)
                inner.update(sc._particle_env(sc.sets[st.set], st.var))
                _block_ranges(sc, st.body, inner, out, pair)
            elif isinstance(st, ir.Assign) and isinstance(st.target, ir.Name) and st.target.id in env:
                v = sc.interval(st.value, env)
                if st.op != "=":
                    v = _compound(INTERVAL, st.op, env[st.target.id], v)
                v = _hull_values(env[st.target.id], v)
                env[st.target.id] = v
                if st.target.id in out:
                    out[st.target.id] = _hull_values(out[st.target.id], v)
            elif isinstance(st, ir.Foreach) and st.neighbours_of:
                out.update(sc.local_ranges(st, env))
        except _EVAL_ERRORS:
            if isinstance(st, ir.Let):
                env[st.name] = Range(-INF, INF)
                out[st.name] = Range(-INF, INF)


def _bare_literal(e: ir.Expr) -> bool:
    """Numbers only, none with a unit and no names (so the declared unit applies)."""
    for n in e.walk():
        if isinstance(n, ir.Name) or (isinstance(n, ir.Num) and n.unit is not None):
            return False
        if isinstance(n, ir.Call) and n.func not in _POINT_FUNCS and n.func != "vec":
            return False
    return True


def _unscaled_literal(e: ir.Expr) -> bool:
    """A bare literal the units pass has not scaled (it sets ``si_factor`` on every Num of a
    bare initial value to the declared unit's factor; without it the scene does)."""
    return _bare_literal(e) and not any(
        isinstance(n, ir.Num) and "si_factor" in n.ann for n in e.walk())


def _as_range(v) -> Range:
    if isinstance(v, tuple):
        return Range.hull_of(v)
    return v


# --------------------------------------------------------------------------- building


def evaluate(ctx_or_program) -> Scene:
    """The scene of a program (or of ``ctx.program``), cached on the program node."""
    program = getattr(ctx_or_program, "program", ctx_or_program)
    if program is None:
        raise SceneError("no program")
    # literals are SI only once the units pass has run: a scene built before it is
    # rebuilt after it
    done = getattr(ctx_or_program, "done", None)
    units_ran = "units" in done if done is not None else any(
        "si_factor" in n.ann for n in program.walk() if isinstance(n, ir.Num))
    cached = program.ann.get("scene")
    if isinstance(cached, tuple) and cached[0] == units_ran:
        return cached[1]
    sc = _build(program)
    program.ann["scene"] = (units_ran, sc)
    return sc


def _build(program: ir.Program) -> Scene:
    sc = Scene(program=program)
    for u in program.of(ir.UnitDef):
        # a user unit: its value in SI (its own unit by the fallback table or si_factor)
        try:
            sc.user_units[u.name] = float(u.value.value) * float(
                u.value.ann.get("si_factor") or unit_factor(u.value.unit, sc.user_units))
        except (TypeError, AttributeError):
            pass
    for p in program.of(ir.Param):
        sc._param_nodes.setdefault(p.name, p)
    for p in program.of(ir.Param):
        try:
            sc._param_value(p.name)
        except SceneError:
            pass
    # A half-written program (an editor buffer) may hold nodes with missing parts: a
    # declaration the scene cannot read is left out, never an exception.
    for d in program.of(ir.Domain):
        with _skip_broken():
            info = _domain(sc, d)
            if info is not None:
                sc.domains.setdefault(d.name, info)
    for s in program.of(ir.ParticleSet):
        with _skip_broken():
            sc.sets.setdefault(s.name, _particle_set(sc, s))
    for nb in program.of(ir.Neighbours):
        with _skip_broken():
            sc.neighbours.setdefault(nb.name, NeighbourInfo(
                nb.name, tuple(nb.sets), _scalar(sc.try_value(nb.cutoff)),
                _scalar(sc.try_value(nb.skin)), nb.span))
    loops = program.of(ir.Timeloop)
    with _skip_broken():
        _timeloop(sc, loops)
    with _skip_broken():
        _initial_ranges(sc, program)
    return sc


class _skip_broken:
    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        return kind is not None and issubclass(kind, _EVAL_ERRORS)


def _timeloop(sc: Scene, loops: list) -> None:
    if loops:
        t = loops[0]
        sc.dt = _scalar(sc.try_value(t.dt))
        steps = _scalar(sc.try_value(t.steps))
        sc.until = _scalar(sc.try_value(t.until))
        if steps is not None:
            sc.steps = int(steps)
        elif sc.until is not None and sc.dt:
            sc.steps = math.ceil(sc.until / sc.dt - 1e-9)
        sc.dimensional = _is_dimensional(sc, t.dt)


def _scalar(v) -> float | None:
    if v is None or isinstance(v, tuple):
        return None
    return float(v)


def _is_dimensional(sc: Scene, dt_expr: ir.Expr) -> bool:
    """Whether the time step carries a unit (s) or the scene is in reduced units."""
    dim = dt_expr.ann.get("dim")
    if getattr(dim, "exps", None) is not None:
        return any(dim.exps)
    if isinstance(dt_expr, ir.Name) and dt_expr.id in sc._param_nodes:
        p = sc._param_nodes[dt_expr.id]
        if p.type is not None and p.type.unit is not None:
            return bool(p.type.unit.terms)
    if isinstance(dt_expr, ir.Num):
        return dt_expr.unit is not None and bool(dt_expr.unit.terms)
    return True


def _domain(sc: Scene, d: ir.Domain) -> DomainInfo | None:
    f = unit_factor(d.unit, sc.user_units)
    lo, hi = [], []
    for iv in d.axes:
        a, b = _scalar(sc.try_value(iv.lo)), _scalar(sc.try_value(iv.hi))
        if a is None or b is None:
            return None
        lo.append(a * f)
        hi.append(b * f)
    bounds = tuple(d.boundaries[i] if i < len(d.boundaries) and d.boundaries[i] else "open"
                   for i in range(len(d.axes)))
    return DomainInfo(d.name, tuple(lo), tuple(hi), bounds, d.span)


_BASIS = {"sc": 1, "bcc": 2, "fcc": 4}
_NEAREST = {"sc": 1.0, "bcc": math.sqrt(3) / 2, "fcc": 1 / math.sqrt(2)}


def _count_along(length: float, step: float) -> int:
    # points lo + k·step ≤ hi, with a relative tolerance for decimal round-off
    return int(math.floor(length / step * (1 + 1e-9) + 1e-9)) + 1


def _layout(sc: Scene, lay: ir.Layout, dom: DomainInfo | None) -> LayoutInfo:
    args = [sc.try_value(a) for a in lay.args]
    if lay.kind == "grid":
        ns = [_scalar(a) for a in args]
        if None in ns or dom is None or len(ns) != dom.dim or any(n <= 0 for n in ns):
            n_ok = None not in ns and ns and all(n > 0 for n in ns)
            return LayoutInfo("grid", int(math.prod(ns)) if n_ok else None, None)
        ns_i = [int(round(n)) for n in ns]
        return LayoutInfo("grid", math.prod(ns_i),
                          tuple(L / n for L, n in zip(dom.extents, ns_i)))
    if lay.kind == "lattice":
        a = _scalar(args[-1]) if args else None
        kind = lay.lattice or "sc"
        if a is None or a <= 0 or dom is None:
            return LayoutInfo("lattice", None, None, kind)
        # cells of side a filling the domain: L/a cells per axis (rounded when L is a
        # whole number of cells, as in a periodic box built from the lattice constant)
        cells = [max(int(math.floor(L / a * (1 + 1e-9) + 1e-9)), 0) for L in dom.extents]
        return LayoutInfo("lattice", math.prod(cells) * _BASIS.get(kind, 1),
                          tuple(a for _ in dom.extents), kind, a * _NEAREST.get(kind, 1.0))
    if lay.kind == "box":
        s = _scalar(args[-1]) if args else None
        reg = lay.region
        if s is None or s <= 0 or reg is None:
            return LayoutInfo("box", None, None)
        f = unit_factor(reg.unit, sc.user_units)
        count = 1
        for iv in reg.axes:
            a, b = _scalar(sc.try_value(iv.lo)), _scalar(sc.try_value(iv.hi))
            if a is None or b is None or b < a:
                return LayoutInfo("box", None, tuple(s for _ in reg.axes))
            count *= _count_along((b - a) * f, s)
        return LayoutInfo("box", count, tuple(s for _ in reg.axes))
    return LayoutInfo(lay.kind, None, None)


def _particle_set(sc: Scene, s: ir.ParticleSet) -> SetInfo:
    dom = sc.domains.get(s.domain)
    layouts = [_layout(sc, lay, dom) for lay in s.layouts]
    props: dict[str, PropInfo] = {}
    if dom is not None:
        props["pos"] = PropInfo("pos", ir.VECTOR, tuple(Range(a, b) for a, b in zip(dom.lo, dom.hi)))
    props["id"] = PropInfo("id", ir.INTEGER, None)
    for p in s.props:
        kind = (p.type.kind if p.type is not None else None) or ir.SCALAR
        if p.init is None:
            rng = None
        else:
            try:
                rng = sc.interval(p.init)
                if p.type is not None and p.type.unit is not None and _unscaled_literal(p.init):
                    f = Range.point(unit_factor(p.type.unit, sc.user_units))
                    rng = _map(lambda r: r * f, rng)
            except _EVAL_ERRORS:
                rng = None
            if kind == ir.VECTOR and isinstance(rng, Range) and dom is not None:
                rng = tuple(rng for _ in range(dom.dim))  # `v = 0` is the zero vector
        props[p.name] = PropInfo(p.name, kind, rng)
    info = SetInfo(s.name, s.domain, dom.dim if dom else None, layouts, s.immobile, props, s.span)
    if info.count is not None and dom is not None:
        props["id"].range = Range(0.0, float(max(info.count - 1, 0)))
    return info


def _initial_ranges(sc: Scene, program: ir.Program) -> None:
    """Widen each property's range by what the init blocks assign to it."""
    for init in program.of(ir.Init):
        _init_block(sc, init.body, {}, conditional=False)


def _init_block(sc: Scene, stmts, env: dict, conditional: bool, var_set: dict | None = None):
    var_set = dict(var_set or {})
    for st in stmts:
        try:
            if isinstance(st, ir.Let):
                env[st.name] = sc.interval(st.value, env)
            elif isinstance(st, ir.Foreach) and st.set in sc.sets:
                s = sc.sets[st.set]
                inner = dict(env)
                inner.update(sc._particle_env(s, st.var))
                _init_block(sc, st.body, inner, conditional, {**var_set, st.var: s})
            elif isinstance(st, ir.If):
                _init_block(sc, st.body, dict(env), True, var_set)
                _init_block(sc, st.orelse, dict(env), True, var_set)
            elif isinstance(st, ir.Assign):
                t = st.target
                if isinstance(t, ir.Attr) and isinstance(t.value, ir.Name) and t.value.id in var_set:
                    s = var_set[t.value.id]
                    prop = s.props.get(t.attr)
                    if prop is None:
                        continue
                    key = f"{t.value.id}.{t.attr}"
                    old = env.get(key, prop.range)
                    new = sc.interval(st.value, env)
                    if st.op != "=":
                        new = _compound(INTERVAL, st.op, old if old is not None else
                                        Range(-INF, INF), new)
                    if prop.kind == ir.VECTOR and isinstance(new, Range):
                        new = tuple(new for _ in range(s.dim or 3))
                    if conditional and old is not None:
                        new = _hull_values(old, new)
                    prop.range = new
                    env[key] = new
                elif isinstance(t, ir.Name):
                    new = sc.interval(st.value, env)
                    if st.op != "=" and t.id in env:
                        new = _compound(INTERVAL, st.op, env[t.id], new)
                    env[t.id] = new
        except _EVAL_ERRORS:
            # a value the scene cannot bound: the property may be anything
            if isinstance(st, ir.Assign) and isinstance(st.target, ir.Attr):
                s = var_set.get(getattr(st.target.value, "id", ""))
                if s is not None and st.target.attr in s.props:
                    p = s.props[st.target.attr]
                    p.range = (tuple(Range(-INF, INF) for _ in range(s.dim or 3))
                               if p.kind == ir.VECTOR else Range(-INF, INF))
