"""Ghost layers.

A ghost is a read-only copy of a particle that a neighbour list may point at: on one rank
the periodic images (like LAMMPS), under MPI also copies of neighbouring ranks' particles.
Everything above this module (neighbour lists, contact state, kernels) sees ghosts only as
slots ``>= n_local`` of the same arrays, so adding MPI means adding an exchange class with
the same two methods:

- ``build(sets, margin)`` (at a rebuild): choose the ghosts of every set and fill their
  ``pos``, ``id`` and ghosted properties;
- ``update(pset, names)`` (between rebuilds): refresh the named properties of the existing
  ghosts (``pos`` included when named) from their owners.

``PeriodicSelfExchange`` is the one-rank exchange. Each ghost records the owned slot it
copies (``ghost_src``) and the shift added to its position (``ghost_shift``), so a refresh is
a gather.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .domain import Domain
from .particles import ParticleSet


class PeriodicSelfExchange:
    """Periodic images on a single rank."""

    def __init__(self, domain: Domain):
        self.domain = domain
        self.src: dict[str, np.ndarray] = {}
        self.shift: dict[str, np.ndarray] = {}
        self.bytes_last_update = 0

    def build(self, sets: list[ParticleSet], margin: float) -> None:
        d = self.domain
        for a in np.flatnonzero(d.periodic):
            if 2.0 * margin > d.length[a]:
                raise ValueError(
                    f"periodic axis {a} is {d.length[a]:g} long, shorter than twice the "
                    f"neighbour range {margin:g}: a particle would meet two images of another"
                )
        periodic = np.asarray(d.periodic, np.bool_)
        for ps in sets:
            n = ps.n_local
            g_src, g_shift = _periodic_images(ps.arrays["pos"], n, np.asarray(d.lo, np.float64),
                                              np.asarray(d.hi, np.float64),
                                              np.asarray(d.length, np.float64), periodic,
                                              float(margin))
            ps.n_ghost = 0
            ps.reserve(n + g_src.size)  # may reallocate: read the arrays after it
            ps.n_ghost = g_src.size
            self.src[ps.name] = g_src
            self.shift[ps.name] = g_shift
            if g_src.size == 0:
                continue
            _gather_shift(ps.arrays["pos"], n, g_src, g_shift)
            _gather1(ps.arrays["id"], n, g_src)
            for name in ps.ghosted:
                a = ps.arrays[name]
                if a.ndim == 1:
                    _gather1(a, n, g_src)
                elif a.ndim == 2:
                    _gather2(a, n, g_src)
                else:
                    a[n : n + g_src.size] = a[g_src]

    def update(self, ps: ParticleSet, names) -> None:
        src = self.src.get(ps.name)
        if src is None or src.size == 0:
            return
        n = ps.n_local
        for name in names:
            if name == "pos":
                _gather_shift(ps.arrays["pos"], n, src, self.shift[ps.name])
            elif name in ps.ghosted:
                a = ps.arrays[name]
                if a.ndim == 1:
                    _gather1(a, n, src)
                else:
                    _gather2(a, n, src)
            elif name != "id":
                raise KeyError(f"property {name!r} of set {ps.name!r} is not ghosted")


@njit(cache=True)
def _periodic_images(pos, n, lo, hi, length, periodic, margin):
    """(owned slot copied, shift added) of every periodic image within ``margin`` of the
    domain: axis by axis over the owned slots and the images found so far (images of images
    give the edges and corners); per axis the images shifted up (near lo) come first, then
    those shifted down. One pass per axis to count, one to fill (numpy's version allocated
    and concatenated a dozen arrays: ~5x slower for the LJ box)."""
    dim = pos.shape[1]
    total = n
    src = np.arange(n, dtype=np.int64)
    shift = np.zeros((n, dim))
    for a in range(dim):
        if not periodic[a]:
            continue
        low = lo[a] + margin
        high = hi[a] - margin
        n_low = 0
        n_high = 0
        for g in range(total):
            x = pos[src[g], a] + shift[g, a]
            if x < low:
                n_low += 1
            if x >= high:
                n_high += 1
        grown = total + n_low + n_high
        src2 = np.empty(grown, np.int64)
        shift2 = np.empty((grown, dim))
        k_low = total
        k_high = total + n_low
        for g in range(total):
            src2[g] = src[g]
            for c in range(dim):
                shift2[g, c] = shift[g, c]
            x = pos[src[g], a] + shift[g, a]
            if x < low:
                src2[k_low] = src[g]
                for c in range(dim):
                    shift2[k_low, c] = shift[g, c]
                shift2[k_low, a] += length[a]
                k_low += 1
            if x >= high:
                src2[k_high] = src[g]
                for c in range(dim):
                    shift2[k_high, c] = shift[g, c]
                shift2[k_high, a] -= length[a]
                k_high += 1
        src = src2
        shift = shift2
        total = grown
    return src[n:].copy(), shift[n:].copy()


@njit(cache=True)
def _gather_shift(pos, n, src, shift):
    for g in range(src.size):
        for a in range(pos.shape[1]):
            pos[n + g, a] = pos[src[g], a] + shift[g, a]


@njit(cache=True)
def _gather1(a, n, src):
    for g in range(src.size):
        a[n + g] = a[src[g]]


@njit(cache=True)
def _gather2(a, n, src):
    for g in range(src.size):
        for c in range(a.shape[1]):
            a[n + g, c] = a[src[g], c]
