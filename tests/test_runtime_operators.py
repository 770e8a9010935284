"""DC-PSE convergence on jittered particles; grid stencils against analytic values."""

import numpy as np
import pytest

from ppme_runtime import DCPSE, Domain, GridStencil, ParticleSet, PropSpec, Scene, grid

def dcpse_errors(n, seed=0):
    """Max error of ∇²u and ∂u/∂x for u = sin(2πx) cos(4πy) on jittered n×n particles."""
    rng = np.random.default_rng(seed)
    h = 1.0 / n
    pts, _ = grid([0, 0], [1, 1], (n, n))
    pts += rng.uniform(-0.25 * h, 0.25 * h, pts.shape)
    scene = Scene(Domain([0, 0], [1, 1], "periodic"))
    ps = scene.add_set(ParticleSet("c", 2, {"u": PropSpec()}, pts))
    scene.neighbour_list("nb", ["c"], cutoff=3.5 * h, skin=0.0)
    scene.setup()
    x, y = ps.local("pos").T
    ps.local("u")[:] = np.sin(2 * np.pi * x) * np.cos(4 * np.pi * y)
    scene.update_ghosts("c", ("pos", "u"))
    op = DCPSE(scene, "c", "nb", eps=h)
    lap = op.laplacian(ps["u"], np.empty(ps.n_local))
    dx = op.diff(ps["u"], 0, np.empty(ps.n_local))
    grad = op.gradient(ps["u"], np.empty((ps.n_local, 2)))
    exact_lap = -20 * np.pi**2 * np.sin(2 * np.pi * x) * np.cos(4 * np.pi * y)
    exact_dx = 2 * np.pi * np.cos(2 * np.pi * x) * np.cos(4 * np.pi * y)
    exact_dy = -4 * np.pi * np.sin(2 * np.pi * x) * np.sin(4 * np.pi * y)
    np.testing.assert_array_equal(grad[:, 0], dx)
    return (np.abs(lap - exact_lap).max() / np.abs(exact_lap).max(),
            np.abs(dx - exact_dx).max() / np.abs(exact_dx).max(),
            np.abs(grad[:, 1] - exact_dy).max() / np.abs(exact_dy).max())

def test_dcpse_converges_at_second_order_on_jittered_particles():
    errs = [dcpse_errors(n) for n in (24, 48, 96)]
    lap = [e[0] for e in errs]
    rates = np.log2(np.array(lap[:-1]) / np.array(lap[1:]))
    assert lap[-1] < 5e-3
    assert np.all(rates > 1.7), rates  # order ≈ 2
    for k in (1, 2):  # the gradient is at least second order too
        g = [e[k] for e in errs]
        assert np.all(np.log2(np.array(g[:-1]) / np.array(g[1:])) > 1.7)

def test_dcpse_is_exact_on_cubics():
    """Moment conditions up to degree 3: a cubic is differentiated exactly (no periodicity
    needed: an open domain, particles scattered)."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 1, (600, 2))
    scene = Scene(Domain([-1, -1], [2, 2], "open"))

    ps = scene.add_set(ParticleSet("c", 2, {"u": PropSpec()}, pts))
    scene.neighbour_list("nb", ["c"], cutoff=0.2, skin=0.0)
    scene.setup()
    x, y = ps.local("pos").T
    ps.local("u")[:] = 1 + x - 2 * y + x * x * y - 0.5 * y**3 + 3 * x * y
    op = DCPSE(scene, "c", "nb", eps=0.2 / 3.5)
    lap = op.laplacian(ps["u"], np.empty(ps.n_local))
    inner = (x > 0.2) & (x < 0.8) & (y > 0.2) & (y < 0.8)  # full neighbourhoods
    np.testing.assert_allclose(lap[inner], (2 * y - 3 * y)[inner], atol=1e-8)

@pytest.mark.parametrize("dim", [2, 3])
def test_grid_stencils_exact_on_quadratics_with_one_sided_boundaries(dim):
    shape = (9, 7, 6)[:dim]
    lo, hi = np.zeros(dim), np.array([1.0, 2.0, 1.5])[:dim]
    pts, h = grid(lo, hi, shape)
    st = GridStencil(shape, h, [False] * dim)
    c = np.array([0.5, -1.0, 2.0])[:dim]
    u = 1.0 + pts @ np.array([2.0, 3.0, -1.0])[:dim] + (pts**2) @ c + 0.7 * pts[:, 0] * pts[:, 1]
    lap = st.laplacian(u, np.empty(len(u)))
    np.testing.assert_allclose(lap, 2 * c.sum(), rtol=0, atol=1e-9)
    g = st.gradient(u, np.empty((len(u), dim)))
    exact = np.array([2.0, 3.0, -1.0])[:dim] + 2 * c * pts
    exact[:, 0] += 0.7 * pts[:, 1]
    exact[:, 1] += 0.7 * pts[:, 0]
    np.testing.assert_allclose(g, exact, rtol=0, atol=1e-9)

def test_periodic_grid_laplacian_matches_the_discrete_symbol():
    """On a periodic grid the 5-point stencil maps sin(kx)cos(qy) to
    -(4/h²)(sin²(kh/2) + sin²(qh/2)) times itself: exact, not approximate."""
    nx, ny = 32, 24
    pts, (hx, hy) = grid([0, 0], [2.0, 1.5], (nx, ny))
    k, q = 2 * np.pi * 3 / 2.0, 2 * np.pi * 2 / 1.5
    u = np.sin(k * pts[:, 0]) * np.cos(q * pts[:, 1])
    symbol = -(4 / hx**2) * np.sin(k * hx / 2) ** 2 - (4 / hy**2) * np.sin(q * hy / 2) ** 2
    for st in (GridStencil((nx, ny), (hx, hy), [True, True]),):
        np.testing.assert_allclose(st.laplacian(u, np.empty(len(u))), symbol * u, atol=1e-10)
    # the generic (3-d capable) path agrees with the specialised 2-d periodic one
    st = GridStencil((nx, ny), (hx, hy), [True, True])
    from ppme_runtime.operators import _grid_lap

    out = np.empty(len(u))
    _grid_lap(u, out, st.shape3, st.h3, st.per3)
    np.testing.assert_allclose(out, symbol * u, atol=1e-10)
