"""What ``ppme compile`` and ``ppme run`` share: check, generate, cache and import.

The generated module is cached under ``$PPME_CACHE_DIR`` (default ``~/.cache/ppme/gen``)
by the hash of its own text, so an unchanged program reuses both the module and numba's
compiled kernels (``cache=True`` keeps them next to the module in ``__pycache__``).
"""

from __future__ import annotations

import hashlib
import importlib
import os
import sys
import tempfile
from pathlib import Path

from .. import pipeline


class BuildError(Exception):
    """The program cannot be built; ``text`` is what to print (diagnostics or a reason)."""

    def __init__(self, text: str, code: int = 1):
        super().__init__(text)
        self.text = text
        self.code = code


def cache_dir() -> Path:
    base = os.environ.get("PPME_CACHE_DIR")
    if base:
        return Path(base)
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "ppme" / "gen"


def format_diagnostics(ctx, path: str) -> str:
    lines = []
    for d in ctx.diagnostics:
        if d.severity == "info":
            continue
        lines.append(f"{path}:{d.span.line}:{d.span.col}: {d.code} {d.message}")
    return "\n".join(lines)


def check_and_generate(path: str, accuracy: bool = False):
    """(ctx, module source) for a program file; BuildError when it has errors."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise BuildError(f"{path}: cannot read: {e.strerror or e}", 2) from None
    if accuracy:
        data = apply_accuracy_rewrites(data, path)
    # the accuracy pass only reports; with --accuracy its rewrites are already in `data`
    ctx = pipeline.check(data, path, stop_after=pipeline.STOP_COMPILE, skip=("accuracy",))
    if ctx.has_errors or "codegen" not in ctx.facts:
        text = format_diagnostics(ctx, path) or f"{path}: nothing to build"
        raise BuildError(text, 1)
    return ctx, ctx.facts["codegen"]


def apply_accuracy_rewrites(data: bytes, path: str, budget: float | None = None) -> bytes:
    """The program with ppme-opt's rewrites applied (in memory: the file is not touched);
    each rewrite is reported on stderr with its bits and cost before and after."""
    from ..passes.accuracy.program import find_rewrites

    report = find_rewrites(data, path, budget=budget)
    for r in report.rewrites:
        print(f"{path}:{r.line}:{r.col}: accuracy: {r.original} -> {r.rewritten} "
              f"({r.bits_before:.1f} -> {r.bits_after:.1f} bits, cost {r.cost_before:g} -> "
              f"{r.cost_after:g}; over {r.ranges})", file=sys.stderr)
    if not report.rewrites:
        print(f"{path}: accuracy: no expression loses enough bits to rewrite", file=sys.stderr)
    return report.new_text().encode("utf-8")


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def load_module(source: str, name_hint: str):
    """Import a generated module from the cache (written once, atomically)."""
    digest = hashlib.sha256(source.encode("utf-8")).hexdigest()[:16]
    safe = "".join(c if c.isalnum() else "_" for c in name_hint)[:40] or "scene"
    modname = f"ppme_gen_{safe}_{digest}"
    d = cache_dir()
    path = d / f"{modname}.py"
    if not path.exists() or path.read_text(encoding="utf-8") != source:
        write_atomic(path, source)
    if modname in sys.modules:
        return sys.modules[modname]
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    # numba's cache pickles the module name: it must be importable under that name
    sys.modules[modname] = module
    if str(d) not in sys.path:
        sys.path.append(str(d))
    spec.loader.exec_module(module)
    return module
