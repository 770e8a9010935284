"""Speed and memory of the three reference scenes on one core, next to plain numpy.

    python bench/scenes.py                 # all three scenes at the issue's sizes
    python bench/scenes.py --scene lj --steps 200
    python bench/scenes.py --quick         # small sizes, a smoke test (seconds)

For each scene: particle-steps per second of the ppme_runtime reference kernels
(``ppme_runtime/reference``, the baseline the code generator must match), of a
straightforward numpy implementation of the same scene run in the same process, their
ratio, and the peak memory (tracemalloc, which sees numpy's buffers) per owned particle
over setup plus a few steps including a neighbour-list rebuild. Timings are process CPU
time (the machine is shared; wall time would count other people's jobs).

Sizes (issue 5): Lennard-Jones 32,000 atoms (LAMMPS in.lj: fcc 20^3 cells, density 0.8442,
T0 = 3, cut-off 2.5, skin 0.3, dt 0.005); DEM avalanche 10,800 grains (the paper's block
with 12 layers) plus 3,075 immobile wall grains; Gray-Scott 512 x 512, rk4, dt = 1.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from ppme_runtime.reference import dem, gray_scott, lennard_jones as lj  # noqa: E402


def cpu() -> float:
    return time.process_time()


# ====================================================================== numpy versions
def numpy_half_pairs(pos, lo, length, periodic, r):
    """Unique pairs i < j closer than r (minimum image on periodic axes), by a padded cell
    matrix: the straightforward vectorised cell list."""
    n, dim = pos.shape
    nc = np.maximum(1, np.floor(length / r).astype(int))
    small = periodic & (nc < 3)
    nc[small] = 1  # fewer than 3 cells on a periodic axis: one cell, image test below
    cs = length / nc
    c = np.clip(np.floor((pos - lo) / cs).astype(int), 0, nc - 1)
    flat = np.ravel_multi_index(c.T, nc)
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=int(np.prod(nc)))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(n) - starts[flat[order]]
    cells = np.full((int(np.prod(nc)), max(int(counts.max()), 1)), -1)
    cells[flat[order], rank] = order
    all_cells = np.array(np.unravel_index(np.arange(cells.shape[0]), nc)).T
    offsets = [o for o in np.ndindex(*(3,) * dim)]
    ii, jj = [], []
    for o in offsets:
        off = np.array(o) - 1
        nb = all_cells + off
        valid = np.ones(len(nb), bool)
        for a in range(dim):
            if periodic[a]:
                nb[:, a] %= nc[a]
            else:
                valid &= (nb[:, a] >= 0) & (nb[:, a] < nc[a])
        src = np.flatnonzero(valid)
        dst = np.ravel_multi_index(nb[valid].T, nc)
        A = cells[src][:, :, None]
        B = cells[dst][:, None, :]
        A, B = np.broadcast_arrays(A, B)
        keep = (A >= 0) & (B >= 0) & (A < B)  # each unordered pair once over +o and -o
        ii.append(A[keep])
        jj.append(B[keep])
    i = np.concatenate(ii)
    j = np.concatenate(jj)
    d = pos[i] - pos[j]
    for a in range(dim):
        if periodic[a]:
            d[:, a] -= length[a] * np.round(d[:, a] / length[a])
    close = np.einsum("ij,ij->i", d, d) < r * r
    i, j = i[close], j[close]
    # unique (several offsets meet the same cell pair when a periodic axis has one cell)
    key = np.unique(i.astype(np.int64) * n + j)
    return key // n, key % n


def numpy_cross_pairs(pa, pb, lo, length, periodic, r):
    """All (i in a, j in b) closer than r, by the same cell matrix on the union."""
    both = np.vstack([pa, pb])
    i, j = numpy_half_pairs(both, lo, length, periodic, r)
    na = len(pa)
    m1 = (i < na) & (j >= na)
    m2 = (j < na) & (i >= na)
    return np.concatenate([i[m1], j[m2]]), np.concatenate([j[m1], i[m2]]) - na


class NumpyLJ:
    def __init__(self, cells=20, rc=2.5, skin=0.3, dt=0.005, seed=87287):
        from ppme_runtime import lattice

        rho = 0.8442
        a = (4 / rho) ** (1 / 3)
        self.L = np.full(3, cells * a)
        self.pos = lattice(np.zeros(3), self.L, "fcc", a)
        rng = np.random.default_rng(seed)
        v = rng.standard_normal(self.pos.shape)
        v -= v.mean(axis=0)
        v *= np.sqrt(3.0 / (np.sum(v * v) / (3 * (len(v) - 1))))
        self.v = v
        self.rc, self.skin, self.dt = rc, skin, dt
        self.ecut = 4 * (rc**-12 - rc**-6)
        self.build()
        self.f = self.forces()

    def build(self):
        self.pos %= self.L
        self.i, self.j = numpy_half_pairs(self.pos, np.zeros(3), self.L, np.ones(3, bool), self.rc + self.skin)
        self.ref = self.pos.copy()

    def forces(self):
        d = self.pos[self.i] - self.pos[self.j]
        d -= self.L * np.round(d / self.L)
        r2 = np.einsum("ij,ij->i", d, d)
        inside = r2 < self.rc**2
        sr6 = np.where(inside, 1 / r2**3, 0.0)
        fpair = np.where(inside, 24 * (2 * sr6 * sr6 - sr6) / r2, 0.0)
        self.epot = np.where(inside, 4 * (sr6 * sr6 - sr6) - self.ecut, 0.0).sum()
        n = len(self.pos)
        f = np.empty_like(self.pos)
        for k in range(3):
            fk = fpair * d[:, k]
            f[:, k] = np.bincount(self.i, fk, n) - np.bincount(self.j, fk, n)
        return f

    def step(self):
        self.v += 0.5 * self.dt * self.f
        self.pos += self.dt * self.v
        if np.max(np.sum((self.pos - self.ref) ** 2, axis=1)) > (0.5 * self.skin) ** 2:
            self.build()
        self.f = self.forces()
        self.v += 0.5 * self.dt * self.f


class NumpyDEM:
    """The same avalanche (grains + immobile wall grains), eqs. 1-12, contact history per
    pair remapped by ids at each list rebuild. Grains leaving the domain are not removed
    (the benchmark runs are too short for any to leave)."""

    def __init__(self, scene_ref):
        g, w = scene_ref["grains"], scene_ref["walls"]
        order = np.argsort(g.local("id"))
        self.pos = g.local("pos")[order].copy()
        self.walls = w.local("pos").copy()
        self.v = np.zeros_like(self.pos)
        self.w = np.zeros_like(self.pos)
        d = scene_ref.domain
        self.lo, self.L, self.per = d.lo, d.length, d.periodic
        self.p = dem.Params()
        self.g = self.p.gravity
        self.range = 2 * self.p.R + self.p.skin_factor * self.p.R
        self.ut_gg = np.zeros((0, 3))
        self.ut_gw = np.zeros((0, 3))
        self.gg = (np.zeros(0, int), np.zeros(0, int))
        self.gw = (np.zeros(0, int), np.zeros(0, int))
        self.build()

    @staticmethod
    def _remap(old_pairs, old_ut, new_pairs, n):
        ko = old_pairs[0] * n + old_pairs[1]
        kn = new_pairs[0] * n + new_pairs[1]
        ut = np.zeros((len(kn), 3))
        if len(ko):
            o = np.argsort(ko)
            at = np.minimum(np.searchsorted(ko[o], kn), len(ko) - 1)
            hit = ko[o][at] == kn
            ut[hit] = old_ut[o[at[hit]]]
        return ut

    def build(self):
        n = len(self.pos) + len(self.walls)
        gg = numpy_half_pairs(self.pos, self.lo, self.L, self.per, self.range)
        gw = numpy_cross_pairs(self.pos, self.walls, self.lo, self.L, self.per, self.range)
        self.ut_gg = self._remap(self.gg, self.ut_gg, gg, n)
        self.ut_gw = self._remap(self.gw, self.ut_gw, gw, n)
        self.gg, self.gw = gg, gw
        self.ref = self.pos.copy()

    def _contacts(self, pi, pj, vi, vj, wi, wj, ut):
        p = self.p
        rij = pi - pj
        for a in np.flatnonzero(self.per):
            rij[:, a] -= self.L[a] * np.round(rij[:, a] / self.L[a])
        r = np.sqrt(np.einsum("ij,ij->i", rij, rij))
        touch = r < 2 * p.R
        ut[~touch] = 0.0
        rij, r, vi, vj, wi, wj = rij[touch], r[touch], vi[touch], vj[touch], wi[touch], wj[touch]
        u = ut[touch]
        delta = 2 * p.R - r
        n = rij / r[:, None]
        vij = vi - vj
        vn = np.einsum("ij,ij->i", vij, n)[:, None] * n
        vt = vij - vn - p.R * np.cross(wi + wj, n)
        u = u + vt * p.dt
        u -= np.einsum("ij,ij->i", u, n)[:, None] * n
        hertz = np.sqrt(delta / (2 * p.R))[:, None]
        Fn = hertz * (p.kn * delta[:, None] * n - p.gn * p.meff * vn)
        Ft = hertz * (-p.kt * u - p.gt * p.meff * vt)
        fn = np.linalg.norm(Fn, axis=1)
        ft = np.linalg.norm(Ft, axis=1)
        slip = ft > p.mu * fn
        Ft[slip] *= (p.mu * fn[slip] / ft[slip])[:, None]
        u[slip] = -(Ft[slip] / hertz[slip] + p.gt * p.meff * vt[slip]) / p.kt
        ut[touch] = u
        return touch, Fn + Ft, -p.R * np.cross(n, Ft)

    def step(self):
        p = self.p
        if np.max(np.sum((self.pos - self.ref) ** 2, axis=1)) > (0.5 * p.skin_factor * p.R) ** 2:
            self.build()
        N = len(self.pos)
        F = np.tile(p.m * self.g, (N, 1))
        T = np.zeros((N, 3))
        i, j = self.gg
        touch, f, t = self._contacts(self.pos[i], self.pos[j], self.v[i], self.v[j], self.w[i], self.w[j], self.ut_gg)
        i, j = i[touch], j[touch]
        for k in range(3):
            F[:, k] += np.bincount(i, f[:, k], N) - np.bincount(j, f[:, k], N)
            T[:, k] += np.bincount(i, t[:, k], N) + np.bincount(j, t[:, k], N)
        i, j = self.gw
        z = np.zeros((len(i), 3))
        touch, f, t = self._contacts(self.pos[i], self.walls[j], self.v[i], z, self.w[i], z, self.ut_gw)
        i = i[touch]
        for k in range(3):
            F[:, k] += np.bincount(i, f[:, k], N)
            T[:, k] += np.bincount(i, t[:, k], N)
        self.v += p.dt / p.m * F
        self.pos += p.dt * self.v
        self.w += p.dt / p.I * T


class NumpyGS:
    def __init__(self, scene_ref):
        c = scene_ref["c"]
        self.n = c.grid_shape[0]
        self.h = c.grid_spacing[0]
        self.U = c.local("U").reshape(self.n, self.n).copy()
        self.V = c.local("V").reshape(self.n, self.n).copy()
        self.p = gray_scott.Params()

    def lap(self, a):
        return (np.roll(a, 1, 0) + np.roll(a, -1, 0) + np.roll(a, 1, 1) + np.roll(a, -1, 1) - 4 * a) / self.h**2

    def rhs(self, u, v):
        p = self.p
        uvv = p.rate * u * v * v
        return p.Du * self.lap(u) - uvv + p.F * (1 - u), p.Dv * self.lap(v) + uvv - (p.F + p.k) * v

    def step(self):
        dt, U, V = self.p.dt, self.U, self.V
        k1 = self.rhs(U, V)
        k2 = self.rhs(U + dt / 2 * k1[0], V + dt / 2 * k1[1])
        k3 = self.rhs(U + dt / 2 * k2[0], V + dt / 2 * k2[1])
        k4 = self.rhs(U + dt * k3[0], V + dt * k3[1])
        self.U = U + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.V = V + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])


# ====================================================================== harness
def rate(sim_step, n_particles, steps) -> float:
    t = cpu()
    for _ in range(steps):
        sim_step()
    return n_particles * steps / (cpu() - t)


def peak_bytes(build_and_run) -> int:
    gc.collect()
    tracemalloc.start()
    tracemalloc.reset_peak()
    keep = build_and_run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del keep
    return peak


def bench_lj(cells, steps, np_steps, warm):
    n = 4 * cells**3
    scene = lj.make_scene(cells=cells)
    sim = lj.LennardJones(scene)
    for _ in range(warm):  # melt first: the rebuild rate of the liquid is what lasts
        sim.step()
    r0 = scene.rebuilds
    ours = rate(sim.step, n, steps)
    rebuild_every = steps / max(scene.rebuilds - r0, 1)
    ref = NumpyLJ(cells=cells)
    for _ in range(min(warm, 20)):
        ref.step()
    theirs = rate(ref.step, n, np_steps)

    def mem():
        s = lj.make_scene(cells=cells)
        m = lj.LennardJones(s)
        for _ in range(25):
            m.step()
        return s
    peak = peak_bytes(mem)
    return dict(scene=f"Lennard-Jones fcc {n:,} atoms", n=n, ours=ours, numpy=theirs, peak=peak,
                note=f"one list rebuild per {rebuild_every:.1f} steps")


def bench_dem(layers, scale, steps, np_steps):
    p = dem.Params()
    scene = dem.avalanche_scene(p, layers=layers, scale=scale)
    n = scene["grains"].n_local
    sim = dem.Silbert(scene, p)
    for _ in range(50):
        sim.step()
    ours = rate(sim.step, n, steps)
    contacts = scene.contacts["ut"].n_touching()
    ref = NumpyDEM(dem.avalanche_scene(p, layers=layers, scale=scale))
    for _ in range(5):
        ref.step()
    theirs = rate(ref.step, n, np_steps)

    def mem():
        s = dem.avalanche_scene(p, layers=layers, scale=scale)
        m = dem.Silbert(s, p)
        for _ in range(50):
            m.step()
        return s
    peak = peak_bytes(mem)
    return dict(scene=f"DEM avalanche {n:,} grains + {scene['walls'].n_local:,} wall grains",
                n=n, ours=ours, numpy=theirs, peak=peak,
                note=f"{contacts:,} touching contacts, removed so far {scene['grains'].removed}")


def bench_gs(n_grid, steps, np_steps):
    # Pearson's spacing (256 points on 2.5): a finer grid on the same box would need a
    # smaller dt (the rk4 diffusion limit falls with h²)
    length = 2.5 * n_grid / 256

    def make():
        return gray_scott.make_scene(n=n_grid, length=length)
    scene = make()
    n = n_grid * n_grid
    sim = gray_scott.GrayScott(scene)
    sim.step()
    ours = max(rate(sim.step, n, max(steps // 3, 1)) for _ in range(3))  # best of 3 windows
    ref = NumpyGS(make())
    ref.step()
    theirs = max(rate(ref.step, n, np_steps) for _ in range(3))  # best of 3, like ppme's

    def mem():
        s = make()
        m = gray_scott.GrayScott(s)
        for _ in range(3):
            m.step()
        return s
    peak = peak_bytes(mem)
    assert np.all(np.isfinite(scene["c"].local("U")))
    return dict(scene=f"Gray-Scott {n_grid}x{n_grid} rk4 on [0, {length:g}]²", n=n, ours=ours,
                numpy=theirs, peak=peak, note="fused stencil + reaction kernel")


# ====================================================================== LAMMPS
LAMMPS_LJ = """units lj
atom_style atomic
lattice fcc 0.8442
region box block 0 {cells} 0 {cells} 0 {cells}
create_box 1 box
create_atoms 1 box
mass 1 1.0
velocity all create 3.0 87287 loop geom
pair_style lj/cut 2.5
pair_modify shift yes
pair_coeff 1 1 1.0 1.0 2.5
neighbor 0.3 bin
neigh_modify delay 0 every {every} check {check}
fix 1 all nve
thermo 100
run {warm}
run {steps}
"""

# The Silbert law in LAMMPS units: gran/hertz/history's Hertz factor is sqrt(δ R/2) for equal
# radii, the paper's sqrt(δ/2R): every coefficient divided by R (DESIGN.md). Walls are
# immobile grains (type 2, no integrator, no wall-wall pairs), newton off, ghost velocities.
LAMMPS_DEM = """units si
atom_style sphere
atom_modify map array
boundary f p f
newton off
comm_modify vel yes
read_data {data}
group grains type 1
group walls type 2
pair_style gran/hertz/history {kn} {kt} {gn} {gt} {mu} 1
pair_coeff * *
neighbor {skin} bin
neigh_modify delay 0 every 1 check yes exclude type 2 2
fix 1 grains nve/sphere
fix 2 grains gravity {g} vector {gx} 0 {gz}
timestep {dt}
thermo_modify lost ignore
thermo 500
run 50
run {steps}
"""


def lammps_rate(text: str, count: int | None = None) -> float | None:
    """atom-steps/s from the last 'Loop time of T on P procs for N steps with A atoms'."""
    import re

    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps with (\d+) atoms", text)
    if not loops:
        return None
    t, n, atoms = loops[-1]
    # Loop time is wall time; scale by LAMMPS's own "% CPU use" to compare CPU with CPU
    use = re.findall(r"([0-9.]+)% CPU use", text)
    frac = float(use[-1]) / 100 if use else 1.0
    return (count if count is not None else int(atoms)) * int(n) / (float(t) * frac)


def run_lammps(inp: str, workdir: str) -> str | None:
    import shutil
    import subprocess

    exe = shutil.which("lmp") or shutil.which("lmp_serial")
    if exe is None:
        return None
    path = os.path.join(workdir, "in.bench")
    with open(path, "w") as f:
        f.write(inp)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([exe, "-in", path, "-log", "none"], cwd=workdir, env=env,
                         capture_output=True, text=True, timeout=1800)
    return out.stdout + out.stderr


def bench_lammps(cells: int, steps: int, layers: int, dem_steps: int) -> list[str]:
    import tempfile

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for every, check, label in ((20, "no", "in.lj as distributed (every 20, check no)"),
                                    (1, "yes", "the runtime's criterion (every 1, check yes)")):
            out = run_lammps(LAMMPS_LJ.format(cells=cells, every=every, check=check, warm=100,
                                              steps=steps), tmp)
            if out is None:
                return ["LAMMPS: no lmp executable (apt-get install lammps)"]
            r = lammps_rate(out)
            lines.append(f"LAMMPS lj/cut {4 * cells**3:,} atoms, {label}: "
                         f"{r:.3e} atom-steps/s" if r else f"LAMMPS LJ failed:\n{out[-2000:]}")
        p = dem.Params()
        scene = dem.avalanche_scene(p, layers=layers)
        g, w = scene["grains"], scene["walls"]
        data = os.path.join(tmp, "dem.data")
        d = scene.domain
        rows = [(1, q) for q in g.local("pos")] + [(2, q) for q in w.local("pos")]
        with open(data, "w") as f:
            f.write(f"DEM avalanche\n\n{len(rows)} atoms\n2 atom types\n\n"
                    f"-0.2 {d.hi[0] + 0.2} xlo xhi\n0 {d.hi[1]} ylo yhi\n-0.2 {d.hi[2] + 0.2} zlo zhi\n\n"
                    "Atoms # sphere\n\n")
            dens = p.m / (4 / 3 * math.pi * p.R**3)
            for k, (typ, q) in enumerate(rows, 1):
                f.write(f"{k} {typ} {2 * p.R!r} {float(dens)!r} {float(q[0])!r} {float(q[1])!r} "
                        f"{float(q[2])!r}\n")
        gvec = p.gravity / p.g
        out = run_lammps(LAMMPS_DEM.format(data=data, kn=p.kn / p.R, kt=p.kt / p.R, gn=p.gn / p.R,
                                           gt=p.gt / p.R, mu=p.mu, skin=p.skin_factor * p.R,
                                           g=p.g, gx=gvec[0], gz=gvec[2], dt=p.dt,
                                           steps=dem_steps), tmp)
        r = lammps_rate(out or "", count=g.n_local)
        lines.append(f"LAMMPS gran/hertz/history {g.n_local:,} grains + {w.n_local:,} walls: "
                     f"{r:.3e} grain-steps/s" if r else f"LAMMPS DEM failed:\n{(out or '')[-2000:]}")
    return lines


def bench_generated(scene: str, steps: int, quick: bool) -> dict:
    """What users run: the example program through ppme's code generator (`ppme run`)."""
    from ppme_analysis.cli.build import check_and_generate, load_module

    root = os.path.join(os.path.dirname(__file__), "..", "examples")
    src = open(os.path.join(root, {"lj": "lennard_jones", "dem": "dem_avalanche",
                                   "gs": "gray_scott"}[scene] + ".ppme"), encoding="utf-8").read()
    if scene == "gs":  # 512 x 512 on [0, 5]^2 (same h as Pearson's 256 on 2.5: dt = 1 stays stable)
        n = 64 if quick else 512
        src = src.replace("grid(256, 256)", f"grid({n}, {n})").replace("[0, 2.5] x [0, 2.5]", "[0, 5] x [0, 5]")
        src = src.replace("1.25 [m]", "2.5 [m]")
    if scene == "lj" and quick:
        src = src.replace("[0, 20 a] x [0, 20 a] x [0, 20 a]", "[0, 5 a] x [0, 5 a] x [0, 5 a]")
    if scene == "dem" and not quick:
        # 12 layers: 10,800 grains (the issue's >= 10,000), the block the LAMMPS run uses
        grains = "box([0.12, 4.32] x [0.06, 2.94] x [0.12, 1.32] [m], 2 R)"
        assert grains in src, "the avalanche's grain block changed: update the benchmark"
        src = src.replace(grains, grains.replace("1.32", "1.44"))
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, f"{scene}.ppme")
        with open(path, "w", encoding="utf-8") as f:
            f.write(src)
        _, module_src = check_and_generate(path)
    sim = load_module(module_src, f"bench_{scene}").Simulation()
    sim.run(3)  # compile every kernel
    n = sum(ps.n_local for ps in sim.scene.sets.values() if not ps.immobile)
    # particle scenes: the best of 3 consecutive windows (the machine is shared; a window
    # of LJ holds ~40 list rebuilds, so each one pays its share of them)
    rates = []
    r0 = sim.scene.rebuilds
    # gs: the numpy version from the same state, timed over the same steps as the first
    # window: once V's front spreads (step ~70 at 512²) values below 1e-154 make V² and
    # U V² subnormal, and both versions slow down (numpy ~1.4x, the sweep ~2x), so a
    # ratio between different steps would compare different arithmetic
    same = NumpyGS(sim.scene) if scene == "gs" else None
    for w in range({"lj": 3, "dem": 3, "gs": 5}.get(scene, 1)):  # gs: a step is ~3 ms
        t0 = cpu()
        for _ in range(steps):
            sim.step_once()
        rates.append(n * steps / (cpu() - t0))
        if same is not None and w == 0:
            t0 = cpu()
            for _ in range(steps):
                same.step()
            same_steps = dict(numpy_rate=n * steps / (cpu() - t0), ours_rate=rates[0],
                              max_dU=float(np.abs(sim.scene["c"].local("U") - same.U.reshape(-1)).max()))
            # the opt-in flush_subnormals (FTZ|DAZ inside the sweep only, not IEEE): a second
            # run over the same steps from the same state, printed next to the IEEE figure
            ftz = load_module(module_src, f"bench_{scene}_ftz").Simulation()
            ftz.flush_subnormals = True
            ftz.run(3)
            t0 = cpu()
            for _ in range(steps):
                ftz.step_once()
            same_steps["ftz_rate"] = n * steps / (cpu() - t0)
            same_steps["ftz_dUV"] = max(float(np.abs(ftz.scene["c"].local(q) - sim.scene["c"].local(q)).max())
                                        for q in ("U", "V"))
    every = len(rates) * steps / max(sim.scene.rebuilds - r0, 1)
    return {"scene": scene, "n": n, "rate": max(rates), "steps": steps,
            "half": any(nl.half for nl in sim.scene.lists.values()), "rebuild_every": every,
            "same_steps": same_steps if same is not None else None}


def validate() -> None:
    """The numpy versions are the same scenes: compare them with the runtime (small sizes)."""
    s = lj.make_scene(cells=5)
    m = lj.LennardJones(s)
    r = NumpyLJ(cells=5)
    for _ in range(30):
        m.step()
        r.step()
    m.step(energy=True)
    r.step()
    e_ref = r.epot / len(r.pos)
    a = s["atoms"]
    o = np.argsort(a.local("id"))
    d = a.local("pos")[o] - r.pos
    d -= r.L * np.round(d / r.L)
    print(f"check LJ   (500 atoms, 31 steps): max |Δpos| = {np.abs(d).max():.1e}, "
          f"|Δ epot/atom| = {abs(m.energies()[1] - e_ref):.1e}")
    p = dem.Params()
    s = dem.avalanche_scene(p, layers=3, scale=0.3)
    m = dem.Silbert(s, p)
    r = NumpyDEM(dem.avalanche_scene(p, layers=3, scale=0.3))
    for _ in range(300):
        m.step()
        r.step()
    g = s["grains"]
    o = np.argsort(g.local("id"))
    print(f"check DEM  ({g.n_local} grains, 300 steps): max |Δv| = "
          f"{np.abs(g.local('v')[o] - r.v).max():.1e}, max |Δω| = {np.abs(g.local('ω')[o] - r.w).max():.1e}")
    s = gray_scott.make_scene(n=64)
    m = gray_scott.GrayScott(s)
    r = NumpyGS(gray_scott.make_scene(n=64))
    for _ in range(20):
        m.step()
        r.step()
    print(f"check GS   (64x64, 20 steps): max |ΔU| = {np.abs(s['c'].local('U') - r.U.reshape(-1)).max():.1e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=["lj", "dem", "gs", "all"], default="all")
    ap.add_argument("--steps", type=int, default=None, help="timed steps of the runtime version")
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--lammps", action="store_true", help="also run LAMMPS (lmp) on the same LJ and DEM setups")
    a = ap.parse_args(argv)
    validate()
    rows = []
    q = a.quick
    if a.scene in ("lj", "all"):
        rows.append(bench_lj(5 if q else 20, a.steps or (20 if q else 200), 3 if q else 10, 20 if q else 100))
    if a.scene in ("dem", "all"):
        rows.append(bench_dem(3 if q else 12, 0.3 if q else 1.0, a.steps or (50 if q else 1000), 5 if q else 30))
    if a.scene in ("gs", "all"):
        rows.append(bench_gs(64 if q else 512, a.steps or (10 if q else 200), 2 if q else 10))
    print(f"\n{'scene':58s} {'ppme_runtime':>14s} {'numpy':>12s} {'ratio':>7s} {'peak/particle':>14s}")
    print(f"{'':58s} {'particle-steps/s':>14s} {'':>12s} {'':>7s}")
    for r in rows:
        print(f"{r['scene']:58s} {r['ours']:14.3e} {r['numpy']:12.3e} {r['ours'] / r['numpy']:6.1f}x "
              f"{r['peak'] / r['n']:10.0f} B   ({r['note']})")
    print("\n(process CPU time on one core; peak = tracemalloc peak over setup + a few steps)")
    print("\ngenerated code (the example programs through `ppme run`'s code generator):")
    for name in ("lj", "dem", "gs"):
        if a.scene not in (name, "all"):
            continue
        g = bench_generated(name, a.steps or (20 if q else {"lj": 200, "dem": 1000, "gs": 200}[name]), q)
        ref = next((r for r in rows if r["scene"].lower().startswith(
            {"lj": "lennard", "dem": "dem", "gs": "gray"}[name])), None)
        vs = f", {g['rate'] / ref['ours']:.2f}x the reference kernels, " \
             f"{g['rate'] / ref['numpy']:.1f}x numpy" if ref else ""
        lists = f" (half lists, a rebuild per {g['rebuild_every']:.1f} steps)" if g["half"] else ""
        print(f"  {name:4s} {g['n']:>8,} particles  {g['rate']:.3e} particle-steps/s{vs}{lists}")
        if g["same_steps"]:
            m = g["same_steps"]
            print(f"       same steps (3..{3 + g['steps']}) as numpy, from the same state: "
                  f"{m['ours_rate'] / m['numpy_rate']:.1f}x numpy ({m['ours_rate']:.3e} vs "
                  f"{m['numpy_rate']:.3e}), max |ΔU| = {m['max_dU']:.1e}")
            print(f"       opt-in flush_subnormals (FTZ|DAZ, `ppme run --flush-subnormals`; not IEEE), "
                  f"same steps: {m['ftz_rate'] / m['numpy_rate']:.1f}x numpy ({m['ftz_rate']:.3e}), "
                  f"max |ΔU|, |ΔV| vs the IEEE run = {m['ftz_dUV']:.1e}")
    if a.lammps:
        for line in bench_lammps(5 if q else 20, 50 if q else 500, 3 if q else 12, 50 if q else 1000):
            print(line)
    return rows


if __name__ == "__main__":
    main()
