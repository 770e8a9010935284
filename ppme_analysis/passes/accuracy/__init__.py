"""Pass "accuracy": floating-point error over the scene's ranges (the A family).

The engine in this package stands alone (``ppme-opt --expr``): ``expr`` (the expression
tree and its parsers), ``sampling``, ``oracle`` (mpmath), ``errors`` (bits of error),
``localize``, ``rules`` (the database in ``rules/``), ``simplify``, ``series`` (sympy),
``regimes``, ``search`` and ``cost``. ``program`` connects it to ppme programs.

The pass itself is cheap when there is nothing to find: it imports nothing heavy at module
import (no sympy, numba), and it only samples expressions that contain an operation that
can lose bits (a subtraction or addition of inexact values, or a transcendental call).
"""

from __future__ import annotations

from ...diagnostics import ERROR, WARNING, Rule
from .. import Context, Pass


class AccuracyLoss(Rule):
    code = "A001"
    name = "accuracy-loss"
    severity = WARNING
    template = ("this expression loses {bits:.1f} bits over the scene's inputs; "
                "`ppme-opt` gets it to {after:.1f}")
    doc = """
    A scalar floating-point expression loses many bits of accuracy over the values the
    scene really gives its inputs (param values, domain extents, initial values, the
    ranges the program implies), measured against an exact (mpmath) evaluation at
    sample points. `ppme-opt --accuracy FILE` finds a rewrite that loses fewer bits, and
    the fix replaces the expression with it.

    Bad:

        let d = sqrt(r*r + 1) - r

    Fixed (the same value, without the cancellation for large r):

        let d = 1 / (sqrt(r*r + 1) + r)
    """


class AccuracyBadInput(Rule):
    code = "A002"
    name = "accuracy-bad-input"
    severity = ERROR
    template = "{message}"
    doc = """
    `ppme-opt` could not read its input: an expression, precondition or FPCore file it
    cannot parse, or an expression without any valid sample point. The message says
    where.

    Bad:

        ppme-opt --expr "sqrt(x +"

    Fixed:

        ppme-opt --expr "sqrt(x + 1) - sqrt(x)"
    """


class AccuracyPass(Pass):
    name = "accuracy"
    requires = ("parse", "types", "units")
    provides = "A-family findings: expressions that lose bits, with the rewrite as a fix"

    def apply(self, ctx: Context) -> None:
        if ctx.program is None:
            return
        from .program import candidate_sites

        sites = candidate_sites(ctx)
        if not sites:  # the common case: nothing to sample, nothing heavy imported
            ctx.facts["accuracy"] = []
            return
        from .program import check_sites

        check_sites(ctx, sites)
