"""Initial particle positions: ``grid``, ``lattice`` and ``box`` layouts of the language.

- ``grid(domain, counts)``: cell-centred points, ``counts[a]`` per axis filling the domain;
  C order (last axis fastest), so slot i is grid point ``np.unravel_index(i, counts)``.
- ``lattice(domain, kind, a)``: sc / bcc / fcc of lattice constant a; whole cells filling
  the domain from ``lo`` (LAMMPS's ``lattice fcc`` + ``create_atoms`` on a box of n·a).
- ``box(lo, hi, spacing)``: simple cubic points ``lo + k·spacing <= hi`` on every axis.
"""

from __future__ import annotations

import numpy as np

# basis points of the unit cell, in units of the lattice constant
LATTICE_BASIS = {
    "sc": [(0.0, 0.0, 0.0)],
    "bcc": [(0.0, 0.0, 0.0), (0.5, 0.5, 0.5)],
    "fcc": [(0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5), (0.0, 0.5, 0.5)],
}

# tolerance (relative to the spacing) for points landing exactly on an upper bound
_EPS = 1e-9


def grid(lo, hi, counts) -> tuple[np.ndarray, tuple[float, ...]]:
    """Cell-centred grid points and the spacing per axis."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    counts = tuple(int(c) for c in counts)
    if len(counts) != lo.size or any(c < 1 for c in counts):
        raise ValueError(f"grid needs one positive count per axis, got {counts}")
    h = (hi - lo) / np.asarray(counts)
    axes = [lo[a] + (np.arange(counts[a]) + 0.5) * h[a] for a in range(lo.size)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1), tuple(h.tolist())


def lattice(lo, hi, kind: str, a: float) -> np.ndarray:
    """Lattice points of constant a filling [lo, hi) with whole unit cells (3-d and 2-d)."""
    if kind not in LATTICE_BASIS:
        raise ValueError(f"lattice kind must be one of {sorted(LATTICE_BASIS)}, got {kind!r}")
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    dim = lo.size
    if a <= 0:
        raise ValueError("lattice constant must be positive")
    cells = np.floor((hi - lo) / a + _EPS).astype(int)
    if np.any(cells < 1):
        raise ValueError(f"lattice constant {a} is larger than the domain")
    basis = np.unique(np.array(LATTICE_BASIS[kind])[:, :dim], axis=0)
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in cells], indexing="ij"), -1).reshape(-1, dim)
    pts = (idx[:, None, :] + basis[None, :, :]).reshape(-1, dim)
    return lo + a * pts


def box(lo, hi, spacing: float) -> np.ndarray:
    """Points lo + k·spacing <= hi on every axis (an interval [x, x] gives one layer)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if spacing <= 0:
        raise ValueError("box spacing must be positive")
    if np.any(hi < lo):
        raise ValueError(f"box needs lo <= hi, got {lo} .. {hi}")
    counts = np.floor((hi - lo) / spacing + _EPS).astype(int) + 1
    axes = [lo[a] + spacing * np.arange(counts[a]) for a in range(lo.size)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)
