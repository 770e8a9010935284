"""Particle storage: one structure of arrays per particle set.

Layout of every array of a set (index = slot):

    [0, n_local)                     particles this rank owns (integrated, reduced, written)
    [n_local, n_local + n_ghost)     ghost copies (periodic images on one rank; copies of
                                     a neighbouring rank's particles under MPI)
    [n_local + n_ghost, capacity)    free

Every slot carries a stable ``id`` (int64) that survives reordering, removal and, under
MPI, migration; ghosts carry the id of the particle they copy. Only the properties a
program asks for are allocated; ``ghosted`` names the ones copied into ghost slots
(``pos`` and ``id`` always are), so a property nobody reads across neighbours costs no
ghost traffic. Arrays are reallocated when the capacity grows, so generated code must
fetch them again after ``Scene.rebuild`` (kernels take arrays as arguments each call).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

SCALAR, VECTOR, INTEGER = "scalar", "vector", "integer"


@njit(cache=True)
def _permute_rows(rows, order, scratch):
    """rows[i] = rows[order[i]] for i < order.size (a permutation of the first rows)."""
    m = rows.shape[1]
    for i in range(order.size):
        for c in range(m):
            scratch[i, c] = rows[order[i], c]
    for i in range(order.size):
        for c in range(m):
            rows[i, c] = scratch[i, c]


@njit(cache=True)
def _compact_rows(rows, keep):
    """rows[i] = rows[keep[i]] for i < keep.size, in place (keep ascending, so keep[i] >= i:
    a row is read before it is overwritten); the rows before the first gap stay put."""
    m = rows.shape[1]
    first = 0
    while first < keep.size and keep[first] == first:
        first += 1
    for i in range(first, keep.size):
        s = keep[i]
        for c in range(m):
            rows[i, c] = rows[s, c]


@dataclass(frozen=True)
class PropSpec:
    """One property: ``kind`` scalar/vector/integer, ``dtype`` float64 unless asked."""

    kind: str = SCALAR
    dtype: str = "float64"
    init: float | tuple = 0.0

    def components(self, dim: int) -> int:
        return dim if self.kind == VECTOR else 1

    def numpy_dtype(self) -> np.dtype:
        return np.dtype(np.int64) if self.kind == INTEGER else np.dtype(self.dtype)


class ParticleSet:
    """Structure of arrays for one particle set (see the module docstring for the layout)."""

    def __init__(
        self,
        name: str,
        dim: int,
        props: dict[str, PropSpec] | None = None,
        positions: np.ndarray | None = None,
        *,
        immobile: bool = False,
        ghosted: tuple[str, ...] | set[str] | None = None,
        pos_dtype: str = "float64",
        grid_shape: tuple[int, ...] | None = None,
        grid_spacing: tuple[float, ...] | None = None,
        capacity: int | None = None,
        first_id: int = 0,
    ):
        self.name = name
        self.dim = int(dim)
        self.props: dict[str, PropSpec] = dict(props or {})
        for reserved in ("pos", "id"):
            if reserved in self.props:
                raise ValueError(f"property name {reserved!r} is built in")
        self.immobile = bool(immobile)
        # None = every property is ghosted (the safe default when no liveness is known)
        self.ghosted = set(self.props) if ghosted is None else set(ghosted)
        unknown = self.ghosted - set(self.props) - {"pos", "id"}
        if unknown:
            raise ValueError(f"ghosted properties not declared in set {name!r}: {sorted(unknown)}")
        self.ghosted -= {"pos", "id"}
        self.pos_dtype = np.dtype(pos_dtype)
        # a set created on a grid keeps its shape: slot i is grid point np.unravel_index(i)
        self.grid_shape = tuple(grid_shape) if grid_shape is not None else None
        self.grid_spacing = tuple(grid_spacing) if grid_spacing is not None else None
        positions = np.zeros((0, dim)) if positions is None else np.asarray(positions, float)
        if positions.ndim != 2 or positions.shape[1] != dim:
            raise ValueError(f"positions of set {name!r} must have shape (n, {dim})")
        n = positions.shape[0]
        self.n_local = 0
        self.n_ghost = 0
        self.removed = 0  # particles removed at open boundaries (an observable)
        self.next_id = int(first_id)
        self.capacity = 0
        self.arrays: dict[str, np.ndarray] = {}
        self._allocate(max(int(capacity or 0), n, 1))
        if n:
            self.add(positions)

    # ------------------------------------------------------------------ storage
    def _shape(self, name: str, cap: int) -> tuple[int, ...]:
        if name == "pos":
            return (cap, self.dim)
        if name == "id":
            return (cap,)
        c = self.props[name].components(self.dim)
        return (cap, c) if self.props[name].kind == VECTOR else (cap,)

    def _dtype(self, name: str) -> np.dtype:
        if name == "pos":
            return self.pos_dtype
        if name == "id":
            return np.dtype(np.int64)
        return self.props[name].numpy_dtype()

    def _allocate(self, cap: int) -> None:
        used = self.n_local + self.n_ghost
        new = {}
        for name in ("pos", "id", *self.props):
            a = np.zeros(self._shape(name, cap), dtype=self._dtype(name))
            if name in self.arrays and used:
                a[:used] = self.arrays[name][:used]
            new[name] = a
        self.arrays = new
        self.capacity = cap

    def reserve(self, total: int) -> bool:
        """Make room for ``total`` slots (local + ghost). True when arrays were reallocated."""
        if total <= self.capacity:
            return False
        self._allocate(max(total, int(self.capacity * 1.5) + 16))
        return True

    def __getitem__(self, name: str) -> np.ndarray:
        """The whole array of a property (all slots); kernels index it with slot numbers."""
        return self.arrays[name]

    def local(self, name: str) -> np.ndarray:
        """A view of the owned particles' values."""
        return self.arrays[name][: self.n_local]

    @property
    def n_total(self) -> int:
        return self.n_local + self.n_ghost

    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays.values())

    # ------------------------------------------------------------------ add / remove / reorder
    def add(self, positions: np.ndarray, ids: np.ndarray | None = None, **values) -> np.ndarray:
        """Append owned particles (drops the ghosts: call ``Scene.rebuild`` afterwards).

        Properties not given start at their declared initial value. Returns the new ids.
        """
        positions = np.asarray(positions, dtype=float).reshape(-1, self.dim)
        k = positions.shape[0]
        self.n_ghost = 0
        self.reserve(self.n_local + k)
        s = slice(self.n_local, self.n_local + k)
        self.arrays["pos"][s] = positions
        if ids is None:
            ids = np.arange(self.next_id, self.next_id + k, dtype=np.int64)
        ids = np.asarray(ids, dtype=np.int64)
        self.arrays["id"][s] = ids
        if k:
            self.next_id = max(self.next_id, int(ids.max()) + 1)
        for name, spec in self.props.items():
            self.arrays[name][s] = values.pop(name) if name in values else spec.init
        if values:
            raise ValueError(f"unknown properties for set {self.name!r}: {sorted(values)}")
        self.n_local += k
        return ids

    def remove(self, mask: np.ndarray, count_as_removed: bool = True) -> int:
        """Remove the owned particles where ``mask`` is true (ghosts are dropped too)."""
        mask = np.asarray(mask, dtype=bool)[: self.n_local]
        k = int(mask.sum())
        if k:
            keep = np.flatnonzero(~mask)
            for a in self.arrays.values():
                if a.flags.c_contiguous:  # in place by a kernel (numpy: a gather and a copy)
                    _compact_rows(a.reshape(a.shape[0], -1), keep)
                else:
                    a[: keep.size] = a[keep]
            self.n_local = keep.size
        self.n_ghost = 0
        if count_as_removed:
            self.removed += k
        return k

    def permute(self, order: np.ndarray) -> None:
        """Reorder the owned particles: new slot i holds old slot ``order[i]``."""
        order = np.asarray(order, dtype=np.int64)
        n = self.n_local
        if order.shape != (n,):
            raise ValueError(f"permute of set {self.name!r} needs {n} slots, got {order.shape}")
        scratch = {}
        for a in self.arrays.values():
            # rows gathered by a kernel through one scratch buffer per dtype and width
            # (numpy's fancy indexing allocated and walked each array twice: 3x slower)
            rows = a.reshape(a.shape[0], -1)
            key = (rows.dtype, rows.shape[1])
            if key not in scratch:
                scratch[key] = np.empty((n, rows.shape[1]), rows.dtype)
            _permute_rows(rows, order, scratch[key])
        self.n_ghost = 0

    def slot_of_ids(self, ids) -> np.ndarray:
        """Slots of the owned particles with the given ids (-1 where absent)."""
        ids = np.asarray(ids, dtype=np.int64)
        own = self.arrays["id"][: self.n_local]
        out = np.full(ids.shape, -1, dtype=np.int64)
        if own.size == 0:
            return out
        order = np.argsort(own, kind="stable")
        at = np.minimum(np.searchsorted(own[order], ids), own.size - 1)
        hit = own[order][at] == ids
        out[hit] = order[at[hit]]
        return out

    def __repr__(self) -> str:
        return (
            f"ParticleSet({self.name!r}, n_local={self.n_local}, n_ghost={self.n_ghost}, "
            f"props={list(self.props)}, immobile={self.immobile})"
        )
