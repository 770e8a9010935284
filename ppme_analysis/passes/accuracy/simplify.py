"""Simplification: constant folding plus the shrinking rules, bottom-up to a fixpoint,
and an exact rational normal form (sympy ``cancel``/``factor``) with every
non-rational sub-term held opaque."""

from __future__ import annotations

from fractions import Fraction

from .expr import num
from .rules import apply_at_root, by_root, load_rules

_FOLD = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b,
    "neg": lambda a: -a,
}


def _fold(e):
    op = e[0]
    # chained constant divisors and factors: (x / 2) / 2 -> x / 4, (x * 3) * 2 -> x * 6
    # (same size, so no shrinking rule does it; x / 2 / 2 is not how anyone writes it)
    if op in ("/", "*") and e[2][0] == "num" and e[1][0] == op and e[1][2][0] == "num":
        k = e[1][2][1] * e[2][1]
        if k != 0 and _power_of_two_scaled(e[1][2][1], e[2][1], op):
            return (op, e[1][1], num(k))
    # a sign moved onto a constant: -(-1 / a / b) -> 1 / a / b, -(2 * x) -> -2 * x
    if op == "neg":
        flipped = _negate_leading_constant(e[1])
        if flipped is not None:
            return flipped
    if op in _FOLD and all(a[0] == "num" for a in e[1:]):
        return num(_FOLD[op](*(a[1] for a in e[1:])))
    if op == "/" and e[1][0] == "num" and e[2][0] == "num" and e[2][1] != 0:
        return num(e[1][1] / e[2][1])
    if op == "pow" and e[1][0] == "num" and e[2][0] == "num" and e[2][1].denominator == 1:
        k = e[2][1].numerator
        if abs(k) <= 64 and not (e[1][1] == 0 and k < 0):
            return num(Fraction(e[1][1]) ** k)
    if op == "sqrt" and e[1][0] == "num" and e[1][1] >= 0:
        q = e[1][1]
        from math import isqrt

        n, d = isqrt(q.numerator), isqrt(q.denominator)
        if n * n == q.numerator and d * d == q.denominator:
            return num(Fraction(n, d))
    return e


def _negate_leading_constant(e):
    """``-e`` with the sign absorbed by the constant leading a product or quotient (exact
    in floating point too: negation commutes with rounding), or None."""
    if e[0] == "num":
        return num(-e[1])
    if e[0] == "neg":
        return e[1]
    if e[0] in ("/", "*"):
        inner = _negate_leading_constant(e[1])
        if inner is not None:
            return (e[0], inner, e[2])
    return None


def _power_of_two_scaled(a, b, op) -> bool:
    """Whether merging the constants a and b is exact in binary floating point too:
    merging x / 3 / 5 into x / 15 changes the rounding, merging by a power of two does
    not (barring overflow), so the merged form is the same float function."""
    def pow2(q):
        q = abs(q)
        return q != 0 and (q.numerator & (q.numerator - 1)) == 0 and \
            (q.denominator & (q.denominator - 1)) == 0
    return pow2(a) or pow2(b)


class Simplifier:
    def __init__(self, rules=None):
        rules = rules if rules is not None else load_rules()
        self.index = by_root([r for r in rules if r.shrinks])
        self.memo: dict = {}

    def __call__(self, e, budget: int = 60):
        return self._simp(e, [budget])

    def _simp(self, e, budget):
        if e[0] in ("num", "var", "const"):
            return e
        hit = self.memo.get(e)
        if hit is not None:
            return hit
        orig = e
        e = self._fixpoint(e, budget)
        if budget[0] > 0:  # a result cut short by the budget is not the fixpoint: no memo
            self.memo[orig] = e
        return e

    def _fixpoint(self, e, budget):
        while True:
            if e[0] in ("num", "var", "const"):
                return e
            e = (e[0],) + tuple(self._simp(a, budget) for a in e[1:])
            e = _fold(e)
            if e[0] in ("num", "var", "const") or budget[0] <= 0:
                return e
            res = apply_at_root(e, self.index)
            if not res:
                return e
            budget[0] -= 1
            e = min((r for _, r in res), key=_size_key)


def _size_key(e):
    from .expr import size

    return size(e)


# --------------------------------------------------------------------------- sympy tidy

_RATIONAL_OPS = ("+", "-", "*", "/", "neg")


def _is_rational_node(e) -> bool:
    return e[0] in _RATIONAL_OPS or (
        e[0] == "pow" and e[2][0] == "num" and e[2][1].denominator == 1)


def cancel_rational_parts(e, seconds: float = 0.2, memo: dict | None = None):
    """``e`` with every maximal rational sub-term (``+ - * /`` over inputs and opaque
    calls) replaced by its cheapest sympy-cancelled spelling when that is cheaper: the
    rule rounds can leave ``sqrt(x + 1)`` spelled as ``sqrt((x^3 + 1) / (x^2 - x + 1))``,
    an identity no shrinking rule sees because it only cancels after expansion.
    Inner calls' arguments are tidied first (bottom-up). The result is an identity of
    the reals but may round differently: the caller checks its accuracy."""
    from .cost import static_cost
    from .series import rational_forms

    memo = {} if memo is None else memo

    def go(t):
        if t[0] in ("num", "var", "const"):
            return t
        hit = memo.get(t)
        if hit is not None:
            return hit
        if not _is_rational_node(t):
            out = (t[0],) + tuple(go(a) for a in t[1:])
        else:
            out = rational(t)
        memo[t] = out
        return out

    def rational(t):
        # tidy the opaque calls inside the rational skeleton first
        def inner(u):
            if u[0] in ("num", "var", "const"):
                return u
            if _is_rational_node(u):
                return (u[0],) + tuple(inner(a) for a in u[1:])
            return go(u)

        t = inner(t)
        if "/" not in _ops(t) and "pow" not in _ops(t) and not _has_product_of_sums(t):
            return t  # a plain polynomial spelled term by term: nothing to cancel
        best, best_cost = t, static_cost(t)
        for f in rational_forms(t, seconds=seconds):
            c = static_cost(f)
            if c < best_cost:
                best, best_cost = f, c
        return best

    return go(e)


def _ops(e, out=None):
    out = set() if out is None else out
    if e[0] not in ("num", "var", "const"):
        out.add(e[0])
        if _is_rational_node(e):
            for a in e[1:]:
                _ops(a, out)
    return out


def _has_product_of_sums(e) -> bool:
    if e[0] in ("num", "var", "const") or not _is_rational_node(e):
        return False
    if e[0] == "*" and any(a[0] in ("+", "-") for a in e[1:]):
        return True
    return any(_has_product_of_sums(a) for a in e[1:])
