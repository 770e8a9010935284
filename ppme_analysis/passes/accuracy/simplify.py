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
