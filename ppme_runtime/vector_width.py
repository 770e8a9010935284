"""``wide_vectors()``: let LLVM vectorise one numba kernel with the CPU's full SIMD width.

LLVM tunes Skylake-server and later Intel CPUs with ``prefer-256-bit``: loops vectorise
with 256-bit registers even where the CPU has 512-bit ones. Called first in a kernel,
``wide_vectors()`` sets that kernel's LLVM function attribute ``prefer-vector-width`` to
512, which overrides the tuning for this one function (on a CPU without AVX-512 the widest
legal registers are used, as before). The code generator emits it in grid sweeps only:

- the Gray-Scott sweep at 512² measured 7.1–7.6× numpy with 256-bit vectors and 9.2–9.4×
  with 512-bit ones (same steps, IEEE; ``bench/scenes.py``), mostly because a subnormal
  result costs a microcode assist per *instruction*, which then covers 8 cells, not 4;
- the pair loops (Lennard-Jones, DEM) measured slower with 512-bit vectors (their rows of
  a few dozen neighbours leave more of the work to the scalar remainder), so they keep
  LLVM's choice.

Results do not change: without fast-math flags LLVM keeps the order and rounding of every
floating-point operation; a wider vector only computes more lanes at once.
"""

from __future__ import annotations

from numba import types
from numba.extending import intrinsic

_ATTRIBUTE = '"prefer-vector-width"="512"'


@intrinsic
def wide_vectors(typingctx):
    """Mark the calling kernel's LLVM function to vectorise 512 bits wide (no run-time cost)."""

    def codegen(context, builder, signature, args):
        # llvmlite's FunctionAttributes accepts only the attributes it knows by name; a
        # string attribute is written into the IR as given, and LLVM parses it.
        set.add(builder.function.attributes, _ATTRIBUTE)
        return context.get_dummy_value()

    return types.void(), codegen
