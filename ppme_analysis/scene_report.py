"""''ppme-lint --explain-scene FILE'': what the scene really needs, in a few lines.

``explain(ctx)`` reads the facts of the operators and liveness passes from a context that
ran the lint pipeline (``pipeline.check(src, stop_after="liveness")``): per particle set
the properties allocated, ghosted (read across neighbours, with why) and dropped; the
neighbour lists and contacts used; the derived operator fields per integrator block; the
redundant applications computed once; the hoisted loop invariants; the statements skipped
because they only feed unused values.
"""

from __future__ import annotations

from . import ir
from .passes import Context
from .passes.operators import expr_text, loop_text

_NONE = "none"


def _names(xs) -> str:
    return ", ".join(xs) if xs else _NONE


def _at(node: ir.Node) -> str:
    return f"{node.span.line}:{node.span.col}" if node.span.line else "?"


def explain(ctx: Context) -> str:
    prog = ctx.program
    if prog is None:
        return f"{ctx.path}: no scene (the program does not parse)\n"
    live = ctx.facts.get("liveness")
    ops = ctx.facts.get("operators")
    lines_src = ctx.source.split("\n")
    mod = prog.module
    title = f"scene {mod.name}" if mod is not None else "scene"
    out = [f"{title} ({ctx.path})"]

    out.append("particles:")
    if live is None:
        out.append("  (liveness not computed)")
    else:
        width = max((len(s) for s in live.sets), default=0)
        for sname, sl in live.sets.items():
            pad = " " * (width + 2)
            ghosted = []
            for p in sl.ghosted:
                why = sl.ghost_reasons.get(p) or []
                ghosted.append(f"{p} ({why[0]})" if why else p)
            out.append(f"  {sname.ljust(width)}  allocated {_names(sl.allocated)}")
            out.append(f"  {pad}ghosted   {_names(ghosted)}")
            out.append(f"  {pad}dropped   {_names(sl.dropped)}")
        out.append(f"neighbour lists used: {_names(live.nlists_used)}")
        out.append(f"contacts used: {_names(live.contacts_used)}")

    out.append("derived operator fields:")
    if ops is None:
        out.append("  (operators not computed)")
    else:
        any_field = False
        for b in ops.derived:
            if not b.fields:
                continue
            any_field = True
            where = f"line {b.block.span.line}, " if b.block is not None and b.block.span.line else ""
            per = "once per step" if b.stages == 1 else f"at each of the {b.stages} stages of a step"
            fields = ", ".join(
                f"{f.name} = {expr_text(lines_src, f.node)}"
                + (f" ×{len(f.uses)}" if len(f.uses) > 1 else "")
                for f in b.fields
            )
            out.append(f"  {b.region} ({where}computed {per}): {fields}")
        if not any_field:
            out.append(f"  {_NONE}")

        out.append("computed once (redundant applications):")
        if not ops.redundant:
            out.append(f"  {_NONE}")
        for g in ops.redundant:
            reps = ", ".join(_at(r) for r in g.repeats)
            out.append(f"  {g.name} = {expr_text(lines_src, g.first)} at {_at(g.first)}; "
                       f"again at {reps}")

        out.append("hoisted loop invariants:")
        if not ops.hoisted:
            out.append(f"  {_NONE}")
        for h in ops.hoisted:
            cond = " (inside a condition)" if h.conditional else ""
            out.append(f"  {_at(h.node)} {expr_text(lines_src, h.node)} out of "
                       f"{loop_text(h.level)}{cond}")

    if live is not None:
        dead = [d for d in live.dead if isinstance(d, (ir.Let, ir.Assign, ir.Equation))]
        out.append("skipped statements (they only feed unused values):")
        if not dead:
            out.append(f"  {_NONE}")
        for d in dead:
            out.append(f"  line {d.span.line}: {_stmt_text(lines_src, d)}")
    return "\n".join(out) + "\n"


def _stmt_text(lines: list[str], s: ir.Node) -> str:
    if s.span.line and s.span.line <= len(lines):
        return lines[s.span.line - 1].split("#")[0].strip()
    if isinstance(s, ir.Equation):
        return f"∂{s.target}/∂t = ..."
    return type(s).__name__


__all__ = ["explain"]
