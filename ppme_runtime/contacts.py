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
            out[key] = _export_touching(b.start, b.index, sets[key[0]].arrays["id"],
                                        sets[key[1]].arrays["id"], self.touch[key],
                                        self.values[key])
        return out

    def remap(self, sets: dict[str, ParticleSet], table: dict | None) -> None:
        """Fresh arrays aligned with the rebuilt list, touching contacts restored by ids.

        An entry (i, j) takes the value of the first table row (id_i, id_j); in a same-set
        block an entry that no row matches takes ``swap_sign`` times the first row
        (id_j, id_i) (the pair seen from its other side, see "Orientation" above). Rows
        are found through the list itself: row (a, b) can only match entries of the row of
        a's owned slot (all entries of a list row are owned particles' rows), so the cost
        is the table length times a row's length, with no sort of the table."""
        for key, b in self.nlist.blocks.items():
            v, t = self._fresh(b.nnz)
            if table and key in table and table[key][0].size and b.nnz:
                oi, oj, ov = table[key]
                oi = np.ascontiguousarray(oi, dtype=np.int64)
                oj = np.ascontiguousarray(oj, dtype=np.int64)
                ov = np.ascontiguousarray(ov, dtype=self.dtype).reshape(oi.size, self.components)
                src = sets[key[0]]
                tgt_ids = sets[key[1]].arrays["id"]
                mark = np.zeros(b.nnz, np.uint8)  # 1: matched directly, 2: from the other side
                _restore_rows(_owned_slots(src, oi), oj, ov, b.start, b.index, tgt_ids,
                              v, t, mark, 1, False)
                if key[0] == key[1]:
                    _restore_rows(_owned_slots(src, oj), oi, ov, b.start, b.index, tgt_ids,
                                  v, t, mark, 2, self.swap_sign < 0)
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


def _owned_slots(ps: ParticleSet, ids: np.ndarray) -> np.ndarray:
    """Owned slot of each id (-1 where absent): a dense id table when the ids are compact
    (they are numbered from 0 when a set is created), else ``slot_of_ids`` (a sort)."""
    n = ps.n_local
    own = ps.arrays["id"][:n]
    if n == 0 or ids.size == 0:
        return np.full(ids.size, -1, np.int64)
    top = int(max(own.max(), ids.max())) + 1
    if int(min(own.min(), ids.min())) < 0 or top > 8 * (n + ids.size) + 1024:
        return ps.slot_of_ids(ids)
    return _dense_slots(own, ids, top)


@njit(cache=True)
def _dense_slots(own, ids, top):
    table = np.full(top, -1, np.int64)
    for s in range(own.size):
        table[own[s]] = s
    out = np.empty(ids.size, np.int64)
    for r in range(ids.size):
        out[r] = table[ids[r]]
    return out


@njit(cache=True)
def _restore_rows(row_slot, other_id, vals, start, index, tgt_ids, values, touch, mark,
                  level, negate):
    """For table row r: every entry of list row ``row_slot[r]`` whose target has id
    ``other_id[r]`` and that no row matched yet (``mark == 0``: the first row wins, as in a
    stable sort of the table) takes ``vals[r]`` (negated if ``negate``) and is marked
    ``level``."""
    for r in range(row_slot.size):
        s = row_slot[r]
        if s < 0 or s >= start.size - 1:
            continue
        b = other_id[r]
        for k in range(start[s], start[s + 1]):
            if mark[k] == 0 and tgt_ids[index[k]] == b:
                mark[k] = level
                touch[k] = 1
                for c in range(values.shape[1]):
                    values[k, c] = -vals[r, c] if negate else vals[r, c]


@njit(cache=True)
def _export_touching(start, index, src_ids, tgt_ids, touch, values):
    """(id_i, id_j, values) of the touching entries, in entry order."""
    cnt = 0
    for k in range(touch.size):
        if touch[k]:
            cnt += 1
    idi = np.empty(cnt, np.int64)
    idj = np.empty(cnt, np.int64)
    out = np.empty((cnt, values.shape[1]), values.dtype)
    at = 0
    for i in range(start.size - 1):
        for k in range(start[i], start[i + 1]):
            if touch[k]:
                idi[at] = src_ids[i]
                idj[at] = tgt_ids[index[k]]
                for c in range(values.shape[1]):
                    out[at, c] = values[k, c]
                at += 1
    return idi, idj, out
