"""The exact value of an expression at a point: mpmath at rising precision.

The working precision doubles until the correctly rounded double of the result is the
same at two successive precisions. A point where the real result does not exist (a
square root of a negative number, a division by zero, a complex power) or is not a
finite double is reported as invalid; the samplers drop and count such points.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
from mpmath import mpf

START_PREC, MAX_PREC = 80, 16384


class Invalid(ArithmeticError):
    """The real-valued result does not exist at this point. ``at_zero``: it failed on an
    argument that is exactly zero at the working precision, the signature of a
    cancellation a higher precision may resolve (exp(a*eps) - 1 for tiny a*eps)."""

    def __init__(self, message: str = "", at_zero: bool = False):
        super().__init__(message)
        self.at_zero = at_zero


def to_double(x) -> float:
    """Round an mpf to the nearest double (ties to even), subnormals and overflow included.

    ``float(mpf)`` truncates, so the rounding is done with Python integers, whose true
    division is correctly rounded.
    """
    if isinstance(x, bool):
        return float(x)
    sign, man, exp, bc = x._mpf_
    if not man:
        if x == 0:
            return -0.0 if sign else 0.0
        return float(x)  # inf, nan
    if exp + bc > 1030:  # beyond the largest double
        return -math.inf if sign else math.inf
    if exp + bc < -1080:  # below half the smallest subnormal
        return -0.0 if sign else 0.0
    try:
        v = float(man << exp) if exp >= 0 else man / (1 << -exp)
    except OverflowError:
        v = math.inf
    return -v if sign else v


def _real(x):
    if isinstance(x, mpmath.mpc):
        if x.imag != 0:
            raise Invalid("complex result")
        return x.real
    return x


def _div(a, b):
    if b == 0:
        raise Invalid("division by zero", at_zero=True)
    return a / b


def _sqrt(a):
    if a < 0:
        raise Invalid("sqrt of a negative number")
    return mpmath.sqrt(a)


def _cbrt(a):
    return -mpmath.cbrt(-a) if a < 0 else mpmath.cbrt(a)


def _log(f):
    def g(a):
        if a <= 0:
            raise Invalid("log of a non-positive number", at_zero=(a == 0))
        return f(a)
    return g


def _log1p(a):
    if a <= -1:
        raise Invalid("log1p of a number <= -1")
    return mpmath.log1p(a)


_HUGE = 2 ** 20  # beyond this, exp(y) is far outside the double range


def _exp(y):
    """exp that stays fast for |y| far outside the double range (mpmath's own exp of
    -1e300 raises e to a 10^300-bit power): 2^(y/ln 2) split into integer and fraction."""
    if abs(y) < _HUGE:
        return mpmath.exp(y)
    extra = int(mpmath.log(abs(y), 2)) + 16
    with mpmath.extraprec(extra):
        t = y / mpmath.ln2
        k = int(mpmath.floor(t))
        return mpmath.ldexp(mpmath.power(2, t - k), k)


def _expm1(y):
    return mpmath.expm1(y) if abs(y) < _HUGE else _exp(y) - 1


def _cosh(y):
    return mpmath.cosh(y) if abs(y) < _HUGE else _exp(abs(y)) / 2


def _sinh(y):
    if abs(y) < _HUGE:
        return mpmath.sinh(y)
    return _exp(y) / 2 if y > 0 else -_exp(-y) / 2


def _tanh(y):
    if abs(y) < _HUGE:
        return mpmath.tanh(y)
    return 1 - 2 * _exp(-2 * y) if y > 0 else -1 + 2 * _exp(2 * y)


def _pow(a, b):
    if a == 0:
        if b < 0:
            raise Invalid("0 to a negative power", at_zero=True)
        return mpf(1) if b == 0 else mpf(0)
    if a < 0:
        if b != int(b):
            raise Invalid("negative base, non-integer power")
        r = _pos_pow(-a, b)
        return r if int(b) % 2 == 0 else -r
    return _pos_pow(a, b)


def _pos_pow(a, b):
    if abs(b) > 64 and abs(b * mpmath.log(a)) > _HUGE:
        return _exp(b * mpmath.log(a))
    return mpmath.power(a, b)


def _asin(f):
    def g(a):
        if a < -1 or a > 1:
            raise Invalid("asin/acos outside [-1, 1]")
        return f(a)
    return g


def _acosh(a):
    if a < 1:
        raise Invalid("acosh below 1")
    return mpmath.acosh(a)


def _atanh(a):
    if a <= -1 or a >= 1:
        raise Invalid("atanh outside (-1, 1)")
    return mpmath.atanh(a)


def _tan(a):
    return mpmath.tan(a)


def _atan2(y, x):
    if x == 0 and y == 0:
        return mpf(0)
    return mpmath.atan2(y, x)


def _hypot(a, b):
    return mpmath.hypot(a, b)


MP_OPS = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b, "/": _div,
    "neg": lambda a: -a, "pow": _pow, "sqrt": _sqrt, "cbrt": _cbrt, "exp": _exp,
    "expm1": _expm1, "log": _log(mpmath.log), "log1p": _log1p,
    "log2": _log(lambda a: mpmath.log(a, 2)), "log10": _log(mpmath.log10),
    "exp2": lambda a: _exp(a * mpmath.ln2), "hypot": _hypot,
    "fma": lambda a, b, c: a * b + c, "sin": mpmath.sin, "cos": mpmath.cos, "tan": _tan,
    "asin": _asin(mpmath.asin), "acos": _asin(mpmath.acos), "atan": mpmath.atan,
    "atan2": _atan2, "sinh": _sinh, "cosh": _cosh, "tanh": _tanh,
    "asinh": mpmath.asinh, "acosh": _acosh, "atanh": _atanh, "fabs": abs,
    "fmin": min, "fmax": max, "copysign": lambda a, b: abs(a) if b >= 0 else -abs(a),
    "<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b, "==": lambda a, b: a == b, "!=": lambda a, b: a != b,
    "and": lambda a, b: a and b, "or": lambda a, b: a or b, "not": lambda a: not a,
}


def exact(e, point: dict, memo: dict | None = None):
    """Evaluate at the current mpmath precision (``point``: name -> mpf)."""
    if memo is not None:
        hit = memo.get(e)
        if hit is not None:
            return hit
    op = e[0]
    if op == "num":
        q = e[1]
        out = mpf(q.numerator) / q.denominator if q.denominator != 1 else mpf(q.numerator)
    elif op == "var":
        out = point[e[1]]
    elif op == "const":
        out = +mpmath.pi if e[1] == "PI" else +mpmath.e
    elif op == "if":
        out = exact(e[2], point, memo) if exact(e[1], point, memo) else exact(e[3], point, memo)
    else:
        args = [exact(a, point, memo) for a in e[1:]]
        try:
            out = _real(MP_OPS[op](*args))
        except ZeroDivisionError as exc:
            raise Invalid(str(exc), at_zero=True) from None
        except ValueError as exc:
            raise Invalid(str(exc)) from None
        if not isinstance(out, bool) and not mpmath.isfinite(out):
            raise Invalid("infinite intermediate")
    if memo is not None:
        memo[e] = out
    return out


def true_value(e, point: dict) -> tuple[float, int]:
    """(correctly rounded double, precision used) at one point (name -> float).

    Raises Invalid where the real value does not exist or rounds to a non-finite double.
    """
    # Start above the inputs' exponent span: x + 1 at x = 1e-200 only differs from 1 at
    # ~700 bits, and two low precisions would agree on the wrong (cancelled) value.
    span = max((abs(math.frexp(v)[1]) for v in point.values() if v and math.isfinite(v)),
               default=0)
    prec, last = START_PREC + span, None
    retries = 0
    while prec <= MAX_PREC:
        with mpmath.workprec(prec):
            env = {k: mpf(v) for k, v in point.items()}
            try:
                v = to_double(exact(e, env))
            except Invalid as exc:
                # exp(a*eps) - 1 is 0 at too low a precision and then divides by zero;
                # only an operation invalid at several precisions is really invalid
                retries += 1
                if not exc.at_zero or retries > 3:
                    raise
                prec *= 2
                last = None
                continue
        if last is not None and (v == last or (math.isnan(v) and math.isnan(last))) and (
                v != 0 or prec >= 4 * (START_PREC + span)):
            # a zero result is accepted only at a high precision: it is the typical
            # wrong answer of a cancellation evaluated too coarsely
            if not math.isfinite(v):
                raise Invalid("result is not a finite double")
            return v, prec
        last = v
        prec *= 2
    if not math.isfinite(last):
        raise Invalid("result is not a finite double")
    return last, MAX_PREC


def true_values(e, columns: dict) -> tuple[np.ndarray, np.ndarray, int]:
    """Exact doubles over a sample set: (values, valid mask, max precision used)."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 1
    out = np.full(n, np.nan)
    ok = np.zeros(n, bool)
    top = START_PREC
    for i in range(n):
        try:
            out[i], p = true_value(e, {k: float(columns[k][i]) for k in names})
            ok[i] = True
            top = max(top, p)
        except Invalid:
            pass
    return out, ok, top


def exact_subvalues(e, columns: dict, prec: int) -> list[dict]:
    """Exact values (mpf) of every sub-expression at each point, at precision ``prec``
    (localization needs each operation's exact arguments); None where invalid."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 1
    out = []
    with mpmath.workprec(prec):
        for i in range(n):
            memo: dict = {}
            try:
                exact(e, {k: mpf(float(columns[k][i])) for k in names}, memo)
                out.append(memo)
            except Invalid:
                out.append(None)
    return out
