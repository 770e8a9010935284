"""Flush-to-zero for one kernel: an explicit, opt-in accuracy trade (``ppme run
--flush-subnormals``, or ``sim.flush_subnormals = True`` before running a generated module).

With MXCSR's FTZ (bit 15: a subnormal result becomes ±0) and DAZ (bit 6: a subnormal input
is read as ±0) set, no instruction takes the microcode assist that subnormal operands and
results cost on x86 (~100+ cycles per vector instruction). What it costs: every value with
|x| < 2.2250738585072014e-308 (the smallest normal double) becomes 0 inside the kernel,
so results differ from IEEE wherever such a value reaches a result that is itself normal
(e.g. a sum of a normal and a subnormal term is unchanged, a subnormal state value decays
to 0 at once instead of gradually). Nothing else changes: normal results are rounded as
IEEE says.

The mode is set at the start of a generated kernel (``begin``) and the caller's MXCSR is
restored at its end (``end``), so numpy and Python code in the same process keep IEEE
arithmetic. Both are compiler barriers for memory: every value the kernel reads from or
stores to an array between them is computed in the mode (LLVM may still move arithmetic on
registers only, e.g. of scalar arguments, across them: the generated sweeps compute on
arrays). On other architectures ``SUPPORTED`` is False and both are no-ops (results stay
IEEE; the driver says so).
"""

from __future__ import annotations

import platform

from numba import njit

SUPPORTED = platform.machine().lower() in ("x86_64", "amd64")

FTZ_DAZ = 0x8040  # MXCSR bits: flush to zero (15), denormals are zero (6)

if SUPPORTED:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    def _barrier(builder):
        # a compiler barrier: no load or store moves across the change of rounding mode
        fnty = ir.FunctionType(ir.VoidType(), [])
        builder.call(ir.InlineAsm(fnty, "", "~{memory}", side_effect=True), [])

    @intrinsic
    def _mxcsr_get(typingctx):
        def codegen(context, builder, signature, args):
            slot = cgutils.alloca_once(builder, ir.IntType(32))
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), [slot.type]), "llvm.x86.sse.stmxcsr")
            _barrier(builder)
            builder.call(fn, [slot])
            return builder.zext(builder.load(slot), ir.IntType(64))
        return types.int64(), codegen

    @intrinsic
    def _mxcsr_set(typingctx, value):
        def codegen(context, builder, signature, args):
            slot = cgutils.alloca_once(builder, ir.IntType(32))
            builder.store(builder.trunc(args[0], ir.IntType(32)), slot)
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), [slot.type]), "llvm.x86.sse.ldmxcsr")
            builder.call(fn, [slot])
            _barrier(builder)
            return context.get_dummy_value()
        return types.void(types.int64), codegen

    @njit(cache=True)
    def begin(flush):
        """If ``flush``: set FTZ and DAZ; returns the MXCSR to give to ``end``."""
        saved = _mxcsr_get()
        if flush:
            _mxcsr_set(saved | FTZ_DAZ)
        return saved

    @njit(cache=True)
    def end(flush, saved):
        """Restore the MXCSR that ``begin`` returned."""
        if flush:
            _mxcsr_set(saved)

    @njit(cache=True)
    def mxcsr():
        """The current MXCSR (for tests)."""
        return _mxcsr_get()
else:
    @njit(cache=True)
    def begin(flush):
        return 0

    @njit(cache=True)
    def end(flush, saved):
        pass

    @njit(cache=True)
    def mxcsr():
        return -1
