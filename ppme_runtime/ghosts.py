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
        for ps in sets:
            n = ps.n_local
            base = ps.arrays["pos"][:n].astype(np.float64)
            src = np.arange(n, dtype=np.int64)
            shift = np.zeros((n, ps.dim))
            # axis by axis, images of images included, so edges and corners are covered
            for a in np.flatnonzero(d.periodic):
                x = base[src, a] + shift[:, a]
                low = np.flatnonzero(x < d.lo[a] + margin)
                high = np.flatnonzero(x >= d.hi[a] - margin)
                add_src = np.concatenate([src[low], src[high]])
                add_shift = np.concatenate([shift[low], shift[high]])
                add_shift[: low.size, a] += d.length[a]
                add_shift[low.size :, a] -= d.length[a]
                src = np.concatenate([src, add_src])
                shift = np.concatenate([shift, add_shift])
            g_src = src[n:].copy()
            g_shift = shift[n:].copy()
            ps.n_ghost = 0
            ps.reserve(n + g_src.size)
            ps.n_ghost = g_src.size
            self.src[ps.name] = g_src
            self.shift[ps.name] = g_shift
            s = slice(n, n + g_src.size)
            ps.arrays["pos"][s] = ps.arrays["pos"][g_src] + g_shift
            ps.arrays["id"][s] = ps.arrays["id"][g_src]
            for name in ps.ghosted:
                ps.arrays[name][s] = ps.arrays[name][g_src]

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
