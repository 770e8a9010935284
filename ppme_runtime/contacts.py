"""Per-contact state (e.g. the DEM tangential displacement ``ut``).

The fast form is one value row and one ``touch`` flag per neighbour-list entry, aligned
with the block's ``index`` array, so a kernel reads ``values[k]`` for entry k. The lasting
form is a table of ``(id_i, id_j, value)`` for the touching entries (``export``); a rebuild
exports, rebuilds the list and imports by ids (``remap``), so the state survives Verlet
rebuilds, reordering, removal of other particles and, under MPI, migration (the table is
what travels with a particle).

Lifetime, enforced by the kernel for every entry it visits (``expire`` does the same for a
kernel that does not):

- pair beyond the cut-off: ``touch[k] = 0`` and ``values[k] = init`` (the contact is dropped);
- pair within the cut-off: ``touch[k] = 1``; a new contact starts from ``init`` because every
  non-touching entry holds ``init``.

Only touching entries are exported, so a contact that ended is never resurrected.

Orientation: within one set, a pair may be listed as (i, j) before a rebuild and as (j, i)
after it (a half list may put it in the other particle's list; a pair that becomes a
periodic or rank-boundary pair is listed from both sides). ``swap_sign`` says how the state looks from
the other side: +1 for a symmetric state (a count, a bond length), -1 for an antisymmetric
one (the DEM tangential displacement: u_t(j, i) = -u_t(i, j)).
The physics of the state (e.g. the tangent-plane projection) belongs to the program.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .neighbours import NeighbourList
from .particles import ParticleSet


class ContactState:
    def __init__(self, name: str, nlist: NeighbourList, components: int = 1, init=0.0,
                 dtype: str = "float64", swap_sign: float = 1.0):
        if swap_sign not in (1.0, -1.0):
            raise ValueError("swap_sign must be +1 (symmetric state) or -1 (antisymmetric)")
        self.swap_sign = float(swap_sign)
        self.name = name
        self.nlist = nlist
        self.components = int(components)
        self.init = np.broadcast_to(np.asarray(init, dtype=dtype), (self.components,)).copy()
        self.dtype = np.dtype(dtype)
        self.values: dict[tuple[str, str], np.ndarray] = {}
        self.touch: dict[tuple[str, str], np.ndarray] = {}

    def block(self, source: str, target: str) -> tuple[np.ndarray, np.ndarray]:
        """(values (nnz, components), touch (nnz,) uint8) of one block."""
        return self.values[(source, target)], self.touch[(source, target)]

    def _fresh(self, nnz: int) -> tuple[np.ndarray, np.ndarray]:
        v = np.empty((nnz, self.components), self.dtype)
        v[:] = self.init
        return v, np.zeros(nnz, np.uint8)

    def export(self, sets: dict[str, ParticleSet]) -> dict:
        """The touching contacts as {block: (id_i, id_j, values)}. Call before a rebuild."""
        out = {}
        for key, b in self.nlist.blocks.items():
            if key not in self.values or self.values[key].shape[0] != b.nnz:
                continue  # the list was rebuilt without us: nothing consistent to keep
            t = self.touch[key].astype(bool)
            idi, idj = self.nlist.pairs(sets, *key)
            out[key] = (idi[t], idj[t], self.values[key][t].copy())
        return out

    def remap(self, sets: dict[str, ParticleSet], table: dict | None) -> None:
        """Fresh arrays aligned with the rebuilt list, touching contacts restored by ids."""
        for key, b in self.nlist.blocks.items():
            v, t = self._fresh(b.nnz)
            if table and key in table and table[key][0].size and b.nnz:
                oi, oj, ov = table[key]
                ni, nj = self.nlist.pairs(sets, *key)
                m = int(max(oi.max(), oj.max(), ni.max(), nj.max())) + 1
                old = oi * m + oj
                order = np.argsort(old, kind="stable")
                old_sorted = old[order]
                new = ni * m + nj
                at = np.minimum(np.searchsorted(old_sorted, new), old_sorted.size - 1)
                hit = old_sorted[at] == new
                v[hit] = ov[order[at[hit]]]
                t[hit] = 1
                if key[0] == key[1] and not hit.all():
                    # the pair seen from its other side (see "Orientation" above)
                    rev = nj * m + ni
                    at2 = np.minimum(np.searchsorted(old_sorted, rev), old_sorted.size - 1)
                    hit2 = (~hit) & (old_sorted[at2] == rev)
                    v[hit2] = self.swap_sign * ov[order[at2[hit2]]]
                    t[hit2] = 1
            self.values[key] = v
            self.touch[key] = t

    def expire(self, sets: dict[str, ParticleSet]) -> None:
        """Drop the contacts whose pair is beyond the cut-off now (the kernel usually does this)."""
        c2 = self.nlist.cutoff**2
        for key, b in self.nlist.blocks.items():
            s, t = key
            _expire(sets[s].arrays["pos"], sets[t].arrays["pos"], b.start, b.index,
                    self.values[key], self.touch[key], self.init, c2)

    def n_touching(self) -> int:
        return int(sum(int(t.sum()) for t in self.touch.values()))

    def lookup(self, sets: dict[str, ParticleSet], id_i: int, id_j: int,
               source: str, target: str) -> np.ndarray | None:
        """The state of the touching contact (id_i, id_j), or None (for tests and debugging)."""
        idi, idj = self.nlist.pairs(sets, source, target)
        k = np.flatnonzero((idi == id_i) & (idj == id_j) & (self.touch[(source, target)] == 1))
        return self.values[(source, target)][k[0]].copy() if k.size else None


@njit(cache=True)
def _expire(spos, tpos, start, index, values, touch, init, c2):
    for i in range(start.size - 1):
        for k in range(start[i], start[i + 1]):
            j = index[k]
            d2 = 0.0
            for a in range(spos.shape[1]):
                d = spos[i, a] - tpos[j, a]
                d2 += d * d
            if d2 >= c2:
                touch[k] = 0
                for c in range(values.shape[1]):
                    values[k, c] = init[c]
            else:
                touch[k] = 1
