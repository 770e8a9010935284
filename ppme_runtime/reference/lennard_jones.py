"""Lennard-Jones melt (LAMMPS ``in.lj``), reduced units, velocity Verlet, half Verlet list.

Potential shifted to zero at the cut-off (``ecut``) so the total energy is conserved.
Only ``pos`` is read across neighbours, so nothing else is ghosted.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import Domain, ParticleSet, PropSpec, Scene, VelocityVerlet, lattice


def make_scene(cells: int = 20, rho: float = 0.8442, T0: float = 3.0, rc: float = 2.5,
               skin: float = 0.3, seed: int = 87287, half: bool = True) -> Scene:
    a = (4.0 / rho) ** (1.0 / 3.0)
    L = cells * a
    domain = Domain([0.0] * 3, [L] * 3, "periodic")
    scene = Scene(domain)
    pts = lattice(domain.lo, domain.hi, "fcc", a)
    atoms = ParticleSet("atoms", 3, {"v": PropSpec("vector"), "f": PropSpec("vector"),
                                     "epot": PropSpec()}, pts, ghosted=())
    scene.add_set(atoms)
    # the program's init: gaussian velocities, zero momentum, scaled to T0
    rng = np.random.default_rng(seed)
    v = atoms.local("v")
    v[:] = rng.standard_normal(v.shape)
    v -= v.mean(axis=0)
    t = np.sum(v * v) / (3 * (atoms.n_local - 1))
    v *= np.sqrt(T0 / t)
    scene.neighbour_list("nb", ["atoms"], rc, skin, half=half)
    scene.setup()
    return scene


@njit(cache=True)
def lj_forces(pos, f, epot, n, n_total, start, index, rc2, ecut, half, energy):
    """Forces, and per-atom potential energy when ``energy`` (half list: Newton's third law
    on the pair). epot is read only by the observables, so like LAMMPS (eflag) it is
    computed only on the steps that output it: 15 % of the kernel's time otherwise."""
    for i in range(n_total):
        f[i, 0] = 0.0
        f[i, 1] = 0.0
        f[i, 2] = 0.0
        if energy:
            epot[i] = 0.0
    for i in range(n):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        ei = 0.0
        for k in range(start[i], start[i + 1]):
            j = index[k]
            dx = xi - pos[j, 0]
            dy = yi - pos[j, 1]
            dz = zi - pos[j, 2]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < rc2:
                sr2 = 1.0 / r2
                sr6 = sr2 * sr2 * sr2
                fpair = 24.0 * (2.0 * sr6 * sr6 - sr6) * sr2
                fx += fpair * dx
                fy += fpair * dy
                fz += fpair * dz
                if half:
                    # a ghost slot is scratch (see neighbours.py): writing it is harmless
                    f[j, 0] -= fpair * dx
                    f[j, 1] -= fpair * dy
                    f[j, 2] -= fpair * dz
                if energy:
                    e = 0.5 * (4.0 * (sr6 * sr6 - sr6) - ecut)
                    ei += e
                    if half:
                        epot[j] += e
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
        if energy:
            epot[i] += ei


class LennardJones:
    def __init__(self, scene: Scene, dt: float = 0.005, rc: float = 2.5, m: float = 1.0):
        self.scene = scene
        self.dt = dt
        self.rc2 = rc * rc
        self.ecut = 4.0 * (rc**-12 - rc**-6)
        self.m = m
        self.vv = VelocityVerlet()
        self.step_no = 0

    def forces(self, energy: bool = True) -> None:
        atoms = self.scene.sets["atoms"]
        nl = self.scene.lists["nb"]
        b = nl.block("atoms", "atoms")
        lj_forces(atoms["pos"], atoms["f"], atoms["epot"], atoms.n_local, atoms.n_total,
                  b.start, b.index, self.rc2, self.ecut, b.half, energy)

    def step(self, energy: bool = False) -> None:
        """One velocity-Verlet step; ``energy`` also computes epot (for ``energies()``)."""
        atoms = self.scene.sets["atoms"]
        if not self.vv.primed:
            self.forces(energy)
            self.vv.primed = True
        n = atoms.n_local
        self.vv.half_kick(atoms["v"], atoms["f"], self.dt, n, 1.0 / self.m)
        self.vv.drift(atoms["pos"], atoms["v"], self.dt, n)
        if not self.scene.maybe_rebuild():
            self.scene.update_ghosts("atoms", ("pos",))
        self.forces(energy)
        self.vv.half_kick(atoms["v"], atoms["f"], self.dt, atoms.n_local, 1.0 / self.m)
        self.step_no += 1

    def energies(self) -> tuple[float, float]:
        """(kinetic, potential) per atom (potential as of the last step(energy=True))."""
        atoms = self.scene.sets["atoms"]
        n = atoms.n_local
        v = atoms.local("v")
        return 0.5 * self.m * float(np.sum(v * v)) / n, float(np.sum(atoms.local("epot"))) / n
