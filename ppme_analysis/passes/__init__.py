"""The pass pipeline.

A pass is a small class with a ``name``, the names of the passes it ``requires``, a short
description of what it ``provides`` (what it adds to the IR or the context), and one
``apply(ctx)`` method. Passes only report: they add ``node.ann`` entries and context facts
and return nothing; diagnostics go through ``ctx.report``.

Defining a pass class registers it. ``PIPELINE`` is the one order in which every tool runs
them; ``ppme-lint``, ``ppme-opt``, ``ppme compile`` and ``ppme-lsp`` stop at different
places of that one list (``stop_after``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import ClassVar

from ..diagnostics import Diagnostic
from ..ir import Program

REGISTRY: dict[str, type["Pass"]] = {}

# The one order of the passes. A module in this package named like the pass defines it.
PIPELINE: list[str] = [
    "parse",  # source -> IR (ppme_analysis/passes/parse.py)
    "resolve",  # names and scopes
    "types",  # scalar / vector / integer / boolean
    "units",  # physical dimensions
    "operators",  # redundant operator applications, loop invariants
    "stability",  # time-step limits the scene implies
    "liveness",  # what the scene really needs
    "accuracy",  # floating-point error over the scene's ranges
    "codegen",  # annotated IR -> Python module with numba kernels (compile and run only)
]

# Every pass runs even when an earlier one reported errors: a pass skips the nodes an
# earlier pass could not annotate (no ``ann["type"]``, say), so one mistake gives one
# finding, not a cascade.
_MODULES = {
    "parse": "parse",
    "resolve": "resolve",
    "types": "types",
    "units": "units",
    "operators": "operators",
    "stability": "stability",
    "liveness": "liveness",
    "accuracy": "accuracy",
    "codegen": "codegen",
}


class Pass:
    name: ClassVar[str] = ""
    requires: ClassVar[tuple[str, ...]] = ()
    provides: ClassVar[str] = ""

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if cls.name:
            REGISTRY[cls.name] = cls

    def apply(self, ctx: "Context") -> None:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass
class Context:
    """What one run of the pipeline over one file knows."""

    source: str
    path: str = "<string>"
    config: dict = field(default_factory=dict)
    program: Program | None = None
    diagnostics: list[Diagnostic] = field(default_factory=list)
    facts: dict = field(default_factory=dict)  # pass name -> what it computed
    done: list[str] = field(default_factory=list)
    current_pass: str = ""

    def report(self, diag: Diagnostic) -> None:
        diag.pass_name = diag.pass_name or self.current_pass
        self.diagnostics.append(diag)

    @property
    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.diagnostics)


def get_pass(name: str) -> type[Pass] | None:
    if name not in REGISTRY and name in _MODULES:
        try:
            importlib.import_module(f"{__name__}.{_MODULES[name]}")
        except ModuleNotFoundError as e:  # a pass not written yet
            if e.name != f"{__name__}.{_MODULES[name]}":
                raise
    return REGISTRY.get(name)


def load_all() -> None:
    for name in PIPELINE:
        get_pass(name)


def run(ctx: Context, stop_after: str | None = None, skip: tuple[str, ...] = ()) -> Context:
    """Run the pipeline on ``ctx`` in order, up to and including ``stop_after``."""
    for name in PIPELINE:
        cls = get_pass(name)
        if cls is not None and name not in skip:
            if ctx.program is None and name != "parse":
                break
            ctx.current_pass = name
            cls().apply(ctx)
            ctx.done.append(name)
        if name == stop_after:
            break
    ctx.current_pass = ""
    ctx.diagnostics.sort(key=Diagnostic.sort_key)
    return ctx
