"""The hand-written reference scenes against independent references."""

import math

import numpy as np
import pytest

from ppme_runtime import Domain
from ppme_runtime.reference import dem, gray_scott, lennard_jones as lj


# ------------------------------------------------------------------ Lennard-Jones
def brute_force_lj(pos, domain, rc):
    d = domain.minimum_image(pos[:, None, :] - pos[None, :, :])
    r2 = np.einsum("ijk,ijk->ij", d, d)
    np.fill_diagonal(r2, np.inf)
    inside = r2 < rc * rc
    sr6 = np.where(inside, (1.0 / r2) ** 3, 0.0)
    fpair = np.where(inside, 24 * (2 * sr6 * sr6 - sr6) / r2, 0.0)
    ecut = 4 * (rc**-12 - rc**-6)
    e = np.where(inside, 0.5 * (4 * (sr6 * sr6 - sr6) - ecut), 0.0)
    return np.einsum("ij,ijk->ik", fpair, d), e.sum(axis=1)


@pytest.mark.parametrize("half", [True, False])
def test_lj_forces_match_brute_force(half):
    scene = lj.make_scene(cells=4, half=half)
    sim = lj.LennardJones(scene)
    atoms = scene["atoms"]
    rng = np.random.default_rng(11)
    atoms.local("pos")[:] += rng.uniform(-0.15, 0.15, (atoms.n_local, 3))
    scene.rebuild()
    for step in range(40):  # across several rebuilds; positions drift out of the box
        sim.forces()
        f_ref, e_ref = brute_force_lj(atoms.local("pos"), scene.domain, 2.5)
        scale = np.abs(f_ref).max()
        np.testing.assert_allclose(atoms.local("f"), f_ref, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(atoms.local("epot"), e_ref, rtol=0, atol=1e-12 * np.abs(e_ref).max())
        f_with_energy = atoms.local("f").copy()
        sim.forces(energy=False)  # the fast path gives the same forces
        np.testing.assert_array_equal(atoms.local("f"), f_with_energy)
        sim.step()
    assert scene.rebuilds > 2


def test_lj_energy_drift_nve():
    """Shifted potential, dt 0.005, fcc at density 0.8442, T0 = 3: after a 200-step melting
    transient the total energy drifts by <= 1e-4 (relative) over 1,000 steps."""
    scene = lj.make_scene(cells=8)
    sim = lj.LennardJones(scene)
    for _ in range(200):
        sim.step()
    t, e = [], []
    for k in range(1000):
        sim.step(energy=(k % 10 == 0))
        if k % 10 == 0:
            t.append(k)
            e.append(sum(sim.energies()))
    e = np.array(e)
    slope = np.polyfit(t, e, 1)[0]
    assert abs(slope * 1000 / e.mean()) < 1e-4
    assert abs(e[-1] - e[0]) / abs(e.mean()) < 1e-3  # bounded fluctuation (2,048 atoms)


# ------------------------------------------------------------------ Gray-Scott
def numpy_gray_scott(U, V, n, h, p, steps):
    U = U.reshape(n, n).copy()
    V = V.reshape(n, n).copy()

    def lap(a):
        return (np.roll(a, 1, 0) + np.roll(a, -1, 0) + np.roll(a, 1, 1) + np.roll(a, -1, 1) - 4 * a) / (h * h)

    def rhs(u, v):
        return (p.Du * lap(u) - p.rate * u * v * v + p.F * (1 - u),
                p.Dv * lap(v) + p.rate * u * v * v - (p.F + p.k) * v)

    dt = p.dt
    for _ in range(steps):
        k1 = rhs(U, V)
        k2 = rhs(U + dt / 2 * k1[0], V + dt / 2 * k1[1])
        k3 = rhs(U + dt / 2 * k2[0], V + dt / 2 * k2[1])
        k4 = rhs(U + dt * k3[0], V + dt * k3[1])
        U = U + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        V = V + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return U.reshape(-1), V.reshape(-1)


@pytest.mark.parametrize("fused", [True, False])
def test_gray_scott_matches_numpy_fd(fused):
    n = 64
    scene = gray_scott.make_scene(n=n, seed=3)
    c = scene["c"]
    U0, V0 = c.local("U").copy(), c.local("V").copy()
    assert (V0 > 0).sum() > 10  # the perturbed square is there
    p = gray_scott.Params()
    sim = gray_scott.GrayScott(scene, p, fused=fused)
    for _ in range(100):
        sim.step()
    U, V = numpy_gray_scott(U0, V0, n, 2.5 / n, p, 100)
    np.testing.assert_allclose(c.local("U"), U, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.local("V"), V, rtol=0, atol=1e-12)
    assert np.abs(c.local("V") - V0).max() > 1e-3  # something happened


# ------------------------------------------------------------------ DEM
def direct_head_on(p, v0, h=1e-6):
    """Independent reference: the overlap ODE of two equal grains meeting head on, from eqs.
    1, 2, 5 with r'' = 2 F·n / m:  δ'' = -(2/m) sqrt(δ/2R) (kn δ + γn meff δ'), by RK4."""
    def acc(d, dd):
        return -(2.0 / p.m) * math.sqrt(max(d, 0.0) / (2 * p.R)) * (p.kn * d + p.gn * p.meff * dd)

    d, dd, t, dmax = 0.0, v0, 0.0, 0.0
    while True:
        k1 = (dd, acc(d, dd))
        k2 = (dd + h / 2 * k1[1], acc(d + h / 2 * k1[0], dd + h / 2 * k1[1]))
        k3 = (dd + h / 2 * k2[1], acc(d + h / 2 * k2[0], dd + h / 2 * k2[1]))
        k4 = (dd + h * k3[1], acc(d + h * k3[0], dd + h * k3[1]))
        d_new = d + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dd_new = dd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        if d_new <= 0.0 and t > 0:
            frac = d / (d - d_new)  # linear interpolation of the exit time
            return t + frac * h, dmax, -(dd + frac * (dd_new - dd)) / v0
        d, dd, t = d_new, dd_new, t + h
        dmax = max(dmax, d)


def two_grains(p, offset_z=0.0, v0=1.0):
    R = p.R
    domain = Domain([-1, -1, -1], [1, 1, 1], "open")
    gap = 1e-3
    pos = np.array([[-R - gap / 2, 0, -offset_z / 2], [R + gap / 2, 0, offset_z / 2]])
    vel = np.array([[v0 / 2, 0, 0], [-v0 / 2, 0, 0]])
    scene = dem.make_scene(pos, np.zeros((0, 3)), domain, p, grain_velocities=vel)
    return scene, dem.Silbert(scene, p, record=True)


def test_dem_head_on_collision_matches_direct_integration():
    p = dem.Params(g=0.0, dt=5e-6)
    scene, sim = two_grains(p)
    g = scene["grains"]
    ut = scene.contacts["ut"]
    steps_in_contact, dmax = 0, 0.0
    while True:
        sim.step()
        touching = ut.touch[("grains", "grains")].any()
        if touching:
            steps_in_contact += 1
            dmax = max(dmax, sim.records[("grains", "grains")][:, 2].max())
        elif steps_in_contact:
            break
        assert sim.step_no < 100_000
    v = g.local("v")[np.argsort(g.local("id"))]
    e_dem = (v[1, 0] - v[0, 0]) / 1.0  # separation speed / approach speed (1 m/s)
    t_ref, dmax_ref, e_ref = direct_head_on(p, 1.0)
    assert 0.02 < t_ref < 0.08 and 0.9 < e_ref < 1.0  # the scene's soft, nearly elastic regime
    assert abs(steps_in_contact * p.dt - t_ref) < 2 * p.dt
    assert abs(dmax - dmax_ref) / dmax_ref < 1e-3
    assert abs(e_dem - e_ref) / e_ref < 1e-3
    np.testing.assert_allclose(g.local("ω"), 0.0, atol=1e-15)  # head on: no spin


def test_dem_oblique_impact_spins_and_respects_coulomb():
    p = dem.Params(g=0.0, dt=5e-6, mu=0.3)
    scene, sim = two_grains(p, offset_z=0.06)
    g = scene["grains"]
    slipped = stuck = 0
    ut = scene.contacts["ut"]
    while True:
        pos = g.local("pos")[np.argsort(g.local("id"))].copy()  # what the kernel will see
        sim.step()
        if ut.touch[("grains", "grains")].any():
            rec = sim.records[("grains", "grains")]
            k = np.argmax(rec[:, 2])
            fn, ft = rec[k, 0], rec[k, 1]
            assert ft <= p.mu * fn * (1 + 1e-12)
            slipped += ft >= p.mu * fn * (1 - 1e-12)
            stuck += ft < p.mu * fn * (1 - 1e-12)
            # the stored displacement stays in the tangent plane
            n = (pos[0] - pos[1]) / np.linalg.norm(pos[0] - pos[1])
            u = ut.values[("grains", "grains")][k]
            assert abs(u @ n) <= 1e-12 * max(np.linalg.norm(u), 1e-30)
        elif sim.step_no > 10 and not ut.touch[("grains", "grains")].any() and (slipped + stuck):
            break
    assert slipped > 0 and stuck > 0  # both regimes of eq. 7 were exercised
    w = g.local("ω")
    assert abs(w[0, 1]) > 0.1 and w[0, 1] == pytest.approx(w[1, 1], rel=1e-12)  # same spin
    np.testing.assert_allclose(w[:, [0, 2]], 0.0, atol=1e-12)


def test_dem_grain_settling_on_a_wall_never_gains_energy():
    p = dem.Params(dt=2e-5, angle_deg=0.0)
    R = p.R
    domain = Domain([0, 0, -0.5], [1.2, 1.2, 1.0], ("open", "periodic", "open"))
    from ppme_runtime import box

    walls = box([0.0, 0.0, 0.0], [1.08, 1.08, 0.0], 2 * R)
    grain = np.array([[0.54 + 0.02, 0.54, 2 * R + 0.02]])  # off-centre: it rolls and slides
    scene = dem.make_scene(grain, walls, domain, p)
    sim = dem.Silbert(scene, p)
    g = scene["grains"]
    wpos = scene["walls"].local("pos")

    def energy():
        x = g.local("pos")[0]
        r = np.linalg.norm(wpos - x, axis=1)
        d = np.clip(2 * R - r, 0, None)
        elastic = np.sum(0.4 * p.kn * d**2.5 / math.sqrt(2 * R))  # ∫ kn δ sqrt(δ/2R) dδ
        return sim.kinetic_energy() + p.m * p.g * x[2] + elastic

    e0 = energy()
    es = []
    for _ in range(6000):
        sim.step()
        es.append(energy())
    es = np.array(es)
    # leapfrog's half-step velocities make the sampled energy wobble by O(dt); allow that
    assert es.max() <= e0 * (1 + 1e-3)
    assert es[-1] < e0
    assert np.all(np.diff(es[::200]) <= 1e-3 * e0)


def test_gray_scott_stability_limit_and_nonfinite_stop():
    """rk4's diffusion limit at Pearson's spacing h = 2.5/256 is 2.785/2 · h²/(4 Du) ≈ 1.66 s:
    0.9x stays bounded over 2,000 steps, 1.5x diverges and the check names where."""
    from ppme_runtime import NonFiniteError, check_finite

    h = 2.5 / 256
    p0 = gray_scott.Params()
    limit = 2.785 / 2 * h * h / (4 * p0.Du)
    assert abs(limit - 1.66) < 0.01

    def run(factor):
        scene = gray_scott.make_scene(n=32, length=32 * h, seed=1)
        scene["c"].local("V")[:] += 0.01 * np.random.default_rng(0).random(32 * 32)
        sim = gray_scott.GrayScott(scene, gray_scott.Params(dt=factor * limit))
        for step in range(1, 2001):
            sim.step()
            if step % 20 == 0:
                check_finite([scene["c"]], step, sim.time)
        return scene["c"]

    c = run(0.9)
    assert np.abs(c.local("U")).max() < 2 and np.abs(c.local("V")).max() < 2
    with pytest.raises(NonFiniteError) as e:
        run(1.5)
    assert e.value.set_name == "c" and e.value.prop in ("U", "V") and e.value.step < 2000
