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
    Row loops with the periodic neighbours resolved per row keep the inner loop branch-free."""
    for ix in range(nx):
        row = ix * ny
        up = ((ix - 1) % nx) * ny
        dn = ((ix + 1) % nx) * ny
        for iy in range(ny):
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


@njit(cache=True)
def _cell(Uin, Vin, i, up, dn, left, right, ihx2, ihy2, Du, Dv, F, k, rate):
    u = Uin[i]
    v = Vin[i]
    lu = (Uin[up] - 2.0 * u + Uin[dn]) * ihx2 + (Uin[left] - 2.0 * u + Uin[right]) * ihy2
    lv = (Vin[up] - 2.0 * v + Vin[dn]) * ihx2 + (Vin[left] - 2.0 * v + Vin[right]) * ihy2
    uvv = rate * u * v * v
    return Du * lu - uvv + F * (1.0 - u), Dv * lv + uvv - (F + k) * v


@njit(cache=True)
def _update(mode, i, ku, kv, U0, V0, AU, AV, OU, OV, c):
    if mode == 0:  # first stage: acc = 1·k1, next input y0 + c·k1
        AU[i] = 0.0 + 1.0 * ku
        AV[i] = 0.0 + 1.0 * kv
        OU[i] = U0[i] + c * ku
        OV[i] = V0[i] + c * kv
    elif mode == 1:  # stages 2 and 3: acc += 2·k, next input y0 + c·k
        AU[i] = AU[i] + 2.0 * ku
        AV[i] = AV[i] + 2.0 * kv
        OU[i] = U0[i] + c * ku
        OV[i] = V0[i] + c * kv
    else:  # last stage: y0 + dt/6 (acc + k4)
        OU[i] = U0[i] + c * (AU[i] + 1.0 * ku)
        OV[i] = V0[i] + c * (AV[i] + 1.0 * kv)


@njit(cache=True)
def _stage_row(mode, Uin, Vin, U0, V0, AU, AV, OU, OV, r, nx, ny, ihx2, ihy2, c,
               Du, Dv, F, k, rate):
    """One row of one rk4 stage: right-hand side and stage update in the same pass; the
    periodic ends of the row are done apart so the interior loop is branch-free (SIMD)."""
    row = r * ny
    up = ((r - 1) % nx) * ny
    dn = ((r + 1) % nx) * ny
    for iy in (0, ny - 1):
        left = iy - 1 if iy > 0 else ny - 1
        right = iy + 1 if iy < ny - 1 else 0
        ku, kv = _cell(Uin, Vin, row + iy, up + iy, dn + iy, row + left, row + right,
                       ihx2, ihy2, Du, Dv, F, k, rate)
        _update(mode, row + iy, ku, kv, U0, V0, AU, AV, OU, OV, c)
    for iy in range(1, ny - 1):
        i = row + iy
        ku, kv = _cell(Uin, Vin, i, up + iy, dn + iy, i - 1, i + 1, ihx2, ihy2, Du, Dv, F, k, rate)
        _update(mode, i, ku, kv, U0, V0, AU, AV, OU, OV, c)


@njit(cache=True)
def rk4_wavefront(U, V, Y1U, Y1V, Y2U, Y2V, Y3U, Y3V, AU, AV, UN, VN, nx, ny, ihx2, ihy2, dt,
                  Du, Dv, F, k, rate):
    """One whole rk4 step as a wavefront over rows: at iteration t, stage 1 does its row
    item t, stage 2 item t-2, stage 3 item t-4, the final combination item t-6. Each stage
    starts its sweep one row earlier than the next (rows nx-3, nx-2, nx-1 and 0), so across
    the periodic wrap every row a stage needs (r-1, r, r+1 of the stage before) is already
    done, and the rows in flight stay in cache. Arithmetic is that of RK4.stage, in the same
    order, so the result is bit-identical to the stage-by-stage version. Writes the new
    state into UN, VN (U, V are read only)."""
    h = 0.5 * dt
    for t in range(nx + 6):
        if t < nx:
            _stage_row(0, U, V, U, V, AU, AV, Y1U, Y1V, (nx - 3 + t) % nx, nx, ny, ihx2, ihy2,
                       h, Du, Dv, F, k, rate)
        if 0 <= t - 2 < nx:
            _stage_row(1, Y1U, Y1V, U, V, AU, AV, Y2U, Y2V, (nx - 4 + t) % nx, nx, ny, ihx2,
                       ihy2, h, Du, Dv, F, k, rate)
        if 0 <= t - 4 < nx:
            _stage_row(1, Y2U, Y2V, U, V, AU, AV, Y3U, Y3V, (nx - 5 + t) % nx, nx, ny, ihx2,
                       ihy2, dt, Du, Dv, F, k, rate)
        if 0 <= t - 6 < nx:
            _stage_row(2, Y3U, Y3V, U, V, AU, AV, UN, VN, t - 6, nx, ny, ihx2, ihy2, dt / 6.0,
                       Du, Dv, F, k, rate)


class GrayScottWavefront:
    """The same scene stepped by ``rk4_wavefront`` (the speed baseline for the generator)."""

    def __init__(self, scene: Scene, params: Params = Params()):
        self.scene = scene
        self.p = params
        self.c = scene.sets["c"]
        n = self.c.n_local
        self.buf = [np.empty(n) for _ in range(10)]
        self.step_no = 0
        self.time = 0.0

    def step(self) -> None:
        c, p = self.c, self.p
        nx, ny = c.grid_shape
        hx, hy = c.grid_spacing
        b = self.buf
        rk4_wavefront(c["U"], c["V"], *b, nx, ny, 1 / hx**2, 1 / hy**2, p.dt,
                      p.Du, p.Dv, p.F, p.k, p.rate)
        # the new state was written into the last two buffers: swap them in
        c.arrays["U"], b[8] = b[8], c.arrays["U"]
        c.arrays["V"], b[9] = b[9], c.arrays["V"]
        self.step_no += 1
        self.time += p.dt
