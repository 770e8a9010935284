"""Generated code against independent implementations of the same physics.

Each test writes a small scene in the language, generates and imports its module, runs
it, and compares with a reference written here from the equations (numpy finite
differences, an O(N²) force loop, a direct integration of the paper's equations 1-12).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppme_analysis import pipeline
from ppme_analysis.cli.build import load_module
from ppme_analysis.codegen.emit import generate
from ppme_runtime.checks import NonFiniteError


def build(src: str, name: str, allow: tuple[str, ...] = ()):
    """Check and generate; ``allow``: error codes to accept (as `# noqa` would)."""
    ctx = pipeline.check(src, f"{name}.ppme", stop_after="liveness")
    errors = [d for d in ctx.diagnostics if d.severity == "error" and d.code not in allow]
    assert not errors, [(d.code, d.span.line, d.message) for d in errors]
    return ctx, load_module(generate(ctx, f"{name}.ppme"), name)


# --------------------------------------------------------------------------- Gray-Scott

GS = """
module gs_small "Gray-Scott on a 32 x 32 grid"
param Du: [m^2/s] = {Du}
param Dv: [m^2/s] = {Dv}
param F: [1/s] = {F}
param k: [1/s] = {k}
param rate: [1/s] = {rate}
param dt: [s] = {dt}
domain box = [0, 2.5] x [0, 2.5] [m] periodic
particles c on grid({n}, {n}) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
init:
    foreach p in c:
        if abs(p.pos.x - 1.25 [m]) < 0.4 [m] and abs(p.pos.y - 1.25 [m]) < 0.4 [m]:
            p.U = 0.5 + 0.1 sin(7 p.pos.x / 1 [m]) cos(3 p.pos.y / 1 [m])
            p.V = 0.25 + {noise} (random() - 0.5)
timeloop step dt for {steps}:
    rk4 c:
        ∂U/∂t = Du ∇²U - rate U V² + F (1 - U)
        ∂V/∂t = Dv ∇²V + rate U V² - (F + k) V
    every 50 steps:
        output "means":
            mean_U = mean(p.U for p in c)
            max_V = max(p.V for p in c)
"""


def gray_scott_numpy(n, L, Du, Dv, F, k, rate, dt, steps):
    """Pearson's equations with a 5-point Laplacian and classic rk4, on (n, n) arrays."""
    h = L / n
    x = (np.arange(n) + 0.5) * h
    X, Y = np.meshgrid(x, x, indexing="ij")
    U = np.ones((n, n))
    V = np.zeros((n, n))
    sq = (np.abs(X - 1.25) < 0.4) & (np.abs(Y - 1.25) < 0.4)
    U[sq] = 0.5 + 0.1 * np.sin(7 * X[sq]) * np.cos(3 * Y[sq])
    V[sq] = 0.25

    def lap(A):
        return (np.roll(A, 1, 0) + np.roll(A, -1, 0) + np.roll(A, 1, 1) + np.roll(A, -1, 1) - 4 * A) / h**2

    def rhs(U, V):
        r = rate * U * V * V
        return Du * lap(U) - r + F * (1 - U), Dv * lap(V) + r - (F + k) * V

    for _ in range(steps):
        k1 = rhs(U, V)
        k2 = rhs(U + 0.5 * dt * k1[0], V + 0.5 * dt * k1[1])
        k3 = rhs(U + 0.5 * dt * k2[0], V + 0.5 * dt * k2[1])
        k4 = rhs(U + dt * k3[0], V + dt * k3[1])
        U = U + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        V = V + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return U, V


def test_gray_scott_matches_numpy_finite_differences():
    p = dict(Du=1e-3, Dv=5e-4, F=0.04, k=0.06, rate=1.0, dt=1.0, n=32, steps=100)
    _, mod = build(GS.format(noise=0, **p), "gs_small")
    sim = mod.Simulation()
    sim.run(p["steps"])
    c = sim.scene.sets["c"]
    U = c.local("U").reshape(32, 32)
    V = c.local("V").reshape(32, 32)
    Ur, Vr = gray_scott_numpy(32, 2.5, p["Du"], p["Dv"], p["F"], p["k"], p["rate"], p["dt"], p["steps"])
    assert np.abs(U - Ur).max() <= 1e-12
    assert np.abs(V - Vr).max() <= 1e-12
    assert np.abs(U - 1).max() > 0.05  # the pattern really evolved
    step, _, row = sim.rows["means"][-1]
    assert step == 100 and row["mean_U"] == pytest.approx(Ur.mean(), rel=1e-12)
    assert row["max_V"] == pytest.approx(Vr.max(), rel=1e-12)


def _diffusion_limit(ctx) -> float:
    limits = [x["limit"] for x in ctx.facts["stability"]["limits"] if x["check"] == "diffusion"]
    return min(limits)


@pytest.mark.parametrize("factor,diverges", [(0.9, False), (1.5, True)])
def test_stability_limit_holds_in_practice(factor, diverges):
    # pure diffusion with a random field (it holds the fastest mode, the checkerboard)
    base = dict(Du=1e-3, Dv=1e-3, F=0, k=0, rate=0, n=32, steps=2000)
    ctx, _ = build(GS.format(noise=0.1, dt=1.0, **base), "gs_probe")
    limit = _diffusion_limit(ctx)
    h = 2.5 / 32
    assert limit == pytest.approx(2.785 / 2 * h * h / (2 * 2 * 1e-3), rel=1e-12)
    ctx, mod = build(GS.format(noise=0.1, dt=repr(factor * limit), **base),
                     f"gs_{int(factor * 10)}", allow=("S001",))
    flagged = {d.code for d in ctx.diagnostics}
    assert ("S001" in flagged) == diverges
    sim = mod.Simulation()
    if diverges:
        with pytest.raises(NonFiniteError) as e:
            sim.run(2000)
        msg = str(e.value)
        assert "step" in msg and ("U" in msg or "V" in msg)
    else:
        sim.run(2000)
        V = sim.scene.sets["c"].local("V")
        assert np.isfinite(V).all() and np.abs(V).max() < 1.0


ADV_SRC = """
module adv "advection-diffusion on a periodic grid"
param D: [m^2/s] = 2e-3
param ax: [m/s] = 0.05
param ay: [m/s] = -0.03
param kz: [1/s] = 0.2
param dt: [s] = 0.05
domain box = [0, 1] x [0, 0.75] [m] periodic
particles c on grid(12, 9) in box:
    U: scalar [1] = 0
    W: scalar [1/s] = 0
    Z: scalar [1] = 0
init:
    foreach p in c:
        p.U = sin(6.283185307179586 p.pos.x / 1 [m]) cos(8.377580409572781 p.pos.y / 1 [m])
        p.W = (0.1 + 0.05 p.pos.y / 1 [m]) 1 [1/s]
timeloop step dt for 30:
    rk4 c:
        ∂U/∂t = D ∇²U - ax ∂U/∂x - ay ∂U/∂y + W (1 - U) + 0.01 [1/s] sin(pos.x / 1 [m])
    euler c:
        ∂Z/∂t = -kz Z + (∇U).x 1 [m/s] + D ∇²U
    every 10 steps:
        output "m":
            mz = mean(p.Z for p in c)
"""


def test_grid_rk4_and_euler_with_gradients_match_numpy():
    """The one-pass grid sweeps (rk4, then euler reading the new U) with ∂/∂x, ∂/∂y, ∇, ∇²,
    a property that is read but not integrated (W) and pos, on a non-square periodic grid,
    against central differences with np.roll."""
    _, mod = build(ADV_SRC, "adv_small")
    sim = mod.Simulation()
    assert "k_rk4_sweep_c" in mod.__dict__ and "k_euler_sweep_c" in mod.__dict__
    sim.run(30)
    c = sim.scene.sets["c"]
    nx, ny, D, ax, ay, kz, dt = 12, 9, 2e-3, 0.05, -0.03, 0.2, 0.05
    hx, hy = 1 / nx, 0.75 / ny
    X, Y = np.meshgrid((np.arange(nx) + 0.5) * hx, (np.arange(ny) + 0.5) * hy, indexing="ij")
    U = np.sin(6.283185307179586 * X) * np.cos(8.377580409572781 * Y)
    W = 0.1 + 0.05 * Y
    Z = np.zeros_like(U)

    def dx(A):
        return (np.roll(A, -1, 0) - np.roll(A, 1, 0)) / (2 * hx)

    def dy(A):
        return (np.roll(A, -1, 1) - np.roll(A, 1, 1)) / (2 * hy)

    def lap(A):
        return ((np.roll(A, 1, 0) - 2 * A + np.roll(A, -1, 0)) / hx**2
                + (np.roll(A, 1, 1) - 2 * A + np.roll(A, -1, 1)) / hy**2)

    def f(A):
        return D * lap(A) - ax * dx(A) - ay * dy(A) + W * (1 - A) + 0.01 * np.sin(X)

    for _ in range(30):
        k1 = f(U)
        k2 = f(U + dt / 2 * k1)
        k3 = f(U + dt / 2 * k2)
        k4 = f(U + dt * k3)
        U = U + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Z = Z + dt * (-kz * Z + dx(U) + D * lap(U))
    assert np.abs(c.local("U").reshape(nx, ny) - U).max() <= 1e-12
    assert np.abs(c.local("Z").reshape(nx, ny) - Z).max() <= 1e-12
    assert np.abs(Z).max() > 0.1  # the gradient really drove Z
    step, _, row = sim.rows["m"][-1]
    assert step == 30 and row["mz"] == pytest.approx(Z.mean(), abs=1e-13)


# --------------------------------------------------------------------------- Lennard-Jones

LJ = """
module lj_small "Lennard-Jones, {cells}^3 fcc cells"
param ρ: [1] = 0.8442
param a: [1] = (4 / ρ)^(1/3)
param ε: [1] = 1
param σ: [1] = 1
param m: [1] = 1
param T0: [1] = 3.0
param rc: [1] = 2.5 σ
param dt: [1] = 0.005
param ecut: [1] = 4 ε ((σ / rc)^12 - (σ / rc)^6)
domain box = [0, {cells} a] x [0, {cells} a] x [0, {cells} a] periodic
particles atoms on lattice(fcc, a) in box:
    v: vector [1] = 0
    f: vector [1] = 0
    epot: scalar [1] = 0
neighbours nb of atoms cutoff rc skin 0.3 σ
init:
    foreach p in atoms:
        p.v = vec(gauss(), gauss(), gauss())
    let vcm = mean(p.v for p in atoms)
    foreach p in atoms:
        p.v -= vcm
    let t = sum(m p.v · p.v for p in atoms) / (3 (count(p in atoms) - 1))
    foreach p in atoms:
        p.v *= sqrt(T0 / t)
timeloop step dt for 1200:
    verlet atoms:
        foreach p in atoms:
            p.f = 0
            p.epot = 0
            foreach q in neighbours(p, nb):
                let rij = p.pos - q.pos
                let r2 = rij · rij
                if r2 < rc²:
                    let sr6 = (σ² / r2)³
                    p.f += 24 ε (2 sr6² - sr6) / r2 rij
                    p.epot += 0.5 (4 ε (sr6² - sr6) - ecut)
        ∂pos/∂t = v
        ∂v/∂t = f / m
    every 10 steps:
        output "thermo":
            total = sum(0.5 m p.v · p.v + p.epot for p in atoms) / count(p in atoms)
            vx = mean(p.v.x for p in atoms)
"""


def lj_brute_force(pos, L, rc, ecut):
    d = pos[:, None, :] - pos[None, :, :]
    d -= L * np.round(d / L)  # minimum image
    r2 = (d * d).sum(-1)
    np.fill_diagonal(r2, np.inf)
    inside = r2 < rc * rc
    sr6 = np.where(inside, (1 / r2) ** 3, 0.0)
    fmag = np.where(inside, 24 * (2 * sr6**2 - sr6) / r2, 0.0)
    f = (fmag[:, :, None] * d).sum(1)
    epot = 0.5 * np.where(inside, 4 * (sr6**2 - sr6) - ecut, 0.0).sum(1)
    return f, epot


def test_lennard_jones_forces_match_brute_force_and_energy_is_conserved():
    _, mod = build(LJ.format(cells=5), "lj_small")
    sim = mod.Simulation(seed=1)
    sim.run(0)  # primes the forces of velocity Verlet
    atoms = sim.scene.sets["atoms"]
    n = atoms.n_local
    assert n == 4 * 5**3
    a = (4 / 0.8442) ** (1 / 3)
    ecut = 4 * (2.5**-12 - 2.5**-6)
    v = atoms.local("v")
    assert np.abs(v.mean(0)).max() < 1e-12  # zero momentum
    assert (v * v).sum() / (3 * (n - 1)) == pytest.approx(3.0, rel=1e-12)
    f_ref, e_ref = lj_brute_force(atoms.local("pos").copy(), 5 * a, 2.5, ecut)
    assert np.abs(atoms.local("f") - f_ref).max() <= 1e-12 * max(1.0, np.abs(f_ref).max())
    assert np.abs(atoms.local("epot") - e_ref).max() <= 1e-12
    # NVE with the potential shifted to zero at the cut-off: after the melting transient
    sim.run(1200)
    rows = sim.rows["thermo"]
    t = np.array([r[0] for r in rows if r[0] >= 200], float)
    e = np.array([r[2]["total"] for r in rows if r[0] >= 200])
    # drift: the trend of the total energy over the 1,000 steps (a least-squares line);
    # what remains around it is the fluctuation of a 500-atom system (pairs crossing rc)
    slope = np.polyfit(t, e, 1)[0]
    drift = abs(slope) * (t[-1] - t[0]) / abs(e.mean())
    assert drift <= 1e-4, drift
    assert np.abs(e - e.mean()).max() / abs(e.mean()) < 2e-3
    # after many rebuilds (sorting, periodic wrapping) the forces still match
    f_ref, _ = lj_brute_force(atoms.local("pos").copy(), 5 * a, 2.5, ecut)
    sim_f = atoms.local("f")
    assert sim.scene.rebuilds > 3
    # the forces were computed at the current positions by the last step
    assert np.abs(sim_f - f_ref).max() <= 1e-10 * max(1.0, np.abs(f_ref).max())


# --------------------------------------------------------------------------- DEM

DEM = """
module two_grains "two grains of the Silbert model"
param kn: [N/m] = 7.849
param kt: [N/m] = 2.243
param γn: [1/s] = 3.401
param γt: [1/s] = γn / 2
param μ: [1] = {mu}
param R: [m] = 0.06
param m: [kg] = 0.001
param I: [kg m^2] = 2/5 m R²
param meff: [kg] = m m / (m + m)
param g: vector [m/s^2] = vec(0, 0, {g})
param v0: [m/s] = {v0}
param vt0: [m/s] = {vt0}
param dt: [s] = 1e-5
domain box = [0, 2] x [0, 2] x [0, 2] [m] open
particles grains on box([{x1}, {x2}] x [1, 1] x [{z1}, {z2}] [m], {spacing}) in box:
    v: vector [m/s] = 0
    ω: vector [1/s] = 0
    F: vector [N] = 0
    T: vector [N m] = 0
particles walls on box([1, 1] x [1, 1] x [{zw}, {zw}] [m], 1 [m]) in box immobile:
    v: vector [m/s] = 0
    ω: vector [1/s] = 0
neighbours nb of grains, walls cutoff 2 R skin 0.02 [m]
contact ut: vector [m] = 0 on nb
init:
    foreach p in grains:
        if p.pos.x < 1 [m]:
            p.v = vec(v0, 0, vt0)
        else:
            p.v = vec(-v0, 0, -vt0)
timeloop step dt for 12000:
    foreach p in grains:
        p.F = m g
        p.T = 0
        foreach q in neighbours(p, nb):
            let rij = p.pos - q.pos
            let r = norm(rij)
            let δ = 2 R - r
            if δ > 0:
                let n = rij / r
                let vij = p.v - q.v
                let vn = (vij · n) n
                let vt = vij - vn - R (p.ω + q.ω) × n
                ut += vt dt
                ut -= (ut · n) n
                let hertz = sqrt(δ / (2 R))
                let Fn = hertz (kn δ n - γn meff vn)
                let Ft = hertz (-kt ut - γt meff vt)
                let fn = norm(Fn)
                let ft = norm(Ft)
                if ft > μ fn:
                    Ft = Ft μ fn / ft
                    ut = -(Ft / hertz + γt meff vt) / kt
                p.F += Fn + Ft
                p.T -= R n × Ft
    leapfrog grains:
        ∂v/∂t = F / m
        ∂pos/∂t = v
        ∂ω/∂t = T / I
"""

KN, GN, R, M = 7.849, 3.401, 0.06, 0.001


def head_on_reference(v0, dt, steps, gap):
    """Two grains on a line, equations (1), (2), (5), (9), (11) written out in 1-D."""
    x = np.array([1.0 - R - gap / 2, 1.0 + R + gap / 2])
    v = np.array([v0, -v0])
    meff = M * M / (M + M)
    in_contact, duration, max_overlap, started = 0, 0, 0.0, False
    for _ in range(steps):
        rij = x[0] - x[1]
        r = abs(rij)
        delta = 2 * R - r
        f = 0.0
        if delta > 0:
            n = rij / r
            vn = (v[0] - v[1]) * n * n
            f = math.sqrt(delta / (2 * R)) * (KN * delta * n - GN * meff * vn)
            duration += 1
            started = True
            max_overlap = max(max_overlap, delta)
        elif started and not in_contact:
            pass
        v = v + dt / M * np.array([f, -f])
        x = x + dt * v
    return v, duration * dt, max_overlap


def dem_src(**kw):
    base = dict(mu=1, g=0, v0=0.5, vt0=0, x1=0.93, x2=1.07, z1=1, z2=1, spacing="0.14 [m]",
                zw=0.2)
    base.update(kw)
    return DEM.format(**base)


def _track(sim, steps):
    g = sim.scene.sets["grains"]
    hist = []
    for _ in range(steps):
        sim.run(1)
        order = np.argsort(g.local_ids() if hasattr(g, "local_ids") else g.arrays["id"][: g.n_local])
        hist.append((g.local("pos")[order].copy(), g.local("v")[order].copy(),
                     g.local("ω")[order].copy(), g.local("F")[order].copy()))
    return hist


def test_dem_head_on_collision_matches_direct_integration():
    _, mod = build(dem_src(), "dem_head_on")
    sim = mod.Simulation()
    hist = _track(sim, 12000)
    v_ref, t_ref, dmax_ref = head_on_reference(0.5, 1e-5, 12000, 0.02)
    pos = np.array([h[0] for h in hist])
    sep = np.linalg.norm(pos[:, 0] - pos[:, 1], axis=1)
    overlap = np.clip(2 * R - sep, 0, None)
    duration = (overlap > 0).sum() * 1e-5
    v_final = hist[-1][1][:, 0]
    assert duration == pytest.approx(t_ref, abs=1.5e-5)
    assert overlap.max() == pytest.approx(dmax_ref, rel=1e-9)
    assert v_final == pytest.approx(v_ref, rel=1e-9)
    assert overlap[-1] == 0 and 0.03 < duration < 0.07  # the contact is over (DESIGN.md)
    e = abs(v_final[1] - v_final[0]) / (2 * 0.5)
    assert 0.5 < e < 1.0  # soft, nearly elastic contacts


def test_dem_oblique_impact_spins_and_keeps_coulomb_bound():
    mu = 0.3
    _, mod = build(dem_src(mu=mu, vt0=0.3, z1=0.99, z2=1.01, spacing="0.14 [m]"), "dem_oblique")
    # the grains meet head-on along x while sliding past each other along z
    sim = mod.Simulation()
    g = sim.scene.sets["grains"]
    assert g.n_local == 2
    hist = _track(sim, 12000)
    spun = max(np.abs(h[2]).max() for h in hist)
    assert spun > 1.0  # friction turned the sliding into spin
    # the force of step k was computed at the positions after step k - 1
    for (p, _, _, _), (_, _, _, F) in zip(hist, hist[1:]):
        n = p[0] - p[1]
        dist = np.linalg.norm(n)
        if dist >= 2 * R:
            continue
        n /= dist
        fn = abs(F[0] @ n)
        ft = np.linalg.norm(F[0] - (F[0] @ n) * n)
        assert ft <= mu * fn * (1 + 1e-9) + 1e-15


def test_grain_settling_on_a_wall_never_gains_energy():
    src = dem_src(g=-9.81, x1=1, x2=1, z1=0.4, z2=0.4, v0=0, zw=0.2)
    _, mod = build(src, "dem_settle")
    sim = mod.Simulation()
    g = sim.scene.sets["grains"]
    assert g.n_local == 1 and sim.scene.sets["walls"].n_local == 1
    energies = []
    for _ in range(40):
        sim.run(500)
        z = g.local("pos")[0, 2]
        v = g.local("v")[0]
        delta = max(0.0, 2 * R - (z - 0.2))
        elastic = 0.4 * KN * delta**2.5 / math.sqrt(2 * R)
        energies.append(0.5 * M * v @ v + M * 9.81 * z + elastic)
    e0 = M * 9.81 * 0.4
    # leapfrog's velocities lag half a step: allow that much (dt g v m ~ 1e-4 of e0)
    assert max(energies) <= e0 * (1 + 1e-4)
    assert all(b <= a + 1e-4 * e0 for a, b in zip(energies, energies[1:]))
    assert energies[-1] < e0  # damping took energy out


def test_unused_property_is_not_allocated_and_ghosts_only_what_is_read():
    ctx, mod = build(dem_src(), "dem_liveness")
    sim = mod.Simulation()
    grains = sim.scene.sets["grains"]
    walls = sim.scene.sets["walls"]
    assert set(grains.props) == {"v", "ω", "F", "T"}
    assert grains.ghosted == {"v", "ω"}  # read across neighbours (pos is always ghosted)
    assert walls.ghosted == {"v", "ω"}
    src = dem_src().replace('    T: vector [N m] = 0\n', '    T: vector [N m] = 0\n    unused: scalar [1] = 0\n')
    ctx, mod = build(src, "dem_unused")
    assert "unused" not in mod.Simulation().scene.sets["grains"].props


# --------------------------------------------------------------------------- Newton's third law

def test_symmetric_pair_loops_use_half_lists_and_asymmetric_ones_do_not():
    from ppme_analysis.codegen.emit import ModuleGen

    def half(src):
        ctx = pipeline.check(src, "x.ppme", stop_after="liveness")
        return ModuleGen(ctx).half_lists

    assert half(LJ.format(cells=5)) == {"nb": True}  # f antisymmetric, epot symmetric
    assert half(dem_src()) == {"nb": True}  # F, u_t antisymmetric; T symmetric
    # the neighbour's velocity alone has no parity: q.v(p, q) is not ±q.v(q, p)
    odd = LJ.format(cells=5).replace("p.f += 24 ε (2 sr6² - sr6) / r2 rij", "p.f += q.v")
    assert half(odd) == {"nb": False}
    # an accumulated value that is read in the same loop must see every pair in order
    reads = LJ.format(cells=5).replace("p.epot += 0.5 (4 ε (sr6² - sr6) - ecut)",
                                       "p.epot += 0.5 (4 ε (sr6² - sr6) - ecut) + 0 p.epot")
    assert half(reads) == {"nb": False}


def test_full_and_half_lists_give_the_same_forces():
    src = LJ.format(cells=5)
    # the same forces written with the neighbour's velocity times zero: no parity, full list
    full_src = src.replace("p.f += 24 ε (2 sr6² - sr6) / r2 rij",
                           "p.f += 24 ε (2 sr6² - sr6) / r2 rij + 0 q.v")
    _, half_mod = build(src, "lj_half")
    _, full_mod = build(full_src, "lj_full")
    a, b = half_mod.Simulation(seed=3), full_mod.Simulation(seed=3)
    assert a.scene.lists["nb"].half and not b.scene.lists["nb"].half
    a.run(30)
    b.run(30)
    ia = np.argsort(a.scene.sets["atoms"].arrays["id"][: a.scene.sets["atoms"].n_local])
    ib = np.argsort(b.scene.sets["atoms"].arrays["id"][: b.scene.sets["atoms"].n_local])
    fa = a.scene.sets["atoms"].local("f")[ia]
    fb = b.scene.sets["atoms"].local("f")[ib]
    assert np.abs(fa - fb).max() <= 1e-9 * np.abs(fb).max()
