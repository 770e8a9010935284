"""Many ranks: Cartesian domain decomposition, ghost layers, migration, collective checks
and parallel output, on mpi4py (imported only here, and only when a run has ranks).

How a run goes parallel (``go_parallel``, called by ``SimulationBase`` after ``init``):
every rank builds the whole scene and runs the init block *replicated*, with the same
seed, so the initial state is bit-for-bit the one-rank state; then each rank keeps the
particles inside its sub-domain and the exchange below takes over the ghosts. The
decomposition is a Cartesian product of slabs: ``MPI.Compute_dims`` factors, the largest
given to the longest axis of the particle distribution; the cuts along an axis sit at the
quantiles of the particles' coordinates (between two distinct values, so a lattice plane is
never split), or at grid-cell boundaries for a set created on a grid.

``MPIExchange`` has the interface of ``ghosts.PeriodicSelfExchange``:

- ``build(sets, margin)``: every owned particle within ``margin`` of its sub-domain's faces
  is tested against every rank's box widened by ``margin``, under every periodic image
  (shift by -L, 0, +L per periodic axis); each hit becomes a ghost on that rank (a shifted
  one on this rank when the rank spans a periodic axis). Ghosts carry ``pos``, ``id`` and
  only the set's ``ghosted`` properties (the liveness result). The search and its sort are
  one numba kernel; after one count ``Alltoall`` the rows travel as a refresh does, by the
  persistent requests the steps then reuse (the ids once, by nonblocking messages).
- ``update(set, names)`` / ``start_update``: the same ghosts refreshed point to point, one
  persistent message per property and peer, packed by numba kernels and received straight
  into the ghost slots (positions with their image shift added by the sender); a rank's
  own periodic images are a local copy.
- ``migrate(scene, tables)`` (called by ``Scene.rebuild`` after wrapping and removal, before
  ghosts and lists): an owned particle whose position is in another rank's box moves there
  with all its properties and its id, and the rows of every contact table whose first
  particle it is (contacts are keyed by ids) move with it, all in one exchange (with the
  copies of same-set rows for the ranks that will hold the particle as a ghost); then the
  particle imbalance is measured and, above ``threshold``, the cuts are moved to the new
  quantiles and the particles migrate once more.

Per step (``sync_parallel``, ``check_finite_collective``): one small reduction (a persistent
``Allreduce_init`` request, MPI 4; an ``Iallreduce`` on an older MPI) carries every rank's
rebuild flag and the verdict of the previous step's non-finite check, while
the ghost messages travel; so a step of a scene with neighbour lists synchronises once.
``MPIExchange.times`` keeps the seconds spent communicating, for ``bench/scaling.py``.

Newton's third law across ranks is avoided, not accumulated back: the generated scenes use
full lists, and a half list lists a pair with a ghost from both sides (``neighbours.py``),
so every rank computes each pair for its own particle and ghosts are never written back.

Pair sums on two ranks visit the same neighbours in another order (ghost slots differ), so
results agree with one rank to rounding (about 1e-16 per step, grown by the dynamics), not
bit for bit; grid stencils are bit-identical (same formula, same order).
"""

from __future__ import annotations

import atexit
import functools
import itertools
import os
import sys
import time as _time
import weakref
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from numba import njit

from .checks import NonFiniteError, find_nonfinite
from .contacts import _owned_slots
from .output import _VTK_TYPES, CSVSeries, atomic_write_text, write_vtu
from .particles import ParticleSet

# max / mean owned particles that triggers new cuts (at a rebuild). Low, because every
# rank waits for the busiest one at each step: 2 % more particles on one rank cost about
# 2 % of the step, a rebalance costs one allgather of a coordinate and a migration.
# (Lennard-Jones needs it: a lattice plane on the periodic seam splits in two as soon as
# the atoms vibrate, leaving one rank ~2.5 % more atoms.)
DEFAULT_IMBALANCE_THRESHOLD = 1.02


_MPI_MODULE = None


def _MPI():
    global _MPI_MODULE
    if _MPI_MODULE is None:
        from mpi4py import MPI  # only ever imported on a run with ranks

        _MPI_MODULE = MPI
    return _MPI_MODULE


# os.sched_yield is missing on some platforms (macOS): there the plain Waitall is used
_YIELD = os.environ.get("PPME_MPI_YIELD", "1") != "0" and hasattr(os, "sched_yield")


def _waitall(reqs, collective=None) -> None:
    """Wait for the requests (and a persistent collective, tested on its own: mpich's
    ``Testall`` fails on one in a list), giving the core away between polls: on a machine
    with more busy processes than cores the rank we wait for may need this core (mpich's own
    wait spins). On an idle machine a poll and a ``sched_yield`` cost about a microsecond."""
    Request = _MPI().Request
    if not _YIELD:
        Request.Waitall(reqs)
        if collective is not None:
            collective.Wait()
        return
    while not Request.Testall(reqs):
        os.sched_yield()
    if collective is not None:
        while not collective.Test():
            os.sched_yield()


# ---------------------------------------------------------------------- decomposition
def choose_dims(size: int, extents) -> list[int]:
    """Ranks per axis: ``MPI.Compute_dims`` factors (descending), the largest factor on the
    longest extent."""
    extents = np.asarray(extents, float)
    factors = sorted(_MPI().Compute_dims(size, extents.size), reverse=True)
    dims = [1] * extents.size
    for f, a in zip(factors, np.argsort(-extents, kind="stable")):
        dims[int(a)] = int(f)
    return dims


def _quantile_cuts(x: np.ndarray, parts: int, lo: float, hi: float) -> np.ndarray:
    """``parts - 1`` interior cuts that split the values x into near-equal counts, each cut
    midway between two distinct values (a lattice plane stays on one side)."""
    if parts == 1:
        return np.zeros(0)
    xs = np.sort(np.asarray(x, float))
    cuts = []
    for k in range(1, parts):
        if xs.size < 2:
            cuts.append(lo + (hi - lo) * k / parts)
            continue
        i = int(round(xs.size * k / parts))
        i = min(max(i, 1), xs.size - 1)
        a, b = xs[i - 1], xs[i]
        if a == b:  # move to the nearest change of value
            up = np.searchsorted(xs, a, side="right")
            down = np.searchsorted(xs, a, side="left")
            if up < xs.size and (up - i <= i - down or down == 0):
                a, b = xs[up - 1], xs[up]
            elif down > 0:
                a, b = xs[down - 1], xs[down]
        cuts.append(0.5 * (a + b) if a != b else a)
    return np.maximum.accumulate(np.asarray(cuts))


class Decomposition:
    """A Cartesian split of the domain: ``dims[a]`` slabs along axis a separated by
    ``cuts[a]`` (interior cut positions). Rank = C-order index of its slab coordinates.
    Outer sides of a non-periodic axis extend to infinity (a grain a little beyond a wall
    or an open side before its removal still has an owner)."""

    def __init__(self, domain, dims, cuts):
        self.domain = domain
        self.dims = [int(p) for p in dims]
        self.cuts = [np.asarray(c, float).reshape(-1) for c in cuts]
        self.size = int(np.prod(self.dims))
        d = domain
        self.edges = []
        for a in range(d.dim):
            lo = d.lo[a] if d.periodic[a] else -np.inf
            hi = d.hi[a] if d.periodic[a] else np.inf
            self.edges.append(np.concatenate([[lo], self.cuts[a], [hi]]))
        # the cuts of all axes in one array for ``_owner_of`` (axis a: cut_at[a]:cut_at[a+1])
        self._cut_flat = np.concatenate([np.zeros(0)] + self.cuts).astype(np.float64)
        self._cut_at = np.concatenate([[0], np.cumsum([c.size for c in self.cuts])]
                                      ).astype(np.int64)
        self._stride = np.array([int(np.prod(self.dims[a + 1:])) for a in range(d.dim)],
                                np.int64)

    def coords(self, rank: int) -> tuple[int, ...]:
        return tuple(int(c) for c in np.unravel_index(rank, self.dims))

    def rank_of(self, coords) -> int:
        return int(np.ravel_multi_index(tuple(coords), self.dims))

    def box(self, rank: int) -> tuple[np.ndarray, np.ndarray]:
        c = self.coords(rank)
        lo = np.array([self.edges[a][c[a]] for a in range(len(c))])
        hi = np.array([self.edges[a][c[a] + 1] for a in range(len(c))])
        return lo, hi

    def owner(self, pos: np.ndarray) -> np.ndarray:
        """Rank owning each position (box [cut_k, cut_k+1) per axis)."""
        pos = np.ascontiguousarray(np.asarray(pos, float).reshape(-1, self.domain.dim))
        return _owner_of(pos, self._cut_flat, self._cut_at, self._stride)

    def __repr__(self) -> str:
        return f"Decomposition(dims={self.dims}, cuts={[c.tolist() for c in self.cuts]})"

    # ------------------------------------------------------------------ choosing the cuts
    @classmethod
    def from_points(cls, domain, size: int, points: np.ndarray, dims=None) -> "Decomposition":
        """Cuts at the quantiles of ``points`` along the split axes."""
        points = np.asarray(points, float).reshape(-1, domain.dim)
        if dims is None:
            dims = choose_dims(size, cls._extents(domain, points))
        cuts = [_quantile_cuts(points[:, a], dims[a], domain.lo[a], domain.hi[a])
                for a in range(domain.dim)]
        return cls(domain, dims, cuts)

    @classmethod
    def for_grid(cls, domain, size: int, shape, spacing, dims=None) -> "Decomposition":
        """Cuts at grid-cell boundaries, as even as the point counts allow."""
        if dims is None:
            dims = choose_dims(size, np.asarray(shape, float) * np.asarray(spacing, float))
        cuts = []
        for a in range(domain.dim):
            k = np.round(np.arange(1, dims[a]) * shape[a] / dims[a]).astype(int)
            cuts.append(domain.lo[a] + k * spacing[a])
        return cls(domain, dims, cuts)

    @classmethod
    def least_loaded(cls, domain, size: int, points: np.ndarray, margin: float) -> "Decomposition":
        """Of the ways to give the ``MPI.Compute_dims`` factors to the axes (cuts at the
        quantiles), the one whose busiest rank holds the fewest particles plus ghosts,
        counted on these points: a step waits for that rank. The split axis is chosen by
        particle counts, not by lengths alone (a periodic axis pays for its seam, an axis
        along which the particles are sparse or lumpy gets more ghosts); ties keep the
        longest-extent choice (``choose_dims``)."""
        points = np.asarray(points, float).reshape(-1, domain.dim)
        default = choose_dims(size, cls._extents(domain, points))
        candidates = [default]
        for perm in itertools.permutations(default):
            if list(perm) not in candidates:
                candidates.append(list(perm))
        best, best_load = None, None
        for dims in candidates:
            dec = cls.from_points(domain, size, points, dims=dims)
            load = int(dec.particles_with_ghosts(points, margin).max())
            if best is None or load < best_load:
                best, best_load = dec, load
        return best

    def particles_with_ghosts(self, points: np.ndarray, margin: float) -> np.ndarray:
        """Per rank: the points (and periodic images) inside its box widened by margin, i.e.
        owned particles plus ghosts."""
        d = self.domain
        per = np.flatnonzero(d.periodic)
        counts = np.zeros(self.size, np.int64)
        boxes = [self.box(r) for r in range(self.size)]
        low = points < d.lo + margin    # an image shifted by +L can only reach a box if so
        high = points >= d.hi - margin  # ... and by -L
        for c in itertools.product((-1, 0, 1), repeat=per.size):
            ok = np.ones(points.shape[0], bool)
            for a, sg in zip(per, c):
                if sg:
                    ok &= low[:, a] if sg > 0 else high[:, a]
            x = points[ok]
            if per.size:
                x[:, per] += np.asarray(c) * d.length[per]
            for r, (lo, hi) in enumerate(boxes):
                counts[r] += int(np.all((x >= lo - margin) & (x < hi + margin), axis=1).sum())
        return counts

    @staticmethod
    def _extents(domain, points) -> np.ndarray:
        """The length to split per axis: the domain's on periodic axes, else the particles'
        spread (the avalanche fills the lower half of a long box)."""
        ext = domain.length.copy()
        if points.shape[0]:
            spread = points.max(axis=0) - points.min(axis=0)
            ext = np.where(domain.periodic, ext, np.minimum(ext, spread))
        return ext


@njit(cache=True)
def _owner_of(pos, cut_flat, cut_at, stride):
    """``Decomposition.owner``: per axis, the number of cuts c with not (x < c) (numpy's
    ``searchsorted(cuts, x, side="right")``, NaN past every cut), raveled in C order."""
    n, dim = pos.shape
    out = np.empty(n, np.int64)
    for i in range(n):
        r = 0
        for a in range(dim):
            c = 0
            for q in range(cut_at[a], cut_at[a + 1]):
                if not (pos[i, a] < cut_flat[q]):
                    c += 1
            r += c * stride[a]
        out[i] = r
    return out


# ---------------------------------------------------------------------- packing rows
def _columns(ps: ParticleSet, names) -> list[tuple[str, int]]:
    return [(nm, ps.arrays[nm].shape[1] if ps.arrays[nm].ndim == 2 else 1) for nm in names]


def _pack(ps: ParticleSet, names, slots: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
    """Rows of float64 (integers travel bit for bit as float64 views)."""
    cols = _columns(ps, names)
    out = np.empty((slots.size, sum(c for _, c in cols)))
    at = 0
    for nm, c in cols:
        v = ps.arrays[nm][slots]
        if nm == "pos" and shift is not None:
            v = v + shift
        if v.dtype == np.int64:
            v = v.view(np.float64)
        out[:, at:at + c] = v.reshape(slots.size, c)
        at += c
    return out


def _unpack(ps: ParticleSet, names, rows: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    at = 0
    for nm, c in _columns(ps, names):
        a = ps.arrays[nm]
        block = np.ascontiguousarray(rows[:, at:at + c])
        if a.dtype == np.int64:
            block = block.view(np.int64)
        block = block.astype(a.dtype, copy=False)
        out[nm] = block.reshape(-1) if a.ndim == 1 else block
        at += c
    return out


def _rows_where(table_block, mask):
    idi, idj, vals = table_block
    return idi[mask], idj[mask], vals[mask]


# ---------------------------------------------------------------------- the exchange
class _GhostPlan:
    """Who gets which of my particles as ghosts, and how many ghosts I get from whom.

    Ghosts from rank r occupy slots ``n + recv_off[r]`` on (rank order, my own periodic
    images at my rank's place). The build and every refresh send each property in its own
    message straight from a packed buffer into those slots of the peer's array (persistent
    requests, no unpacking); my own images are a local copy."""

    def __init__(self, n, slots, shift, scount, rcount, rank, tag):
        """``slots``/``shift``: the rows sent, sorted by destination rank (``scount`` per
        rank; my own periodic images at my rank's place), as ``_ghost_slots`` gives them."""
        self.n = n                  # ghosts start here (owned slots do not change until a rebuild)
        self.scount = scount        # rows sent per rank
        self.rcount = rcount        # rows received per rank (my ghosts, in rank order)
        self.recv_off = np.concatenate([[0], np.cumsum(rcount)[:-1]]).astype(np.int64)
        self.peers = [r for r in range(scount.size) if r != rank and (scount[r] or rcount[r])]
        lo = int(scount[:rank].sum())
        hi = lo + int(scount[rank])
        # the peers' rows, in rank order: every row but my own images
        self.send_slots = np.concatenate([slots[:lo], slots[hi:]])
        self.send_shift = np.concatenate([shift[:lo], shift[hi:]])
        self.send_off = np.concatenate([[0], np.cumsum([scount[r] for r in self.peers])]
                                       ).astype(np.int64)
        self.self_slots = slots[lo:hi]
        self.self_shift = np.ascontiguousarray(shift[lo:hi])
        self.self_dst = n + int(self.recv_off[rank])
        self.tag = tag              # first message tag of this set (one per property)
        self.requests: dict = {}    # property names -> (requests, bound arrays, send buffers)

    def free(self) -> None:
        for ref in self.requests.values():
            for q in ref.reqs:
                q.Free()
        self.requests.clear()


class _Refresh:
    """One prepared ghost refresh (a set, some properties): packing calls, persistent
    requests, local copies of my own images, and the bytes it sends."""

    def __init__(self, names, bound):
        self.names = names
        self.bound = bound          # the property arrays the receives write into
        self.packs: list = []
        self.reqs: list = []
        self.nbytes = 0
        self.full_nbytes = 0

    def valid(self, ps: ParticleSet, plan: _GhostPlan) -> bool:
        if ps.n_local != plan.n:
            return False
        arrays = ps.arrays
        for nm, a in zip(self.names, self.bound):
            if arrays[nm] is not a:
                return False
        return True


class CommTimes:
    """Wall and CPU seconds this rank spent in communication, per kind: inside MPI calls
    (``wait_*``: transfer plus waiting for the other ranks) and packing ghost rows
    (``pack``). ``bench/scaling.py`` prints them against the step time, so that the split
    of a 2-rank run into compute and communication can be judged on a loaded machine."""

    def __init__(self):
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    def add(self, kind: str, wall0: float, cpu0: float) -> None:
        self.wall[kind] = self.wall.get(kind, 0.0) + (_time.perf_counter() - wall0)
        self.cpu[kind] = self.cpu.get(kind, 0.0) + (_time.process_time() - cpu0)

    def as_dict(self) -> dict:
        return {"wall": dict(self.wall), "cpu": dict(self.cpu)}


@njit(cache=True)
def _pack_refresh(a, send_slots, send_shift, out, self_slots, self_shift, dst, shifted):
    """A ghost refresh of one property (rows of ``a``; a 1-d property as a (cap, 1) view):
    out[g] = a[send_slots[g]] for the peers, and my own periodic images
    a[dst + g] = a[self_slots[g]]; positions (``shifted``) plus their image shifts."""
    w = a.shape[1]
    if w == 3:  # 3-d vectors, spelled out: twice as fast as the loop over components
        _pack_refresh3(a, send_slots, send_shift, out, self_slots, self_shift, dst, shifted)
    elif shifted:
        for g in range(send_slots.size):
            s = send_slots[g]
            for c in range(w):
                out[g, c] = a[s, c] + send_shift[g, c]
        for g in range(self_slots.size):
            s = self_slots[g]
            for c in range(w):
                a[dst + g, c] = a[s, c] + self_shift[g, c]
    else:
        for g in range(send_slots.size):
            s = send_slots[g]
            for c in range(w):
                out[g, c] = a[s, c]
        for g in range(self_slots.size):
            s = self_slots[g]
            for c in range(w):
                a[dst + g, c] = a[s, c]


@njit(cache=True)
def _pack_refresh3(a, send_slots, send_shift, out, self_slots, self_shift, dst, shifted):
    """``_pack_refresh`` for rows of 3 components."""
    if shifted:
        for g in range(send_slots.size):
            s = send_slots[g]
            out[g, 0] = a[s, 0] + send_shift[g, 0]
            out[g, 1] = a[s, 1] + send_shift[g, 1]
            out[g, 2] = a[s, 2] + send_shift[g, 2]
        for g in range(self_slots.size):
            s = self_slots[g]
            d = dst + g
            a[d, 0] = a[s, 0] + self_shift[g, 0]
            a[d, 1] = a[s, 1] + self_shift[g, 1]
            a[d, 2] = a[s, 2] + self_shift[g, 2]
    else:
        for g in range(send_slots.size):
            s = send_slots[g]
            out[g, 0] = a[s, 0]
            out[g, 1] = a[s, 1]
            out[g, 2] = a[s, 2]
        for g in range(self_slots.size):
            s = self_slots[g]
            d = dst + g
            a[d, 0] = a[s, 0]
            a[d, 1] = a[s, 1]
            a[d, 2] = a[s, 2]


@njit(cache=True)
def _ghost_slots(pos, n, my_lo, my_hi, dlo, dhi, margin, shifts, per, image_of, box_lo,
                 box_hi, me):
    """The ghosts this rank sends at a build, in the order of the ghost slots: every (rank,
    image k, owned slot) such that image k of the particle lies in that rank's box widened
    by margin (my own box unshifted excepted), sorted by rank, then image, then slot.
    Returns the slots, each one's image shift (rows of ``shifts``) and the count per rank."""
    dim = pos.shape[1]
    size = box_lo.shape[0]
    nimg = shifts.shape[0]
    lo_m = np.empty((size, dim))
    hi_m = np.empty((size, dim))
    for r in range(size):
        for a in range(dim):
            lo_m[r, a] = box_lo[r, a] - margin
            hi_m[r, a] = box_hi[r, a] + margin
    cap = 16 + 2 * n
    hit_key = np.empty(cap, np.int64)   # rank * nimg + image
    hit_slot = np.empty(cap, np.int64)
    i, cnt = 0, 0
    while True:
        # the scan stops before a particle whose hits might not fit (growing the arrays
        # inside its loop halves its speed)
        i, cnt = _ghost_scan(pos, i, n, my_lo, my_hi, dlo, dhi, margin, shifts, per,
                             image_of, lo_m, hi_m, me, hit_key, hit_slot, cnt)
        if i == n:
            break
        cap *= 2
        hit_key = _grow(hit_key, cap)
        hit_slot = _grow(hit_slot, cap)
    # counting sort by (rank, image); slots ascend within each, as they were found
    nkey = size * nimg
    first = np.zeros(nkey + 1, np.int64)
    for g in range(cnt):
        first[hit_key[g] + 1] += 1
    for q in range(nkey):
        first[q + 1] += first[q]
    scount = np.zeros(size, np.int64)
    for r in range(size):
        scount[r] = first[(r + 1) * nimg] - first[r * nimg]
    slots = np.empty(cnt, np.int64)
    shift = np.empty((cnt, dim))
    for g in range(cnt):
        q = hit_key[g]
        at = first[q]
        first[q] = at + 1
        slots[at] = hit_slot[g]
        k = q % nimg
        for a in range(dim):
            shift[at, a] = shifts[k, a]
    return slots, shift, scount


@njit(cache=True)
def _ghost_scan(pos, i0, n, my_lo, my_hi, dlo, dhi, margin, shifts, per, image_of, lo_m,
                hi_m, me, hit_key, hit_slot, cnt):
    """The hits of ``_ghost_slots`` from particle i0 on, appended at ``cnt``; returns where
    it stopped (n, or a particle whose hits might overflow the arrays) and the new count.

    Only the images a particle can have are visited: along periodic axis ``per[j]`` the
    shift +L (-L) only when the particle is within margin of the domain's low (high) side
    (``image_of`` maps the signs, coded base 3 over ``per``, to the row of ``shifts``);
    ``lo_m``/``hi_m``: every rank's box widened by margin."""
    dim = pos.shape[1]
    size = lo_m.shape[0]
    nimg = shifts.shape[0]
    npr = per.size
    cap = hit_key.size
    pow3 = np.empty(npr, np.int64)
    base = 0  # the code of no shift
    p3 = 1
    for j in range(npr):
        pow3[j] = p3
        base += p3
        p3 *= 3
    most = p3 * size  # the most hits one particle can have
    codes = np.empty(p3, np.int64)
    x = np.empty(dim)
    for i in range(i0, n):
        # only a particle within margin of my faces can be within margin of another box
        near = False
        for a in range(dim):
            if pos[i, a] < my_lo[a] + margin or pos[i, a] >= my_hi[a] - margin:
                near = True
        if not near:
            continue
        if cnt + most > cap:
            return i, cnt
        # the codes of the images it can have: each periodic axis near a side of the
        # domain doubles them (a sign +1 adds 3^j to the code, -1 subtracts it)
        codes[0] = base
        combos = 1
        for j in range(npr):
            a = per[j]
            m = combos
            if pos[i, a] < dlo[a] + margin:
                for t in range(m):
                    codes[combos + t] = codes[t] + pow3[j]
                combos += m
            if pos[i, a] >= dhi[a] - margin:
                for t in range(m):
                    codes[combos + t] = codes[t] - pow3[j]
                combos += m
        for c in range(combos):
            k = image_of[codes[c]]
            for a in range(dim):
                x[a] = pos[i, a] + shifts[k, a]
            for r in range(size):
                if r == me and k == 0:
                    continue
                inside = True
                for a in range(dim):
                    if not (x[a] >= lo_m[r, a] and x[a] < hi_m[r, a]):
                        inside = False
                        break
                if inside:
                    hit_key[cnt] = r * nimg + k
                    hit_slot[cnt] = i
                    cnt += 1
    return n, cnt


@njit(cache=True)
def _seen_by(pos, slots, box_lo, box_hi, shifts, margin, owner):
    """send[r, k]: rank r (not ``owner[k]``) holds an image of owned particle ``slots[k]``
    in its box widened by margin (``slots[k] < 0``: not owned here, never sent)."""
    size = box_lo.shape[0]
    dim = pos.shape[1]
    send = np.zeros((size, slots.size), np.bool_)
    for k in range(slots.size):
        i = slots[k]
        if i < 0:
            continue
        for r in range(size):
            if r == owner[k]:
                continue
            for s in range(shifts.shape[0]):
                inside = True
                for a in range(dim):
                    x = pos[i, a] + shifts[s, a]
                    if not (x >= box_lo[r, a] - margin and x < box_hi[r, a] + margin):
                        inside = False
                        break
                if inside:
                    send[r, k] = True
                    break
    return send


@njit(cache=True)
def _grow(a, cap):
    b = np.empty(cap, a.dtype)
    b[:a.size] = a
    return b


_LIVE_EXCHANGES: "weakref.WeakSet" = weakref.WeakSet()


def _track(ex) -> None:
    """Persistent requests must be freed before ``MPI_Finalize`` (mpich warns otherwise): one
    exit hook, registered after mpi4py's own, so it runs first."""
    if not _LIVE_EXCHANGES and not getattr(_track, "registered", False):
        atexit.register(_free_live_exchanges)
        _track.registered = True
    _LIVE_EXCHANGES.add(ex)


def _free_live_exchanges() -> None:
    if _MPI().Is_finalized():
        return
    for ex in list(_LIVE_EXCHANGES):
        ex.free()


class MPIExchange:
    """Ghosts and migration across ranks (see the module docstring)."""

    def __init__(self, domain, comm, decomposition: Decomposition,
                 threshold: float = DEFAULT_IMBALANCE_THRESHOLD):
        self.domain = domain
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self.decomp = decomposition
        self.threshold = float(threshold)
        self.plans: dict[str, _GhostPlan] = {}
        self.margin = 0.0
        # traffic accounting (the bench's ghost bytes vs a full-property exchange)
        self.ghost_bytes = 0            # bytes this rank sent in ghost builds and updates
        self.full_ghost_bytes = 0       # what sending every property of those ghosts costs
        self.migrated = 0               # particles this rank sent away
        self.contacts_migrated = 0      # contact rows this rank sent away
        self.rebalances = 0
        self.imbalance = 1.0
        self.times = CommTimes()
        self.pending_check = None       # a non-finite check waiting for the step's reduction
        self.sync_names: dict[str, tuple] = {}  # set -> what _sync refreshes (pos + ghosted)
        self.grid_refresh: dict = {}    # (set, arrays) -> persistent halo-row requests
        _track(self)
        per = np.flatnonzero(domain.periodic)
        combos = [np.zeros(domain.dim)]
        signs = [np.zeros(domain.dim, np.int64)]
        for c in itertools.product((-1, 0, 1), repeat=per.size):
            if any(c):
                s = np.zeros(domain.dim)
                s[per] = np.asarray(c) * domain.length[per]
                combos.append(s)
                sg = np.zeros(domain.dim, np.int64)
                sg[per] = c
                signs.append(sg)
        self.shifts = combos
        self.shift_signs = signs  # -1 / 0 / +1 per axis of each shift
        # shift row of each sign combination, coded base 3 over the periodic axes (the
        # ghost search visits only the images a particle can have, ``_ghost_slots``)
        self.periodic_axes = per.astype(np.int64)
        self.image_of = np.zeros(3 ** per.size, np.int64)
        for k, sg in enumerate(signs):
            self.image_of[sum((int(sg[a]) + 1) * 3 ** j for j, a in enumerate(per))] = k

    # ------------------------------------------------------------------ geometry
    def region(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """The cell-grid region: my box, widened by the ghost margin (infinite sides are cut
        at the domain; positions beyond are clamped into the border cells)."""
        lo, hi = self.decomp.box(self.rank)
        d = self.domain
        lo = np.where(np.isfinite(lo), lo, d.lo)
        hi = np.where(np.isfinite(hi), hi, d.hi)
        return lo - margin, hi + margin

    # ------------------------------------------------------------------ ghosts
    def build(self, sets: list[ParticleSet], margin: float) -> None:
        d = self.domain
        for a in np.flatnonzero(d.periodic):
            if 2.0 * margin > d.length[a]:
                raise ValueError(
                    f"periodic axis {a} is {d.length[a]:g} long, shorter than twice the "
                    f"neighbour range {margin:g}: a particle would meet two images of another")
        self.margin = margin
        for plan in self.plans.values():
            plan.free()
        self.plans = {}
        boxes = [self.decomp.box(r) for r in range(self.size)]
        box_lo = np.array([b[0] for b in boxes], dtype=np.float64)
        box_hi = np.array([b[1] for b in boxes], dtype=np.float64)
        my_lo, my_hi = boxes[self.rank]
        shifts = np.array(self.shifts, dtype=np.float64)
        args = (np.asarray(my_lo, np.float64), np.asarray(my_hi, np.float64),
                np.asarray(d.lo, np.float64), np.asarray(d.hi, np.float64), float(margin),
                shifts, self.periodic_axes, self.image_of, box_lo, box_hi, self.rank)
        # the ghosts of every set (numba), then one count Alltoall for all sets; the rows
        # then travel as a ghost refresh does (one message per property and peer, straight
        # into the ghost slots), by the persistent requests the steps' refreshes reuse
        w0, c0 = _time.perf_counter(), _time.process_time()
        found = []
        scounts = np.zeros((self.size, len(sets)), np.int64)
        for s, ps in enumerate(sets):
            n = ps.n_local
            pos = np.ascontiguousarray(ps.arrays["pos"][:n], dtype=np.float64)
            slots, shift, scount = _ghost_slots(pos, n, *args)
            found.append((n, slots, shift, scount))
            scounts[:, s] = scount
        self.times.add("pack", w0, c0)
        w0, c0 = _time.perf_counter(), _time.process_time()
        rcounts = np.empty_like(scounts)
        self.comm.Alltoall(scounts, rcounts)
        self.times.add("wait_rebuild", w0, c0)
        reqs, keep = [], []
        for s, (ps, (n, slots, shift, scount)) in enumerate(zip(sets, found)):
            w0, c0 = _time.perf_counter(), _time.process_time()
            plan = self.plans[ps.name] = _GhostPlan(n, slots, shift, scount,
                                                    rcounts[:, s].copy(), self.rank,
                                                    tag=1000 + 64 * s)
            k = int(plan.rcount.sum())
            ps.n_ghost = 0
            ps.reserve(n + k)  # before the receives are bound to the arrays
            ps.n_ghost = k
            reqs += self._start_ids(ps, plan, keep)
            self.times.add("pack", w0, c0)
            reqs += self.start_update(ps, self.sync_key(ps))  # times itself
        w0, c0 = _time.perf_counter(), _time.process_time()
        if reqs:
            _waitall(reqs)
        self.times.add("wait_rebuild", w0, c0)

    def sync_key(self, ps: ParticleSet) -> tuple:
        """What a step refreshes of a set's ghosts (and a build sends besides the ids):
        positions and the ghosted properties."""
        key = self.sync_names.get(ps.name)
        if key is None:
            key = self.sync_names[ps.name] = ("pos",) + tuple(sorted(ps.ghosted))
        return key

    def _start_ids(self, ps: ParticleSet, plan: _GhostPlan, keep: list) -> list:
        """The ghosts' ids, sent once per build (they do not change between builds):
        nonblocking messages into the ghost slots, my own images copied; ``keep`` holds the
        send buffer until the wait."""
        ids = ps.arrays["id"].reshape(-1, 1)
        buf = np.empty((plan.send_slots.size, 1), ids.dtype)
        _pack_refresh(ids, plan.send_slots, plan.send_shift, buf, plan.self_slots,
                      plan.self_shift, plan.self_dst, False)
        keep.append(buf)
        tag = plan.tag + 1  # "id" is second in ["pos", "id", *ghosted] (see _prepare)
        reqs = []
        n = plan.n
        for p_i, r in enumerate(plan.peers):
            if plan.rcount[r]:
                at = n + int(plan.recv_off[r])
                reqs.append(self.comm.Irecv(ids[at:at + int(plan.rcount[r])], source=r, tag=tag))
            if plan.scount[r]:
                reqs.append(self.comm.Isend(buf[plan.send_off[p_i]:plan.send_off[p_i + 1]],
                                            dest=r, tag=tag))
        self.ghost_bytes += int(plan.scount.sum()) * 8
        return reqs

    def update(self, ps: ParticleSet, names) -> None:
        """Refresh the named properties of the ghosts (between rebuilds)."""
        reqs = self.start_update(ps, names)
        if reqs:
            w0, c0 = _time.perf_counter(), _time.process_time()
            _waitall(reqs)
            self.times.add("wait_ghosts", w0, c0)

    def start_update(self, ps: ParticleSet, names) -> list:
        """Pack and start the ghost refresh of the named properties; my own periodic images
        are copied while the messages travel. Returns the requests to wait for (the ghost
        slots are valid once they complete)."""
        plan = self.plans.get(ps.name)
        if plan is None:
            return []
        w0, c0 = _time.perf_counter(), _time.process_time()
        key = tuple(names)
        ref = plan.requests.get(key)
        if ref is None or not ref.valid(ps, plan):
            ref = self._prepare(ps, plan, key)
        for fn, args in ref.packs:  # also copies my own periodic images
            fn(*args)
        if ref.reqs:
            _MPI().Prequest.Startall(ref.reqs)
        self.ghost_bytes += ref.nbytes
        self.full_ghost_bytes += ref.full_nbytes
        self.times.add("pack", w0, c0)
        return ref.reqs

    def _prepare(self, ps: ParticleSet, plan: _GhostPlan, key: tuple) -> "_Refresh":
        """The persistent sends and receives of these properties and the packing calls, made
        once per build (and again if a property array was reallocated: a receive is bound
        to its memory)."""
        old = plan.requests.pop(key, None)
        if old is not None:
            for q in old.reqs:
                q.Free()
        if ps.n_local != plan.n:
            raise RuntimeError(f"set {ps.name!r}: owned particles changed without a rebuild")
        send_names = []
        for nm in key:
            if nm == "id":
                continue  # ids of ghosts never change between builds
            if nm != "pos" and nm not in ps.ghosted:
                raise KeyError(f"property {nm!r} of set {ps.name!r} is not ghosted")
            send_names.append(nm)
        all_names = ["pos", "id", *sorted(ps.ghosted)]
        ref = _Refresh(send_names, [ps.arrays[nm] for nm in send_names])
        n = plan.n
        k = plan.self_slots.size
        for nm, arr in zip(send_names, ref.bound):
            rows = arr if arr.ndim == 2 else arr.reshape(-1, 1)
            tag = plan.tag + all_names.index(nm)
            buf = np.empty((plan.send_slots.size, rows.shape[1]), dtype=rows.dtype)
            if buf.shape[0] or k:
                # one call per property: the rows for the peers and my own periodic images
                # (a numba dispatch costs about as much as packing a few hundred rows)
                ref.packs.append((_pack_refresh, (rows, plan.send_slots, plan.send_shift, buf,
                                                  plan.self_slots, plan.self_shift,
                                                  plan.self_dst, nm == "pos")))
            for p_i, r in enumerate(plan.peers):
                if plan.rcount[r]:
                    at = n + int(plan.recv_off[r])
                    ref.reqs.append(self.comm.Recv_init(rows[at:at + int(plan.rcount[r])],
                                                        source=r, tag=tag))
                if plan.scount[r]:
                    ref.reqs.append(self.comm.Send_init(
                        buf[plan.send_off[p_i]:plan.send_off[p_i + 1]], dest=r, tag=tag))
        rows_sent = int(plan.scount.sum())
        ref.nbytes = rows_sent * 8 * sum(c for _, c in _columns(ps, send_names))
        ref.full_nbytes = rows_sent * 8 * sum(c for _, c in _columns(ps, ["pos", "id", *ps.props]))
        plan.requests[key] = ref
        return ref

    def free(self) -> None:
        """Release the persistent requests and complete a check's reduction still in flight
        (before MPI is finalised; every rank that exits normally does the same)."""
        pending = self.pending_check
        if pending is not None and pending.request is not None:
            pending.request.Wait()
            pending.request = None
        for plan in self.plans.values():
            plan.free()
        step_req = getattr(self, "_step_req", None)
        if step_req is not None:
            step_req.Free()
            self._step_req = None
        self._step_req_ok = False  # a step after this (none is expected) uses Iallreduce
        for ref in self.grid_refresh.values():
            for q in ref.reqs:
                q.Free()
        self.grid_refresh.clear()

    def update_grid(self, ps: ParticleSet, arrays: dict[str, np.ndarray]) -> None:
        """Refresh the two halo rows of a slab-decomposed grid set in ``arrays`` (property
        name -> the array a kernel reads: the set's own or an rk stage buffer laid out like
        it): my first row goes to the rank below (its row after), my last row to the rank
        above (its row before). Rows are contiguous, so they travel straight from and into
        the arrays, by persistent requests made once per set of arrays (an rk4 step cycles
        through three)."""
        w0, c0 = _time.perf_counter(), _time.process_time()
        key = (ps.name, tuple((nm, id(a)) for nm, a in arrays.items()))
        ref = self.grid_refresh.get(key)
        if ref is None or ref.n != ps.n_local or \
                any(arrays[nm] is not a for nm, a in zip(ref.names, ref.bound)):
            ref = self._prepare_grid(ps, arrays, key)
        if ref.reqs:
            _MPI().Prequest.Startall(ref.reqs)
            _waitall(ref.reqs)
        ps.n_ghost = 2 * ref.ny
        self.ghost_bytes += ref.nbytes
        self.full_ghost_bytes += ref.full_nbytes
        self.times.add("wait_halo", w0, c0)

    def _prepare_grid(self, ps: ParticleSet, arrays: dict, key) -> "_Refresh":
        old = self.grid_refresh.pop(key, None)
        if old is not None:
            for q in old.reqs:
                q.Free()
        lo_nb, hi_nb, ny = self.grid_halo[ps.name]
        names = sorted(nm for nm in arrays if nm not in ("id", "pos"))  # points never move
        ref = _Refresh(names, [arrays[nm] for nm in names])
        ref.n, ref.ny = ps.n_local, ny
        n = ps.n_local
        for k, (nm, c) in enumerate(zip(names, ref.bound)):
            if not c.flags.c_contiguous:
                raise ValueError(f"grid halo of {nm!r}: expected a C-contiguous array")
            ref.reqs += [self.comm.Recv_init(c[n:n + ny], source=hi_nb, tag=20 + 2 * k),
                         self.comm.Recv_init(c[n + ny:n + 2 * ny], source=lo_nb, tag=21 + 2 * k),
                         self.comm.Send_init(c[:ny], dest=lo_nb, tag=20 + 2 * k),
                         self.comm.Send_init(c[n - ny:n], dest=hi_nb, tag=21 + 2 * k)]
        rows = 2 * ny
        ref.nbytes = rows * 8 * sum(c for _, c in _columns(ps, names))
        ref.full_nbytes = rows * 8 * sum(c for _, c in _columns(ps, ["pos", "id", *ps.props]))
        self.grid_refresh[key] = ref
        return ref

    # ------------------------------------------------------------------ migration
    def migrate(self, scene, tables: dict) -> dict:
        """Send owned particles (and their contact rows) to the owners of their positions;
        re-decompose once when the imbalance exceeds the threshold. Returns the tables."""
        w0, c0 = _time.perf_counter(), _time.process_time()
        try:
            return self._migrate(scene, tables)
        finally:
            self.times.add("migrate", w0, c0)

    def _migrate(self, scene, tables: dict) -> dict:
        tables = self._migrate_once(scene, tables)
        self.imbalance = self.measure_imbalance(scene)
        if self.imbalance > self.threshold:
            self.decomp = self._rebalanced(scene)
            self.rebalances += 1
            tables = self._migrate_once(scene, tables)
            self.imbalance = self.measure_imbalance(scene)
        return tables

    def _migrate_once(self, scene, tables: dict) -> dict:
        """One migration under the current cuts, in one count exchange and one
        ``Alltoallv`` for everything: the particles of every set (all properties and ids),
        the contact rows that follow their first particle i, and the copies of same-set
        rows for the ranks that will hold i as a ghost (see ``_table_rows``)."""
        # a table may hold copies of rows another rank owns: drop them, the owner sends
        # fresh copies where they are needed
        tables = {cname: {key: _rows_where(t, _owned_slots(scene.sets[key[0]], t[0]) >= 0)
                          for key, t in table.items()} for cname, table in tables.items()}
        size, me = self.size, self.rank
        segments = []   # (kind, what, width, [rows for each destination])
        leaving: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        moving = []
        for ps in scene.sets.values():
            if ps.grid_shape is not None:
                continue  # a grid set keeps its block (its points never change owner)
            n = ps.n_local
            owner = self.decomp.owner(ps.arrays["pos"][:n])
            go = owner != me
            names = ["pos", "id", *ps.props]
            ncols = sum(c for _, c in _columns(ps, names))
            blocks = [_pack(ps, names, np.flatnonzero(owner == r)) if r != me and go.any()
                      else np.empty((0, ncols)) for r in range(size)]
            segments.append(("set", ps.name, ncols, blocks))
            ids_out = ps.arrays["id"][:n][go]
            order = np.argsort(ids_out, kind="stable")
            leaving[ps.name] = (ids_out[order], owner[go][order])
            moving.append((ps, go, names))
        kept = self._table_rows(scene, tables, leaving, segments)
        recv, _ = self._exchange_segments(segments)
        for (ps, go, names), got in zip(moving, recv):
            self.migrated += int(go.sum())
            ps.remove(go, count_as_removed=False)
            if got.shape[0]:
                vals = _unpack(ps, names, got)
                ps.add(vals.pop("pos"), ids=vals.pop("id"), **vals)
        out: dict = {}
        got = recv[len(moving):]  # two segments per block: rows for i's owner, copies
        for b, (cname, key, cs, own, copies) in enumerate(kept):
            rows = np.concatenate([own, got[2 * b], copies, got[2 * b + 1]])
            out.setdefault(cname, {})[key] = (
                np.ascontiguousarray(rows[:, 0]).view(np.int64).copy(),
                np.ascontiguousarray(rows[:, 1]).view(np.int64).copy(),
                rows[:, 2:].astype(cs.dtype))
        for cname in scene.contacts:
            out.setdefault(cname, {})
        return out

    def _table_rows(self, scene, tables: dict, leaving: dict, segments: list) -> list:
        """Contact rows follow their first particle i (the owned side of the pair). A row of
        a same-set block is also copied to every other rank whose box widened by the ghost
        margin holds an image of i (computed here, from i's position, by the rank that
        sends the row): in a half list a pair that straddles a cut is listed from both
        sides, so the owner of j may need the state of (i, j) seen from the other side
        (``ContactState.remap``). Appends two segments per block (rows for i's owner, the
        copies) and returns, per block, the rows and copies this rank keeps. The order of
        rows in a table does not matter: a pair's key is in it once."""
        size, me = self.size, self.rank
        boxes = [self.decomp.box(r) for r in range(size)]
        box_lo = np.array([bx[0] for bx in boxes], dtype=np.float64)
        box_hi = np.array([bx[1] for bx in boxes], dtype=np.float64)
        shifts = np.array(self.shifts, dtype=np.float64)
        kept = []
        for cname in sorted(scene.contacts):
            cs = scene.contacts[cname]
            table = tables.get(cname) or {}
            comps = cs.components
            for key in sorted(cs.nlist.blocks):
                idi, idj, vals = table.get(key, (np.zeros(0, np.int64), np.zeros(0, np.int64),
                                                 np.zeros((0, comps), cs.dtype)))
                lids, ldest = leaving.get(key[0], (np.zeros(0, np.int64), np.zeros(0, np.int64)))
                dest = np.full(idi.size, me, dtype=np.int64)
                if lids.size and idi.size:
                    at = np.minimum(np.searchsorted(lids, idi), lids.size - 1)
                    hit = lids[at] == idi
                    dest[hit] = ldest[at[hit]]
                rows = np.empty((idi.size, 2 + comps))
                rows[:, 0] = idi.astype(np.int64).view(np.float64)
                rows[:, 1] = idj.astype(np.int64).view(np.float64)
                rows[:, 2:] = np.asarray(vals, np.float64).reshape(idi.size, comps)
                self.contacts_migrated += int((dest != me).sum())
                segments.append(("rows", key, 2 + comps,
                                 [rows[dest == r] if r != me else rows[:0] for r in range(size)]))
                copy_to = np.zeros((size, idi.size), np.bool_)
                if key[0] == key[1] and size > 1 and idi.size:
                    ps = scene.sets[key[0]]
                    copy_to = _seen_by(ps.arrays["pos"], _owned_slots(ps, idi), box_lo, box_hi,
                                       shifts, float(scene.margin), dest)
                segments.append(("copies", key, 2 + comps,
                                 [rows[copy_to[r]] if r != me else rows[:0]
                                  for r in range(size)]))
                kept.append((cname, key, cs, rows[dest == me], rows[copy_to[me]]))
        return kept

    def _exchange_segments(self, segments: list) -> tuple[list[np.ndarray], np.ndarray]:
        """Send ``segments[s][3][r]`` (rows of width ``segments[s][2]``) to rank r for every
        segment in one ``Alltoall`` of the row counts and one ``Alltoallv``; returns per
        segment the rows received, in source rank order, and the row counts received
        (source rank x segment)."""
        MPI = _MPI()
        size = self.size
        if not segments:
            return [], np.zeros((size, 0), np.int64)
        widths = np.array([seg[2] for seg in segments], dtype=np.int64)
        scount = np.array([[seg[3][r].shape[0] for seg in segments] for r in range(size)],
                          dtype=np.int64).reshape(size, len(segments))
        rcount = np.empty_like(scount)
        self.comm.Alltoall(scount, rcount)
        send = np.concatenate([seg[3][r].reshape(-1) for r in range(size) for seg in segments]
                              + [np.zeros(0)])
        recv = np.empty(int((rcount * widths).sum()))
        sc = (scount * widths).sum(axis=1)
        rc = (rcount * widths).sum(axis=1)
        sd = np.concatenate([[0], np.cumsum(sc)[:-1]])
        rd = np.concatenate([[0], np.cumsum(rc)[:-1]])
        self.comm.Alltoallv([send, (sc.tolist(), sd.tolist()), MPI.DOUBLE],
                            [recv, (rc.tolist(), rd.tolist()), MPI.DOUBLE])
        parts = [[] for _ in segments]
        at = 0
        for src in range(size):
            for k, w in enumerate(widths):
                m = int(rcount[src, k]) * int(w)
                parts[k].append(recv[at:at + m].reshape(-1, int(w)))
                at += m
        return [np.concatenate(p) if p else np.zeros((0, int(w)))
                for p, w in zip(parts, widths)], rcount

    # ------------------------------------------------------------------ load balance
    def measure_imbalance(self, scene) -> float:
        counts = self.counts(scene)
        mean = counts.mean()
        return float(counts.max() / mean) if mean > 0 else 1.0

    def counts(self, scene) -> np.ndarray:
        """Owned particles of the mobile sets per rank (what the step's cost follows)."""
        mine = sum(ps.n_local for ps in scene.sets.values() if not ps.immobile) or \
            sum(ps.n_local for ps in scene.sets.values())
        out = np.empty(self.size)
        self.comm.Allgather(np.array([float(mine)]), out)  # a buffer, not a pickle
        return out

    def _rebalanced(self, scene) -> Decomposition:
        """New cuts at the quantiles of all ranks' mobile particles (same dims)."""
        sets = [ps for ps in scene.sets.values() if not ps.immobile] or list(scene.sets.values())
        local = np.concatenate([ps.arrays["pos"][:ps.n_local] for ps in sets]) if sets else \
            np.zeros((0, self.domain.dim))
        d = self.domain
        cuts = []
        for a in range(d.dim):
            if self.decomp.dims[a] == 1:
                cuts.append(np.zeros(0))
                continue
            x = np.concatenate(self.comm.allgather(np.ascontiguousarray(local[:, a])))
            if d.periodic[a]:
                x = x - d.length[a] * np.floor((x - d.lo[a]) / d.length[a])
            cuts.append(_quantile_cuts(x, self.decomp.dims[a], d.lo[a], d.hi[a]))
        return Decomposition(d, self.decomp.dims, cuts)


# ---------------------------------------------------------------------- grid sets
class MPIGridStencil:
    """``GridStencil`` on this rank's block of a grid: a one-point halo per axis exchanged
    with the neighbouring blocks (``Sendrecv``), then the same second-order formulas as
    ``operators.GridStencil`` in the same order, so the values are bit-identical."""

    def __init__(self, comm, decomp: Decomposition, global_shape, offset, local_shape,
                 spacing, periodic):
        self.comm = comm
        self.decomp = decomp
        self.dim = len(global_shape)
        self.gshape3 = np.ones(3, np.int64)
        self.gshape3[:self.dim] = global_shape
        self.off3 = np.zeros(3, np.int64)
        self.off3[:self.dim] = offset
        self.lshape3 = np.ones(3, np.int64)
        self.lshape3[:self.dim] = local_shape
        self.spacing = np.asarray(spacing, float)
        self.h3 = np.ones(3)
        self.h3[:self.dim] = self.spacing
        self.per3 = np.ones(3, np.bool_)
        self.per3[:self.dim] = periodic
        self.periodic = np.asarray(periodic, bool)
        self.n = int(np.prod(local_shape))
        self.pad = np.zeros(3, np.int64)
        self.pad[:self.dim] = 1
        for a in range(self.dim):
            if not self.periodic[a] and self.gshape3[a] > 1 and self.lshape3[a] < 4:
                raise ValueError(f"grid axis {a}: a block of {self.lshape3[a]} points is too "
                                 f"thin for the one-sided stencils (needs >= 4): use fewer ranks")
        me = decomp.coords(comm.Get_rank())
        MPI = _MPI()
        self.neighbours = []
        for a in range(self.dim):
            pair = []
            for step in (-1, 1):
                c = list(me)
                c[a] += step
                if decomp.dims[a] == 1:
                    pair.append(None)  # my own block wraps (or the side is physical)
                    continue
                if not 0 <= c[a] < decomp.dims[a]:
                    if not self.periodic[a]:
                        pair.append(MPI.PROC_NULL)
                        continue
                    c[a] %= decomp.dims[a]
                pair.append(decomp.rank_of(c))
            self.neighbours.append(pair)
        self.halo_bytes = 0  # bytes this rank sent in halo exchanges
        self.exchanges = 0

    def _halo(self, u: np.ndarray) -> np.ndarray:
        s = self.lshape3
        p = self.pad
        P = np.zeros(tuple(s + 2 * p))
        P[p[0]:p[0] + s[0], p[1]:p[1] + s[1], p[2]:p[2] + s[2]] = u[:self.n].reshape(tuple(s))
        self.exchanges += 1
        for a in range(self.dim):
            lo_nb, hi_nb = self.neighbours[a]
            first = [slice(None)] * 3
            last = [slice(None)] * 3
            lo_halo = [slice(None)] * 3
            hi_halo = [slice(None)] * 3
            first[a] = slice(1, 2)
            last[a] = slice(s[a], s[a] + 1)
            lo_halo[a] = slice(0, 1)
            hi_halo[a] = slice(s[a] + 1, s[a] + 2)
            first, last, lo_halo, hi_halo = map(tuple, (first, last, lo_halo, hi_halo))
            if lo_nb is None:
                if self.periodic[a]:
                    P[lo_halo] = P[last]
                    P[hi_halo] = P[first]
                continue
            send_up = np.ascontiguousarray(P[last])
            recv_lo = np.empty_like(send_up)
            self.comm.Sendrecv(send_up, dest=hi_nb, sendtag=2 * a, recvbuf=recv_lo,
                               source=lo_nb, recvtag=2 * a)
            send_down = np.ascontiguousarray(P[first])
            recv_hi = np.empty_like(send_down)
            self.comm.Sendrecv(send_down, dest=lo_nb, sendtag=2 * a + 1, recvbuf=recv_hi,
                               source=hi_nb, recvtag=2 * a + 1)
            proc_null = _MPI().PROC_NULL  # a physical side: nothing received
            if lo_nb != proc_null:
                P[lo_halo] = recv_lo
            if hi_nb != proc_null:
                P[hi_halo] = recv_hi
            self.halo_bytes += send_up.nbytes + send_down.nbytes
        return P

    def laplacian(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        P = self._halo(u)
        if self.dim == 2 and self.periodic.all():
            h = self.spacing
            _pad_lap2_periodic(P, out, int(self.lshape3[0]), int(self.lshape3[1]),
                               1 / h[0] ** 2, 1 / h[1] ** 2)
        else:
            _pad_lap(P, out, self.lshape3, self.off3, self.gshape3, self.h3, self.per3)
        return out

    def diff(self, u: np.ndarray, axis: int, out: np.ndarray) -> np.ndarray:
        P = self._halo(u)
        _pad_diff(P, out, self.lshape3, self.off3, self.gshape3, self.h3, self.per3, axis)
        return out

    def gradient(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        P = self._halo(u)
        tmp = np.empty(self.n)
        for a in range(self.dim):
            _pad_diff(P, tmp, self.lshape3, self.off3, self.gshape3, self.h3, self.per3, a)
            out[: self.n, a] = tmp
        return out


@njit(cache=True)
def _pad_lap2_periodic(P, out, nx, ny, ihx2, ihy2):
    for ix in range(nx):
        for iy in range(ny):
            c = P[ix + 1, iy + 1, 0]
            out[ix * ny + iy] = ((P[ix, iy + 1, 0] - 2.0 * c + P[ix + 2, iy + 1, 0]) * ihx2
                                 + (P[ix + 1, iy, 0] - 2.0 * c + P[ix + 1, iy + 2, 0]) * ihy2)


@njit(cache=True)
def _pad_at(P, q, a, m):
    """P at padded index q moved by m along axis a."""
    if a == 0:
        return P[q[0] + m, q[1], q[2]]
    if a == 1:
        return P[q[0], q[1] + m, q[2]]
    return P[q[0], q[1], q[2] + m]


@njit(cache=True)
def _pad_second(P, q, g, a, gshape, h, per):
    n = gshape[a]
    if n == 1:
        return 0.0
    ih2 = 1.0 / (h[a] * h[a])
    i = g[a]
    if per[a] or (0 < i < n - 1):
        return (_pad_at(P, q, a, -1) - 2.0 * _pad_at(P, q, a, 0) + _pad_at(P, q, a, 1)) * ih2
    sgn = 1 if i == 0 else -1
    return (2.0 * _pad_at(P, q, a, 0) - 5.0 * _pad_at(P, q, a, sgn)
            + 4.0 * _pad_at(P, q, a, 2 * sgn) - _pad_at(P, q, a, 3 * sgn)) * ih2


@njit(cache=True)
def _pad_first(P, q, g, a, gshape, h, per):
    n = gshape[a]
    if n == 1:
        return 0.0
    i2h = 0.5 / h[a]
    i = g[a]
    if per[a] or (0 < i < n - 1):
        return (_pad_at(P, q, a, 1) - _pad_at(P, q, a, -1)) * i2h
    sgn = 1 if i == 0 else -1
    return sgn * (-3.0 * _pad_at(P, q, a, 0) + 4.0 * _pad_at(P, q, a, sgn)
                  - _pad_at(P, q, a, 2 * sgn)) * i2h


@njit(cache=True)
def _pad_lap(P, out, lshape, off, gshape, h, per):
    q = np.zeros(3, np.int64)
    g = np.zeros(3, np.int64)
    # pads are 1 on the grid's axes, 0 on the unit axes that make it 3-d
    pad = np.array([(P.shape[0] - lshape[0]) // 2, (P.shape[1] - lshape[1]) // 2,
                    (P.shape[2] - lshape[2]) // 2])
    for i0 in range(lshape[0]):
        for i1 in range(lshape[1]):
            for i2 in range(lshape[2]):
                q[0] = i0 + pad[0]
                q[1] = i1 + pad[1]
                q[2] = i2 + pad[2]
                g[0] = i0 + off[0]
                g[1] = i1 + off[1]
                g[2] = i2 + off[2]
                s = 0.0
                for a in range(3):
                    s += _pad_second(P, q, g, a, gshape, h, per)
                out[(i0 * lshape[1] + i1) * lshape[2] + i2] = s


@njit(cache=True)
def _pad_diff(P, out, lshape, off, gshape, h, per, axis):
    q = np.zeros(3, np.int64)
    g = np.zeros(3, np.int64)
    pad = np.array([(P.shape[0] - lshape[0]) // 2, (P.shape[1] - lshape[1]) // 2,
                    (P.shape[2] - lshape[2]) // 2])
    for i0 in range(lshape[0]):
        for i1 in range(lshape[1]):
            for i2 in range(lshape[2]):
                q[0] = i0 + pad[0]
                q[1] = i1 + pad[1]
                q[2] = i2 + pad[2]
                g[0] = i0 + off[0]
                g[1] = i1 + off[1]
                g[2] = i2 + off[2]
                out[(i0 * lshape[1] + i1) * lshape[2] + i2] = _pad_first(P, q, g, axis, gshape, h, per)


def grid_stencil(sim, ps: ParticleSet) -> MPIGridStencil:
    ex = sim.scene.exchange
    gshape, offset, lshape = ex.grid_blocks[ps.name]
    return MPIGridStencil(sim.comm, ex.decomp, gshape, offset, lshape, ps.grid_spacing,
                          sim.scene.domain.periodic)


# ---------------------------------------------------------------------- going parallel
def go_parallel(sim, comm, threshold: float | None = None) -> MPIExchange:
    """Split the replicated scene over the ranks (see the module docstring) and switch its
    ghosts and migration to ``MPIExchange``. Every rank holds the same particles here."""
    scene = sim.scene
    size = comm.Get_size()
    if threshold is None:
        threshold = DEFAULT_IMBALANCE_THRESHOLD
    grid_sets = [ps for ps in scene.sets.values() if ps.grid_shape is not None]
    slab = bool(grid_sets) and scene.domain.dim == 2 and bool(scene.domain.periodic.all())
    if slab:
        _check_halo_refresh(sim)
    if grid_sets:
        g = grid_sets[0]
        # a periodic 2-d grid is cut in slabs of whole rows: generated kernels may apply
        # the 5-point stencil inline, wrapping rows, and see the halo rows as the wrap
        decomp = Decomposition.for_grid(scene.domain, size, g.grid_shape, g.grid_spacing,
                                        dims=[size, 1] if slab else None)
    else:
        mobile = [ps for ps in scene.sets.values() if not ps.immobile] or list(scene.sets.values())
        pts = np.concatenate([ps.arrays["pos"][:ps.n_local] for ps in mobile])
        decomp = Decomposition.least_loaded(scene.domain, size, pts, scene.margin)
    ex = MPIExchange(scene.domain, comm, decomp, threshold)
    tables = {name: cs.export(scene.sets) for name, cs in scene.contacts.items()}
    rank = comm.Get_rank()
    ex.grid_blocks = {}
    ex.grid_halo = {}
    for ps in scene.sets.values():
        n = ps.n_local
        ps.n_ghost = 0
        keep = decomp.owner(ps.arrays["pos"][:n]) == rank
        halo_rows = None
        if ps.grid_shape is not None:
            # the kept points of a C-ordered grid are a C-ordered block of it
            idx = np.array(np.unravel_index(np.flatnonzero(keep), ps.grid_shape))
            offset = tuple(int(v) for v in idx.min(axis=1)) if idx.size else (0,) * ps.dim
            lshape = tuple(int(v) for v in (idx.max(axis=1) - idx.min(axis=1) + 1)) \
                if idx.size else (0,) * ps.dim
            if int(np.prod(lshape)) != int(keep.sum()):
                raise ValueError(f"grid set {ps.name!r}: rank {rank}'s points are not a block")
            ex.grid_blocks[ps.name] = (tuple(ps.grid_shape), offset, lshape)
            if slab:
                halo_rows = _slab_halo_rows(ps, scene.domain, offset, lshape)
            ps.grid_shape = lshape
        ps.remove(~keep, count_as_removed=False)
        if halo_rows is not None:
            # layout: owned rows, then the row after my last one, then the row before my
            # first one: a kernel wrapping rows on (rows + 2, ny) reads them as neighbours
            ny = lshape[1]
            ps.reserve(ps.n_local + 2 * ny)
            ps.n_ghost = 2 * ny
            for nm, v in halo_rows.items():
                ps.arrays[nm][ps.n_local:ps.n_local + 2 * ny] = v
            ps.grid_shape = (lshape[0] + 2, ny)
            c = decomp.coords(rank)[0]
            p0 = decomp.dims[0]
            ex.grid_halo[ps.name] = (decomp.rank_of(((c - 1) % p0, 0)),
                                     decomp.rank_of(((c + 1) % p0, 0)), ny)
    # contact rows of particles another rank now owns are that rank's (it has them too)
    for name, table in tables.items():
        for key, (idi, idj, vals) in list(table.items()):
            own = scene.sets[key[0]].slot_of_ids(idi) >= 0
            table[key] = (idi[own], idj[own], vals[own])
    scene.exchange = ex
    scene.comm = comm
    sim.ops.clear()  # operators built during init saw the whole grid
    sim.ops._stamp.clear()
    if scene.lists:
        scene.rebuild(tables)
    _bind_step_calls(sim)
    sim.seed(sim.seed_base + rank)  # independent streams for random numbers in the timeloop
    _abort_on_uncaught_exception(comm)
    return ex


def _bind_step_calls(sim) -> None:
    """``SimulationBase`` reaches this module's per-step calls (``_sync``, ``check``) through
    an import statement in the method, which after a step's kernels (cold caches) costs
    ~15-20 us each: a tenth of a DEM step on two ranks. Bind them to the instance instead
    (``_sync`` only where the class does not override it)."""
    from .driver import SimulationBase

    sim._check_collective = check_finite_collective
    if type(sim)._sync is SimulationBase._sync and sim.scene.lists:
        sim._sync = functools.partial(_sync_step, sim)


def _sync_step(sim) -> None:
    """``SimulationBase._sync`` on ranks, for a scene with neighbour lists."""
    sync_parallel(sim)


def _slab_halo_rows(ps: ParticleSet, domain, offset, lshape) -> dict[str, np.ndarray]:
    """From the replicated grid: the row after and the row before this rank's rows (every
    property; positions shifted across the periodic seam)."""
    gnx, gny = ps.grid_shape
    after = (offset[0] + lshape[0]) % gnx
    before = (offset[0] - 1) % gnx
    slots = np.concatenate([after * gny + np.arange(gny), before * gny + np.arange(gny)])
    rows = {nm: ps.arrays[nm][slots].copy() for nm in ["pos", "id", *ps.props]}
    if offset[0] + lshape[0] == gnx:
        rows["pos"][:gny, 0] += domain.length[0]
    if offset[0] == 0:
        rows["pos"][gny:, 0] -= domain.length[0]
    return rows


def _check_halo_refresh(sim) -> None:
    """A generated module that applies a grid stencil inline must refresh the halo rows
    before it (``self._sync_grid(set)``); refuse to run one that does not, rather than
    compute with stale halos."""
    import inspect

    from .driver import SceneSetupError

    try:
        src = inspect.getsource(type(sim).advance)
    except (OSError, TypeError):
        return
    if ".grid_shape[" in src and "_sync_grid(" not in src:
        raise SceneSetupError(
            "this generated module applies the grid stencil inside its kernels without "
            "refreshing the halo rows (self._sync_grid) and cannot run on more than one rank; "
            "regenerate it with a ppme whose code generator emits the halo refresh")


def _abort_on_uncaught_exception(comm) -> None:
    """An exception on one rank must not leave the others waiting in a collective: print
    it, then abort the whole job (as ``python -m mpi4py`` does)."""
    previous = sys.excepthook
    if getattr(previous, "_ppme_abort", False):
        return

    def hook(kind, value, tb):
        previous(kind, value, tb)
        sys.stderr.flush()
        # the abort tears down mpiexec's output forwarding at once: give it a moment to
        # pass the traceback on, or the user may see only its first lines (seen under load)
        _time.sleep(0.3)
        comm.Abort(1)

    hook._ppme_abort = True
    sys.excepthook = hook


# ---------------------------------------------------------------------- the step's reduction
class _PendingCheck:
    """A non-finite check whose verdict travels with the next step's reduction, or (grid
    scenes) in its own nonblocking reduction (``request``, result in ``out[1]``)."""

    def __init__(self, hit, step: int, time: float):
        self.hit = hit      # (particle id, set, property, component, value) or None
        self.step = step
        self.time = time
        self.request = None
        self.buf = None     # the send buffer, kept alive while the reduction is in flight
        self.out = None


def _local_nonfinite(sim):
    """This rank's non-finite value with the smallest particle id, or None."""
    hit = None
    names = sim.state
    for ps in sim.scene.sets.values():
        found = find_nonfinite(ps, None if names is None else names.get(ps.name))
        if found is not None:
            prop, slot, comp = found
            a = ps.arrays[prop]
            value = float(a[slot] if comp < 0 else a[slot, comp])
            cand = (int(ps.arrays["id"][slot]), ps.name, prop, comp, value)
            if hit is None or cand[0] < hit[0]:
                hit = cand
    return hit


def _raise_nonfinite(comm, pending: _PendingCheck) -> None:
    """Collective, once some rank found a non-finite value: every rank raises the same
    ``NonFiniteError`` (the hit with the smallest particle id)."""
    hits = [h for h in comm.allgather(pending.hit) if h is not None]
    pid, set_name, prop, comp, value = min(hits, key=lambda h: h[0])
    raise NonFiniteError(pending.step, set_name, pid, prop, comp, value, pending.time)


def _flags(ex):
    if getattr(ex, "_flag_buf", None) is None:
        ex._flag_buf = np.zeros(2)
        ex._flag_out = np.zeros(2)
    return ex._flag_buf, ex._flag_out


def _step_reduction(ex):
    """The step's reduction (MAX of the flag buffers) as a persistent collective
    (``Allreduce_init``, MPI 4), made once at the first step, where every rank calls this;
    None on an MPI without persistent collectives (then an ``Iallreduce`` per step).
    Starting it costs ~10 us of CPU after a step's kernels have left the caches cold, a new
    ``Iallreduce`` ~23 us (measured in the 2-rank DEM avalanche: ~2 % of its step)."""
    req = getattr(ex, "_step_req", None)
    if req is None and getattr(ex, "_step_req_ok", True):
        buf, out = _flags(ex)
        MPI = _MPI()
        try:
            req = ex._step_req = ex.comm.Allreduce_init(buf, out, op=MPI.MAX)
        except (NotImplementedError, AttributeError, MPI.Exception):
            ex._step_req_ok = False
    return req


def check_finite_collective(sim) -> None:
    """``SimulationBase.check`` under MPI. Each rank looks at its own particles; the
    verdict (did any rank find a NaN/Inf?) is not waited for here. In a scene with
    neighbour lists it travels in the next step's one reduction (``sync_parallel``); in a
    scene without (grids) a nonblocking ``Iallreduce`` starts here and is completed by the
    next check, while the step in between runs. Either way a non-finite value on any rank
    stops all ranks one step later at most, with the message of the step that found it,
    and a pending verdict is settled before any CSV row, frame or snapshot is written and
    at the end of ``run`` (``settle_checks``), so no output holds a non-finite state."""
    ex = sim.scene.exchange
    settle_checks(sim)  # the previous step's verdict, when no _sync carried it
    # as on one rank (the generated check): a step whose fused update kernel counted only
    # finite stored values needs no scan of this rank's particles; the verdict still travels
    swept = sim.flags.get("swept_finite") == (sim.step - 1, 1)
    pending = _PendingCheck(None if swept else _local_nonfinite(sim), sim.step, sim.time)
    if not sim.scene.lists:
        buf = np.array([0.0, 1.0 if pending.hit is not None else 0.0])
        pending.out = np.zeros(2)
        pending.request = sim.comm.Iallreduce(buf, pending.out, op=_MPI().MAX)
        pending.buf = buf
    ex.pending_check = pending


def _verdict(sim, pending: _PendingCheck, kind: str) -> bool:
    """Whether any rank's pending check found a non-finite value (collective)."""
    ex = sim.scene.exchange
    w0, c0 = _time.perf_counter(), _time.process_time()
    if pending.request is not None:
        _waitall([pending.request])
        found = bool(pending.out[1])
    else:
        buf, out = _flags(ex)
        buf[0] = 0.0
        buf[1] = 1.0 if pending.hit is not None else 0.0
        sim.comm.Allreduce(buf, out, op=_MPI().MAX)
        found = bool(out[1])
    times = getattr(ex, "times", None)
    if times is not None:
        times.add(kind, w0, c0)
    return found


def settle_checks(sim) -> None:
    """Finish a deferred non-finite check now (collective): raise on every rank if any rank
    found a non-finite value. A no-op when none is pending."""
    ex = sim.scene.exchange
    pending = getattr(ex, "pending_check", None)
    if pending is None:
        return
    ex.pending_check = None
    if _verdict(sim, pending, "wait_check"):
        _raise_nonfinite(sim.comm, pending)


def sync_parallel(sim) -> bool:
    """``SimulationBase._sync`` under MPI, with one reduction per step: this rank's rebuild
    flag and the verdict of the last non-finite check travel in one small reduction,
    which runs while the ghost refresh (started speculatively, point to point) is in
    flight; both are waited for together. If any rank needs a rebuild the refreshed ghosts
    are discarded and every rank rebuilds. Returns whether it rebuilt."""
    sc = sim.scene
    if not sc.is_setup:
        sc.setup()
        return True
    ex = sc.exchange
    pending = getattr(ex, "pending_check", None)
    if pending is not None and pending.request is not None:
        settle_checks(sim)  # one with its own reduction in flight (not made by a list scene)
    # the ghost messages first: they travel while this rank tests its rebuild criterion
    reqs = []
    for ps in sc.sets.values():
        if not ps.immobile:
            reqs += ex.start_update(ps, ex.sync_key(ps))
    local = sc.needs_rebuild(reduce=False)
    pending = ex.pending_check
    ex.pending_check = None
    buf, out = _flags(ex)
    buf[0] = 1.0 if local else 0.0
    buf[1] = 1.0 if pending is not None and pending.hit is not None else 0.0
    w0, c0 = _time.perf_counter(), _time.process_time()
    step_req = _step_reduction(ex)
    if step_req is not None:
        step_req.Start()
        _waitall(reqs, step_req)
    else:
        reqs.append(sim.comm.Iallreduce(buf, out, op=_MPI().MAX))
        _waitall(reqs)
    ex.times.add("wait_step", w0, c0)
    if out[1]:
        _raise_nonfinite(sim.comm, pending)
    if out[0]:
        w0, c0 = _time.perf_counter(), _time.process_time()
        sc.rebuild()
        ex.times.add("rebuild_total", w0, c0)
        return True
    return False


# ---------------------------------------------------------------------- output
class ParallelFrameWriter:
    """One ``.vtu`` per rank (``name_000042_r1.vtu``) and, written by rank 0 once every
    piece is on disk, a ``.pvtu`` index per frame and the ``.pvd`` series of the indices.
    Every frame also reports the particle imbalance (``balance.csv``, rank 0)."""

    def __init__(self, out_dir, name: str, comm):
        from .output import PVDSeries

        self.out_dir = Path(out_dir)
        self.name = name
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self.pvd = PVDSeries(self.out_dir / f"{name}.pvd") if self.rank == 0 else None
        self.frames = 0

    def write(self, ps: ParticleSet, names, step: int, time: float) -> Path:
        n = ps.n_local
        data = {"id": ps.arrays["id"][:n]}
        for nm in names:
            data[nm] = ps.arrays[nm][:n]
        piece = f"{self.name}_{step:06d}_r{self.rank}.vtu"
        write_vtu(self.out_dir / piece, ps.arrays["pos"][:n], data)
        pieces = self.comm.gather(piece, root=0)  # after this every piece is written
        index = self.out_dir / f"{self.name}_{step:06d}.pvtu"
        if self.rank == 0:
            atomic_write_text(index, pvtu_text(pieces, data, ps.dim))
            self.pvd.add(time, index.name)
        self.frames += 1
        return index


def pvtu_text(pieces: list[str], data: dict[str, np.ndarray], dim: int) -> str:
    def decl(name, a):
        a = np.asarray(a)
        t = _VTK_TYPES.get(a.dtype, "Float64")
        ncomp = a.shape[1] if a.ndim > 1 else 1
        if ncomp == 2:
            ncomp = 3  # vtu_bytes writes 2-vectors as 3-vectors
        return f'<PDataArray type="{t}" Name={quoteattr(name)} NumberOfComponents="{ncomp}"/>'

    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="PUnstructuredGrid" version="1.0" byte_order="LittleEndian" '
             'header_type="UInt64">',
             '<PUnstructuredGrid GhostLevel="0">', "<PPointData>"]
    lines += [decl(nm, a) for nm, a in data.items()]
    lines += ["</PPointData>", "<PPoints>",
              '<PDataArray type="Float64" NumberOfComponents="3"/>', "</PPoints>"]
    lines += [f"<Piece Source={quoteattr(p)}/>" for p in pieces]
    lines += ["</PUnstructuredGrid>", "</VTKFile>"]
    return "\n".join(lines) + "\n"


def write_frame(sim, name: str, set_name: str, props) -> None:
    """``SimulationBase._frame`` under MPI: the parallel frame plus the balance report."""
    settle_checks(sim)  # never write a frame of a state a check found non-finite
    report_balance(sim)
    if sim.out_dir is None:
        return
    w = sim.writers.get(name)
    if w is None:
        w = sim.writers[name] = ParallelFrameWriter(sim.out_dir, name, sim.comm)
    w.write(sim.scene.sets[set_name], list(props), sim.step, sim.time)


def report_balance(sim) -> float:
    """Imbalance (max / mean owned mobile particles) at this frame, kept in
    ``sim.balance`` and written to ``balance.csv`` by rank 0."""
    ex = sim.scene.exchange
    counts = ex.counts(sim.scene)
    imb = float(counts.max() / counts.mean()) if counts.mean() > 0 else 1.0
    row = {"imbalance": imb, "min_particles": int(counts.min()),
           "max_particles": int(counts.max()), "rebalances": ex.rebalances}
    if not hasattr(sim, "balance"):
        sim.balance = []
    sim.balance.append((sim.step, row))
    if sim.out_dir is not None and sim.rank == 0:
        s = sim.series.get("_balance")
        if s is None:
            s = sim.series["_balance"] = CSVSeries(sim.out_dir / "balance.csv", list(row))
        s.append(sim.step, sim.time, row)
    return imb


def local_snapshot(sim, path, set_name: str, prop) -> Path | None:
    """``SimulationBase.snapshot`` under MPI (collective): every rank's owned particles are
    gathered to rank 0 in id order, which writes one PNG of the whole set."""
    from types import SimpleNamespace

    from .output import write_png

    settle_checks(sim)
    ps = sim.scene.sets[set_name]
    n = ps.n_local
    mine = (ps.arrays["pos"][:n].copy(), ps.arrays["id"][:n].copy(),
            None if prop is None else np.asarray(ps.arrays[prop][:n]).copy())
    parts = sim.comm.gather(mine, root=0)
    if sim.rank != 0:
        return None
    ids = np.concatenate([p[1] for p in parts])
    order = np.argsort(ids, kind="stable")
    arrays = {"pos": np.concatenate([p[0] for p in parts])[order]}
    if prop is not None:
        arrays[prop] = np.concatenate([p[2] for p in parts])[order]
    block = getattr(sim.scene.exchange, "grid_blocks", {}).get(set_name)
    whole = SimpleNamespace(name=ps.name, dim=ps.dim, n_local=int(ids.size), arrays=arrays,
                            grid_shape=block[0] if block is not None else ps.grid_shape)
    write_png(path, whole, prop, sim.scene.domain,
              title=f"{sim.name} {set_name} step {sim.step} ({sim.comm.Get_size()} ranks)")
    return Path(path)
