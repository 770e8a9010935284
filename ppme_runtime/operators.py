"""Differential operators on particles: DC-PSE on arbitrary distributions, exact
finite-difference stencils on regular grids.

DC-PSE (Schrader, Reboux & Sbalzarini 2010), order 2. For particle p with neighbours q
(a *full* neighbour list of the set with itself, ghosts included), with h_q = x_q - x_p and
z_q = h_q / eps:

    D^beta u(x_p) ~ eps^-|beta| sum_q w_q (u_q - u_p),
    w_q = exp(-|z_q|^2) sum_alpha a_alpha z_q^alpha,   1 <= |alpha| <= |beta| + 1

(degree 3 for the Laplacian, exactness on all polynomials up to that degree). The
coefficients a solve the moment conditions sum_q w_q z_q^alpha = beta! delta(alpha, beta),
a small SPD system per particle (9 x 9 in 2-d, 19 x 19 in 3-d) solved by Gaussian
elimination inside numba (no LAPACK needed). Recommended: eps = mean spacing, cutoff
3.5 eps. Weights depend on positions: ``compute()`` again after particles move (it is
called automatically when the neighbour list was rebuilt).

Grid stencils (sets created with ``grid``): second-order central differences; one-sided
second-order formulas on non-periodic sides; all exact on quadratics.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

from .particles import ParticleSet


def _monomials(dim: int, max_degree: int) -> np.ndarray:
    out = [e for deg in range(1, max_degree + 1)
           for e in itertools.product(range(deg + 1), repeat=dim) if sum(e) == deg]
    return np.array(sorted(out, key=lambda e: (sum(e), [-x for x in e])), dtype=np.int64)


class DCPSE:
    """DC-PSE weights for ∇², ∇ and ∂/∂x_a on one set (see the module docstring)."""

    def __init__(self, scene, set_name: str, nlist: str, eps: float | None = None):
        self.scene = scene
        self.set_name = set_name
        self.nlist = scene.lists[nlist]
        if self.nlist.half:
            raise ValueError("DC-PSE needs a full neighbour list (half=False)")
        ps = scene.sets[set_name]
        self.dim = ps.dim
        if eps is None:
            vol = float(np.prod(scene.domain.length))
            eps = (vol / max(ps.n_local, 1)) ** (1.0 / self.dim)
        self.eps = float(eps)
        self.mono = _monomials(self.dim, 3)
        # right-hand sides: beta = 2 e_a (value beta! = 2) for the Laplacian, e_a for ∂/∂x_a
        nm = len(self.mono)
        rhs = np.zeros((nm, 1 + self.dim))
        for a in range(self.dim):
            e2 = np.zeros(self.dim, int)
            e2[a] = 2
            rhs[self._row(e2), 0] = 2.0
            e1 = np.zeros(self.dim, int)
            e1[a] = 1
            rhs[self._row(e1), 1 + a] = 1.0
        self.rhs = rhs
        self.weights = None
        self._built_at = -1

    def _row(self, e) -> int:
        return int(np.flatnonzero((self.mono == np.asarray(e)).all(axis=1))[0])

    def compute(self) -> None:
        ps = self.scene.sets[self.set_name]
        b = self.nlist.block(self.set_name, self.set_name)
        w = np.zeros((b.nnz, 1 + self.dim))
        bad = _dcpse_weights(ps.arrays["pos"], ps.n_local, b.start, b.index, self.eps,
                             self.nlist.cutoff**2, self.mono, self.rhs, w)
        if bad >= 0:
            raise ValueError(
                f"DC-PSE: the neighbours of particle id {int(ps.arrays['id'][bad])} of set "
                f"{self.set_name!r} do not determine the operator (too few within the cut-off?)")
        w[:, 0] /= self.eps**2
        w[:, 1:] /= self.eps
        self.weights = w
        self._built_at = self.nlist.builds

    def _ready(self):
        if self.weights is None or self._built_at != self.nlist.builds:
            self.compute()
        ps = self.scene.sets[self.set_name]
        return ps, self.nlist.block(self.set_name, self.set_name)

    def laplacian(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[:n_local] = ∇²u (u must have its ghosts up to date)."""
        ps, b = self._ready()
        _apply_scalar(u, out, ps.n_local, b.start, b.index, self.weights, 0)
        return out

    def diff(self, u: np.ndarray, axis: int, out: np.ndarray) -> np.ndarray:
        """out[:n_local] = ∂u/∂x_axis."""
        ps, b = self._ready()
        _apply_scalar(u, out, ps.n_local, b.start, b.index, self.weights, 1 + axis)
        return out

    def gradient(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[:n_local, :] = ∇u."""
        ps, b = self._ready()
        _apply_gradient(u, out, ps.n_local, b.start, b.index, self.weights)
        return out


@njit(cache=True)
def _solve(m, rhs):
    """Gaussian elimination with partial pivoting; returns (x, ok)."""
    n = m.shape[0]
    a = m.copy()
    x = rhs.copy()
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(a[i, i]))
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if abs(a[p, c]) <= 1e-13 * scale:
            return x, False
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            for k in range(x.shape[1]):
                x[c, k], x[p, k] = x[p, k], x[c, k]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            if f != 0.0:
                for k in range(c, n):
                    a[r, k] -= f * a[c, k]
                for k in range(x.shape[1]):
                    x[r, k] -= f * x[c, k]
    for c in range(n - 1, -1, -1):
        for k in range(x.shape[1]):
            s = x[c, k]
            for j in range(c + 1, n):
                s -= a[c, j] * x[j, k]
            x[c, k] = s / a[c, c]
    return x, True


@njit(cache=True)
def _dcpse_weights(pos, n, start, index, eps, cut2, mono, rhs, w):
    dim = pos.shape[1]
    nm = mono.shape[0]
    for i in range(n):
        k0 = start[i]
        k1 = start[i + 1]
        nq = k1 - k0
        zp = np.zeros((nq, nm))
        phi = np.zeros(nq)
        for kk in range(nq):
            j = index[k0 + kk]
            d2 = 0.0
            for a in range(dim):
                d = pos[j, a] - pos[i, a]
                d2 += d * d
            if d2 >= cut2:
                continue  # in the skin: outside the operator's support
            r2 = d2 / (eps * eps)
            phi[kk] = np.exp(-r2)
            for m in range(nm):
                v = 1.0
                for a in range(dim):
                    z = (pos[j, a] - pos[i, a]) / eps
                    for _ in range(mono[m, a]):
                        v *= z
                zp[kk, m] = v
        gram = np.zeros((nm, nm))
        for kk in range(nq):
            if phi[kk] == 0.0:
                continue
            for r in range(nm):
                for c in range(nm):
                    gram[r, c] += phi[kk] * zp[kk, r] * zp[kk, c]
        coef, ok = _solve(gram, rhs)
        if not ok:
            return i
        for kk in range(nq):
            for o in range(rhs.shape[1]):
                s = 0.0
                for m in range(nm):
                    s += coef[m, o] * zp[kk, m]
                w[k0 + kk, o] = phi[kk] * s
    return -1


@njit(cache=True)
def _apply_scalar(u, out, n, start, index, w, col):
    for i in range(n):
        s = 0.0
        ui = u[i]
        for k in range(start[i], start[i + 1]):
            s += w[k, col] * (u[index[k]] - ui)
        out[i] = s


@njit(cache=True)
def _apply_gradient(u, out, n, start, index, w):
    dim = out.shape[1]
    for i in range(n):
        ui = u[i]
        for a in range(dim):
            out[i, a] = 0.0
        for k in range(start[i], start[i + 1]):
            du = u[index[k]] - ui
            for a in range(dim):
                out[i, a] += w[k, 1 + a] * du


# ---------------------------------------------------------------------- grids
class GridStencil:
    """Finite differences on a set created on a grid (C order, cell-centred)."""

    def __init__(self, shape, spacing, periodic):
        self.shape = tuple(int(s) for s in shape)
        self.dim = len(self.shape)
        self.spacing = np.asarray(spacing, float)
        self.periodic = np.asarray(periodic, dtype=np.bool_)
        for a, (n, p) in enumerate(zip(self.shape, self.periodic)):
            if not p and n < 4:
                raise ValueError(f"grid axis {a} needs >= 4 points for one-sided stencils")
        s3 = list(self.shape) + [1] * (3 - self.dim)
        self.shape3 = np.array(s3, dtype=np.int64)
        h = np.ones(3)
        h[: self.dim] = self.spacing
        self.h3 = h
        per = np.ones(3, dtype=np.bool_)
        per[: self.dim] = self.periodic
        self.per3 = per
        self.n = int(np.prod(self.shape))

    @classmethod
    def for_set(cls, ps: ParticleSet, domain) -> "GridStencil":
        if ps.grid_shape is None:
            raise ValueError(f"set {ps.name!r} was not created on a grid")
        return cls(ps.grid_shape, ps.grid_spacing, domain.periodic)

    def laplacian(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        if self.dim == 2 and self.periodic.all():
            # the common case (Gray-Scott) gets the branch-free stencil
            h = self.spacing
            _grid_lap2_periodic(u, out, self.shape[0], self.shape[1], 1 / h[0] ** 2, 1 / h[1] ** 2)
        else:
            _grid_lap(u, out, self.shape3, self.h3, self.per3)
        return out

    def diff(self, u: np.ndarray, axis: int, out: np.ndarray) -> np.ndarray:
        _grid_diff(u, out, self.shape3, self.h3, self.per3, axis)
        return out

    def gradient(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        tmp = np.empty(self.n)
        for a in range(self.dim):
            _grid_diff(u, tmp, self.shape3, self.h3, self.per3, a)
            out[: self.n, a] = tmp
        return out


@njit(cache=True, inline="always")
def _at(u, i0, i1, i2, shape):
    return u[(i0 * shape[1] + i1) * shape[2] + i2]


@njit(cache=True)
def _second(u, idx, axis, shape, h, per):
    """d²u/dx_axis² at grid index idx (3 ints)."""
    n = shape[axis]
    if n == 1:
        return 0.0
    i = idx[axis]
    c = idx.copy()
    ih2 = 1.0 / (h[axis] * h[axis])
    if per[axis] or (0 < i < n - 1):
        c[axis] = (i - 1) % n
        a = _at(u, c[0], c[1], c[2], shape)
        c[axis] = (i + 1) % n
        b = _at(u, c[0], c[1], c[2], shape)
        return (a - 2.0 * _at(u, idx[0], idx[1], idx[2], shape) + b) * ih2
    sgn = 1 if i == 0 else -1
    vals = np.empty(4)
    for m in range(4):
        c[axis] = i + sgn * m
        vals[m] = _at(u, c[0], c[1], c[2], shape)
    return (2.0 * vals[0] - 5.0 * vals[1] + 4.0 * vals[2] - vals[3]) * ih2


@njit(cache=True)
def _first(u, idx, axis, shape, h, per):
    n = shape[axis]
    if n == 1:
        return 0.0
    i = idx[axis]
    c = idx.copy()
    i2h = 0.5 / h[axis]
    if per[axis] or (0 < i < n - 1):
        c[axis] = (i + 1) % n
        b = _at(u, c[0], c[1], c[2], shape)
        c[axis] = (i - 1) % n
        a = _at(u, c[0], c[1], c[2], shape)
        return (b - a) * i2h
    sgn = 1 if i == 0 else -1
    vals = np.empty(3)
    for m in range(3):
        c[axis] = i + sgn * m
        vals[m] = _at(u, c[0], c[1], c[2], shape)
    return sgn * (-3.0 * vals[0] + 4.0 * vals[1] - vals[2]) * i2h


@njit(cache=True)
def _grid_lap(u, out, shape, h, per):
    idx = np.zeros(3, np.int64)
    for i0 in range(shape[0]):
        for i1 in range(shape[1]):
            for i2 in range(shape[2]):
                idx[0] = i0
                idx[1] = i1
                idx[2] = i2
                s = 0.0
                for a in range(3):
                    s += _second(u, idx, a, shape, h, per)
                out[(i0 * shape[1] + i1) * shape[2] + i2] = s


@njit(cache=True)
def _grid_diff(u, out, shape, h, per, axis):
    idx = np.zeros(3, np.int64)
    for i0 in range(shape[0]):
        for i1 in range(shape[1]):
            for i2 in range(shape[2]):
                idx[0] = i0
                idx[1] = i1
                idx[2] = i2
                out[(i0 * shape[1] + i1) * shape[2] + i2] = _first(u, idx, axis, shape, h, per)


@njit(cache=True)
def lap2_periodic(u, i, nx, ny, ihx2, ihy2):
    """∇²u at flat index i of a periodic nx × ny grid (a device function for fused kernels)."""
    ix = i // ny
    iy = i - ix * ny
    xm = ((ix - 1) % nx) * ny + iy
    xp = ((ix + 1) % nx) * ny + iy
    ym = ix * ny + (iy - 1) % ny
    yp = ix * ny + (iy + 1) % ny
    c = u[i]
    return (u[xm] - 2.0 * c + u[xp]) * ihx2 + (u[ym] - 2.0 * c + u[yp]) * ihy2


@njit(cache=True)
def _grid_lap2_periodic(u, out, nx, ny, ihx2, ihy2):
    """Row by row: the two periodic ends apart, then a branch-free (vectorised) interior."""
    for ix in range(nx):
        row = ix * ny
        up = ((ix - 1) % nx) * ny
        dn = ((ix + 1) % nx) * ny
        for e in range(2):
            iy = 0 if e == 0 else ny - 1
            left = iy - 1 if iy > 0 else ny - 1
            right = iy + 1 if iy < ny - 1 else 0
            c = u[row + iy]
            out[row + iy] = ((u[up + iy] - 2.0 * c + u[dn + iy]) * ihx2
                             + (u[row + left] - 2.0 * c + u[row + right]) * ihy2)
        ur = u[row:row + ny]
        uu = u[up:up + ny]
        ud = u[dn:dn + ny]
        o = out[row:row + ny]
        for iy in range(1, ny - 1):
            c = ur[iy]
            o[iy] = (uu[iy] - 2.0 * c + ud[iy]) * ihx2 + (ur[iy - 1] - 2.0 * c + ur[iy + 1]) * ihy2
