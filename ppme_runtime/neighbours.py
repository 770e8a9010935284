"""Cell lists and Verlet lists (with skin) over one or several particle sets.

A ``NeighbourList`` is a set of *blocks*, one per (source set, target set) pair: block
``(s, t)`` lists, for every owned particle i of s, the slots j of t (owned or ghost) with
``|pos_i - pos_j| < cutoff + skin`` at the last build, as CSR arrays ``start`` (n_local + 1)
and ``index``. Generated code loops ``for k in range(start[i], start[i+1]): j = index[k]``
and runs the loop body once per block with the target set's arrays, so one list can span
sets (DEM grains see grains and immobile wall grains) without a per-pair branch.

Half lists (``half=True``) apply Newton's third law within a set: an owned-owned pair
appears once, found by a half stencil over the cells (the rest of i's cell column after i
in cell order, then the columns after it), so the search scans half the volume. Which of
the two lists holds a pair can change at a rebuild; contact state follows it
(``ContactState.swap_sign``). A pair with a ghost always appears in the owned particle's list, and the ghost is never
written back ("newton off" across the ghost boundary, like LAMMPS ``newton off``): each side
of a periodic or rank boundary computes the pair for its own particle. Kernels may still
add the reaction to a ghost slot; ghost slots are scratch and are overwritten at the next
ghost update.

Periodic axes need no minimum image: periodic images are ghosts. Positions are binned on a
grid of cells of side >= cutoff + skin covering the domain plus the ghost margin; positions
outside are clamped into the border cells (clamping is monotone, so neighbours stay within
one cell of each other).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .particles import ParticleSet

# guard against absurd cell counts (tiny cutoffs in a large box)
_MAX_CELLS_PER_PARTICLE = 4
# mean entries per row from which kernels gather the pairs within the cut-off first
_LONG_ROW = 8
# mean particles per (cut-off + skin)³ from which the cell grid is made of columns
_DENSE = 6


@dataclass
class Block:
    source: str
    target: str
    start: np.ndarray  # int64 (n_source_local + 1)
    index: np.ndarray  # int32 (nnz,): target slots
    half: bool  # Newton's third law inside this block (source is target)
    max_row: int = 0  # the longest row: generated kernels size their per-row scratch by it
    # per row, the end of its leading entries that were within cutoff - skin at the build:
    # they stay within the cut-off until the next rebuild (each end moves <= skin/2), so
    # kernels take them without a distance test (None: no such entries, test every one)
    inner: np.ndarray | None = None

    @property
    def nnz(self) -> int:
        return int(self.start[-1]) if self.start.size else 0


class CellGrid:
    """Cell geometry over a region; ``bin(pos, n)`` sorts slots by cell (counting sort)."""

    def __init__(self, lo, hi, cell_size: float, n_particles: int, reach: int = 2):
        """Cells of side >= cell_size / reach; a search visits ``reach`` cells each way
        (reach 2 scans 2.2x less volume than 27 cells of full size, as LAMMPS's half bins).

        Dense 3-d sets (``_DENSE`` particles or more per cell_size³ on average) get columns
        instead: cells of side >= cell_size across, ``fine`` times thinner along z. The
        search (``_search_columns``) then reads, per neighbouring column, the one
        contiguous run of slots whose z is within reach of the particle (narrowed by the
        column's distance across): fewer and longer scans than 5x5x5 cells, -16 % for the
        LJ liquid; a sparse packing (grains) keeps the cubes."""
        lo = np.asarray(lo, np.float64)
        hi = np.asarray(hi, np.float64)
        dim = lo.size
        ext = hi - lo
        limit = max(27, _MAX_CELLS_PER_PARTICLE * max(n_particles, 1))
        self.fine = 1
        coarse = np.maximum(1, np.floor(ext / cell_size * (1 - 1e-12)).astype(np.int64))
        per_cell = 0.5 * n_particles / float(np.prod(coarse))  # callers pass 2x the count
        if dim == 3 and per_cell >= _DENSE:
            self.fine = int(min(8, per_cell // 3))
            nc = coarse.copy()
            nc[2] = max(1, int(np.floor(ext[2] / cell_size * self.fine * (1 - 1e-12))))
            if np.prod(nc) <= limit:
                self._finish(lo, ext, nc, dim, 1)
                return
            self.fine = 1
        nc = np.maximum(1, np.floor(ext / cell_size * reach * (1 - 1e-12)).astype(np.int64))
        while np.prod(nc) > limit and reach > 1:
            reach -= 1
            nc = np.maximum(1, np.floor(ext / cell_size * reach * (1 - 1e-12)).astype(np.int64))
        while np.prod(nc) > limit:
            nc = np.maximum(1, nc // 2)
        self._finish(lo, ext, nc, dim, reach)

    def _finish(self, lo, ext, nc, dim, reach) -> None:
        self.reach = int(reach)
        self.lo = np.zeros(3)
        self.lo[:dim] = lo
        self.nc = np.ones(3, dtype=np.int64)
        self.nc[:dim] = nc
        self.inv_cs = np.zeros(3)
        self.inv_cs[:dim] = nc / ext
        self.n_cells = int(np.prod(self.nc))

    def bin(self, pos: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cell of each slot, cell start offsets, slots ordered by cell)."""
        cell = np.empty(n, np.int64)
        start = np.zeros(self.n_cells + 1, np.int64)
        order = np.empty(n, np.int64)
        _bin(pos, n, self.lo, self.inv_cs, self.nc, cell, start, order)
        return cell, start, order


class NeighbourList:
    """Verlet list with skin over ``sources`` x ``targets`` (see the module docstring)."""

    def __init__(self, name: str, sources: list[str], targets: list[str], cutoff: float,
                 skin: float = 0.0, half: bool = False):
        if cutoff <= 0 or skin < 0:
            raise ValueError(f"neighbour list {name!r}: cutoff must be > 0 and skin >= 0")
        self.name = name
        self.sources = list(sources)
        self.targets = list(targets)
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.half = bool(half)
        self.blocks: dict[tuple[str, str], Block] = {}
        self.builds = 0
        self._capacity: dict[tuple[str, str], int] = {}

    @property
    def range(self) -> float:
        return self.cutoff + self.skin

    @property
    def long_rows(self) -> bool:
        """Whether the rows are long enough (on average) for generated kernels to gather
        the entries within the cut-off first, then run the pair body without a branch
        (ppme_analysis/codegen/emit.py): measured, a liquid's ~40 entries gain a quarter of
        the kernel's time, a granular packing's ~3 lose a tenth."""
        rows = sum(b.start.size - 1 for b in self.blocks.values())
        nnz = sum(b.nnz for b in self.blocks.values())
        return nnz >= _LONG_ROW * max(rows, 1)

    def block(self, source: str, target: str) -> Block:
        return self.blocks[(source, target)]

    def build(self, sets: dict[str, ParticleSet], grid: CellGrid) -> None:
        # owned slots and ghost slots are binned apart: owned pairs of a half list use a
        # half stencil (each pair met once), ghosts always a full one (see module docstring)
        binned = {}
        for t in self.targets:
            ts = sets[t]
            pos = ts.arrays["pos"]
            nl = ts.n_local
            _, cs_l, order_l = grid.bin(pos, nl)
            _, cs_g, order_g = grid.bin(pos[nl:], ts.n_ghost)
            order_g = order_g + nl
            rank = np.empty(nl, np.int64)
            rank[order_l] = np.arange(nl)
            if grid.fine > 1:
                # the column search reads the copies by axis (one array per axis: its
                # distance pass runs on several candidates at once, SIMD)
                cpos_l = np.ascontiguousarray(pos[order_l].T)
                cpos_g = np.ascontiguousarray(pos[order_g].T)
            else:
                cpos_l = np.ascontiguousarray(pos[order_l])
                cpos_g = np.ascontiguousarray(pos[order_g])
            binned[t] = (cs_l, cpos_l, order_l.astype(np.int32),
                         cs_g, cpos_g, order_g.astype(np.int32), rank)
        r2 = self.range**2
        # "surely inside": r < cutoff - skin at the build, so r < cutoff while no particle
        # moved more than skin/2 (the rebuild criterion); 1e-9 below it against round-off
        inner2 = (self.cutoff - self.skin) ** 2 * (1.0 - 1e-9) if self.cutoff > self.skin else -1.0
        for s in self.sources:
            ss = sets[s]
            for t in self.targets:
                cs_l, cpos_l, cslot_l, cs_g, cpos_g, cslot_g, rank = binned[t]
                same = s == t
                half = self.half and same
                key = (s, t)
                cap = self._capacity.get(key, max(64, 32 * ss.n_local))
                start = np.empty(ss.n_local + 1, np.int64)
                inner = np.empty(ss.n_local, np.int64)
                # one row's entries beyond cutoff - skin wait here while it is scanned, and
                # one column run's squared distances (a row meets each slot at most once)
                shell = np.empty(max(1, cslot_l.size + cslot_g.size), np.int32)
                dist2 = np.empty(shell.size) if grid.fine > 1 else shell[:0].astype(np.float64)
                old = self.blocks.pop(key, None)  # free the old list before the new one
                del old
                while True:
                    index = np.empty(cap, np.int32)  # slots < 2**31: half the bytes of int64
                    if grid.fine > 1:
                        nnz = _search_columns(ss.arrays["pos"], ss.n_local, rank, cs_l, cpos_l,
                                              cslot_l, cs_g, cpos_g, cslot_g, grid.lo,
                                              grid.inv_cs, grid.nc, self.range, same, half,
                                              start, index, inner2, inner, shell, dist2)
                    else:
                        nnz = _search(ss.arrays["pos"], ss.n_local, rank, cs_l, cpos_l, cslot_l,
                                      cs_g, cpos_g, cslot_g, grid.lo, grid.inv_cs, grid.nc,
                                      grid.reach, r2, same, half, start, index)
                        inner[:] = start[:-1]  # cubes (sparse sets, short rows): no split
                    if nnz <= cap:
                        break
                    cap = int(nnz * 1.1) + 16
                # keep the buffer (at most ~10 % slack) rather than copying it: lower peak memory
                self._capacity[key] = int(nnz * 1.1) + 16
                max_row = int(np.max(start[1:] - start[:-1])) if ss.n_local else 0
                self.blocks[key] = Block(s, t, start, index[:nnz], half, max_row, inner)
        self.builds += 1

    def pairs(self, sets: dict[str, ParticleSet], source: str, target: str) -> tuple[np.ndarray, np.ndarray]:
        """(id of i, id of j) per entry of a block, for tests and contact remapping."""
        b = self.blocks[(source, target)]
        rows = np.repeat(np.arange(b.start.size - 1), np.diff(b.start))
        return sets[source].arrays["id"][rows], sets[target].arrays["id"][b.index]


@njit(cache=True)
def _cell_coord(x, lo, inv_cs, nc):
    c = int(np.floor((x - lo) * inv_cs))
    if c < 0:
        c = 0
    elif c >= nc:
        c = nc - 1
    return c


@njit(cache=True)
def _gap_to_cell(x, a, c, lo, cs, nc):
    """Distance along one axis from x (in cell c) to cell a; 0 for c itself and for the
    border cells, which reach to infinity (positions outside the grid are clamped in)."""
    if a < c and a > 0:
        return max(x - (lo + (a + 1) * cs), 0.0)
    if a > c and a < nc - 1:
        return max((lo + a * cs) - x, 0.0)
    return 0.0


@njit(cache=True)
def _bin(pos, n, lo, inv_cs, nc, cell, start, order):
    dim = pos.shape[1]
    for i in range(n):
        c0 = _cell_coord(pos[i, 0], lo[0], inv_cs[0], nc[0])
        c1 = _cell_coord(pos[i, 1], lo[1], inv_cs[1], nc[1]) if dim > 1 else 0
        c2 = _cell_coord(pos[i, 2], lo[2], inv_cs[2], nc[2]) if dim > 2 else 0
        c = (c0 * nc[1] + c1) * nc[2] + c2
        cell[i] = c
        start[c + 1] += 1
    for c in range(start.size - 1):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    for i in range(n):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1


@njit(cache=True)
def _search(spos, ns, rank, cs_l, cpos_l, cslot_l, cs_g, cpos_g, cslot_g, lo, inv_cs, nc,
            reach, r2, same, half, start, index):
    """Verlet list of the owned source slots against the target's owned slots (cs_l...,
    in cell order) and ghost slots (cs_g...). Half lists: owned targets by a half stencil,
    i.e. the rest of i's own cell column after i in cell order, then the columns after
    i's column; ghosts always by the full stencil.

    Acceptance is branch-free: about one candidate in four is kept and a mispredicted
    branch costs more than the test; when a range surely fits, the slot is written always
    and kept only if accepted. (The scan is written out, not a helper: a call per cell
    column cost more than the scan itself.)"""
    dim = spos.shape[1]
    cap = index.size
    k = 0
    for i in range(ns):
        start[i] = k
        x0 = spos[i, 0]
        x1 = spos[i, 1] if dim > 1 else 0.0
        x2 = spos[i, 2] if dim > 2 else 0.0
        c0 = _cell_coord(x0, lo[0], inv_cs[0], nc[0])
        c1 = _cell_coord(x1, lo[1], inv_cs[1], nc[1]) if dim > 1 else 0
        c2 = _cell_coord(x2, lo[2], inv_cs[2], nc[2]) if dim > 2 else 0
        z_lo = max(c2 - reach, 0)
        z_hi = min(c2 + reach, nc[2] - 1)
        for a in range(max(c0 - reach, 0), min(c0 + reach + 1, nc[0])):
            for b in range(max(c1 - reach, 0), min(c1 + reach + 1, nc[1])):
                row = (a * nc[1] + b) * nc[2]
                for part in range(2):
                    if part == 0:  # owned targets
                        cpos = cpos_l
                        cslot = cslot_l
                        m0 = cs_l[row + z_lo]
                        m1 = cs_l[row + z_hi + 1]
                        skip = i if same else -1
                        if half:
                            if a < c0 or (a == c0 and b < c1):
                                continue  # an earlier column holds the pair
                            if a == c0 and b == c1:
                                m0 = rank[i] + 1  # own column: what follows i only
                    else:  # ghost targets
                        cpos = cpos_g
                        cslot = cslot_g
                        m0 = cs_g[row + z_lo]
                        m1 = cs_g[row + z_hi + 1]
                        skip = -1
                    if k + (m1 - m0) <= cap:
                        for m in range(m0, m1):
                            d = x0 - cpos[m, 0]
                            d2 = d * d
                            if dim > 1:
                                d = x1 - cpos[m, 1]
                                d2 += d * d
                            if dim > 2:
                                d = x2 - cpos[m, 2]
                                d2 += d * d
                            j = cslot[m]
                            index[k] = j
                            k += np.int64((d2 < r2) & (j != skip))
                    else:
                        for m in range(m0, m1):
                            d = x0 - cpos[m, 0]
                            d2 = d * d
                            if dim > 1:
                                d = x1 - cpos[m, 1]
                                d2 += d * d
                            if dim > 2:
                                d = x2 - cpos[m, 2]
                                d2 += d * d
                            j = cslot[m]
                            if d2 < r2 and j != skip:
                                if k < cap:
                                    index[k] = j
                                k += 1
    start[ns] = k
    return k


@njit(cache=True)
def _scan_column_run(cx, cy, cz, m0, m1, x0, x1, x2, r2, inner2, slots, skip, index, k, shell,
                     ks, dist2):
    """One column run of candidates m0..m1 (copies by axis: cx, cy, cz). First their
    squared distances, a pass without other stores that LLVM runs on several candidates at
    once (unsigned indices: no negative-index wraparound in the way); then the kept slots,
    split as they come, branch-free: each slot written to both streams, a stream's end
    advanced when it keeps it (within sqrt(inner2): ``index`` at k, the others: ``shell``
    at ks). Near the end of ``index`` it counts what does not fit (the caller grows it)."""
    b = np.uint64(m0)
    n = np.uint64(m1 - m0)
    for q in range(n):
        m = b + q
        d = x0 - cx[m]
        d2 = d * d
        d = x1 - cy[m]
        d2 += d * d
        d = x2 - cz[m]
        d2 += d * d
        dist2[q] = d2
    if k + ks + (m1 - m0) <= index.size:
        for q in range(n):
            j = slots[b + q]
            d2 = dist2[q]
            ok = j != skip
            index[k] = j
            shell[ks] = j
            k += np.int64((d2 < inner2) & ok)
            ks += np.int64((d2 >= inner2) & (d2 < r2) & ok)
        return k, ks
    for q in range(n):
        j = slots[b + q]
        d2 = dist2[q]
        if j == skip or d2 >= r2:
            continue
        if d2 < inner2:
            if k < index.size:
                index[k] = j
            k += 1
        else:
            shell[ks] = j
            ks += 1
    return k, ks


@njit(cache=True)
def _search_columns(spos, ns, rank, cs_l, cpos_l, cslot_l, cs_g, cpos_g, cslot_g, lo, inv_cs,
                    nc, r, same, half, start, index, inner2, inner, shell, dist2):
    """``_search`` on a grid of columns (3-d, ``CellGrid.fine`` > 1): per neighbouring
    column (a, b), the z-window of half-width sqrt(r² - (distance to the column across)²)
    is one contiguous run of cells. Half lists: owned targets in the columns after i's,
    and in i's own column those after i in cell order; ghosts in every column. Positions
    outside the grid are clamped into the border cells, so a border column reaches to
    infinity across (no pruning there). The copies are by axis (``cpos[a, m]``).

    Each row holds its entries within sqrt(inner2) (up to ``inner[i]``), then the others,
    each group in scan order: the kept entries go to two streams as they are scanned
    (the row's others wait in ``shell``), which costs less than a second pass over the
    row gathering the positions again (-15 % for the LJ liquid)."""
    cap = index.size
    r2 = r * r
    r2p = r2 * (1.0 + 1e-9)  # pruning only: conservative against rounding at cell edges
    n0 = nc[0]
    n1 = nc[1]
    n2 = nc[2]
    cs0 = 1.0 / inv_cs[0]
    cs1 = 1.0 / inv_cs[1]
    lx, ly, lz = cpos_l[0], cpos_l[1], cpos_l[2]
    gx, gy, gz = cpos_g[0], cpos_g[1], cpos_g[2]
    k = 0
    for i in range(ns):
        start[i] = k
        x0 = spos[i, 0]
        x1 = spos[i, 1]
        x2 = spos[i, 2]
        c0 = _cell_coord(x0, lo[0], inv_cs[0], n0)
        c1 = _cell_coord(x1, lo[1], inv_cs[1], n1)
        skip = i if same else -1
        ks = 0
        for a in range(_cell_coord(x0 - r, lo[0], inv_cs[0], n0),
                       _cell_coord(x0 + r, lo[0], inv_cs[0], n0) + 1):
            ex = _gap_to_cell(x0, a, c0, lo[0], cs0, n0)
            for b in range(_cell_coord(x1 - r, lo[1], inv_cs[1], n1),
                           _cell_coord(x1 + r, lo[1], inv_cs[1], n1) + 1):
                ey = _gap_to_cell(x1, b, c1, lo[1], cs1, n1)
                rem = r2p - ex * ex - ey * ey
                if rem <= 0.0:
                    continue
                w = np.sqrt(rem)
                z_lo = _cell_coord(x2 - w, lo[2], inv_cs[2], n2)
                z_hi = _cell_coord(x2 + w, lo[2], inv_cs[2], n2)
                row = (a * n1 + b) * n2
                if not (half and (a < c0 or (a == c0 and b < c1))):
                    m0 = cs_l[row + z_lo]
                    m1 = cs_l[row + z_hi + 1]
                    if half and a == c0 and b == c1:
                        m0 = max(m0, rank[i] + 1)
                    if m1 > m0:
                        k, ks = _scan_column_run(lx, ly, lz, m0, m1, x0, x1, x2, r2, inner2,
                                                 cslot_l, skip, index, k, shell, ks, dist2)
                m0 = cs_g[row + z_lo]
                m1 = cs_g[row + z_hi + 1]
                if m1 > m0:
                    k, ks = _scan_column_run(gx, gy, gz, m0, m1, x0, x1, x2, r2, inner2, cslot_g,
                                             -1, index, k, shell, ks, dist2)
        inner[i] = k
        for q in range(ks):
            if k + q < cap:
                index[k + q] = shell[q]
        k += ks
    start[ns] = k
    return k


@njit(cache=True)
def max_displacement2(pos, ref, n):
    """Largest squared displacement of the first n slots since ``ref`` was taken."""
    best = 0.0
    for i in range(n):
        d2 = 0.0
        for a in range(pos.shape[1]):
            d = pos[i, a] - ref[i, a]
            d2 += d * d
        if d2 > best:
            best = d2
    return best


@njit(cache=True)
def rebuild_due(pos, ref, n, lo, hi, check, half_skin2, moved):
    """The per-step Verlet test in one pass: one of the first n positions is beyond a
    checked side (``check[a]``), or (``moved``) moved more than the half skin since ``ref``
    (squared: ``half_skin2``). Tested block by block with an OR (no branch per particle),
    leaving at the first block that decides; an unchecked side is at infinity."""
    dim = pos.shape[1]
    blo = np.full(3, -np.inf)
    bhi = np.full(3, np.inf)
    for a in range(dim):
        if check[a]:
            blo[a] = lo[a]
            bhi[a] = hi[a]
    if n == 0:
        return False
    p = pos[:n].reshape(-1)  # rows of dim values (C order): constant strides below
    r = ref[:n].reshape(-1) if moved else p
    lim = half_skin2 if moved else np.inf
    if dim == 3:
        for b0 in range(0, n, 256):
            hit = False
            for i in range(b0, min(b0 + 256, n)):
                x = p[3 * i]
                y = p[3 * i + 1]
                z = p[3 * i + 2]
                dx = x - r[3 * i]
                dy = y - r[3 * i + 1]
                dz = z - r[3 * i + 2]
                hit |= ((dx * dx + dy * dy + dz * dz > lim) | (x < blo[0]) | (x > bhi[0])
                        | (y < blo[1]) | (y > bhi[1]) | (z < blo[2]) | (z > bhi[2]))
            if hit:
                return True
        return False
    for b0 in range(0, n, 256):
        hit = False
        for i in range(b0, min(b0 + 256, n)):
            d2 = 0.0
            for a in range(dim):
                x = p[dim * i + a]
                d = x - r[dim * i + a]
                d2 += d * d
                hit |= (x < blo[a]) | (x > bhi[a])
            hit |= d2 > lim
        if hit:
            return True
    return False


@njit(cache=True)
def any_outside(pos, n, lo, hi, check):
    """True when one of the first n positions is outside [lo, hi] on a checked axis."""
    for i in range(n):
        for a in range(pos.shape[1]):
            if check[a] and (pos[i, a] < lo[a] or pos[i, a] > hi[a]):
                return True
    return False


def brute_force_pairs(pos_i: np.ndarray, pos_j: np.ndarray, r: float, domain=None,
                      same: bool = False) -> set[tuple[int, int]]:
    """All (i, j) with minimum-image distance < r by O(N^2) search (reference for tests)."""
    d = pos_i[:, None, :] - pos_j[None, :, :]
    if domain is not None:
        d = domain.minimum_image(d)
    close = np.einsum("ijk,ijk->ij", d, d) < r * r
    if same:
        np.fill_diagonal(close, False)
    return set(zip(*map(lambda a: a.tolist(), np.nonzero(close))))
