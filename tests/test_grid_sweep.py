"""The rk4 grid sweep on the cases the Gray-Scott and advection tests do not cover: an
integrated property that no right side reads (only an output does: the row kernel gets no
rows of it to read), one read only point-wise, on the smallest grid the sweep takes (4 rows,
an odd number of columns), against numpy rk4 with np.roll central differences."""

from __future__ import annotations

import numpy as np

from ppme_analysis import pipeline
from ppme_analysis.cli.build import load_module
from ppme_analysis.codegen.emit import generate

SRC = """
module sweep_cases "rk4 grid sweep: a state read by nobody, one read point-wise"
param D: [m^2/s] = 3e-3
param b: [1/s] = 0.7
param dt: [s] = 0.05
domain box = [0, {lx}] x [0, {ly}] [m] periodic
particles c on grid({nx}, {ny}) in box:
    U: scalar [1] = 0
    P: scalar [1] = 0
    Z: scalar [1] = 0
init:
    foreach p in c:
        p.U = sin(6.283185307179586 p.pos.x / {lx} [m]) + 0.5 cos(6.283185307179586 p.pos.y / {ly} [m])
        p.P = 0.2 + 0.1 p.pos.y / 1 [m]
timeloop step dt for 25:
    rk4 c:
        ∂U/∂t = D ∇²U - b P U + 0.3 ∂U/∂y 1 [m/s]
        ∂P/∂t = -b P + 0.1 [1/s] U
        ∂Z/∂t = b U
    every 25 steps:
        output "z":
            mean_Z = mean(p.Z for p in c)
"""


def numpy_rk4(nx, ny, lx, ly, steps, D=3e-3, b=0.7, dt=0.05):
    hx, hy = lx / nx, ly / ny
    X, Y = np.meshgrid((np.arange(nx) + 0.5) * hx, (np.arange(ny) + 0.5) * hy, indexing="ij")
    U = np.sin(6.283185307179586 * X / lx) + 0.5 * np.cos(6.283185307179586 * Y / ly)
    P = 0.2 + 0.1 * Y
    Z = np.zeros_like(U)

    def f(U, P, Z):
        lap = ((np.roll(U, 1, 0) - 2 * U + np.roll(U, -1, 0)) / hx**2
               + (np.roll(U, 1, 1) - 2 * U + np.roll(U, -1, 1)) / hy**2)
        dy = (np.roll(U, -1, 1) - np.roll(U, 1, 1)) / (2 * hy)
        return D * lap - b * P * U + 0.3 * dy, -b * P + 0.1 * U, b * U

    s = (U, P, Z)
    for _ in range(steps):
        k1 = f(*s)
        k2 = f(*(y + dt / 2 * k for y, k in zip(s, k1)))
        k3 = f(*(y + dt / 2 * k for y, k in zip(s, k2)))
        k4 = f(*(y + dt * k for y, k in zip(s, k3)))
        s = tuple(y + dt / 6 * (a + 2 * b_ + 2 * c + d) for y, a, b_, c, d in zip(s, k1, k2, k3, k4))
    return s


def test_rk4_sweep_state_read_by_nobody_on_the_smallest_grid():
    nx, ny = 4, 5  # 4 rows: the fewest the sweep takes (every ring slot and seam row in use)
    lx, ly = 0.1 * nx, 0.1 * ny
    src = SRC.format(nx=nx, ny=ny, lx=lx, ly=ly)
    ctx = pipeline.check(src, "sweep_cases.ppme", stop_after="liveness")
    assert not [d for d in ctx.diagnostics if d.severity == "error"], ctx.diagnostics
    mod = load_module(generate(ctx, "sweep_cases.ppme"), f"sweep_cases_{nx}x{ny}")
    assert "k_rk4_sweep_c" in mod.__dict__
    sim = mod.Simulation()
    sim.run(25)
    c = sim.scene.sets["c"]
    for name, ref in zip("UPZ", numpy_rk4(nx, ny, lx, ly, 25)):
        assert np.abs(c.local(name).reshape(nx, ny) - ref).max() <= 1e-12, name
    assert np.abs(c.local("Z")).max() > 0.05  # Z really integrated
