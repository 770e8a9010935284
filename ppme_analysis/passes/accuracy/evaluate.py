"""Float64 evaluation of expressions, vectorised with numpy over a whole sample set.

Candidates share most of their sub-trees, so values are cached per sub-expression in a
``dict`` that belongs to one sample set: evaluating a new candidate computes only its new
nodes. Every operation is IEEE double with the C library's rounding (numpy's ufuncs are
the libm functions the generated code calls too).
"""

from __future__ import annotations

import numpy as np

_SPLIT = 134217729.0  # 2**27 + 1, Dekker's splitting constant


def _two_prod(a, b):
    p = a * b
    # Dekker: split both factors into 26-bit halves so the partial products are exact
    ca = _SPLIT * a
    ah = ca - (ca - a)
    al = a - ah
    cb = _SPLIT * b
    bh = cb - (cb - b)
    bl = b - bh
    err = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, err


def fma(a, b, c):
    """a*b + c with one rounding (error-free transformations; exact except for ties and
    when a*b overflows, where it falls back to the plain expression)."""
    a, b, c = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float),
                                  np.asarray(c, float))
    p, e = _two_prod(a, b)
    s = p + c
    bb = s - p
    t = (p - (s - bb)) + (c - bb)
    out = s + (t + e)
    return np.where(np.isfinite(out), out, a * b + c)


def _pow(a, b):
    return np.power(a, b)


UNARY = {
    "neg": np.negative, "sqrt": np.sqrt, "cbrt": np.cbrt, "exp": np.exp, "expm1": np.expm1,
    "log": np.log, "log1p": np.log1p, "log2": np.log2, "log10": np.log10, "exp2": np.exp2,
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
    "atan": np.arctan, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
    "asinh": np.arcsinh, "acosh": np.arccosh, "atanh": np.arctanh, "fabs": np.fabs,
    "not": np.logical_not,
}
BINARY = {
    "+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "pow": _pow,
    "hypot": np.hypot, "atan2": np.arctan2, "fmin": np.fmin, "fmax": np.fmax,
    "copysign": np.copysign, "<": np.less, "<=": np.less_equal, ">": np.greater,
    ">=": np.greater_equal, "==": np.equal, "!=": np.not_equal, "and": np.logical_and,
    "or": np.logical_or,
}
_CONST = {"PI": np.pi, "E": np.e}


def apply_op(op: str, args):
    """One float64 operation on arrays (localization applies single operations)."""
    if op in UNARY:
        return UNARY[op](args[0])
    if op in BINARY:
        return BINARY[op](args[0], args[1])
    if op == "fma":
        return fma(*args)
    if op == "if":
        return np.where(args[0], args[1], args[2])
    raise KeyError(op)


def evaluate(e, env: dict, cache: dict | None = None, n: int | None = None):
    """Values of ``e`` at every sample: ``env`` maps variable names to float64 arrays."""
    if cache is None:
        cache = {}
    if n is None:
        n = len(next(iter(env.values()))) if env else 1
    with np.errstate(all="ignore"):
        return _eval(e, env, cache, n)


def _eval(e, env, cache, n):
    hit = cache.get(e)
    if hit is not None:
        return hit
    op = e[0]
    if op == "num":
        out = np.full(n, float(e[1]))
    elif op == "var":
        out = env[e[1]]
    elif op == "const":
        out = np.full(n, _CONST[e[1]])
    else:
        out = apply_op(op, [_eval(a, env, cache, n) for a in e[1:]])
    cache[e] = out
    return out
