"""Sample points: uniform over the bit patterns of doubles inside each input's range.

Uniform bit patterns (Herbie's choice) give every binade the same weight, so tiny and huge
inputs are as well represented as ordinary ones; that is where floating-point formulas
break. The precondition gives each variable's range (its conjuncts ``lo <= x``, ``x < hi``,
``fabs(x) <= c``); the whole precondition then filters the drawn points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from . import oracle
from .errors import from_ordinal, ordinal
from .evaluate import evaluate
from .expr import free_vars

MAXF = 1.7976931348623157e308


@dataclass
class SampleSet:
    """Points (name -> float64 array), their true values, and what was dropped."""

    columns: dict
    truth: np.ndarray
    prec: int = oracle.START_PREC
    dropped_invalid: int = 0
    drawn: int = 0
    cache: dict = field(default_factory=dict)  # sub-expression -> float64 values

    def __len__(self) -> int:
        return len(self.truth)

    def subset(self, idx) -> "SampleSet":
        return SampleSet({k: v[idx] for k, v in self.columns.items()}, self.truth[idx],
                         self.prec, 0, 0)

    def values(self, e):
        return evaluate(e, self.columns, self.cache, len(self.truth))


def ranges_from_pre(pre, names: list[str]) -> dict[str, list[float]]:
    """Per-variable [lo, hi] implied by the conjuncts of the precondition (default: every
    finite double)."""
    rng = {v: [-MAXF, MAXF] for v in names}

    def conj(e):
        if e is None:
            return
        if e[0] == "and":
            conj(e[1])
            conj(e[2])
            return
        if e[0] not in ("<", "<=", ">", ">=", "=="):
            return
        op, a, b = e
        if b[0] == "var" or (b[0] == "fabs" and b[1][0] == "var"):
            op = {"<": ">", "<=": ">=", ">": "<", ">=": "<=", "==": "=="}[op]
            a, b = b, a
        c = _const(b)
        if c is None:
            return
        if a[0] == "var" and a[1] in rng:
            r = rng[a[1]]
            if op in ("<", "<="):
                r[1] = min(r[1], c)
            elif op in (">", ">="):
                r[0] = max(r[0], c)
            else:
                r[0] = r[1] = c
        elif a[0] == "fabs" and a[1][0] == "var" and a[1][1] in rng and op in ("<", "<="):
            r = rng[a[1][1]]
            r[0], r[1] = max(r[0], -c), min(r[1], c)

    conj(pre)
    return rng


def _const(e):
    try:
        if e[0] == "num":
            return float(e[1])
        if e[0] == "neg" and e[1][0] == "num":
            return -float(e[1][1])
    except OverflowError:
        return None
    return None


def draw(names, ranges, n, rng) -> dict:
    cols = {}
    for v in names:
        lo, hi = ranges[v]
        olo, ohi = int(ordinal(np.float64(lo))), int(ordinal(np.float64(hi)))
        o = rng.integers(olo, ohi + 1, size=n, dtype=np.int64, endpoint=False)
        cols[v] = from_ordinal(o)
    return cols


def sample(expr, pre=None, n: int = 256, seed: int = 0, names: list[str] | None = None,
           ranges: dict | None = None, max_tries: int = 60) -> SampleSet:
    """``n`` valid points of ``expr`` with their true values (fewer if the precondition
    or the domain of the expression rejects almost every draw)."""
    names = names or free_vars(expr)
    ranges = ranges or ranges_from_pre(pre, names)
    for v in names:
        if ranges[v][0] > ranges[v][1]:
            raise ValueError(f"empty range for {v}: {ranges[v]}")
    rng = np.random.default_rng(seed)
    cols = {v: np.empty(0) for v in names}
    truth = np.empty(0)
    dropped = drawn = 0
    top = oracle.START_PREC
    batch = max(4 * n, 1024)
    for _ in range(max_tries):
        if len(truth) >= n:
            break
        c = draw(names, ranges, batch, rng)
        if pre is not None:
            keep = np.asarray(evaluate(pre, c, {}, batch), bool)
            c = {k: v[keep] for k, v in c.items()}
        # only as many as still needed go to the (slow) oracle
        need = n - len(truth)
        m = len(next(iter(c.values()))) if names else (1 if not len(truth) else 0)
        take = min(m, need + need // 4 + 4)
        c = {k: v[:take] for k, v in c.items()}
        drawn += take
        vals, ok, p = oracle.true_values(expr, c)
        top = max(top, p)
        dropped += int((~ok).sum())
        cols = {k: np.concatenate([cols[k], c[k][ok]]) for k in names}
        truth = np.concatenate([truth, vals[ok]])
        if not names:
            break
        if m < batch // 50:
            batch = min(batch * 4, 1 << 20)
    cols = {k: v[:n] for k, v in cols.items()}
    return SampleSet(cols, truth[:n], top, dropped, drawn)


def describe_ranges(ranges: dict) -> str:
    parts = []
    for v, (lo, hi) in ranges.items():
        f = lambda x: "-max" if x == -MAXF else "max" if x == MAXF else f"{x:.6g}"
        parts.append(f"{v} in [{f(lo)}, {f(hi)}]")
    return ", ".join(parts)
