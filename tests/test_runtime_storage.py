"""Particle storage, layouts, boundaries, integrators and reductions."""

import numpy as np
import pytest

from ppme_runtime import (RK4, Domain, ParticleSet, PropSpec, Scene, VelocityVerlet, box, euler,
                          grid, lattice, reduce_max, reduce_mean, reduce_min, reduce_sum, removed)


def test_only_declared_properties_with_their_precision():
    ps = ParticleSet("a", 3, {"v": PropSpec("vector"), "rho": PropSpec(dtype="float32"),
                              "n": PropSpec("integer")}, np.zeros((5, 3)))
    assert set(ps.arrays) == {"pos", "id", "v", "rho", "n"}
    assert ps["v"].shape[1:] == (3,) and ps["v"].dtype == np.float64
    assert ps["rho"].dtype == np.float32 and ps["n"].dtype == np.int64
    assert ps["rho"].ndim == 1


def test_ids_survive_removal_permutation_and_growth():
    rng = np.random.default_rng(0)
    ps = ParticleSet("a", 2, {"m": PropSpec(init=2.0)}, rng.uniform(size=(10, 2)))
    ps.local("m")[:] = ps.local("id") * 1.5
    ps.remove(np.isin(ps.local("id"), [2, 5, 7]))
    assert ps.removed == 3 and ps.n_local == 7
    ps.permute(rng.permutation(7))
    new = ps.add(np.zeros((100, 2)))  # forces a reallocation
    np.testing.assert_array_equal(new, np.arange(10, 110))  # ids are never reused
    own = ps.local("id")
    first = own < 10
    assert set(own[first]) == {0, 1, 3, 4, 6, 8, 9}
    np.testing.assert_array_equal(ps.local("m")[first], own[first] * 1.5)
    assert np.all(ps.local("m")[~first] == 2.0)  # declared initial value
    slots = ps.slot_of_ids([8, 5, 50]).tolist()
    assert slots == [int(np.flatnonzero(own == 8)[0]), -1, int(np.flatnonzero(own == 50)[0])]


def test_layouts():
    pts, h = grid([0, 0], [2.5, 2.5], (4, 5))
    assert pts.shape == (20, 2) and h == (0.625, 0.5)
    np.testing.assert_allclose(pts[0], [0.3125, 0.25])
    np.testing.assert_allclose(pts[6], [0.3125 + 0.625, 0.25 + 0.5])  # C order: i = ix*ny+iy
    a = (4 / 0.8442) ** (1 / 3)
    fcc = lattice([0, 0, 0], [20 * a] * 3, "fcc", a)
    assert fcc.shape == (32000, 3)  # the in.lj box
    d = np.linalg.norm(fcc[1:200] - fcc[0], axis=1)
    np.testing.assert_allclose(d.min(), a / np.sqrt(2))
    assert lattice([0, 0, 0], [3, 3, 3], "bcc", 1.0).shape == (54, 3)
    # the DEM block of DESIGN.md: 36 x 25 x 11 = 9,900 grains at spacing 2R
    assert box([0.12, 0.06, 0.12], [4.32, 2.94, 1.32], 0.12).shape == (9900, 3)
    assert box([0, 0.06, 0], [8.4, 2.94, 0], 0.12).shape == (71 * 25, 3)


def test_boundaries_wrap_reflect_and_open_removal():
    d = Domain([0, 0, 0], [1, 1, 1], ("periodic", "wall", "open"))
    scene = Scene(d)
    ps = scene.add_set(ParticleSet("a", 3, {"v": PropSpec("vector")},
                                   [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [0.5, 0.5, 0.5]]))
    scene.setup()
    ps.local("v")[:] = [[0.7, 0.0, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 0.9]]
    ps.local("pos")[:] += ps.local("v")  # x = 1.2, y = 1.3, z = 1.4
    assert scene.apply_walls("a") == 1
    np.testing.assert_allclose(ps.local("pos")[1], [0.5, 0.7, 0.5])
    np.testing.assert_allclose(ps.local("v")[1], [0.0, -0.8, 0.0])
    assert scene.maybe_rebuild()  # a particle beyond an open side triggers the rebuild
    assert ps.n_local == 2 and removed(ps) == 1 and 2 not in ps.local("id")
    np.testing.assert_allclose(ps.local("pos")[ps.slot_of_ids([0])[0]], [0.2, 0.5, 0.5])


def test_euler_and_rk4_orders():
    """y' = -y: rk4's error falls 16x when dt halves, euler's 2x."""
    def run(method, dt):
        ps = ParticleSet("a", 1, {"y": PropSpec(init=1.0)}, np.zeros((3, 1)))
        rk = RK4(ps, ["y"])
        for _ in range(round(1.0 / dt)):
            if method == "euler":
                euler(ps["y"], -ps["y"], dt, ps.n_local)
            else:
                rk.begin()
                for s in range(4):
                    rk.k["y"][: ps.n_local] = -ps["y"][: ps.n_local]
                    rk.stage(s, dt)
        return abs(ps.local("y")[0] - np.exp(-1.0))
    e = [run("euler", dt) for dt in (0.01, 0.005)]
    r = [run("rk4", dt) for dt in (0.1, 0.05)]
    assert 1.9 < e[0] / e[1] < 2.1
    assert 15 < r[0] / r[1] < 17 and r[1] < 1e-7


def test_velocity_verlet_harmonic_oscillator():
    """x'' = -x with velocity Verlet: energy error O(dt²) bounded, phase second order."""
    ps = ParticleSet("a", 1, {"v": PropSpec("vector"), "f": PropSpec("vector")}, [[1.0]])
    vv = VelocityVerlet()
    dt = 0.01
    ps["f"][0] = -ps["pos"][0]
    steps = int(round(2 * np.pi / dt))
    for _ in range(steps):
        vv.half_kick(ps["v"], ps["f"], dt, 1)
        vv.drift(ps["pos"], ps["v"], dt, 1)
        ps["f"][0] = -ps["pos"][0]
        vv.half_kick(ps["v"], ps["f"], dt, 1)
    x, v = ps["pos"][0, 0], ps["v"][0, 0]
    assert abs(0.5 * (x * x + v * v) - 0.5) < dt**2
    assert abs(x - np.cos(steps * dt)) < 1e-4


def test_reductions_ignore_ghost_slots():
    ps = ParticleSet("a", 2, {"e": PropSpec(), "w": PropSpec("vector")}, np.zeros((4, 2)), capacity=10)
    ps.local("e")[:] = [1.0, -2.0, 3.0, 4.0]
    ps.local("w")[:] = [[1, 2], [3, 4], [5, 6], [7, 8]]
    ps["e"][4:] = 1e9  # ghost / free slots
    n = ps.n_local
    assert reduce_sum(ps["e"], n) == 6.0 and reduce_mean(ps["e"], n) == 1.5
    assert reduce_min(ps["e"], n) == -2.0 and reduce_max(ps["e"], n) == 4.0
    np.testing.assert_array_equal(reduce_mean(ps["w"], n), [4.0, 5.0])


def test_bad_declarations_are_refused_with_messages():
    with pytest.raises(ValueError, match="lo < hi"):
        Domain([0, 0], [1, 0])
    with pytest.raises(ValueError, match="boundary"):
        Domain([0], [1], "sticky")
    with pytest.raises(ValueError, match="built in"):
        ParticleSet("a", 2, {"pos": PropSpec()})
    with pytest.raises(ValueError, match="ghosted"):
        ParticleSet("a", 2, {"v": PropSpec()}, ghosted=("u",))
    with pytest.raises(ValueError, match="lattice kind"):
        lattice([0, 0, 0], [1, 1, 1], "hcp", 0.5)
