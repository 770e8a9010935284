"""``vector_width.wide_vectors()``: the kernel that calls it gets LLVM's 512-bit preference,
and computes exactly what the same kernel computes without it."""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.core import codegen

from ppme_runtime.vector_width import wide_vectors


def _stencil(a, out):
    # a loop LLVM vectorises: a 3-point stencil with a product that goes subnormal
    for i in range(1, a.size - 1):
        out[i] = (a[i - 1] - 2.0 * a[i] + a[i + 1]) * 0.25 + a[i] * a[i] * 0.5


_stencil_kernel = njit(inline="always")(_stencil)


@njit
def narrow(a, out):
    _stencil_kernel(a, out)


@njit
def wide(a, out):
    wide_vectors()
    _stencil_kernel(a, out)


def test_the_attribute_reaches_the_kernel_and_only_it():
    a = np.linspace(-1.0, 1.0, 101)
    out = np.zeros_like(a)
    wide(a, out)
    narrow(a, out)
    assert '"prefer-vector-width"="512"' in "".join(wide.inspect_llvm().values())
    assert "prefer-vector-width" not in "".join(narrow.inspect_llvm().values())
    if "+avx512f" in codegen.get_host_cpu_features().split(","):
        assert "zmm" in "".join(wide.inspect_asm().values())


def test_wide_and_narrow_kernels_give_the_same_bits():
    rng = np.random.default_rng(5)
    # normal values, values whose square is subnormal (|a| < 1.5e-154) and exact zeros
    a = np.concatenate([rng.random(997), rng.random(997) * 1e-160, np.zeros(13),
                        -rng.random(500) * 1e-300])
    rng.shuffle(a)
    expected = np.zeros_like(a)
    _stencil(a, expected)  # the plain Python loop: IEEE double arithmetic, one op at a time
    for kernel in (narrow, wide):
        out = np.zeros_like(a)
        kernel(a, out)
        assert np.array_equal(out.view(np.int64), expected.view(np.int64))
