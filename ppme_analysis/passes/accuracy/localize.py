"""Localization: the local error of every operation, on exact arguments.

For an operation node, its exact arguments are rounded to doubles, the operation is
applied in float64, and the result is compared with the correctly rounded exact value of
the node. A large local error marks where the expression loses bits (a cancellation, an
overflow): that is where rewriting pays.
"""

from __future__ import annotations

import numpy as np

from . import oracle
from .errors import bits
from .evaluate import apply_op
from .expr import subterms


def local_errors(e, samples, npts: int = 64) -> list[tuple[tuple, float]]:
    """(path, mean local bits) for every operation of ``e``, largest first."""
    n = min(npts, len(samples))
    cols = {k: v[:n] for k, v in samples.columns.items()}
    memos = oracle.exact_subvalues(e, cols, min(max(samples.prec, 128), 1024))
    ok = [m for m in memos if m is not None]
    if not ok:
        return []
    out = []
    for path, sub in subterms(e):
        if sub[0] in ("num", "var", "const"):
            continue
        try:
            args = [np.array([_dbl(m.get(a)) for m in ok]) for a in sub[1:]]
            whole = np.array([_dbl(m.get(sub)) for m in ok])
        except (KeyError, TypeError):
            continue
        with np.errstate(all="ignore"):
            approx = apply_op(sub[0], args)
        err = bits(np.asarray(approx, float), whole)
        out.append((path, float(np.nanmean(err))))
    out.sort(key=lambda pe: -pe[1])
    return out


def _dbl(v):
    if v is None:
        return np.nan
    if isinstance(v, bool):
        return float(v)
    return oracle.to_double(v)
