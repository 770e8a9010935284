"""Regimes: branch on one input's value and use, in each interval, the candidate that is
best there. The split points come from dynamic programming over the sorted samples
(Herbie's regime inference); each boundary is then refined by bisection with the oracle
between the two samples that straddle it."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from . import oracle
from .errors import bits, from_ordinal, ordinal
from .evaluate import evaluate
from .expr import num

MAX_SEGMENTS = 4


def _segment(errs: np.ndarray, penalty: float, max_segments: int):
    """errs: (candidates, points) sorted along one variable. Returns (total, [(cand, end)])."""
    C, n = errs.shape
    P = np.concatenate([np.zeros((C, 1)), np.cumsum(errs, axis=1)], axis=1)
    best_prev = P.min(axis=0)  # one segment covering [0, j)
    choice_prev = [[(int(P[:, j].argmin()), j)] for j in range(n + 1)]
    results = [(best_prev[n], choice_prev[n])]
    for _k in range(2, max_segments + 1):
        best = np.full(n + 1, np.inf)
        choice = [None] * (n + 1)
        for j in range(2, n + 1):
            seg = P[:, j:j + 1] - P[:, 1:j]  # (C, j-1): segment [i, j) for i in 1..j-1
            cbest = seg.min(axis=0)
            tot = best_prev[1:j] + cbest
            i = int(tot.argmin())
            start = i + 1
            if not np.isfinite(tot[i]) or choice_prev[start] is None:
                continue
            best[j] = tot[i]
            choice[j] = choice_prev[start] + [(int(seg[:, i].argmin()), j)]
        best_prev, choice_prev = best, choice
        results.append((best[n], choice[n]))
    total, segs = min(results, key=lambda r: r[0] + penalty * (len(r[1]) - 1))
    # merge neighbours that chose the same candidate
    merged = []
    for c, end in segs:
        if merged and merged[-1][0] == c:
            merged[-1] = (c, end)
        else:
            merged.append((c, end))
    return total, merged


def infer(cands: list, errs: np.ndarray, samples, truth_expr, penalty_bits: float = 0.15,
          max_segments: int = MAX_SEGMENTS, depth: int = 2, idx=None):
    """The best branched expression over ``cands`` (errs: candidates x points), or None
    when no split beats the best single candidate by ``penalty_bits`` per point.

    With ``depth`` 2 each interval may branch again on another input (Herbie branches on
    one variable only; a quadratic's regimes depend on two of its coefficients)."""
    if idx is None:
        idx = np.arange(errs.shape[1])
    sub = errs[:, idx]
    n = sub.shape[1]
    single = sub.sum(axis=1).min()
    best = None
    for v, col in samples.columns.items():
        order = idx[np.argsort(col[idx], kind="stable")]
        total, segs = _segment(errs[:, order], penalty_bits * n, max_segments)
        if len(segs) < 2:
            continue
        if best is None or total < best[0]:
            best = (total, v, order, segs)
    if best is None or best[0] > single - penalty_bits * n:
        return None
    total, v, order, segs = best
    col = samples.columns[v][order]
    bounds = []
    for (c_left, end), (c_right, _) in zip(segs, segs[1:]):
        lo, hi = col[end - 1], col[end]
        other = {k: samples.columns[k][order[end]] for k in samples.columns}
        bounds.append(refine(cands[c_left], cands[c_right], v, lo, hi, other, truth_expr))
    pieces = []
    start = 0
    for c, end in segs:
        piece = cands[c]
        if depth > 1 and end - start >= 32:
            inner = infer(cands, errs, samples, truth_expr, penalty_bits, max_segments,
                          depth - 1, order[start:end])
            if inner is not None:
                piece = inner
        pieces.append(piece)
        start = end
    expr = pieces[-1]
    for piece, t in reversed(list(zip(pieces[:-1], bounds))):
        expr = ("if", ("<", ("var", v), num(Fraction(t))), piece, expr)
    return expr


def refine(left, right, v, lo, hi, other: dict, truth_expr, steps: int = 10) -> float:
    """A threshold t in (lo, hi] with ``left`` used below it: bisection in the ordinal
    space of doubles on which candidate is more accurate at the probe point."""
    olo, ohi = int(ordinal(np.float64(lo))), int(ordinal(np.float64(hi)))
    for _ in range(steps):
        if ohi - olo <= 1:
            break
        mid = (olo + ohi) // 2
        x = float(from_ordinal(np.int64(mid)))
        point = dict(other)
        point[v] = x
        try:
            t, _ = oracle.true_value(truth_expr, point)
        except oracle.Invalid:
            break
        cols = {k: np.array([float(val)]) for k, val in point.items()}
        el = bits(evaluate(left, cols, {}, 1), t)[0]
        er = bits(evaluate(right, cols, {}, 1), t)[0]
        if el <= er:
            olo = mid
        else:
            ohi = mid
    lo_f = float(from_ordinal(np.int64(olo)))
    hi_f = float(from_ordinal(np.int64(ohi)))
    return shortest_between(lo_f, hi_f)


def shortest_between(lo: float, hi: float) -> str:
    """The shortest decimal whose double lies in (lo, hi] (a readable threshold)."""
    for p in range(1, 18):
        for s in (f"{hi:.{p}g}", f"{(lo + hi) / 2:.{p}g}"):
            if lo < float(s) <= hi:
                return s
    return repr(hi)
