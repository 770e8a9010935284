"""Hand-written numba kernels for the three reference scenes, written against the runtime
API exactly as generated code uses it (docs/runtime.md). They are the correctness baseline
for the code generator and the speed baseline for bench/scenes.py.

- ``gray_scott``: rk4 on a periodic grid with the exact 5-point stencil;
- ``lennard_jones``: velocity Verlet with a half Verlet list (in.lj setup);
- ``dem``: the Silbert model, equations 1-12 of the PPME paper, with contact history,
  tangent-plane projection and Coulomb truncation, leapfrog.
"""
