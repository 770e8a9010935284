"""Gray-Scott reaction-diffusion on a periodic grid, rk4 (Pearson's setup by default).

    ∂U/∂t = Du ∇²U - rate U V² + F (1 - U)
    ∂V/∂t = Dv ∇²V + rate U V² - (F + k) V
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import RK4, Domain, GridStencil, ParticleSet, PropSpec, Scene, grid


@dataclass
class Params:
    Du: float = 2e-5
    Dv: float = 1e-5
    F: float = 0.04
    k: float = 0.06
    rate: float = 1.0
    dt: float = 1.0


def make_scene(n: int = 256, length: float = 2.5, seed: int = 0) -> Scene:
    domain = Domain([0.0, 0.0], [length, length], "periodic")
    scene = Scene(domain)
    pts, h = grid(domain.lo, domain.hi, (n, n))
    c = ParticleSet("c", 2, {"U": PropSpec(init=1.0), "V": PropSpec(init=0.0)}, pts,
                    immobile=True, ghosted=(), grid_shape=(n, n), grid_spacing=h)
    scene.add_set(c)
    initial_square(c, length, seed)
    scene.setup()
    return scene


def initial_square(c: ParticleSet, length: float, seed: int) -> None:
    """The program's init block: a perturbed square in the middle (1 % noise)."""
    rng = np.random.default_rng(seed)
    pos = c.local("pos")
    mid = 0.5 * length
    inside = (np.abs(pos[:, 0] - mid) < 0.1 * length / 2.5) & (np.abs(pos[:, 1] - mid) < 0.1 * length / 2.5)
    k = int(inside.sum())
    c.local("U")[inside] = 0.5 + 0.01 * (rng.random(k) - 0.5)
    c.local("V")[inside] = 0.25 + 0.01 * (rng.random(k) - 0.5)


@njit(cache=True)
def rhs_fused(U, V, kU, kV, nx, ny, ihx2, ihy2, Du, Dv, F, k, rate):
    """Both right-hand sides with the 5-point stencil fused in (one pass over the grid).
    Per row: the two periodic ends apart, then a branch-free interior loop over row slices
    (numba vectorises it; 2.6x faster than resolving the wrap per point)."""
    for ix in range(nx):
        row = ix * ny
        up = ((ix - 1) % nx) * ny
        dn = ((ix + 1) % nx) * ny
        for e in range(2):
            iy = 0 if e == 0 else ny - 1
            left = iy - 1 if iy > 0 else ny - 1
            right = iy + 1 if iy < ny - 1 else 0
            i = row + iy
            u = U[i]
            v = V[i]
            lu = (U[up + iy] - 2.0 * u + U[dn + iy]) * ihx2 + (U[row + left] - 2.0 * u + U[row + right]) * ihy2
            lv = (V[up + iy] - 2.0 * v + V[dn + iy]) * ihx2 + (V[row + left] - 2.0 * v + V[row + right]) * ihy2
            uvv = rate * u * v * v
            kU[i] = Du * lu - uvv + F * (1.0 - u)
            kV[i] = Dv * lv + uvv - (F + k) * v
        Ur = U[row:row + ny]
        Vr = V[row:row + ny]
        Uu = U[up:up + ny]
        Ud = U[dn:dn + ny]
        Vu = V[up:up + ny]
        Vd = V[dn:dn + ny]
        kUr = kU[row:row + ny]
        kVr = kV[row:row + ny]
        for iy in range(1, ny - 1):
            u = Ur[iy]
            v = Vr[iy]
            lu = (Uu[iy] - 2.0 * u + Ud[iy]) * ihx2 + (Ur[iy - 1] - 2.0 * u + Ur[iy + 1]) * ihy2
            lv = (Vu[iy] - 2.0 * v + Vd[iy]) * ihx2 + (Vr[iy - 1] - 2.0 * v + Vr[iy + 1]) * ihy2
            uvv = rate * u * v * v
            kUr[iy] = Du * lu - uvv + F * (1.0 - u)
            kVr[iy] = Dv * lv + uvv - (F + k) * v


@njit(cache=True)
def rhs_from_laplacians(U, V, lapU, lapV, kU, kV, n, Du, Dv, F, k, rate):
    """The per-particle kernel when the operator applications were computed separately."""
    for i in range(n):
        u = U[i]
        v = V[i]
        uvv = rate * u * v * v
        kU[i] = Du * lapU[i] - uvv + F * (1.0 - u)
        kV[i] = Dv * lapV[i] + uvv - (F + k) * v


class GrayScott:
    """Drives one rk4 step per ``step()`` (``fused=False`` uses ``GridStencil`` + a kernel)."""

    def __init__(self, scene: Scene, params: Params = Params(), fused: bool = True):
        self.scene = scene
        self.p = params
        self.c = scene.sets["c"]
        self.rk = RK4(self.c, ["U", "V"])
        self.stencil = GridStencil.for_set(self.c, scene.domain)
        self.fused = fused
        n = self.c.n_local
        self.lapU = np.empty(n)
        self.lapV = np.empty(n)
        self.step_no = 0
        self.time = 0.0

    def step(self) -> None:
        c, p, rk = self.c, self.p, self.rk
        nx, ny = c.grid_shape
        hx, hy = c.grid_spacing
        rk.begin()
        for s in range(4):
            U, V = c["U"], c["V"]
            if self.fused:
                rhs_fused(U, V, rk.k["U"], rk.k["V"], nx, ny, 1 / hx**2, 1 / hy**2,
                          p.Du, p.Dv, p.F, p.k, p.rate)
            else:
                self.stencil.laplacian(U, self.lapU)
                self.stencil.laplacian(V, self.lapV)
                rhs_from_laplacians(U, V, self.lapU, self.lapV, rk.k["U"], rk.k["V"], c.n_local,
                                    p.Du, p.Dv, p.F, p.k, p.rate)
            rk.stage(s, p.dt)
        self.step_no += 1
        self.time += p.dt
