"""The accuracy engine on ppme programs: find scalar expressions that lose bits over the
scene's inputs, rewrite them, and give the rewrite as a text edit.

Each maximal scalar arithmetic expression of a statement (a ``let``, an assignment, an
equation's right side, an output column) is converted to the engine's tree; its leaves
(params, properties, locals, components of positions) get their ranges from the scene
(``ppme_analysis.scene``: param values, initial values, domain extents and interval
propagation through the program, e.g. an overlap ``δ ∈ [0, 2R]``). The search then runs
on those ranges. Expressions with literals carrying units, vectors, differential
operators or reductions are left alone: a rewrite must print back as valid ppme without
changing any dimension.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from fractions import Fraction

from ... import ir

MAXF = 1.7976931348623157e308

_CALLS = {"sqrt": "sqrt", "cbrt": "cbrt", "exp": "exp", "expm1": "expm1", "log": "log",
          "log1p": "log1p", "log2": "log2", "log10": "log10", "pow": "pow",
          "hypot": "hypot", "fma": "fma", "sin": "sin", "cos": "cos", "tan": "tan",
          "asin": "asin", "acos": "acos", "atan": "atan", "atan2": "atan2", "sinh": "sinh",
          "cosh": "cosh", "tanh": "tanh", "abs": "fabs", "fabs": "fabs", "min": "fmin",
          "max": "fmax"}
_BACK = {"fabs": "abs", "fmin": "min", "fmax": "max"}
_RISKY = {"-", "+", "exp", "log", "pow", "sin", "cos", "tan", "sqrt", "cbrt", "atan", "sinh",
          "cosh", "tanh", "asin", "acos", "atan2", "/"}


@dataclass
class Site:
    node: ir.Expr
    tree: tuple
    leaves: dict  # engine variable name -> IR leaf node
    block: ir.Node | None  # enclosing foreach / integrator block
    dims: bool = False  # some leaf carries a physical dimension


@dataclass
class Rewrite:
    line: int
    col: int
    end_line: int
    end_col: int
    original: str
    rewritten: str
    bits_before: float
    bits_after: float
    cost_before: float
    cost_after: float
    ranges: str
    ns_before: float | None = None
    ns_after: float | None = None

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class Report:
    source: str
    path: str
    rewrites: list[Rewrite] = field(default_factory=list)
    problems: list[dict] = field(default_factory=list)

    def new_text(self) -> str:
        lines = self.source.splitlines(keepends=True)
        # apply from the end so earlier positions stay valid
        for r in sorted(self.rewrites, key=lambda r: (r.line, r.col), reverse=True):
            start = _offset(lines, r.line, r.col)
            end = _offset(lines, r.end_line, r.end_col)
            text = "".join(lines)
            text = text[:start] + r.rewritten + text[end:]
            lines = text.splitlines(keepends=True)
        return "".join(lines)

    def diff(self) -> str:
        return "".join(difflib.unified_diff(
            self.source.splitlines(keepends=True), self.new_text().splitlines(keepends=True),
            fromfile=self.path if self.path.startswith("/") else f"a/{self.path}",
            tofile=self.path if self.path.startswith("/") else f"b/{self.path}"))

    def to_json(self) -> dict:
        return {"path": self.path, "rewrites": [r.to_json() for r in self.rewrites],
                "problems": self.problems}


def _offset(lines, line, col) -> int:
    return sum(len(x) for x in lines[: line - 1]) + col - 1


# --------------------------------------------------------------------------- IR -> tree


class _Unsupported(Exception):
    pass


def to_tree(e: ir.Expr, leaves: dict, keys: dict) -> tuple:
    """The engine's tree of a scalar IR expression; raises _Unsupported."""
    if isinstance(e, ir.Num):
        if e.unit is not None:
            raise _Unsupported("literal with a unit")
        return ("num", Fraction(repr(float(e.value))) if isinstance(e.value, float)
                else Fraction(e.value))
    if isinstance(e, (ir.Name, ir.Attr)):
        if isinstance(e, ir.Attr) and not isinstance(e.value, (ir.Name, ir.Attr)):
            raise _Unsupported("attribute of an expression")
        ty = e.ann.get("type")
        kind = getattr(ty, "kind", ty)  # the types pass stores a Type(kind=...) or a str
        if kind not in (None, ir.SCALAR):
            raise _Unsupported("not a scalar")
        text = _leaf_text(e)
        if text in ("time", "step"):
            raise _Unsupported("time-dependent builtin")
        if text not in keys:
            keys[text] = f"v{len(keys)}"
            leaves[keys[text]] = e
        return ("var", keys[text])
    if isinstance(e, ir.Unary):
        if e.op == "-":
            a = to_tree(e.operand, leaves, keys)
            return ("num", -a[1]) if a[0] == "num" else ("neg", a)
        if e.op == "+":
            return to_tree(e.operand, leaves, keys)
        raise _Unsupported(e.op)
    if isinstance(e, ir.BinOp):
        op = {"^": "pow"}.get(e.op, e.op)
        if op not in ("+", "-", "*", "/", "pow"):
            raise _Unsupported(e.op)
        return (op, to_tree(e.left, leaves, keys), to_tree(e.right, leaves, keys))
    if isinstance(e, ir.Call):
        f = _CALLS.get(e.func)
        if f is None:
            raise _Unsupported(e.func)
        args = tuple(to_tree(a, leaves, keys) for a in e.args)
        from .expr import OPS

        if OPS[f] != len(args):
            raise _Unsupported("arity")
        return (f,) + args
    raise _Unsupported(type(e).__name__)


def _leaf_text(e) -> str:
    if isinstance(e, ir.Name):
        return e.id
    return f"{_leaf_text(e.value)}.{e.attr}"


def from_tree(t: tuple, leaves: dict) -> ir.Expr:
    """A ppme IR expression of an engine tree (leaves are copies of the original nodes)."""
    op = t[0]
    if op == "num":
        q = t[1]
        if q < 0:
            return ir.Unary("-", from_tree(("num", -q), leaves))
        if q.denominator == 1:
            return ir.Num(int(q.numerator))
        f = float(q)
        if Fraction(repr(f)) == q:
            return ir.Num(f)
        return ir.BinOp("/", ir.Num(int(q.numerator)), ir.Num(int(q.denominator)))
    if op == "var":
        return _copy(leaves[t[1]])
    if op == "const":
        raise _Unsupported("constant")
    if op == "neg":
        return ir.Unary("-", from_tree(t[1], leaves))
    if op in ("+", "-", "*", "/", "<", "<=", ">", ">=", "==", "!=", "and", "or"):
        return ir.BinOp(op, from_tree(t[1], leaves), from_tree(t[2], leaves))
    if op == "pow":
        return ir.BinOp("^", from_tree(t[1], leaves), from_tree(t[2], leaves))
    if op == "if":
        return ir.IfExp(from_tree(t[1], leaves), from_tree(t[2], leaves),
                        from_tree(t[3], leaves))
    if op in _CALLS.values():
        return ir.Call(_BACK.get(op, op), tuple(from_tree(a, leaves) for a in t[1:]))
    raise _Unsupported(op)


def _copy(n):
    if isinstance(n, ir.Name):
        return ir.Name(n.id)
    return ir.Attr(_copy(n.value), n.attr)


# --------------------------------------------------------------------------- sites


def _risky(t) -> bool:
    from .expr import free_vars, subterms

    if len(free_vars(t)) == 0:
        return False
    return any(s[0] in _RISKY for _, s in subterms(t)) and any(
        s[0] in ("-", "+") or s[0] in ("exp", "log", "pow", "sin", "cos", "tan", "sqrt")
        for _, s in subterms(t))


def _exprs_of(stmt):
    if isinstance(stmt, (ir.Let, ir.Assign)):
        yield stmt.value
    elif isinstance(stmt, ir.Equation):
        yield stmt.rhs
    elif isinstance(stmt, ir.Output):
        for c in stmt.columns:
            yield c.value


def _bodies(stmt):
    if isinstance(stmt, ir.If):
        yield from (("same", s) for s in stmt.body + stmt.orelse)
    elif isinstance(stmt, (ir.Foreach, ir.Integrate)):
        yield from (("new", s) for s in stmt.body)
    elif isinstance(stmt, ir.Every):
        yield from (("same", s) for s in stmt.body)


def candidate_sites(ctx) -> list[Site]:
    """Scalar expressions worth sampling (cheap: no sampling, no heavy import)."""
    prog = ctx.program
    if prog is None:
        return []
    sites: list[Site] = []
    stack = []
    for d in prog.decls:
        if isinstance(d, (ir.Init, ir.Timeloop)):
            stack.extend((s, None) for s in reversed(d.body))
    while stack:
        stmt, block = stack.pop()
        for e in _exprs_of(stmt):
            _collect(e, block, sites)
        kids = list(_bodies(stmt))
        for kind, s in reversed(kids):
            stack.append((s, stmt if kind == "new" else block))
    return sites


def _collect(e, block, sites):
    if not isinstance(e, ir.Expr):
        return
    leaves: dict = {}
    try:
        t = to_tree(e, leaves, {})
    except (_Unsupported, KeyError, ValueError, TypeError):
        for c in e.children():
            _collect(c, block, sites)
        return
    if _risky(t) and e.span.line:
        dims = any(_has_dim(n) for n in leaves.values())
        sites.append(Site(e, t, leaves, block, dims))


def _has_dim(n) -> bool:
    d = n.ann.get("dim")
    try:
        return d is not None and not d.dimensionless
    except AttributeError:
        return False


# --------------------------------------------------------------------------- ranges


def site_ranges(scene, site: Site) -> dict:
    """Per engine variable [lo, hi] from the scene; unbounded ends become the largest
    doubles (the sampler covers them)."""
    env = {}
    b = site.block
    try:
        if isinstance(b, ir.Integrate):
            env.update(scene.ranges(b.set))  # bare property names of the integrated set
        if isinstance(b, ir.Foreach) and b.set in getattr(scene, "sets", {}):
            env.update(scene._particle_env(scene.sets[b.set], b.var))
        if b is not None:
            env.update(scene.local_ranges(b, env))
    except Exception:  # the scene cannot bound this block: fall back to every double
        pass
    out = {}
    for name, leaf in site.leaves.items():
        lo, hi = -MAXF, MAXF
        try:
            r = scene.interval(leaf, env)
            if hasattr(r, "lo"):
                lo = max(-MAXF, float(r.lo)) if math.isfinite(r.lo) else -MAXF
                hi = min(MAXF, float(r.hi)) if math.isfinite(r.hi) else MAXF
        except Exception:
            pass
        out[name] = [lo, hi]
    return out


# --------------------------------------------------------------------------- checking


def analyse(ctx, sites, threshold=2.0, budget=None, options=None, measure=False,
            quick_points=64):
    """(site, Result) for each site whose error exceeds ``threshold`` and that the
    search improves by at least a bit, within the cost budget."""
    try:
        from ... import scene as scene_mod

        scene = scene_mod.evaluate(ctx)
    except Exception:
        scene = None
    options = dict(options or {})
    out = []
    for site in sites:
        try:
            found = _analyse_site(site, scene, threshold, budget, options, measure,
                                  quick_points)
        except (ValueError, ArithmeticError, RecursionError, KeyError):
            continue  # an expression the engine cannot model is left alone
        if found is not None:
            out.append(found)
    return out


def _analyse_site(site, scene, threshold, budget, options, measure, quick_points):
    from .errors import bits
    from .sampling import sample
    from .search import Search, measure_front

    ranges = site_ranges(scene, site) if scene is not None else {
        n: [-MAXF, MAXF] for n in site.leaves}
    quick = sample(site.tree, None, quick_points, ranges=ranges)
    if len(quick) == 0:
        return None
    if float(bits(quick.values(site.tree), quick.truth).mean()) <= threshold:
        return None
    # a branch threshold on a dimensional input would need a unit: no regimes there
    s = Search(site.tree, None, ranges=ranges, regimes=not site.dims, **options)
    r = s.run()
    # in a program the cheaper of two nearly equal rewrites is the better one
    r = _within(r, budget, allow_if=not site.dims)
    if r.bits_after > r.bits_before - 1.0:
        return None
    if measure:
        measure_front(r, s.test.columns)
    return site, r, ranges


def _within(r, budget, allow_if=True):
    """The best front member whose cost is within ``budget`` x the original's (and
    without branches when thresholds would need units)."""
    from .expr import subterms

    ok = [a for a in r.front
          if (budget is None or a.cost <= budget * r.cost_before)
          and (allow_if or not any(s[0] == "if" for _, s in subterms(a.expr)))]
    if not ok:
        r.best, r.bits_after, r.cost_after = r.original, r.bits_before, r.cost_before
        return r
    top = min(a.bits for a in ok)
    tol = max(0.25, 0.05 * top)  # as accurate as the best: take the cheapest
    best = min((a for a in ok if a.bits <= top + tol), key=lambda a: (a.cost, a.bits))
    r.best, r.bits_after, r.cost_after, r.max_bits_after = best.expr, best.bits, best.cost, best.max_bits
    return r


def _describe(ranges, leaves) -> str:
    from .sampling import describe_ranges

    return describe_ranges({_leaf_text(leaves[k]): v for k, v in ranges.items()})


def find_rewrites(data, path, threshold=2.0, budget=None, options=None, measure=False):
    """``ppme-opt --accuracy``: the rewrites of one program, with their figures."""
    from ...pipeline import check
    from ...syntax.printer import expr_to_source

    ctx = check(data, path, stop_after="liveness")
    text = ctx.source
    report = Report(text, path)
    for d in ctx.diagnostics:
        if d.severity == "error":
            report.problems.append({"code": d.code, "message": d.message,
                                    "line": d.span.line, "column": d.span.col})
    if ctx.program is None:
        return report
    for site, r, ranges in analyse(ctx, candidate_sites(ctx), threshold, budget, options,
                                   measure):
        try:
            new = expr_to_source(from_tree(r.best, site.leaves))
        except _Unsupported:
            continue
        sp = site.node.span
        report.rewrites.append(Rewrite(
            sp.line, sp.col, sp.end_line, sp.end_col, expr_to_source(site.node), new,
            r.bits_before, r.bits_after, r.cost_before, r.cost_after,
            _describe(ranges, site.leaves), r.ns_before, r.ns_after))
    return report


def check_sites(ctx, sites) -> None:
    """The pipeline pass: one A001 finding per improvable expression, with its fix."""
    from ...diagnostics import Fix, TextEdit
    from ...syntax.printer import expr_to_source
    from . import AccuracyLoss

    cfg = ctx.config.get("accuracy", {}) if isinstance(ctx.config, dict) else {}
    options = {"n_train": 128, "n_test": 256, "iterations": 3,
               "time_budget": float(cfg.get("time", 3.0))}
    found = []
    for site, r, ranges in analyse(ctx, sites, float(cfg.get("threshold", 2.0)),
                                   cfg.get("budget"), options):
        try:
            new = expr_to_source(from_tree(r.best, site.leaves))
        except _Unsupported:
            continue
        fix = Fix(f"rewrite to {new}", (TextEdit(site.node.span, new),), safe=False)
        ctx.report(AccuracyLoss(site.node.span, bits=r.bits_before, after=r.bits_after,
                                fixes=(fix,), data={"rewrite": new,
                                                    "cost_before": r.cost_before,
                                                    "cost_after": r.cost_after,
                                                    "ranges": _describe(ranges, site.leaves)}))
        found.append(new)
    ctx.facts["accuracy"] = found
