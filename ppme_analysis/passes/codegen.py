"""The ``codegen`` pass: the annotated IR → a Python module with numba kernels.

It runs last and only for the tools that build code (``ppme compile``, ``ppme run``); the
linter and the language server stop before it. The module text goes to
``ctx.facts["codegen"]``; the generator lives in ``ppme_analysis/codegen/``.
"""

from __future__ import annotations

from ..diagnostics import ERROR, Rule
from . import Context, Pass


class UnsupportedConstruct(Rule):
    code = "G001"
    name = "unsupported-construct"
    severity = ERROR
    template = "cannot generate code: {message}"
    doc = """
A construct that checks out but that the code generator cannot turn into a kernel, for
example a neighbour loop that writes a property of the neighbour (the neighbour may be a
ghost copy owned by another rank, so the write would be lost).

Bad:

    foreach p in grains:
        foreach q in neighbours(p, nb):
            q.F -= p.pos - q.pos

Good (each particle accumulates its own force):

    foreach p in grains:
        foreach q in neighbours(p, nb):
            p.F += p.pos - q.pos
"""


class CodegenPass(Pass):
    name = "codegen"
    requires = ("liveness", "operators", "units", "types", "resolve")
    provides = "facts['codegen']: the generated module's source text"

    def apply(self, ctx: Context) -> None:
        if ctx.program is None or ctx.has_errors:
            return  # an erroneous program is reported, not compiled
        from ..codegen.emit import CodegenError, generate

        try:
            ctx.facts["codegen"] = generate(ctx, ctx.path)
        except CodegenError as e:
            ctx.report(UnsupportedConstruct(e.span, message=e.message))
