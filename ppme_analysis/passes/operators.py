"""Pass "operators": operator applications, redundant work, loop invariants (the O family).

What it records (``ctx.facts["operators"]``, an :class:`OperatorFacts`) for the code
generator and ``ppme-lint --explain-scene``:

* ``derived``: per integrator block (and per top-level region for applications outside
  integrators) the *derived fields*: every application of a differential operator
  (∇², ∇, ∇·, ∂/∂x), once per distinct operand field, with the name the code generator
  gives it (``lap_U``, ``grad_p``, ``div_v``, ``dU_dx``; unique in the scene and never a
  name the program declares). Every ``Diff`` node carries
  ``ann["derived"]`` = the name of its field. Fields are per stage: an rk4 block evaluates
  them 4 times a step (``stages``), each time at that stage's state; leapfrog and verlet
  apply their equations in order, so an equation writing ``U`` between two ``∇²U`` makes
  the second a new field (``lap_U_2``).
* ``redundant``: structurally equal applications (IR nodes compare equal ignoring spans) of
  an operator or of an expensive pure function (sqrt, norm, exp, log, pow, trig, hypot,
  cbrt, ...) within one stage / one loop iteration, with no write in between to anything
  they read, and available on every path (an application in one branch of an ``if`` does
  not make a later one redundant). Reported as O001 (operator) / O002 (function) with the
  place of the first application; the repeated calls carry ``ann["derived"]`` = the local
  the code generator computes once.
* ``hoisted``: loop-invariant expressions inside particle loops, neighbour loops, the
  implicit per-particle loop of an integrator block and reductions (O003, info). The
  largest subexpression that reads nothing bound or written inside a loop is hoisted out
  of the outermost loop it does not depend on; the node carries ``ann["hoist"]`` (a
  :class:`Hoist`).

Threshold for hoisting: an invariant is recorded only when it costs at least
``HOIST_MIN_COST`` = 2 operations, counting each arithmetic, comparison or vector operation
and cheap call as 1, an expensive function or a non-integer power as 8, a reduction or an
operator as 20, and a unary sign or an all-literal subexpression (``1/2``, ``sin(30 [deg])``,
folded by the compiler) as 0. So ``2 R`` or ``rc²`` (one multiply) stay where they are, as
LLVM would hoist them anyway, while ``m m/(m+m)`` or ``sqrt(T0 / t)`` are hoisted.
Invariants in ``init`` (which runs once) are recorded but not reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import attrgetter

from .. import ir
from ..diagnostics import INFO, WARNING, Rule
from . import Context, Pass
from .liveness import (
    _BIG_COST,
    _DIFF_F,
    _EXPENSIVE_COST,
    _EXPR_KIDS,
    _HOIST_F,
    _HOIST_MIN_COST,
    _IMPURE_F,
    _INTEREST_F,
    _OP_IMPURE,
    _READS_F,
    EXPENSIVE_FUNCS,
    SceneModel,
    _small_int,
    expr_children,
    expr_walk,
    no_gc,
    scene_model,
    subtree_reads,
)

# defined next to the scene model, whose one walk over the expressions summarises them
EXPENSIVE = EXPENSIVE_FUNCS
IMPURE = _OP_IMPURE
HOIST_MIN_COST = _HOIST_MIN_COST
DIFF_SYMBOL = {"lap": "∇²", "grad": "∇", "div": "∇·", "partial": "∂"}
_UNSEEN = object()  # (an argument not given)
_binding_name = attrgetter("name")
STAGES = {"rk4": 4, "euler": 1, "leapfrog": 1, "verlet": 1}


# --------------------------------------------------------------------------- rules


class RedundantOperator(Rule):
    code = "O001"
    name = "redundant-operator"
    severity = WARNING
    template = (
        "'{expr}' is applied again to the same operand with nothing written in between "
        "(first at line {line}, column {col}); it is computed once as '{derived}'"
    )
    doc = """A differential operator (∇², ∇, ∇·, ∂/∂x) applied more than once to the same
operand within one integrator stage (or one loop iteration), with no write to the operand
in between. Each application costs a pass over every particle's neighbours; the code
generator computes the field once (the derived field named in the message), so write it
once too, e.g. with a `let`. Across the equations of an euler or rk4 block nothing is
written until the stage ends; leapfrog and verlet write each equation's target in turn.

Bad:
    rk4 c:
        ∂U/∂t = Du ∇²U + ∇²U V
        ∂V/∂t = Dv ∇²V - ∇²U V       # ∇²U again

Good:
    rk4 c:
        let lapU = ∇²U
        ∂U/∂t = Du lapU + lapU V
        ∂V/∂t = Dv ∇²V - lapU V
"""


class RedundantCall(Rule):
    code = "O002"
    name = "redundant-call"
    severity = WARNING
    template = (
        "'{expr}' is computed again with the same arguments and nothing written in between "
        "(first at line {line}, column {col}); it is computed once as '{derived}'"
    )
    doc = """An expensive pure function (sqrt, cbrt, exp, log, pow, hypot, trigonometric and
hyperbolic functions, norm, normalize, or a non-integer power) applied twice to the same
arguments in one loop iteration or stage, with nothing they read written in between and
the first application on every path to the second. random(), gauss() and extern
functions are never merged.

Bad:
    foreach q in neighbours(p, nb):
        let n = (p.pos - q.pos) / norm(p.pos - q.pos)
        let δ = 2 R - norm(p.pos - q.pos)

Good:
    foreach q in neighbours(p, nb):
        let r = norm(p.pos - q.pos)
        let n = (p.pos - q.pos) / r
        let δ = 2 R - r
"""


class LoopInvariant(Rule):
    code = "O003"
    name = "loop-invariant"
    severity = INFO
    template = "'{expr}' does not change inside {loop}: it will be hoisted out of it"
    doc = """An expression inside a particle loop, a neighbour loop, an integrator block or a
reduction that reads nothing bound or written inside the loop (only params, constants,
outer locals, or the outer particle inside a neighbour loop). The code generator computes
it once, outside the loop. Reported as information for the loops of the `timeloop` (they
run every step; invariants in `init` are hoisted too, silently); invariants cheaper than
two operations (`2 R`, `rc²`) are left alone, and all-literal parts (`1/2`) are folded.

Example (hoisted out of `foreach p in grains`):
    foreach p in grains:
        foreach q in neighbours(p, nb):
            let meff = m m / (m + m)
"""


# --------------------------------------------------------------------------- facts


@dataclass
class DerivedField:
    """One field the code generator computes once per stage: ``name = op(operand)``."""

    name: str
    node: ir.Diff  # the first application
    op: str
    axis: str | None
    set: str | None  # the set whose properties the operand reads
    props: tuple[str, ...]  # the properties the operand reads
    uses: list = field(default_factory=list)  # every Diff node that reads this field


@dataclass
class DerivedBlock:
    """The derived fields of one integrator block (or of a region outside integrators)."""

    block: ir.Node | None = field(repr=False)  # the Integrate node; None outside integrators
    region: str  # "rk4 c", "timeloop", "init"
    method: str | None
    set: str | None
    stages: int  # evaluations per time step; each evaluation recomputes the fields
    fields: list[DerivedField] = field(default_factory=list)

    @property
    def pairs(self) -> list[tuple[str, ir.Diff]]:
        return [(f.name, f.node) for f in self.fields]


@dataclass
class RedundantGroup:
    kind: str  # "operator" | "call"
    name: str  # the derived field / local computed once
    first: ir.Expr
    repeats: list = field(default_factory=list)


@dataclass
class Hoist:
    node: ir.Expr
    level: ir.Node = field(repr=False)  # the outermost loop it moves out of
    inner: ir.Node = field(repr=False)  # the innermost loop it is in (Foreach/Integrate/Reduction)
    cost: int
    conditional: bool  # inside an if/every within that loop: hoisting evaluates it anyway


@dataclass
class OperatorFacts:
    derived: list[DerivedBlock] = field(default_factory=list)
    redundant: list[RedundantGroup] = field(default_factory=list)
    hoisted: list[Hoist] = field(default_factory=list)

    def __getitem__(self, key: str):  # facts["operators"]["derived"] works too
        return getattr(self, key)

    def fields_of(self, block: ir.Node) -> list[tuple[str, ir.Diff]]:
        for b in self.derived:
            if b.block is block:
                return b.pairs
        return []


# --------------------------------------------------------------------------- helpers


def expr_text(lines: list[str], node: ir.Node) -> str:
    """The source text of an expression (one line), or a plain rendering."""
    sp = node.span
    if sp.line and sp.line == sp.end_line:
        if sp.line <= len(lines):
            t = lines[sp.line - 1][sp.col - 1 : sp.end_col - 1]
            if t.strip():
                return t.strip()
    return render(node)


def render(n: ir.Node) -> str:
    """A compact rendering of an expression (for nodes without a span)."""
    try:
        return _render(n)
    except RecursionError:  # a hand-built, absurdly deep tree
        return type(n).__name__


def _render(n: ir.Node) -> str:
    if isinstance(n, ir.Num):
        v = n.value
        s = repr(int(v)) if isinstance(v, float) and v.is_integer() else repr(v)
        if n.unit is not None:
            s += " [" + " ".join(f"{u}^{e}" if e != 1 else u for u, e in n.unit.terms) + "]"
        return s
    if isinstance(n, ir.Name):
        return n.id
    if isinstance(n, ir.Attr):
        return f"{_render(n.value)}.{n.attr}"
    if isinstance(n, ir.Unary):
        return f"{n.op}{' ' if n.op == 'not' else ''}{_render(n.operand)}"
    if isinstance(n, ir.BinOp):
        return f"({_render(n.left)} {n.op} {_render(n.right)})"
    if isinstance(n, ir.Call):
        return f"{n.func}(" + ", ".join(_render(a) for a in n.args) + ")"
    if isinstance(n, ir.Diff):
        if n.op == "partial":
            return f"∂{_render(n.operand)}/∂{n.axis}"
        return DIFF_SYMBOL.get(n.op, n.op) + _render(n.operand)
    if isinstance(n, ir.Reduction):
        if n.expr is None:
            return f"{n.op}({n.var} in {n.set})"
        return f"{n.op}({_render(n.expr)} for {n.var} in {n.set})"
    if isinstance(n, ir.IfExp):
        return f"({_render(n.then)} if {_render(n.cond)} else {_render(n.orelse)})"
    return type(n).__name__


def loop_text(node: ir.Node) -> str:
    line = f" (line {node.span.line})" if node.span.line else ""
    if isinstance(node, ir.Foreach):
        if node.neighbours_of is not None:
            nl = f", {node.nlist}" if node.nlist else ""
            return f"'foreach {node.var} in neighbours({node.neighbours_of}{nl})'{line}"
        return f"'foreach {node.var} in {node.set}'{line}"
    if isinstance(node, ir.Integrate):
        return f"'{node.method} {node.set}'{line}"
    if isinstance(node, ir.Reduction):
        return f"'{node.op}(... for {node.var} in {node.set})'{line}"
    return type(node).__name__


class _Info:
    __slots__ = ("key", "reads", "dep", "pure", "cost", "literal", "diff")

    def __init__(self, key, reads, dep, pure, cost, literal, diff):
        self.key = key  # structural key (equal keys: equal nodes, spans ignored)
        self.reads = reads  # frozenset of symbols
        self.dep = dep  # innermost binding level read (-1: none)
        self.pure = pure
        self.cost = cost
        self.literal = literal  # only literals: the compiler folds it
        self.diff = diff  # contains a differential operator


class _LazyInfo:
    """An _Info whose structural key and reads are computed when first asked for."""

    __slots__ = ("_ops", "_node", "dep", "pure", "cost", "literal", "diff")

    def __init__(self, ops, node, dep, pure, cost, literal, diff):
        self._ops, self._node = ops, node
        self.dep, self.pure, self.cost, self.literal, self.diff = dep, pure, cost, literal, diff

    @property
    def key(self):
        return self._ops._key(self._node)

    @property
    def reads(self):
        return subtree_reads(self._node, self._ops.m)


class _Entry:
    __slots__ = ("node", "reads", "stamp", "group", "derived", "skey", "bucket")

    def __init__(self, node, reads, stamp, derived=None):
        self.node = node
        # what the value reads (None: subtree_reads(node), computed when first needed:
        # most values are never looked up again) and the write clock when it was computed
        self.reads = reads
        self.stamp = stamp
        self.group: RedundantGroup | None = None
        self.derived = derived  # DerivedField for field entries
        # calls and powers (see _Operators._repeat_key): the structural key (None until
        # needed) and the bucket the entry is kept in
        self.skey = None
        self.bucket = None


# --------------------------------------------------------------------------- the pass


class OperatorsPass(Pass):
    name = "operators"
    requires = ("parse",)
    provides = "facts['operators']: derived fields, redundant applications, hoisted invariants"

    def apply(self, ctx: Context) -> None:
        with no_gc():
            model = scene_model(ctx)
        if model is None:
            return
        walker = _Operators(ctx, model)
        try:
            with no_gc():
                try:
                    walker.run()
                finally:
                    ctx.facts["operators"] = walker.facts
                    # the walk's tables (structural keys, available values) go while the
                    # collector is off, so the collection after the pass does not walk them
                    walker.__dict__.clear()
        except RecursionError:  # absurdly deep statement nesting: report what we have
            pass


class _Operators:
    def __init__(self, ctx: Context, model: SceneModel):
        self.ctx = ctx
        self.m = model
        self.facts = OperatorFacts()
        self.intern: dict[tuple, int] = {}
        self.keys: dict[int, int] = {}  # id(node) -> its structural key (see _key)
        self.num_keys: dict = {}  # a number literal's value -> the key of ("N", value, None)
        self.bound: dict[frozenset, tuple] = {}  # a name's symbols -> the bindings in them
        # a name's symbols -> (its name or property, Name or Attr, p of p.U, its key)
        self.leaf_keys: dict[frozenset, tuple] = {}
        self.frames: list[ir.Node] = []
        self.if_depths: list[int] = []
        self.ver: dict[tuple, int] = {}  # symbol -> clock of its last write
        self.clock = 0
        self.avail: dict[tuple, _Entry] = {}
        # the available calls and powers, by _bucket: one _Entry, or a dict structural key
        # -> _Entry once a second value falls in the bucket (see _repeat_key)
        self.buckets: dict[tuple, _Entry | dict] = {}
        self.scopes: list[list] = []
        self.block: DerivedBlock | None = None
        self.block_scope = 0  # index in self.scopes of the current block's scope
        self.region_blocks: dict[str, DerivedBlock] = {}
        self.region = ""
        self.used_names = self._program_names()
        self.call_count: dict[str, int] = {}
        self.lines = ctx.source.split("\n")

    def _program_names(self) -> set:
        m = self.m
        names = set(m.params) | set(m.sets) | set(m.nlists) | set(m.contacts) | set(m.externs)
        for props in m.props.values():
            names |= set(props)
        names.update(map(_binding_name, m.bindings))  # (one per let: no Python loop)
        return names

    # ---- driver
    def run(self) -> None:
        for d in self.m.program.decls:
            if isinstance(d, ir.Init):
                self._region("init", d.body)
        for d in self.m.program.decls:
            if isinstance(d, ir.Timeloop):
                self._region("timeloop", d.body)

    def _region(self, name: str, body) -> None:
        # each region starts afresh: a time step sees nothing computed in the previous one
        self.ver.clear()
        self.avail.clear()
        self.buckets.clear()
        self.region = name
        self.block = None
        self.scopes = [[]]
        self.block_scope = 0
        self._block(body)

    # ---- availability (a value computed earlier, not killed by a write since)
    # A write bumps the clock and records when each symbol was last written
    # (``self.ver``); a value stays valid while nothing it reads was written after it
    # was computed (its ``stamp``).
    def _valid(self, e: _Entry) -> bool:
        reads = e.reads
        if reads is None:
            reads = e.reads = subtree_reads(e.node, self.m)
        last = self.ver
        stamp = e.stamp
        return all(last.get(s, -1) < stamp for s in reads if s[0] != "pvar")

    def _lookup(self, key) -> _Entry | None:
        e = self.avail.get(key)
        if e is not None and self._valid(e):
            return e
        return None

    def _add(self, key, node, reads, derived=None, scope: int = -1) -> _Entry:
        e = _Entry(node, reads, self.clock, derived)
        self.avail[key] = e
        self.scopes[scope].append(key)
        return e

    def _bump(self, syms) -> None:
        if syms:
            last = self.ver
            t = self.clock
            for s in syms:
                last[s] = t
            self.clock = t + 1

    def _scoped(self, fn, *args) -> None:
        # values computed inside a branch or a loop body are not available after it
        self.scopes.append([])
        try:
            fn(*args)
        finally:
            for k in self.scopes.pop():
                if k.__class__ is _Entry:  # a call or a power: see _repeat_key
                    st = self.buckets.get(k.bucket)
                    if st is k:
                        del self.buckets[k.bucket]
                    elif st is not None and st.__class__ is not _Entry:
                        st.pop(k.skey, None)
                else:
                    self.avail.pop(k, None)

    # ---- statements
    # A let writes only its own new local, and every read of that local comes after the
    # let in this walk (a read before it, or in its own value, names another binding), so
    # no value computed before the let reads it: a let never moves the write clock. A let
    # whose value holds nothing to merge nor to hoist (the scene model's summary says so)
    # needs no visit at all; that is most statements.
    def _block(self, stmts) -> None:
        expr_info = self.m.expr_info
        for s in stmts:
            if s.__class__ is _Let:  # the most common statement: _stmt inline
                value = s.value
                summary = expr_info.get(id(value))
                if summary is None or summary[2] & _INTEREST_F:
                    self._expr(value, summary)
            else:
                self._stmt(s)

    def _stmt(self, s) -> None:
        m = self.m
        if isinstance(s, ir.Let):
            self._expr(s.value)  # (no write clock: see _block)
        elif isinstance(s, ir.Assign):
            self._expr(s.value)
            self._bump(m.writes.get(id(s), ()))
        elif isinstance(s, ir.If):
            self._expr(s.cond)
            self.if_depths.append(len(self.frames))
            self._scoped(self._block, s.body)
            self._scoped(self._block, s.orelse)
            self.if_depths.pop()
        elif isinstance(s, ir.Every):
            self._expr(s.interval)
            self.if_depths.append(len(self.frames))
            self._scoped(self._block, s.body)
            self.if_depths.pop()
        elif isinstance(s, ir.Foreach):
            self.frames.append(s)
            # the body runs again and again: what it writes is stale at its start
            self._bump(m.frame_writes.get(id(s), ()))
            self._scoped(self._block, s.body)
            self.frames.pop()
        elif isinstance(s, ir.Integrate):
            self._integrate(s)
        elif isinstance(s, ir.Output):
            for c in s.columns:
                self._expr(c.value)

    def _integrate(self, s: ir.Integrate) -> None:
        m = self.m
        outer_block = self.block
        self.block = DerivedBlock(s, f"{s.method} {s.set}", s.method, s.set,
                                  STAGES.get(s.method, 1))
        self.facts.derived.append(self.block)
        self.frames.append(s)
        self._bump(m.frame_writes.get(id(s), ()))  # each stage sees the previous one's writes
        outer_scope = self.block_scope

        def stage():
            self.block_scope = len(self.scopes) - 1
            eqs = []
            for st in s.body:
                if isinstance(st, ir.Equation):
                    eqs.append(st)
                else:
                    self._stmt(st)
            in_order = s.method in ("leapfrog", "verlet")
            for st in eqs:
                self._expr(st.rhs)
                if in_order:  # each equation sees the values already updated
                    self._bump(m.writes.get(id(st), ()))
            if not in_order:  # euler / rk4: every right side at the stage's state
                for st in eqs:
                    self._bump(m.writes.get(id(st), ()))

        self._scoped(stage)
        self.frames.pop()
        self.block = outer_block
        self.block_scope = outer_scope

    # ---- expressions
    def _info(self, e) -> dict:
        """Post-order, without recursion: structural key, reads, cost, purity."""
        m = self.m
        sym, unresolved, externs = m.sym, m.unresolved, m.externs
        out: dict[int, _Info] = {}
        intern = self.intern
        bindings = m.bindings
        empty = frozenset()
        kids_of = _EXPR_KIDS
        Attr = ir.Attr
        # (node, None) on the way down; (node, its children) on the way up
        stack = [(e, None)]
        while stack:
            n, kids = stack.pop()
            t = type(n)
            if kids is None:
                if t is Attr and id(n) in sym:
                    stack.append((n, ()))
                    continue  # a property access is a leaf
                f = kids_of.get(t)
                kids = f(n) if f is not None else expr_children(n)
                stack.append((n, kids))
                for c in kids:
                    stack.append((c, None))
                continue
            syms = sym.get(id(n))
            if syms is not None:  # a name or a property access: a leaf
                dep = -1
                for x in syms:
                    if x[0] == "pvar" or x[0] == "local":
                        lv = bindings[x[1]].level
                        if lv > dep:
                            dep = lv
                # which binding a name stands for is part of its identity: `p.v` of a
                # reduction over set a is not `p.v` of a reduction over set b
                bound = tuple(x[1] for x in syms if x[0] == "pvar" or x[0] == "local")
                if t is Attr:
                    tag = ("a", n.attr, n.value.id, bound)
                else:
                    tag = ("n", n.id, bound)
                key = intern.setdefault(tag, len(intern))
                out[id(n)] = _Info(key, syms, dep, True, 0, False, False)
                continue
            pure, diff, cost, dep = True, False, 0, -1
            reads = empty
            keys = []
            for c in kids:
                k = out.get(id(c))
                if k is None:
                    continue
                keys.append(k.key)
                pure = pure and k.pure
                diff = diff or k.diff
                cost += k.cost
                if k.dep > dep:
                    dep = k.dep
                if k.reads:
                    reads = k.reads if not reads else reads | k.reads
            if t is ir.Num:
                tag = ("N", n.value, (n.unit.terms, n.unit.scale) if n.unit else None)
            elif t is ir.Name:
                tag = ("n", n.id)
                if id(n) in unresolved:
                    pure = False  # unknown: never merged nor hoisted
            elif t is ir.BinOp:
                tag = ("b", n.op, *keys)
                cost += _EXPENSIVE_COST if n.op == "^" and not _small_int(n.right) else 1
            elif t is ir.Attr:
                tag = ("a", n.attr, *keys)
            elif t is ir.Unary:
                tag = ("u", n.op, *keys)
                cost += 1 if n.op == "not" else 0
            elif t is ir.Call:
                tag = ("c", n.func, *keys)
                if n.func in IMPURE or n.func in externs:
                    pure = False
                    cost += _EXPENSIVE_COST
                elif n.func in EXPENSIVE:
                    cost += _EXPENSIVE_COST
                else:
                    cost += 1
            elif t is ir.Diff:
                tag = ("d", n.op, n.axis, *keys)
                cost += _BIG_COST
                diff = True
            elif t is ir.Reduction:
                tag = ("r", n.op, n.var, n.set, *keys)
                cost += _BIG_COST
                own = ("pvar", m.uid_of.get(id(n), -1))
                if own in reads:
                    reads = reads - {own}
                    dep = max((bindings[x[1]].level for x in reads if x[0] in ("pvar", "local")),
                              default=-1)
            elif t is ir.IfExp:
                tag = ("i", *keys)
                cost += 1
            else:
                tag = ("?", id(n))
            key = intern.setdefault(tag, len(intern))
            literal = pure and not diff and not reads and t is not ir.Reduction
            if literal:
                cost = 0
            out[id(n)] = _Info(key, reads, dep, pure, cost, literal, diff)
        return out

    def _expr(self, e, summary=_UNSEEN) -> None:
        """Track the applications and invariants of one expression; ``summary``: its
        ``expr_info`` entry when the caller looked it up already."""
        if e is None:
            return
        m = self.m
        if summary is _UNSEEN:
            summary = m.expr_info.get(id(e))
        if summary is None:  # not summarised when the model was built
            self._expr_walk(e)
            return
        if not summary[2] & _INTEREST_F:
            return  # nothing to merge nor to hoist in it
        op_info = m.op_info
        externs = m.externs
        d = len(self.frames)
        # pre-order over the parts of interest: node, whether its parent is hoisted,
        # enclosing reductions (the same visit as _expr_walk, less the parts that hold
        # neither a tracked application nor a possible invariant)
        stack = [(e, False, ())]
        while stack:
            n, parent_hoisted, reds = stack.pop()
            cost, dep, f = op_info[id(n)]
            if cost == 0 and not f & _DIFF_F:
                continue  # a literal: nothing to hoist or merge in it
            level = None
            if f & _HOIST_F:  # (the tests of _hoist_level before its loop: see _HOIST_F)
                # the outermost enclosing loop it does not depend on, if the innermost
                k = dep + 1
                if k < d:
                    reads = subtree_reads(n, m)
                    fw = m.frame_writes
                    while k < d and reads & fw.get(id(self.frames[k]), frozenset()):
                        k += 1
                if k <= d + len(reds) - 1:
                    level = k
                    if not parent_hoisted:
                        self._hoist(n, cost, level, d, reds)
            t = type(n)
            if t is _Call:
                # an expensive pure call that reads something (else the compiler folds it)
                if (n.func in EXPENSIVE and n.func not in externs and not f & _IMPURE_F
                        and f & (_DIFF_F | _READS_F)
                        and self._repeat_key(n, True, None, None)):
                    continue  # a repeat: its parts are part of the repeat
            elif t is _BinOp:
                if (n.op == "^" and not f & _IMPURE_F and f & (_DIFF_F | _READS_F)
                        and not _small_int(n.right)
                        and self._repeat_key(n, False, None, None)):
                    continue
            elif t is _Diff:
                if self._diff(n, self._lazy_info(n, cost, dep, f)):
                    continue
            hoisted = level is not None
            if t is _BinOp:  # (children pushed last to first: popped in source order)
                c = n.right
                if id(c) in op_info:
                    stack.append((c, hoisted, reds))
                c = n.left
                if id(c) in op_info:
                    stack.append((c, hoisted, reds))
                continue
            inner_reds = reds + (n,) if t is ir.Reduction else reds
            for c in reversed(expr_children(n)):
                if id(c) in op_info:
                    stack.append((c, hoisted, inner_reds))

    def _lazy_info(self, n, cost: int, dep: int, f: int) -> "_Info":
        """The full _Info of a summarised node (structural key and reads on demand)."""
        pure = not f & _IMPURE_F
        diff = bool(f & _DIFF_F)
        literal = pure and not diff and not f & _READS_F and type(n) is not ir.Reduction
        return _LazyInfo(self, n, dep, pure, cost, literal, diff)

    def _key(self, n) -> int:
        """The structural key of a summarised node: the key _info gives it."""
        k = self.keys.get(id(n))
        if k is None:
            k = self.keys[id(n)] = self._k(n)
        return k

    def _k(self, n) -> int:
        t = n.__class__
        if t is _BinOp:  # the most common inner node first
            left = n.left
            if left.__class__ is _Name:  # a name read before with these symbols, inline
                syms = self.m.sym.get(id(left))
                known = self.leaf_keys.get(syms) if syms is not None else None
                if known is not None and known[0] == left.id and known[1] is _Name:
                    lk = known[3]
                else:
                    lk = self._k(left)
            else:
                lk = self._k(left)
            r = n.right
            if r.__class__ is _Num and r.unit is None:  # x^2, x/2: the number inline
                # the key of ("N", value, None), by value (a dict compares keys as the
                # tuple compares its items, so 2 and 2.0 share one, as there)
                rk = self.num_keys.get(r.value)
                if rk is None:
                    intern = self.intern
                    rk = self.num_keys[r.value] = intern.setdefault(("N", r.value, None), len(intern))
            else:
                rk = self._k(r)
            intern = self.intern
            return intern.setdefault(("b", n.op, lk, rk), len(intern))
        if t is _Name or t is _Attr:
            syms = self.m.sym.get(id(n))
            if syms is not None:
                # the key of a name (property access) read before with these symbols
                word = n.id if t is _Name else n.attr
                known = self.leaf_keys.get(syms)
                if known is not None and known[0] == word and known[1] is t and (
                        t is _Name or known[2] == n.value.id):
                    return known[3]
                # which binding a name stands for is part of its identity (see _info)
                bound = self.bound.get(syms)
                if bound is None:
                    bound = self.bound[syms] = tuple(
                        [x[1] for x in syms if x[0] == "pvar" or x[0] == "local"])
                if t is _Attr:
                    tag = ("a", n.attr, n.value.id, bound)
                else:
                    tag = ("n", n.id, bound)
                intern = self.intern
                k = intern.setdefault(tag, len(intern))
                self.leaf_keys[syms] = (word, t, n.value.id if t is _Attr else None, k)
                return k
            if t is _Name:
                tag = ("n", n.id)
            else:
                tag = ("a", n.attr, self._k(n.value))
        elif t is _Num:
            tag = ("N", n.value, (n.unit.terms, n.unit.scale) if n.unit else None)
        elif t is _Call:
            args = n.args
            if len(args) == 1:  # sqrt(x): no list of one
                tag = ("c", n.func, self._k(args[0]))
            else:
                tag = ("c", n.func, *[self._k(c) for c in args])
        elif t is _Unary:
            tag = ("u", n.op, self._k(n.operand))
        else:
            kids = [self._k(c) for c in expr_children(n)]
            if t is _Diff:
                tag = ("d", n.op, n.axis, *kids)
            elif t is ir.Reduction:
                tag = ("r", n.op, n.var, n.set, *kids)
            elif t is ir.IfExp:
                tag = ("i", *kids)
            else:
                tag = ("?", id(n))
        intern = self.intern
        return intern.setdefault(tag, len(intern))

    def _expr_walk(self, e) -> None:
        # An expression the scene model could not summarise (a hand-built tree deeper
        # than recursion allows, or one with removed(...)): the same visit, with the
        # information of every node computed here (_info) instead of in the model's walk.
        if e is None:
            return
        info = self._info(e)
        d = len(self.frames)
        # pre-order: node, whether its parent is hoisted, enclosing reductions
        stack = [(e, False, ())]
        candidates = (ir.Call, ir.BinOp, ir.Diff)
        while stack:
            n, parent_hoisted, reds = stack.pop()
            ni = info.get(id(n))
            if ni is None or ni.cost == 0 and not ni.diff:
                continue  # a leaf or literal: nothing to hoist or merge in it
            # a part cheaper than the threshold has no part above it either
            level = self._hoist_level(ni, d, len(reds)) if ni.cost >= HOIST_MIN_COST else None
            if level is not None and not parent_hoisted:
                self._hoist(n, ni.cost, level, d, reds)
            if isinstance(n, candidates) and self._candidate(n, ni):
                continue  # a repeat: its parts are part of the repeat
            inner_reds = reds + (n,) if isinstance(n, ir.Reduction) else reds
            hoisted = level is not None
            for c in reversed(expr_children(n)):
                stack.append((c, hoisted, inner_reds))

    # ---- loop invariants
    def _hoist_level(self, ni: _Info, d: int, r: int) -> int | None:
        """Index of the outermost enclosing loop (statement frames, then reductions) that
        the value does not depend on, if the innermost is one of them."""
        if not ni.pure or ni.diff or ni.literal or d + r == 0:
            return None
        k = ni.dep + 1
        fw = self.m.frame_writes
        while k < d and ni.reads & fw.get(id(self.frames[k]), frozenset()):
            k += 1
        return k if k <= d + r - 1 else None

    def _hoist(self, n, cost: int, level: int, d: int, reds) -> None:
        frames = self.frames
        out_of = frames[level] if level < d else reds[level - d]
        inner = reds[-1] if reds else frames[-1]
        conditional = any(depth > level for depth in self.if_depths)
        h = Hoist(n, out_of, inner, cost, conditional)
        n.ann["hoist"] = h
        self.facts.hoisted.append(h)
        if self.region != "timeloop":
            return  # init runs once: hoisting there is recorded, not worth a finding
        self.ctx.report(LoopInvariant(n.span, expr=expr_text(self.lines, n),
                                      loop=loop_text(out_of), data={"cost": cost}))

    # ---- operator applications and expensive calls
    def _candidate(self, n, ni: _Info) -> bool:
        """Track an application; True when it repeats an available one."""
        if isinstance(n, ir.Diff):
            return self._diff(n, ni)
        is_call = isinstance(n, ir.Call) and n.func in EXPENSIVE and n.func not in self.m.externs
        is_pow = isinstance(n, ir.BinOp) and n.op == "^" and not _small_int(n.right)
        if not (is_call or is_pow) or not ni.pure or ni.literal:
            return False
        return self._repeat(n, is_call, ni)

    def _repeat(self, n, is_call: bool, ni) -> bool:
        """_candidate of an expensive pure call (``is_call``) or a non-integer power that
        is no literal."""
        return self._repeat_key(n, is_call, ni.key, None if ni.__class__ is _LazyInfo else ni.reads)

    def _repeat_key(self, n, is_call: bool, structural_key, reads) -> bool:
        """_repeat of a value of this structural key (None: computed when needed);
        ``reads`` None: found when a lookup needs them (a summarised node).

        The available values are kept as the table structural key -> latest entry (a
        lookup finds that entry if still valid; a miss adds one; a scope's end removes
        the keys added in it), split by _bucket, which equal keys share: most values are
        alone in their bucket, and their key is never computed."""
        bucket = _bucket(n, is_call)
        st = self.buckets.get(bucket)
        if st is None:
            e = _Entry(n, reads, self.clock)
            e.skey, e.bucket = structural_key, bucket
            self.buckets[bucket] = e
            self.scopes[-1].append(e)
            return False
        if structural_key is None:
            structural_key = self._key(n)
        if st.__class__ is _Entry:  # a second value in the bucket: keys from now on
            if st.skey is None:
                st.skey = self._key(st.node)
            st = self.buckets[bucket] = {st.skey: st}
        first = st.get(structural_key)
        if first is None or not self._valid(first):
            e = _Entry(n, reads, self.clock)
            e.skey, e.bucket = structural_key, bucket
            st[structural_key] = e
            self.scopes[-1].append(e)
            return False
        g = first.group
        if g is None:
            g = RedundantGroup("call", self._fresh(n.func if is_call else "pow"), first.node)
            first.group = g
            first.node.ann["derived"] = g.name
            self.facts.redundant.append(g)
        g.repeats.append(n)
        n.ann["derived"] = g.name
        sp = first.node.span
        self.ctx.report(RedundantCall(n.span, expr=expr_text(self.lines, n), line=sp.line,
                                      col=sp.col, derived=g.name))
        return True

    def _diff(self, n: ir.Diff, ni: _Info) -> bool:
        block = self._current_block()
        vkey = ("val", ni.key)
        first = self._lookup(vkey)
        if first is not None:
            f = first.derived
            g = first.group
            if g is None:
                g = RedundantGroup("operator", f.name if f else "?", first.node)
                first.group = g
                self.facts.redundant.append(g)
            g.repeats.append(n)
            if f is not None:
                f.uses.append(n)
                n.ann["derived"] = f.name
            sp = first.node.span
            self.ctx.report(RedundantOperator(n.span, expr=expr_text(self.lines, n),
                                              line=sp.line, col=sp.col,
                                              derived=f.name if f else "?"))
            return True
        # the field (the operand over the whole set): ∇²U in an equation and ∇²p.U in a
        # loop over the same set are one field, evaluated at different particles
        fkey, fset, fprops = self._field_key(n)
        field_reads = frozenset(x for x in ni.reads if x[0] != "pvar")
        fentry = self._lookup(("field", id(block), fkey))
        if fentry is None:
            f = DerivedField(self._field_name(n, block), n, n.op, n.axis, fset, fprops)
            block.fields.append(f)
            # a field is computed for the whole set once per stage, so it stays available
            # after the loop or branch that first needed it, until its operand is written
            self._add(("field", id(block), fkey), n, field_reads, derived=f,
                      scope=self.block_scope)
        else:
            f = fentry.derived
        f.uses.append(n)
        n.ann["derived"] = f.name
        self._add(vkey, n, ni.reads, derived=f)
        return False

    def _current_block(self) -> DerivedBlock:
        if self.block is not None:
            return self.block
        b = self.region_blocks.get(self.region)
        if b is None:
            b = DerivedBlock(None, self.region, None, None, 1)
            self.region_blocks[self.region] = b
            self.facts.derived.append(b)
        return b

    def _field_key(self, n: ir.Diff):
        """A key of the operand in which property reads name the property, not the
        particle variable; also the set and properties it reads."""
        m = self.m
        props, sets = [], []
        parts = []
        for x in expr_walk(n.operand):
            s = m.sym.get(id(x))
            if s is not None and (isinstance(x, ir.Attr) or any(y[0] == "prop" for y in s)):
                ps = sorted(y for y in s if y[0] == "prop")
                parts.append(("P", tuple(ps)))
                for y in ps:
                    sets.append(y[1])
                    props.append(y[2])
            elif isinstance(x, ir.Name) and id(x) in m.pvar_base:
                continue
            else:
                parts.append(_shallow(x))
        key = (n.op, n.axis, tuple(parts))
        fset = sets[0] if sets else (self.block.set if self.block else None)
        return key, fset, tuple(dict.fromkeys(props))

    def _field_name(self, n: ir.Diff, block: DerivedBlock) -> str:
        opnd = n.operand
        base = None
        if isinstance(opnd, ir.Name):
            base = opnd.id
        elif isinstance(opnd, ir.Attr) and isinstance(opnd.value, ir.Name):
            base = opnd.attr
        if n.op == "partial":
            name = f"d{base}_d{n.axis}" if base else f"d_d{n.axis}"
        else:
            name = f"{n.op}_{base}" if base else n.op
        taken = {f.name for b in self.facts.derived for f in b.fields} | self.used_names
        if name not in taken:
            return name
        k = 2
        while f"{name}_{k}" in taken:
            k += 1
        return f"{name}_{k}"

    def _fresh(self, func: str) -> str:
        k = self.call_count.get(func, 0)
        while True:
            k += 1
            name = f"{func}_{k}"
            if name not in self.used_names:
                self.call_count[func] = k
                self.used_names.add(name)
                return name


_Call, _BinOp, _Diff, _Let = ir.Call, ir.BinOp, ir.Diff, ir.Let
_Name, _Attr, _Num, _Unary = ir.Name, ir.Attr, ir.Num, ir.Unary


def _bucket(n, is_call: bool) -> tuple:
    """A coarse key of a call (``is_call``) or a power that structurally equal ones share:
    the function (or ^) and the leftmost leaf of the operands (a name's or property's
    word, a number's value), found by following the first operand down."""
    if is_call:
        head = n.func
        if not n.args:
            return (True, head, None)
        x = n.args[0]
    else:
        head = "^"
        x = n.left
    while True:
        c = x.__class__
        if c is _BinOp:
            x = x.left
        elif c is _Name:
            return (is_call, head, x.id)
        elif c is _Attr:
            return (is_call, head, x.attr)
        elif c is _Num:
            return (is_call, head, x.value)
        elif c is _Unary:
            x = x.operand
        elif c is _Call:
            if not x.args:
                return (is_call, head, x.func)
            x = x.args[0]
        else:
            return (is_call, head, c)


def _shallow(x: ir.Node) -> tuple:
    if isinstance(x, ir.Num):
        return ("N", x.value)
    if isinstance(x, ir.Name):
        return ("n", x.id)
    return (type(x).__name__, getattr(x, "op", None), getattr(x, "attr", None),
            getattr(x, "func", None))
