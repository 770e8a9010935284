"""The opt-in flush-to-zero of the grid sweeps (ppme_runtime.fpenv, `ppme run
--flush-subnormals`): off by default (IEEE, subnormals kept), scoped to the kernel (the
caller's MXCSR restored), and what it changes: values below 2.2e-308 become 0."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from ppme_analysis import pipeline
from ppme_analysis.cli import run as run_cli
from ppme_analysis.cli.build import load_module
from ppme_analysis.codegen.emit import generate
from ppme_runtime import fpenv

TINY = np.finfo(np.float64).tiny  # the smallest normal double, 2.2e-308

# uniform W: ∇²W is exactly 0, so each rk4 step multiplies W by the same rounded stage
# sequence; from 1e-306 the 4th step is below TINY (0.375 per step at a dt = 1)
DECAY = """
module fpz "decay into the subnormal range"
param a: [1/s] = 1
param D: [m^2/s] = 1e-3
param dt: [s] = 1
domain box = [0, 1] x [0, 0.75] [m] periodic
particles c on grid(8, 6) in box:
    W: scalar [1] = 1e-306
timeloop step dt for 6:
    rk4 c:
        ∂W/∂t = D ∇²W - a W
    every 6 steps:
        output "w":
            wmax = max(p.W for p in c)
"""

needs_x86 = pytest.mark.skipif(not fpenv.SUPPORTED, reason="MXCSR is x86-64 only")


def rk4_decay(w: float, a: float, dt: float, steps: int) -> float:
    """The sweep's stage arithmetic for dW/dt = -a W in IEEE doubles (numpy keeps subnormals)."""
    w = np.float64(w)
    for _ in range(steps):
        k1 = -a * w
        k2 = -a * (w + 0.5 * dt * k1)
        k3 = -a * (w + 0.5 * dt * k2)
        k4 = -a * (w + 1.0 * dt * k3)
        acc = k1 + 2.0 * k2 + 2.0 * k3
        w = w + dt / 6.0 * (acc + 1.0 * k4)
    return float(w)


@pytest.fixture(scope="module")
def decay_module():
    ctx = pipeline.check(DECAY, "fpz.ppme", stop_after="liveness")
    assert not [d for d in ctx.diagnostics if d.severity == "error"]
    return load_module(generate(ctx, "fpz.ppme"), "fpz")


@needs_x86
def test_begin_end_flush_inside_and_restore_the_callers_mode():
    @njit
    def square_and_scale(x, out, flush):
        saved = fpenv.begin(flush)
        out[0] = x[0] * x[0]  # 1e-320: a subnormal result (FTZ makes it 0)
        out[1] = x[1] * x[2]  # a subnormal input (DAZ reads it as 0)
        fpenv.end(flush, saved)

    x, out = np.array([1e-160, 5e-324, 2.0]), np.empty(2)
    mode = fpenv.mxcsr() & fpenv.FTZ_DAZ
    square_and_scale(x, out, False)
    assert out.tolist() == [1e-160 * 1e-160, 1e-323] and 0 < out[0] < TINY
    square_and_scale(x, out, True)
    assert out.tolist() == [0.0, 0.0]
    assert fpenv.mxcsr() & fpenv.FTZ_DAZ == mode == 0
    assert np.float64(1e-160) * np.float64(1e-160) > 0  # numpy still IEEE afterwards


def test_default_is_ieee_with_subnormals(decay_module):
    sim = decay_module.Simulation()
    assert "k_rk4_sweep_c" in decay_module.__dict__  # the grid sweep ran, not the stage kernels
    sim.run(6)
    w = sim.scene.sets["c"].local("W")
    ref = rk4_decay(1e-306, 1.0, 1.0, 6)
    assert 0 < ref < TINY
    assert np.all(w == ref)


@needs_x86
def test_flush_subnormals_makes_them_zero_and_leaves_normal_values_alone(decay_module):
    ieee, ftz = decay_module.Simulation(), decay_module.Simulation()
    ftz.flush_subnormals = True
    ieee.run(3)
    ftz.run(3)
    w3 = ftz.scene.sets["c"].local("W")
    assert np.all(w3 >= TINY)
    assert np.array_equal(w3, ieee.scene.sets["c"].local("W"))  # normal range: bit-identical
    ftz.run(3)
    assert np.all(ftz.scene.sets["c"].local("W") == 0.0)
    assert fpenv.mxcsr() & fpenv.FTZ_DAZ == 0  # the mode does not leak out of the kernel


@needs_x86
def test_ppme_run_flush_subnormals_option(tmp_path):
    src = tmp_path / "fpz.ppme"
    src.write_text(DECAY, encoding="utf-8")
    last = {}
    for flag in ([], ["--flush-subnormals"]):
        out = tmp_path / ("ftz" if flag else "ieee")
        assert run_cli.main([str(src), "--out", str(out), "--no-progress", "--no-png", *flag]) == 0
        head, *rows = (out / "w.csv").read_text().splitlines()
        col = head.split(",").index("wmax")
        last[bool(flag)] = float(rows[-1].split(",")[col])
    assert last[False] == rk4_decay(1e-306, 1.0, 1.0, 6) and 0 < last[False] < TINY
    assert last[True] == 0.0
