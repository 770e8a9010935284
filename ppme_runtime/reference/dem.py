"""DEM avalanche with the Silbert model: equations 1-12 of the PPME paper, verbatim.

Per contact (i, j) with δ = 2R - r > 0 (1):
    n = r_ij / r,  v_n = (v_ij·n) n (2),  v_t = v_ij - v_n - R (ω_i + ω_j) × n (3)
    u_t += v_t dt (4), then u_t -= (u_t·n) n  (kept in the tangent plane, as LAMMPS does)
    F_n = sqrt(δ/2R) (kn δ n - γn meff v_n) (5),  F_t = sqrt(δ/2R) (-kt u_t - γt meff v_t) (6)
    if |F_t| > μ|F_n|: F_t *= μ|F_n|/|F_t| (7),  u_t = -(F_t sqrt(2R/δ) + γt meff v_t)/kt (8)
    F_i += F_n + F_t (9),  T_i -= R n × F_t (10)
then leapfrog: v += dt F/m, r += dt v (11), ω += dt T/I (12).

The grain-grain block is a half list (the pair's reaction is F_j -= F_n + F_t and, since
n and F_t both flip sign, T_j -= R n × F_t as well); u_t is stored once per pair, oriented
by ids. The grain-wall block is a full list from the grains' side (walls are immobile).
A contact is dropped (u_t = 0) as soon as r >= 2R, the cut-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import Domain, ParticleSet, PropSpec, Scene, box, leapfrog_update


@dataclass
class Params:
    kn: float = 7.849
    kt: float = 2.243
    gn: float = 3.401
    gt: float = 3.401 / 2
    mu: float = 1.0
    R: float = 0.06
    m: float = 0.001
    g: float = 9.81
    angle_deg: float = 30.0
    dt: float = 1e-4
    skin_factor: float = 0.4  # skin = skin_factor · R

    @property
    def I(self) -> float:
        return 0.4 * self.m * self.R**2

    @property
    def meff(self) -> float:
        return self.m * self.m / (self.m + self.m)

    @property
    def gravity(self) -> np.ndarray:
        a = math.radians(self.angle_deg)
        return self.g * np.array([math.sin(a), 0.0, -math.cos(a)])


GRAIN_PROPS = {"v": PropSpec("vector"), "ω": PropSpec("vector"), "F": PropSpec("vector"),
               "T": PropSpec("vector")}
WALL_PROPS = {"v": PropSpec("vector"), "ω": PropSpec("vector")}


def make_scene(grain_positions: np.ndarray, wall_positions: np.ndarray, domain: Domain,
               p: Params = Params(), grain_velocities: np.ndarray | None = None,
               grain_spins: np.ndarray | None = None) -> Scene:
    scene = Scene(domain)
    grains = ParticleSet("grains", 3, GRAIN_PROPS, grain_positions, ghosted=("v", "ω"))
    walls = ParticleSet("walls", 3, WALL_PROPS, wall_positions, immobile=True,
                        ghosted=("v", "ω"), first_id=grains.next_id)
    if grain_velocities is not None:
        grains.local("v")[:] = grain_velocities
    if grain_spins is not None:
        grains.local("ω")[:] = grain_spins
    scene.add_set(grains)
    scene.add_set(walls)
    scene.neighbour_list("nb", ["grains", "walls"], 2 * p.R, p.skin_factor * p.R, half=True)
    scene.contact("ut", "nb", components=3, init=0.0, swap_sign=-1.0)  # u_t(j,i) = -u_t(i,j)
    scene.setup()
    return scene


def avalanche_scene(p: Params = Params(), layers: int = 11, scale: float = 1.0) -> Scene:
    """The paper's avalanche (DESIGN.md "Reference scenes"); ``layers`` = 11 gives 9,900
    grains, 12 gives 10,800; ``scale`` multiplies the lateral lengths."""
    d = 2 * p.R
    L = np.array([8.4 * scale, 3.0 * scale, 3.18])
    domain = Domain([0, 0, 0], L, ("open", "periodic", "open"))
    ylo, yhi = 0.06, L[1] - 0.06
    grains = box([0.12, ylo, 0.12], [0.12 + 4.2 * scale, yhi, 0.12 + (layers - 1) * d], d)
    walls = np.vstack([
        box([0, ylo, 0], [L[0], yhi, 0], d),
        box([0, ylo, 0.12], [0, yhi, 3.12], d),
        box([L[0], ylo, 0.12], [L[0], yhi, 3.12], d),
    ])
    return make_scene(grains, walls, domain, p)


@njit(cache=True)
def init_forces(F, T, n, n_total, mg):
    for i in range(n_total):
        for a in range(3):
            F[i, a] = mg[a] if i < n else 0.0
            T[i, a] = 0.0


@njit(cache=True)
def silbert_block(pos_p, v_p, w_p, F, T, n, pos_q, v_q, w_q, start, index, ut, touch, half,
                  R, kn, kt, gn, gt, mu, meff, dt, rec, record):
    cut2 = 4.0 * R * R
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = index[k]
            rx = pos_p[i, 0] - pos_q[j, 0]
            ry = pos_p[i, 1] - pos_q[j, 1]
            rz = pos_p[i, 2] - pos_q[j, 2]
            r2 = rx * rx + ry * ry + rz * rz
            if r2 >= cut2:  # not touching: the contact (if any) ends here
                touch[k] = 0
                ut[k, 0] = 0.0
                ut[k, 1] = 0.0
                ut[k, 2] = 0.0
                continue
            touch[k] = 1
            r = math.sqrt(r2)
            delta = 2.0 * R - r  # (1)
            nx = rx / r
            ny = ry / r
            nz = rz / r
            vx = v_p[i, 0] - v_q[j, 0]
            vy = v_p[i, 1] - v_q[j, 1]
            vz = v_p[i, 2] - v_q[j, 2]
            vdn = vx * nx + vy * ny + vz * nz
            vnx = vdn * nx  # (2)
            vny = vdn * ny
            vnz = vdn * nz
            wx = R * (w_p[i, 0] + w_q[j, 0])
            wy = R * (w_p[i, 1] + w_q[j, 1])
            wz = R * (w_p[i, 2] + w_q[j, 2])
            vtx = vx - vnx - (wy * nz - wz * ny)  # (3)
            vty = vy - vny - (wz * nx - wx * nz)
            vtz = vz - vnz - (wx * ny - wy * nx)
            ux = ut[k, 0] + vtx * dt  # (4)
            uy = ut[k, 1] + vty * dt
            uz = ut[k, 2] + vtz * dt
            udn = ux * nx + uy * ny + uz * nz  # tangent-plane projection
            ux -= udn * nx
            uy -= udn * ny
            uz -= udn * nz
            hertz = math.sqrt(delta / (2.0 * R))
            fnx = hertz * (kn * delta * nx - gn * meff * vnx)  # (5)
            fny = hertz * (kn * delta * ny - gn * meff * vny)
            fnz = hertz * (kn * delta * nz - gn * meff * vnz)
            ftx = hertz * (-kt * ux - gt * meff * vtx)  # (6)
            fty = hertz * (-kt * uy - gt * meff * vty)
            ftz = hertz * (-kt * uz - gt * meff * vtz)
            fn = math.sqrt(fnx * fnx + fny * fny + fnz * fnz)
            ft = math.sqrt(ftx * ftx + fty * fty + ftz * ftz)
            if ft > mu * fn:
                s = mu * fn / ft  # (7)
                ftx *= s
                fty *= s
                ftz *= s
                ux = -(ftx / hertz + gt * meff * vtx) / kt  # (8)
                uy = -(fty / hertz + gt * meff * vty) / kt
                uz = -(ftz / hertz + gt * meff * vtz) / kt
            ut[k, 0] = ux
            ut[k, 1] = uy
            ut[k, 2] = uz
            fx = fnx + ftx
            fy = fny + fty
            fz = fnz + ftz
            tx = R * (ny * ftz - nz * fty)
            ty = R * (nz * ftx - nx * ftz)
            tz = R * (nx * fty - ny * ftx)
            F[i, 0] += fx  # (9)
            F[i, 1] += fy
            F[i, 2] += fz
            T[i, 0] -= tx  # (10)
            T[i, 1] -= ty
            T[i, 2] -= tz
            if half:
                F[j, 0] -= fx
                F[j, 1] -= fy
                F[j, 2] -= fz
                T[j, 0] -= tx
                T[j, 1] -= ty
                T[j, 2] -= tz
            if record:
                rec[k, 0] = fn
                rec[k, 1] = math.sqrt(ftx * ftx + fty * fty + ftz * ftz)
                rec[k, 2] = delta


class Silbert:
    def __init__(self, scene: Scene, p: Params = Params(), record: bool = False):
        self.scene = scene
        self.p = p
        self.record = record
        self.records: dict = {}
        self.step_no = 0
        self.time = 0.0

    def forces(self) -> None:
        sc, p = self.scene, self.p
        g = sc.sets["grains"]
        init_forces(g["F"], g["T"], g.n_local, g.n_total, p.m * p.gravity)
        nl = sc.lists["nb"]
        ut = sc.contacts["ut"]
        for (s, t), b in nl.blocks.items():
            q = sc.sets[t]
            values, touch = ut.block(s, t)
            rec = np.zeros((b.nnz if self.record else 0, 3))
            silbert_block(g["pos"], g["v"], g["ω"], g["F"], g["T"], g.n_local,
                          q["pos"], q["v"], q["ω"], b.start, b.index, values, touch, b.half,
                          p.R, p.kn, p.kt, p.gn, p.gt, p.mu, p.meff, p.dt, rec, self.record)
            if self.record:
                self.records[(s, t)] = rec

    def step(self) -> None:
        sc, p = self.scene, self.p
        if not sc.maybe_rebuild():
            sc.update_ghosts("grains", ("pos", "v", "ω"))
        self.forces()
        g = sc.sets["grains"]
        n = g.n_local
        leapfrog_update(g["v"], g["F"], p.dt / p.m, n)  # (11), kick then drift
        leapfrog_update(g["pos"], g["v"], p.dt, n)
        leapfrog_update(g["ω"], g["T"], p.dt / p.I, n)  # (12)
        self.step_no += 1
        self.time += p.dt

    def kinetic_energy(self) -> float:
        g = self.scene.sets["grains"]
        v = g.local("v")
        w = g.local("ω")
        return 0.5 * self.p.m * float(np.sum(v * v)) + 0.5 * self.p.I * float(np.sum(w * w))
