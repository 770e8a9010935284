"""What a candidate costs: a static model for the search and a measured one (numba).

The static cost sums per-operation weights over the distinct sub-terms (a compiler shares
common sub-expressions). The weights are rough cycle counts of x86-64 libm calls; they
only need to order candidates (``fma`` counts 8: the generated numba code has no fma
intrinsic and emulates it with error-free transformations). The measured cost compiles the candidate with numba and
times it over the samples: nanoseconds per evaluation.
"""

from __future__ import annotations

import time

import numpy as np

from .expr import CALLS, free_vars

WEIGHTS = {
    "+": 1, "-": 1, "neg": 1, "*": 1, "/": 4, "fabs": 1, "fma": 8, "sqrt": 6, "cbrt": 25,
    "exp": 20, "expm1": 25, "log": 20, "log1p": 25, "log2": 20, "log10": 22, "exp2": 20,
    "pow": 45, "hypot": 15, "sin": 25, "cos": 25, "tan": 35, "asin": 30, "acos": 30,
    "atan": 30, "atan2": 35, "sinh": 30, "cosh": 30, "tanh": 30, "asinh": 35, "acosh": 35,
    "atanh": 35, "fmin": 1, "fmax": 1, "copysign": 1, "if": 2, "<": 1, "<=": 1, ">": 1,
    ">=": 1, "==": 1, "!=": 1, "and": 1, "or": 1, "not": 1,
}


def static_cost(e) -> float:
    seen = set()
    total = 0.0

    def walk(t):
        nonlocal total
        if t[0] in ("num", "var", "const") or t in seen:
            return
        seen.add(t)
        total += WEIGHTS.get(t[0], 10)
        for a in t[1:]:
            walk(a)

    walk(e)
    return total


# --------------------------------------------------------------------------- numba

_MATH = {
    "sqrt": "math.sqrt", "exp": "math.exp", "expm1": "math.expm1", "log": "math.log",
    "log1p": "math.log1p", "log2": "math.log2", "log10": "math.log10", "sin": "math.sin",
    "cos": "math.cos", "tan": "math.tan", "asin": "math.asin", "acos": "math.acos",
    "atan": "math.atan", "atan2": "math.atan2", "sinh": "math.sinh", "cosh": "math.cosh",
    "tanh": "math.tanh", "asinh": "math.asinh", "acosh": "math.acosh", "atanh": "math.atanh",
    "fabs": "math.fabs", "hypot": "math.hypot", "copysign": "math.copysign",
    "cbrt": "np.cbrt", "exp2": "np.exp2", "fmin": "min", "fmax": "max", "fma": "_fma",
}


def numba_source(e, names: list[str]) -> str:
    """Python source of a scalar function numba compiles (``math`` calls, libm)."""

    def g(t):
        op = t[0]
        if op == "num":
            return repr(float(t[1]))
        if op == "var":
            return names_map[t[1]]
        if op == "const":
            return "math.pi" if t[1] == "PI" else "math.e"
        if op == "if":
            return f"({g(t[2])} if {g(t[1])} else {g(t[3])})"
        if op == "neg":
            return f"(-{g(t[1])})"
        if op == "not":
            return f"(not {g(t[1])})"
        if op == "pow":
            return f"({g(t[1])} ** {g(t[2])})"
        if op in _MATH:
            return f"{_MATH[op]}({', '.join(g(a) for a in t[1:])})"
        return f"({g(t[1])} {op} {g(t[2])})"

    names_map = {n: f"v{i}" for i, n in enumerate(names)}
    args = ", ".join(names_map[n] for n in names)
    return f"def f({args}):\n    return {g(e)}\n"


_KERNEL = """
def kernel(cols, out):
    for i in range(out.shape[0]):
        out[i] = f({args})
"""


def _fma_py(a, b, c):
    p = a * b
    ca = 134217729.0 * a
    ah = ca - (ca - a)
    al = a - ah
    cb = 134217729.0 * b
    bh = cb - (cb - b)
    bl = b - bh
    err = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    s = p + c
    bb = s - p
    t = (p - (s - bb)) + (c - bb)
    return s + (t + err)


def measured_ns(e, columns: dict, repeats: int = 5, min_points: int = 20000) -> float:
    """Nanoseconds per evaluation of the numba-compiled candidate (best of ``repeats``)."""
    import math

    from numba import njit

    names = sorted(columns) or []
    names = [n for n in names if n in free_vars(e)] or names[:1]
    src = numba_source(e, names)
    ns = {"math": math, "np": np, "_fma": njit(error_model="numpy")(_fma_py)}
    exec(src, ns)
    f = njit(error_model="numpy")(ns["f"])
    ns["f"] = f
    exec(_KERNEL.format(args=", ".join(f"cols[{i}, i]" for i in range(len(names)))), ns)
    kernel = njit(error_model="numpy")(ns["kernel"])
    n0 = len(next(iter(columns.values())))
    reps = max(1, -(-min_points // max(n0, 1)))
    cols = np.ascontiguousarray(np.stack([np.tile(columns[n], reps) for n in names]))
    out = np.empty(cols.shape[1])
    kernel(cols, out)  # compile
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        kernel(cols, out)
        best = min(best, time.perf_counter() - t)
    return best / cols.shape[1] * 1e9


def measured_values(e, columns: dict) -> np.ndarray:
    """The numba-compiled candidate's values (tests compare them with numpy's)."""
    import math

    from numba import njit

    names = sorted(columns)
    ns = {"math": math, "np": np, "_fma": njit(error_model="numpy")(_fma_py)}
    exec(numba_source(e, names), ns)
    f = njit(error_model="numpy")(ns["f"])
    return np.array([f(*(float(columns[n][i]) for n in names))
                     for i in range(len(columns[names[0]]))])


__all__ = ["static_cost", "measured_ns", "numba_source", "CALLS"]
