"""Herbie's error measure: bits of error between a computed and the true double.

``bits = log2(1 + number of doubles between them)``: 0 when exact, 1 for one ulp, 64
for a NaN where the true value is a number. Doubles are mapped to integers in order (the
"ordinal"), so -0.0 and +0.0 are the same point and the measure is symmetric.
"""

from __future__ import annotations

import numpy as np

_MIN64 = np.int64(-0x8000000000000000)
MAX_BITS = 64.0


def ordinal(x) -> np.ndarray:
    """Monotone map of doubles to int64: consecutive doubles get consecutive integers."""
    i = np.asarray(x, dtype=np.float64).view(np.int64)
    return np.where(i < 0, _MIN64 - i, i)


def from_ordinal(o) -> np.ndarray:
    o = np.asarray(o, dtype=np.int64)
    return np.where(o < 0, _MIN64 - o, o).view(np.float64)


def ulps(approx, truth) -> np.ndarray:
    """Number of doubles between the two, exact (uint64: the span of doubles is 2^64)."""
    a = ordinal(approx)
    b = ordinal(truth)
    au, bu = a.view(np.uint64), b.view(np.uint64)
    with np.errstate(over="ignore"):
        # wrapping uint64 subtraction gives the exact difference of two int64 values
        return np.where(a >= b, au - bu, bu - au)


def bits(approx, truth) -> np.ndarray:
    """Per-point bits of error of ``approx`` against the correctly rounded ``truth``."""
    approx = np.atleast_1d(np.asarray(approx, dtype=np.float64))
    truth = np.atleast_1d(np.asarray(truth, dtype=np.float64))
    approx, truth = np.broadcast_arrays(approx, truth)
    d = ulps(approx, truth).astype(np.float64)  # large spans lose low bits: harmless
    out = np.log2(1.0 + d)
    an, tn = np.isnan(approx), np.isnan(truth)
    out = np.where(an != tn, MAX_BITS, out)
    out = np.where(an & tn, 0.0, out)
    return np.minimum(out, MAX_BITS)
