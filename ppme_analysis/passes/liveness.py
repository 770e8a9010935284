"""Pass "liveness": model only what a scene requires (the L family).

What it finds:

* declarations nobody uses: properties (L001), params (L002), neighbour lists (L003),
  contact state (L004), locals (L005), extern functions (L008);
* values written but never used (L006): a property or contact whose value reaches no
  output, no ``print``, no condition and not the particles' motion, directly or through
  other values (``p.epot += ...`` and nothing reads ``epot``);
* a property (or contact) without ``= init`` read before anything wrote it (L007).

What it records (``ctx.facts["liveness"]``, a :class:`LivenessFacts`), for the code
generator and ``ppme-lint --explain-scene``:

* per particle set (:class:`SetLiveness`): ``needed`` (``pos`` and every property whose
  value is used), ``allocated`` (``needed`` plus whatever any statement reads, ``id`` when
  read: a property only read by skippable ``dead`` statements is allocated so that code
  that runs them stays valid), ``ghosted``
  (read across neighbours: ``q.v`` inside ``foreach q in neighbours(p, nb)`` ghosts ``v`` of
  every set of ``nb``; an operand of ∇²/∇/∇·/∂ is ghosted too; ``pos`` of every set of a
  used neighbour list, since the neighbour search needs it), ``dropped`` (declared, not
  allocated), ``written`` and ``read``;
* neighbour lists and contacts used; ``dead``: statements whose every effect is unused (the
  code generator skips them; they carry ``ann["dead"] = True``).

The scene model at the top of this module (:func:`scene_model`) resolves every name of the
program to a symbol once; the operators pass uses it too. It does its own scoping (it does
not need resolve's ``ann["symbol"]``) and skips what it cannot resolve, so a program with
name errors gives the name error, not a cascade here.
"""

from __future__ import annotations

import functools

import gc
from contextlib import contextmanager
from dataclasses import dataclass, field

from .. import ir
from ..diagnostics import ERROR, WARNING, Fix, Rule, TextEdit
from ..ir import Span
from . import Context, Pass

# --------------------------------------------------------------------------- scene model
#
# Symbols are tuples:
#   ("param", name)        ("prop", set, prop)      ("local", uid)      ("contact", name)
#   ("pvar", uid)          a particle variable (loop, reduction or an integrator's current
#                          particle); read whenever a property is read through it
#   ("builtin", name)      time, step

BUILTIN_NAMES = ("time", "step")
BUILTIN_PROPS = ("pos", "id")


# shared with the operators pass
_EXPR_KIDS = ir.EXPR_CHILDREN
expr_children = ir.expr_children


def stmt_blocks(prog: ir.Program):
    """Every statement block (a tuple of statements) of the program, outermost first."""
    stack = [d.body for d in reversed(prog.decls) if isinstance(d, (ir.Init, ir.Timeloop))]
    while stack:
        blk = stack.pop()
        yield blk
        for s in reversed(blk):
            if isinstance(s, (ir.If, ir.Foreach, ir.Every, ir.Integrate)):
                if isinstance(s, ir.If) and s.orelse:
                    stack.append(s.orelse)
                stack.append(s.body)


def expr_walk(e: ir.Node):
    """Pre-order over an expression, without recursion."""
    stack = [e]
    while stack:
        n = stack.pop()
        yield n
        f = _EXPR_KIDS.get(type(n))
        kids = f(n) if f is not None else expr_children(n)
        if kids:
            stack.extend(reversed(kids))


@dataclass(slots=True)  # (one per let: no __dict__ each)
class Binding:
    """A name bound by the program: a local (``let``) or a particle variable."""

    uid: int
    kind: str  # local | particle | neighbour | reduction | current
    name: str
    node: ir.Node
    level: int  # index of the loop frame it is bound in (-1: outside every loop)
    sets: tuple[str, ...] = ()  # particle variables: the sets it ranges over
    nlist: str | None = None  # neighbour variables: their list
    outer: int | None = None  # neighbour variables: uid of the particle they are around


class _Env:
    """A lexical scope frame; ``bare`` = (set, uid) inside an integrator block,
    ``nlist`` = (list, uid of q) inside a neighbour loop (for contact names)."""

    __slots__ = ("names", "parent", "bare", "nlist", "seen", "plain", "props")

    def __init__(self, parent=None, bare=None, nlist=None):
        self.names: dict[str, tuple] = {}
        self.parent = parent
        self.bare = bare
        self.nlist = nlist
        # name -> what env_lookup found from here. Only this frame's own bindings change
        # while it is in use (an enclosing block goes on only after this one has ended),
        # so bind() forgets the one name it binds.
        self.seen: dict[str, tuple | None] = {}
        # name -> what _ModelBuilder._name gives for it here, for the names that resolve
        # to one symbol (not a bare property nor a contact variable); forgotten likewise
        self.plain: dict[str, tuple] = {}
        # particle variable name -> property name -> what _ModelBuilder._prop gives for
        # p.U here (it follows from what the name p means); forgotten likewise
        self.props: dict[str, dict[str, tuple]] = {}

    def bind(self, name: str, sym: tuple) -> None:
        self.names[name] = sym
        self.seen.pop(name, None)
        self.plain.pop(name, None)
        self.props.pop(name, None)


@dataclass
class SceneModel:
    program: ir.Program
    params: dict[str, ir.Param] = field(default_factory=dict)
    sets: dict[str, ir.ParticleSet] = field(default_factory=dict)
    # per set: property name -> its declaration (None for the built-ins pos and id)
    props: dict[str, dict[str, ir.Property | None]] = field(default_factory=dict)
    nlists: dict[str, ir.Neighbours] = field(default_factory=dict)
    contacts: dict[str, ir.Contact] = field(default_factory=dict)
    externs: dict[str, ir.Extern] = field(default_factory=dict)
    bindings: list[Binding] = field(default_factory=list)
    # id(Name or Attr node) -> the symbols reading that node reads
    sym: dict[int, frozenset] = field(default_factory=dict)
    # id(Name node) that is only the particle of a property access (p in p.v): not a read
    pvar_base: set = field(default_factory=set)
    # id(Let / Foreach / Reduction / Integrate) -> uid of the binding it introduces
    uid_of: dict[int, int] = field(default_factory=dict)
    # id(Foreach / Integrate) -> every symbol written anywhere inside it, less the locals
    # of the lets inside it: nothing the operators pass (the one reader) asks about can
    # read one of them (a read of such a local comes after its let, inside the loop, and
    # binds at that loop's level or deeper)
    frame_writes: dict[int, set] = field(default_factory=dict)
    # id(Assign / Let / Equation) -> the symbols it writes
    writes: dict[int, frozenset] = field(default_factory=dict)
    # id(Foreach) -> the neighbour list it iterates (None when unknown)
    loop_nlist: dict[int, str | None] = field(default_factory=dict)
    # id(Call node) of extern calls
    extern_calls: list = field(default_factory=list)
    # id(Name node) that names nothing this model knows (resolve reports it)
    unresolved: set = field(default_factory=set)
    # Summaries computed in the one walk that resolves the names, so that the operators
    # and liveness passes need not walk every expression again:
    # id(expression root) -> (the values it reads: a set, never changed, of the prop,
    # local and contact symbols of its names and property accesses; the nodes in it that
    # read across neighbours or apply an operator, in pre-order; the flags of the root);
    # absent for a root the walk could not summarise (the passes walk it themselves)
    expr_info: dict[int, tuple] = field(default_factory=dict)
    # id(node) -> (cost, dep, flags) of the nodes of interest to the operators pass (a
    # candidate application or a possible loop invariant in them; see _ModelBuilder._v)
    op_info: dict[int, tuple] = field(default_factory=dict)
    # id(node) -> what it reads (see subtree_reads); filled on demand
    op_reads: dict[int, frozenset] = field(default_factory=dict)

    def binding(self, sym: tuple) -> Binding | None:
        if sym[0] in ("pvar", "local"):
            return self.bindings[sym[1]]
        return None

    def reads_of(self, node: ir.Node) -> frozenset:
        """Every symbol an expression reads (its Names and property accesses)."""
        out: set = set()
        for n in expr_walk(node):
            s = self.sym.get(id(n))
            if s:
                out |= s
        return frozenset(out)


@contextmanager
def no_gc():
    """Pause the cyclic garbage collector: the passes allocate many small acyclic objects
    (freed by reference counting anyway) over a large IR, and each collection would walk
    the whole IR again; this roughly halves their time on large programs."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def scene_model(ctx: Context) -> SceneModel | None:
    """The scene model of ``ctx.program``, built once and kept in ``program.ann``."""
    prog = ctx.program
    if prog is None:
        return None
    model = prog.ann.get("scene_model")
    if model is None or model.program is not prog:
        model = _ModelBuilder(prog).build()
        prog.ann["scene_model"] = model
    return model


class _ModelBuilder:
    def __init__(self, prog: ir.Program):
        self.m = SceneModel(prog)
        self.sym = self.m.sym  # (looked up for every name)
        # the enclosing loop frames (Foreach, Integrate), as their frame_writes sets (a
        # write goes into each, without a look-up per frame)
        self.frames: list[set] = []
        self.acc: set = set()  # what the expression being walked reads
        self.events: list = []  # its across-neighbour reads and operators, in pre-order
        self.whole = True  # False: the summary of that expression would be incomplete
        # (symbol, name) -> (the frozenset of symbols a name reads, its binding level):
        # one frozenset per symbol, not one per occurrence
        self.name_syms: dict = {}
        self.prop_syms: dict = {}  # (particle variable, property name) -> see _prop

    # ---- declarations
    def build(self) -> SceneModel:
        m = self.m
        prog = m.program
        for d in prog.decls:
            if isinstance(d, ir.Param):
                m.params.setdefault(d.name, d)
            elif isinstance(d, ir.ParticleSet):
                if d.name in m.sets:
                    continue
                m.sets[d.name] = d
                props: dict[str, ir.Property | None] = {"pos": None, "id": None}
                for p in d.props:
                    props.setdefault(p.name, p)
                m.props[d.name] = props
            elif isinstance(d, ir.Neighbours):
                m.nlists.setdefault(d.name, d)
            elif isinstance(d, ir.Contact):
                m.contacts.setdefault(d.name, d)
            elif isinstance(d, ir.Extern):
                m.externs.setdefault(d.name, d)
        top = _Env()
        for d in prog.decls:
            self._decl(d, top)
        return m

    def _decl(self, d: ir.Decl, env: _Env) -> None:
        if isinstance(d, (ir.Init, ir.Timeloop)):
            if isinstance(d, ir.Timeloop):
                for e in (d.dt, d.steps, d.until):
                    self._expr(e, env)
            self._block(d.body, _Env(env))
            return
        if isinstance(d, ir.ParticleSet) and self.m.sets.get(d.name) is d:
            # initial values may read the set's other properties (bare names) and params
            b = self._new_binding("current", d.name, d, sets=(d.name,))
            inner = _Env(env, bare=(d.name, b.uid))
            for p in d.props:
                if p.init is not None:
                    self._expr(p.init, inner)
            for lay in d.layouts:  # spacings, counts, regions: params
                for n in lay.walk():
                    if isinstance(n, ir.Name):
                        self._resolve_name(n, env)
            return
        # declarations hold expressions of params only (values, bounds, cut-offs, inits)
        for n in d.walk():
            if isinstance(n, ir.Expr) and not isinstance(n, (ir.Num,)):
                if isinstance(n, ir.Name):
                    self._resolve_name(n, env)

    # ---- statements
    def _block(self, stmts, env: _Env) -> None:
        for s in stmts:
            if s.__class__ is _Let:  # (most statements: here, without _stmt's dispatch)
                self._let(s, env)
            else:
                self._stmt(s, env)

    def _let(self, s: ir.Let, env: _Env) -> None:
        """A let: its value, then its local bound in ``env`` (_new_binding, env.bind and
        _record_write, inline: one per let; frame_writes leaves its local out)."""
        self._expr(s.value, env)
        m = self.m
        bindings = m.bindings
        uid = len(bindings)
        name = s.name
        level = len(self.frames) - 1
        # Binding(uid, "local", name, s, level) without the call of the class (calling a
        # Python __init__ through type() cost as much as the rest of this method)
        b = _new_object(Binding)
        b.uid = uid
        b.kind = "local"
        b.name = name
        b.node = s
        b.level = level
        b.sets = ()
        b.nlist = None
        b.outer = None
        bindings.append(b)
        m.uid_of[id(s)] = uid
        local = ("local", uid)
        env.names[name] = local
        if name in env.seen:
            del env.seen[name]
        if name in env.props:
            del env.props[name]
        syms = frozenset((local,))
        m.writes[id(s)] = syms
        # what _name gives for a read of it in this block (the usual next statement); its
        # value symbols are syms itself (sets: acc.update reuses their hashes)
        env.plain[name] = (syms, level, syms)

    def _new_binding(self, kind, name, node, **kw) -> Binding:
        b = Binding(len(self.m.bindings), kind, name, node, len(self.frames) - 1, **kw)
        self.m.bindings.append(b)
        self.m.uid_of[id(node)] = b.uid
        return b

    def _record_write(self, stmt: ir.Node, syms: frozenset) -> None:
        self.m.writes[id(stmt)] = syms
        for written in self.frames:
            written.update(syms)

    def _stmt(self, s: ir.Stmt, env: _Env) -> None:
        m = self.m
        if s.__class__ is _Let:
            self._let(s, env)
        elif isinstance(s, ir.Assign):
            self._expr(s.value, env)
            self._record_write(s, self._target(s.target, env))
        elif isinstance(s, ir.If):
            self._expr(s.cond, env)
            self._block(s.body, _Env(env))
            self._block(s.orelse, _Env(env))
        elif isinstance(s, ir.Every):
            self._expr(s.interval, env)
            self._block(s.body, _Env(env))
        elif isinstance(s, ir.Foreach):
            written = m.frame_writes[id(s)] = set()
            self.frames.append(written)
            inner = _Env(env)
            if s.neighbours_of is not None:
                outer = env_lookup(env, s.neighbours_of, m)
                outer_b = m.bindings[outer[1]] if outer and outer[0] == "pvar" else None
                outer_sets = outer_b.sets if outer_b else ()
                nl = s.nlist if s.nlist in m.nlists else self._default_nlist(outer_sets, s.nlist)
                m.loop_nlist[id(s)] = nl
                sets = tuple(x for x in m.nlists[nl].sets if x in m.sets) if nl else outer_sets
                b = self._new_binding(
                    "neighbour", s.var, s, sets=sets, nlist=nl,
                    outer=outer_b.uid if outer_b else None,
                )
                inner.nlist = (nl, b.uid)
            else:
                sets = (s.set,) if s.set in m.sets else ()
                b = self._new_binding("particle", s.var, s, sets=sets)
            inner.bind(s.var, ("pvar", b.uid))
            self._block(s.body, inner)
            self.frames.pop()
        elif isinstance(s, ir.Integrate):
            written = m.frame_writes[id(s)] = set()
            self.frames.append(written)
            sets = (s.set,) if s.set in m.sets else ()
            b = self._new_binding("current", s.set, s, sets=sets)
            inner = _Env(env, bare=(s.set, b.uid) if sets else None)
            for st in s.body:
                if isinstance(st, ir.Equation):
                    self._expr(st.rhs, inner)
                    if sets and st.target in m.props[s.set]:
                        self._record_write(st, frozenset({("prop", s.set, st.target)}))
                    else:
                        self._record_write(st, frozenset())
                else:
                    self._stmt(st, inner)
            self.frames.pop()
        elif isinstance(s, ir.Output):
            for c in s.columns:
                self._expr(c.value, env)
        elif isinstance(s, ir.Equation):  # outside an integrator: resolve reports it
            self._expr(s.rhs, env)
        # Print names properties, not expressions: the liveness pass reads them itself.

    def _default_nlist(self, outer_sets, named):
        # neighbours(p) without a list: the list of p's set (the only one, or the one
        # whose first set is p's set)
        if named is not None:
            return None  # an unknown list: resolve reports it
        lists = list(self.m.nlists.values())
        if len(lists) == 1:
            return lists[0].name
        first = [nl.name for nl in lists if nl.sets and nl.sets[0] in outer_sets]
        if len(first) == 1:
            return first[0]
        return None

    def _target(self, t: ir.Expr, env: _Env) -> frozenset:
        if isinstance(t, ir.Name):
            s = self._resolve_name(t, env)
            # a write is not a read: the symbol stays on the node for the passes that
            # want it, but reads_of() of the value never sees the target
            return frozenset(x for x in s if x[0] != "pvar")
        if isinstance(t, ir.Attr):
            s = self._attr(t, env)
            if s is not None:
                return frozenset(x for x in s if x[0] != "pvar")
            self._expr(t, env)
        return frozenset()

    # ---- expressions
    def _expr(self, e, env: _Env) -> None:
        """Resolve the names of an expression and summarise it (``expr_info``)."""
        if e is None:
            return
        acc = self.acc = set()
        events = self.events = []
        self.whole = True
        try:
            summary = self._v(e, env, len(self.frames), True)
        except RecursionError:
            # a hand-built tree deeper than the parser allows: resolve it without
            # recursion (names already resolved resolve the same way again); the passes
            # walk it themselves
            self._expr_iter(e, env)
            return
        if self.whole:  # (few objects per statement: the collector walks every one)
            self.m.expr_info[id(e)] = (acc, events or (), summary[2])

    def _v(self, n, env: _Env, loops: int, res: bool) -> tuple:
        """Resolve the names below ``n`` (``res``; else only read what is resolved) and
        return what the operators pass needs of ``n``: ``(cost, dep, flags)``.

        Exactly the rules of operators._Operators._info: ``cost`` in operations (0 for a
        leaf or an all-literal part), ``dep`` the innermost binding level it reads (-1:
        none), ``flags`` OR-ed from the children: _IMPURE_F (reads something unknown or
        calls random/gauss/an extern), _DIFF_F (applies an operator), _READS_F (reads a
        symbol), _INTEREST_F (holds an application the operators pass tracks or a part it
        may hoist out of a loop). Nodes with _INTEREST_F are kept in ``op_info``.
        ``loops``: the loops around ``n``: frames around the statement, then reductions.
        """
        t = type(n)
        if t is _BinOp:
            v = self._v
            # operands that are numbers (x^2, x/2) or names resolved here before: what _v
            # gives for them, inline
            left, right = n.left, n.right
            lt = left.__class__
            if lt is _Num:
                lc, ld, lf = 0, -1, 0
            elif lt is _Name and res and (got := env.plain.get(left.id)) is not None:
                self.sym[id(left)] = got[0]
                if got[2]:
                    self.acc.update(got[2])
                lc, ld, lf = 0, got[1], 4  # _READS_F
            elif (lt is _Attr and res and (base := left.value).__class__ is _Name
                    and (got := env.props.get(base.id)) is not None
                    and (got := got.get(left.attr)) is not None):
                # p.U read here before: what _prop and the Attr case below give, inline
                m = self.m
                m.sym[id(left)] = got[0]
                m.pvar_base.add(id(base))
                if got[2]:
                    self.acc.update(got[2])
                if got[3]:
                    self.events.append(left)
                lc, ld, lf = 0, got[1], 4  # _READS_F
            else:
                lc, ld, lf = v(left, env, loops, res)
            rt = right.__class__
            if rt is _Num:
                rc, rdep, rf = 0, -1, 0
            elif rt is _Name and res and (got := env.plain.get(right.id)) is not None:
                self.sym[id(right)] = got[0]
                if got[2]:
                    self.acc.update(got[2])
                rc, rdep, rf = 0, got[1], 4  # _READS_F
            elif (rt is _Attr and res and (base := right.value).__class__ is _Name
                    and (got := env.props.get(base.id)) is not None
                    and (got := got.get(right.attr)) is not None):
                m = self.m
                m.sym[id(right)] = got[0]
                m.pvar_base.add(id(base))
                if got[2]:
                    self.acc.update(got[2])
                if got[3]:
                    self.events.append(right)
                rc, rdep, rf = 0, got[1], 4  # _READS_F
            else:
                rc, rdep, rf = v(right, env, loops, res)
            f = lf | rf
            dep = ld if ld > rdep else rdep
            if n.op == "^" and not (
                    (right.__class__ is _Num and right.value.__class__ is int and -8 <= right.value <= 8)
                    or _small_int(right)):  # (x^2: a small int literal, the usual case, first)
                cost = lc + rc + _EXPENSIVE_COST
                f |= _INTEREST_F  # a power the operators pass merges
            else:
                cost = lc + rc + 1
        elif t is _Name:
            if res:
                got = env.plain.get(n.id)
                if got is not None:  # resolved here before: _name's result, inline
                    self.m.sym[id(n)] = got[0]
                    if got[2]:
                        self.acc.update(got[2])
                    return 0, got[1], _READS_F
                got = self._name(n, env)
                if got is not None:
                    return 0, got[1], _READS_F
                return 0, -1, (_IMPURE_F if id(n) in self.m.unresolved else 0)
            m = self.m
            syms = m.sym.get(id(n))
            if syms is not None:
                return 0, _dep_of(syms, m), _READS_F
            return 0, -1, (_IMPURE_F if id(n) in m.unresolved else 0)
        elif t is _Num:
            return 0, -1, 0
        elif t is _Attr:
            m = self.m
            if res:
                got = self._prop(n, env)
                if got is not None:  # a property access: a leaf
                    syms, dep, props, across = got
                    if props:
                        self.acc.update(props)
                    if across:
                        self.events.append(n)
                    return 0, dep, _READS_F
            else:
                syms = m.sym.get(id(n))
                if syms is not None:
                    return 0, _dep_of(syms, m), _READS_F
            cost, dep, f = self._v(n.value, env, loops, res)
        elif t is _Call:
            m = self.m
            func = n.func
            if res and func in m.externs:
                m.extern_calls.append(n)
            cost, dep, f = 0, -1, 0
            # the argument of removed() is a set name: nothing to resolve in it
            sub = res and func != "removed"
            if not sub:
                self.whole = False  # the old walks still look into it: let them
            for a in n.args:
                ac = a.__class__
                if ac is _Num:
                    continue  # what _v gives for a number, (0, -1, 0), adds nothing
                if ac is _Name and sub and (got := env.plain.get(a.id)) is not None:
                    # a name resolved here before: what _v gives for it, inline
                    self.sym[id(a)] = got[0]
                    if got[2]:
                        self.acc.update(got[2])
                    f |= 4  # _READS_F
                    if got[1] > dep:
                        dep = got[1]
                    continue
                c, d, g = self._v(a, env, loops, sub)
                cost += c
                f |= g
                if d > dep:
                    dep = d
            if func in _OP_IMPURE or func in m.externs:
                f |= _IMPURE_F
                cost += _EXPENSIVE_COST
            elif func in EXPENSIVE_FUNCS:
                cost += _EXPENSIVE_COST
                f |= _INTEREST_F
            else:
                cost += 1
        elif t is _Unary:
            a = n.operand
            if a.__class__ is _Name and res and (got := env.plain.get(a.id)) is not None:
                self.sym[id(a)] = got[0]  # (a name resolved here before, inline)
                if got[2]:
                    self.acc.update(got[2])
                cost, dep, f = 0, got[1], 4  # _READS_F
            else:
                cost, dep, f = self._v(a, env, loops, res)
            if n.op == "not":
                cost += 1
        elif t is _Diff:
            if res:
                self.events.append(n)
            cost, dep, f = self._v(n.operand, env, loops, res)
            cost += _BIG_COST
            f |= _DIFF_F | _INTEREST_F
        elif t is _Reduction:
            m = self.m
            if res:
                inner = _Env(env)
                sets = (n.set,) if n.set in m.sets else ()
                # a reduction is a loop: its variable is bound one frame inside the
                # enclosing statement loops and reductions
                b = Binding(len(m.bindings), "reduction", n.var, n, loops, sets=sets)
                m.bindings.append(b)
                m.uid_of[id(n)] = b.uid
                inner.bind(n.var, ("pvar", b.uid))
            else:
                inner = env
            if n.expr is not None:
                cost, dep, f = self._v(n.expr, inner, loops + 1, res)
            else:
                cost, dep, f = 0, -1, 0
            cost += _BIG_COST
            own = ("pvar", m.uid_of.get(id(n), -1))
            reads = subtree_reads(n.expr, m) if n.expr is not None else _NO_READS
            if own in reads:
                reads = reads - {own}
                dep = max((m.bindings[x[1]].level for x in reads if x[0] in ("pvar", "local")),
                          default=-1)
            f = (f & ~_READS_F) | (_READS_F if reads else 0)
        elif t is _IfExp:
            cost, dep, f = self._v(n.cond, env, loops, res)
            for c in (n.then, n.orelse):
                if c.__class__ is _Name and res and (got := env.plain.get(c.id)) is not None:
                    self.sym[id(c)] = got[0]  # (a name resolved here before, inline)
                    if got[2]:
                        self.acc.update(got[2])
                    f |= 4  # _READS_F
                    if got[1] > dep:
                        dep = got[1]
                    continue
                c, d, g = self._v(c, env, loops, res)
                cost += c
                f |= g
                if d > dep:
                    dep = d
            cost += 1
        else:  # an expression kind the operators pass does not know: only its parts
            cost, dep, f = 0, -1, 0
            for c in expr_children(n):
                c, d, g = self._v(c, env, loops, res)
                cost += c
                f |= g
                if d > dep:
                    dep = d
        # (7: _IMPURE_F | _DIFF_F | _READS_F; 3: _IMPURE_F | _DIFF_F; 2: _HOIST_MIN_COST;
        # the test most parts fail, reading something of the innermost loop, first)
        if not f & 7:
            if t is not _Reduction:
                cost = 0  # only literals: the compiler folds it
            elif dep + 2 <= loops and cost >= 2:
                f |= _INTEREST_F  # may be hoisted out of a loop (the operators pass decides)
                self.m.op_info[id(n)] = (cost, dep, f | _HOIST_F)
                return cost, dep, f
        elif dep + 2 <= loops and cost >= 2 and not f & 3:
            f |= _INTEREST_F  # (likewise)
            self.m.op_info[id(n)] = (cost, dep, f | _HOIST_F)
            return cost, dep, f
        if f & 8:  # _INTEREST_F
            self.m.op_info[id(n)] = (cost, dep, f)
        return cost, dep, f

    def _prop(self, n: ir.Attr, env: _Env):
        """_attr for the walk: (symbols, binding level, the property symbols, whether it
        reads across neighbours) or None, one frozenset per particle variable and name."""
        base = n.value
        if type(base) is not _Name:
            return None
        m = self.m
        s = env_lookup(env, base.id, m)
        if s is None or s[0] != "pvar":
            return None
        got = self.prop_syms.get((s, n.attr))
        if got is None:
            b = m.bindings[s[1]]
            props = [("prop", st, n.attr) for st in b.sets if n.attr in m.props[st]]
            got = self.prop_syms[(s, n.attr)] = (
                frozenset(props + [s]), b.level, frozenset(props), b.kind == "neighbour")
        cache = env.props.get(base.id)
        if cache is None:
            cache = env.props[base.id] = {}
        cache[n.attr] = got
        m.sym[id(n)] = got[0]
        m.pvar_base.add(id(base))
        return got

    def _name(self, n: ir.Name, env: _Env):
        """_resolve_name for the walk: (symbols, binding level, the value symbols among
        them) or None, with the symbols' frozenset shared by every name resolving to the
        same thing. Adds the value symbols to what the expression reads."""
        m = self.m
        s = env_lookup(env, n.id, m)
        if s is None or s[0] == "bareprop" or s[0] == "contactvar":
            syms = self._resolve_name(n, env)
            if not syms:
                return None
            got = (syms, _dep_of(syms, m), [x for x in syms if x[0] in _VALUE_KINDS])
        else:
            got = self.name_syms.get(s)
            if got is None:
                one = frozenset({s})
                got = self.name_syms[s] = (
                    one, _dep_of((s,), m), one if s[0] in _VALUE_KINDS else ())
            env.plain[n.id] = got
            m.sym[id(n)] = got[0]
        if got[2]:
            self.acc.update(got[2])
        return got

    # ---- expressions without recursion (a hand-built tree may nest very deeply)
    def _expr_iter(self, e, env: _Env) -> None:
        if e is None:
            return
        m = self.m
        BinOp, Name, Attr = ir.BinOp, ir.Name, ir.Attr
        stack = [(e, env, 0)]  # node, scope, number of enclosing reductions
        while stack:
            n, en, rd = stack.pop()
            c = type(n)
            if c is BinOp:  # the most common inner node (the IR has no subclasses)
                stack.append((n.right, en, rd))
                stack.append((n.left, en, rd))
            elif c is Name:
                self._resolve_name(n, en)
            elif c is Attr:
                if self._attr(n, en) is None:
                    stack.append((n.value, en, rd))
            elif isinstance(n, ir.Reduction):
                inner = _Env(en)
                sets = (n.set,) if n.set in m.sets else ()
                # a reduction is a loop: its variable is bound one frame inside the
                # enclosing statement loops and reductions
                level = len(self.frames) + rd
                b = Binding(len(m.bindings), "reduction", n.var, n, level, sets=sets)
                m.bindings.append(b)
                m.uid_of[id(n)] = b.uid
                inner.bind(n.var, ("pvar", b.uid))
                if n.expr is not None:
                    stack.append((n.expr, inner, rd + 1))
            elif isinstance(n, ir.Call):
                if n.func in m.externs:
                    m.extern_calls.append(n)
                if n.func == "removed":
                    continue  # its argument is a set name
                stack.extend((a, en, rd) for a in reversed(n.args))
            else:
                stack.extend((c, en, rd) for c in reversed(expr_children(n)))

    def _attr(self, n: ir.Attr, env: _Env) -> frozenset | None:
        """''p.U'' where p is a particle variable: the property symbols; else None."""
        base = n.value
        if not isinstance(base, ir.Name):
            return None
        s = env_lookup(env, base.id, self.m)
        if s is None or s[0] != "pvar":
            return None
        b = self.m.bindings[s[1]]
        syms = frozenset(
            [("prop", st, n.attr) for st in b.sets if n.attr in self.m.props[st]] + [s]
        )
        self.m.sym[id(n)] = syms
        self.m.pvar_base.add(id(base))
        return syms

    def _resolve_name(self, n: ir.Name, env: _Env) -> frozenset:
        s = env_lookup(env, n.id, self.m)
        if s is None:
            # where resolve's rules see further (a contact named outside its loop, an
            # error it reports), take its word for params and contacts
            rs = n.ann.get("symbol")
            kind = getattr(rs, "kind", None)
            if kind == "param" and n.id in self.m.params:
                s = ("param", n.id)
            elif kind == "contact" and n.id in self.m.contacts:
                s = ("contact", n.id)
            else:
                self.m.unresolved.add(id(n))
                return frozenset()
        if s[0] == "bareprop":
            syms = frozenset({("prop", s[1], n.id), ("pvar", s[2])})
        elif s[0] == "contactvar":
            syms = frozenset({("contact", n.id), ("pvar", s[1])})
        else:
            syms = frozenset({s})
        self.m.sym[id(n)] = syms
        return syms


_new_object = object.__new__
_BinOp, _Name, _Num, _Attr, _Call, _Let = ir.BinOp, ir.Name, ir.Num, ir.Attr, ir.Call, ir.Let
_Unary, _Diff, _Reduction, _IfExp = ir.Unary, ir.Diff, ir.Reduction, ir.IfExp

# what the builder's summaries need of the operators pass (which imports them from here)
EXPENSIVE_FUNCS = frozenset(
    "sqrt cbrt exp expm1 log log1p log2 log10 pow hypot sin cos tan asin acos atan atan2 "
    "sinh cosh tanh norm normalize".split()
)
_OP_IMPURE = frozenset(("random", "gauss", "removed"))
_HOIST_MIN_COST = 2
_EXPENSIVE_COST, _BIG_COST = 8, 20
_IMPURE_F, _DIFF_F, _READS_F, _INTEREST_F = 1, 2, 4, 8
# in op_info only (never OR-ed into a parent's flags): the part passes every test the
# operators pass makes before it looks for the loop to hoist it out of (pure, reads
# something or is a reduction, costs HOIST_MIN_COST, and reads nothing of the innermost
# loop around it); a part without it is never hoisted
_HOIST_F = 16
# (_ModelBuilder._v spells _IMPURE_F | _DIFF_F | _READS_F as 7, _IMPURE_F | _DIFF_F as 3,
# _HOIST_MIN_COST as 2, _READS_F as 4 and _INTEREST_F as 8: one constant instead of global
# look-ups per node)
assert (_IMPURE_F | _DIFF_F | _READS_F, _IMPURE_F | _DIFF_F, _HOIST_MIN_COST, _READS_F,
        _INTEREST_F) == (7, 3, 2, 4, 8)
_NO_READS = frozenset()


def _small_int(e) -> bool:
    # x^n with a small integer n is a few multiplications, not a pow()
    if isinstance(e, ir.Unary) and e.op == "-":
        e = e.operand
    return isinstance(e, ir.Num) and float(e.value).is_integer() and abs(e.value) <= 8


def _dep_of(syms, m: SceneModel) -> int:
    dep = -1
    for x in syms:
        if x[0] == "pvar" or x[0] == "local":
            lv = m.bindings[x[1]].level
            if lv > dep:
                dep = lv
    return dep


def subtree_reads(n: ir.Node, m: SceneModel) -> frozenset:
    """The symbols an expression reads, as the operators pass counts them: the symbols of
    its names and property accesses, less the variable of each reduction in it."""
    got = m.op_reads.get(id(n))
    if got is not None:
        return got
    sym = m.sym
    syms = sym.get(id(n))
    if syms is not None:
        return syms
    acc: set = set()
    stack = [n]
    while stack:
        x = stack.pop()
        s = sym.get(id(x))
        if s is not None:
            acc.update(s)
            continue
        t = type(x)
        if t is _BinOp:
            stack.append(x.left)
            stack.append(x.right)
        elif t is _Num or t is _Name:
            pass
        elif t is _Reduction and x is not n:
            acc.update(subtree_reads(x, m))  # less its own variable
        else:
            stack.extend(expr_children(x))
    if type(n) is _Reduction:
        acc.discard(("pvar", m.uid_of.get(id(n), -1)))
    out = m.op_reads[id(n)] = frozenset(acc)
    return out


_UNSEEN = object()


def env_lookup(env: _Env | None, name: str, m: SceneModel):
    """Innermost first: locals and loop variables, an integrator's bare properties,
    contact variables of the enclosing neighbour loop, then params and builtins."""
    if env is None:
        return _env_lookup(env, name, m)
    s = env.seen.get(name, _UNSEEN)
    if s is _UNSEEN:
        s = env.seen[name] = _env_lookup(env, name, m)
    return s


def _env_lookup(env: _Env | None, name: str, m: SceneModel):
    e = env
    while e is not None:
        s = e.names.get(name)
        if s is not None:
            return s
        if e.bare is not None and name in m.props.get(e.bare[0], ()):
            return ("bareprop", e.bare[0], e.bare[1])
        if e.nlist is not None and name in m.contacts:
            c = m.contacts[name]
            if c.nlist == e.nlist[0] or e.nlist[0] is None:
                return ("contactvar", e.nlist[1])
        e = e.parent
    if name in m.params:
        return ("param", name)
    if name in BUILTIN_NAMES:
        return ("builtin", name)
    return None


# --------------------------------------------------------------------------- fixes


@functools.lru_cache(maxsize=4)
def _source_lines(source: str) -> tuple[str, ...]:
    # one split per source, not one per finding (a file may have thousands of findings)
    return tuple(source.split("\n"))


def delete_lines_fix(source: str, node: ir.Node, title: str) -> tuple[Fix, ...]:
    """A safe fix deleting ``node``'s lines, offered only when nothing else (but a comment)
    shares them."""
    sp = node.span
    if not sp.line:
        return ()
    lines = _source_lines(source)
    if sp.end_line > len(lines):
        return ()
    first, last = lines[sp.line - 1], lines[sp.end_line - 1]
    if first[: sp.col - 1].strip():
        return ()
    rest = last[sp.end_col - 1 :].strip()
    if rest and not rest.startswith("#"):
        return ()
    if sp.end_line < len(lines):
        span = Span(sp.line, 1, sp.end_line + 1, 1)
    elif sp.line > 1:  # the last line: take the newline before it instead
        span = Span(sp.line - 1, len(lines[sp.line - 2]) + 1, sp.end_line, len(last) + 1)
    else:
        span = Span(sp.line, 1, sp.end_line, len(last) + 1)
    return (Fix(title, (TextEdit(span, ""),), safe=True),)


# --------------------------------------------------------------------------- rules


class UnusedProperty(Rule):
    code = "L001"
    name = "unused-property"
    severity = WARNING
    template = "property '{prop}' of '{set}' is {why}"
    doc = """A property that the scene never uses costs memory for every particle (and ghost
traffic). `ppme run` does not allocate it; remove it (the fix deletes the line, offered when
nothing refers to the property at all).

Bad:
    particles c on grid(64, 64) in box:
        U: scalar [1] = 1
        W: scalar [1] = 0      # never read nor written

Good:
    particles c on grid(64, 64) in box:
        U: scalar [1] = 1
"""


class UnusedParam(Rule):
    code = "L002"
    name = "unused-param"
    severity = WARNING
    template = "param '{param}' is never used"
    doc = """A param that nothing reads (no expression, bound, cut-off or other param). The fix
deletes its line.

Bad:
    param kn: [N/m] = 7.849
    param kt: [N/m] = 2.243    # never used

Good:
    param kn: [N/m] = 7.849
"""


class UnusedNeighbourList(Rule):
    code = "L003"
    name = "unused-neighbour-list"
    severity = WARNING
    template = "neighbour list '{nlist}' is never iterated"
    doc = """A neighbour list that no `foreach q in neighbours(p, nb)` loop uses would still be
built and rebuilt every time particles move. The fix deletes it (offered when no contact
is declared on it).

Bad:
    neighbours nb of atoms cutoff rc skin 0.3 σ     # no loop over it

Good: delete the line, or loop over it.
"""


class UnusedContact(Rule):
    code = "L004"
    name = "unused-contact"
    severity = WARNING
    template = "contact state '{contact}' is never used"
    doc = """Per-contact state that no neighbour loop reads or writes; it would still be
created, carried across rebuilds and dropped for every touching pair. The fix deletes it.

Bad:
    contact ut: vector [m] = 0 on nb     # nothing reads ut

Good: delete the line.
"""


class UnusedLocal(Rule):
    code = "L005"
    name = "unused-local"
    severity = WARNING
    template = "local '{local}' is assigned but never read"
    doc = """A `let` whose value nothing reads. Locals whose name starts with `_` are exempt.
The fix deletes the line when the value has no effect (no random(), gauss() or extern
call) and the block keeps another statement.

Bad:
    foreach q in neighbours(p, nb):
        let d = p.pos - q.pos
        let r = norm(d)          # never read
        p.f += d

Good:
    foreach q in neighbours(p, nb):
        let d = p.pos - q.pos
        p.f += d
"""


class WrittenNeverRead(Rule):
    code = "L006"
    name = "written-never-read"
    severity = WARNING
    template = "{what} is {why}"
    doc = """A property or contact that the program writes but whose value never reaches an
output, a `print`, a condition or the particles' motion, directly or through other values.
Computing it is wasted work; `ppme run` skips the statements that only feed it.

Bad:
    foreach p in atoms:
        p.epot = 0
        foreach q in neighbours(p, nb):
            p.epot += 4 ε (sr6² - sr6)      # epot is never printed or output

Good: output it (`potential = sum(p.epot for p in atoms)`) or remove it.
"""


class ReadBeforeWrite(Rule):
    code = "L007"
    name = "read-before-write"
    severity = WARNING
    template = "{what} is read before anything writes it and has no initial value"
    doc = """A property declared without `= value` (or a contact without one) that is read
before any statement writes it for every particle: the first step uses an undefined value.

Bad:
    particles atoms on lattice(fcc, a) in box:
        f: vector [1]
    timeloop step dt for 100:
        verlet atoms:
            ∂v/∂t = f / m        # f is never set before

Good:
    particles atoms on lattice(fcc, a) in box:
        f: vector [1] = 0
"""


class UnusedExtern(Rule):
    code = "L008"
    name = "unused-extern"
    severity = WARNING
    template = "extern function '{extern}' is never called"
    doc = """An extern declaration no expression calls. The fix deletes it.

Bad:
    extern drag(v: vector [m/s]) -> vector [N] from "mylib.forces"    # never called

Good: delete the line, or call it.
"""


# --------------------------------------------------------------------------- facts


@dataclass
class SetLiveness:
    """What one particle set needs; names in declaration order (pos and id first)."""

    allocated: tuple[str, ...] = ()
    ghosted: tuple[str, ...] = ()
    dropped: tuple[str, ...] = ()
    written: tuple[str, ...] = ()
    read: tuple[str, ...] = ()
    # the properties whose values reach an output, a print, a condition or the motion; the
    # allocated ones not needed are only read by statements in LivenessFacts.dead
    needed: tuple[str, ...] = ()
    # why each ghosted property is ghosted: "q.v at 40:28", "∇²U at 26:24", "neighbour search"
    ghost_reasons: dict = field(default_factory=dict)
    # properties written through a neighbour variable (q.F -= ...): ghosts send them back
    ghost_written: tuple[str, ...] = ()

    def __getitem__(self, key: str):  # facts["liveness"].sets["c"]["allocated"] works too
        return getattr(self, key)


@dataclass
class LivenessFacts:
    sets: dict[str, SetLiveness] = field(default_factory=dict)
    nlists_used: tuple[str, ...] = ()
    contacts_used: tuple[str, ...] = ()
    params_used: tuple[str, ...] = ()
    externs_used: tuple[str, ...] = ()
    dead: list = field(default_factory=list)  # statements the code generator skips

    def __getitem__(self, key: str):
        return getattr(self, key)

    def as_dict(self) -> dict:
        return {
            "sets": {
                k: {
                    "allocated": list(v.allocated),
                    "ghosted": list(v.ghosted),
                    "dropped": list(v.dropped),
                    "written": list(v.written),
                    "read": list(v.read),
                }
                for k, v in self.sets.items()
            },
            "nlists_used": list(self.nlists_used),
            "contacts_used": list(self.contacts_used),
        }


# --------------------------------------------------------------------------- the pass

_IMPURE = ("random", "gauss", "removed")
_VALUE_KINDS = frozenset(("prop", "local", "contact"))
_NOTHING = frozenset()  # what a simple statement writes for every particle of a set


def _pos(node: ir.Node) -> str:
    return f"{node.span.line}:{node.span.col}"


class LivenessPass(Pass):
    name = "liveness"
    requires = ("parse",)
    provides = "facts['liveness']: allocated / ghosted / dropped per set; L001-L008"

    def apply(self, ctx: Context) -> None:
        with no_gc():
            model = scene_model(ctx)
        if model is None:
            return
        # With a syntax or name error some uses are missing from the IR (a misspelt `kk`
        # leaves `k` unused): the facts are still computed, but findings would cascade
        # from the one mistake, so they are held back until it is fixed.
        quiet = any(d.severity == ERROR and d.code[:1] in ("P", "N") for d in ctx.diagnostics)
        try:
            with no_gc():
                _Liveness(ctx, model, report=(lambda diag: None) if quiet else ctx.report).run()
        except RecursionError:  # absurdly deep statement nesting: nothing to add
            ctx.facts.setdefault("liveness", LivenessFacts())


class _Readers:
    """Who reads whom (outside its own update): the reverse of ``deps``, built when first
    asked for, since only the message of a value written but never used needs it."""

    def __init__(self, *deps: dict):
        self.deps = deps  # (deps, let_deps of _Liveness: a symbol's value is made of both)
        self.table: dict | None = None

    def get(self, x, default=()):
        if self.table is None:
            self.table = {}
            for table in self.deps:
                for t, ds in table.items():
                    for d in ds:
                        if d != t:
                            self.table.setdefault(d, set()).add(t)
        return self.table.get(x, default)


class _Liveness:
    def __init__(self, ctx: Context, model: SceneModel, report=None):
        self.ctx = ctx
        self.m = model
        self.report = report or ctx.report
        self.deps: dict[tuple, set] = {}  # symbol -> the symbols its value is made from
        # a let's local -> what its value reads: the model's summary set itself (never
        # changed; not copied into deps, and later writes of the local go to deps)
        self.let_deps: dict[tuple, set] = {}
        # what the lets of _block read, added to read_any after the walk in one go
        self.let_reads: list = []
        self.roots: set = set()
        self.read_any: set = set()  # value symbols read anywhere (not as their own update)
        self.written: set = set()
        self.across: dict[tuple, list] = {}  # ("prop", set, P) -> reasons (ghosting)
        self.ghost_written: set = set()
        self.write_stmts: list = []  # (stmt, target symbols)
        # the target symbols of the lets of _block (their statement: the local's binding)
        self.let_targets: list = []
        self.first_read_unset: dict[tuple, ir.Node] = {}  # L007 findings
        self.block_len: dict | None = None
        self.name_spans: dict | None = None

    # ---- reads of an expression, with the across-neighbour reads noted
    def _reads(self, e) -> set:
        if e is None:
            return set()
        m = self.m
        info = m.expr_info.get(id(e))
        if info is not None:  # summarised when the model was built: no walk
            reads, events = info[0], info[1]
            for n in events:
                if type(n) is ir.Diff:
                    self._diff_ghosts(n)
                    continue
                where = None
                for y in m.sym[id(n)]:
                    if y[0] == "prop":
                        if where is None:
                            where = f"{n.value.id}.{n.attr} at {_pos(n)}"
                        self.across.setdefault(y, []).append(where)
            return reads
        out: set = set()
        for n in expr_walk(e):
            s = m.sym.get(id(n))
            if s:
                out |= s
                if isinstance(n, ir.Attr):
                    for x in s:
                        if x[0] == "pvar" and m.bindings[x[1]].kind == "neighbour":
                            for y in s:
                                if y[0] == "prop":
                                    self.across.setdefault(y, []).append(
                                        f"{n.value.id}.{n.attr} at {_pos(n)}")
            elif isinstance(n, ir.Diff):
                self._diff_ghosts(n)
        return {x for x in out if x[0] in ("prop", "local", "contact")}

    def _diff_ghosts(self, d: ir.Diff) -> None:
        # a differential operator reads its operand at the neighbours (DC-PSE / stencils)
        m = self.m
        label = {"lap": "∇²", "grad": "∇", "div": "∇·", "partial": "∂"}.get(d.op, d.op)
        sets = set()
        for n in expr_walk(d.operand):
            s = m.sym.get(id(n))
            if not s:
                continue
            for x in s:
                if x[0] == "prop":
                    self.across.setdefault(x, []).append(f"{label} at {_pos(d)}")
                    sets.add(x[1])
        for st in sets:  # DC-PSE needs the neighbours' positions, a regular grid does not
            layouts = m.sets[st].layouts
            if not (layouts and all(lay.kind == "grid" for lay in layouts)):
                self.across.setdefault(("prop", st, "pos"), []).append(f"{label} at {_pos(d)}")

    def run(self) -> None:
        m, prog = self.m, self.m.program
        for st in m.sets:
            self.roots.add(("prop", st, "pos"))
        # initial values: a property's value is made from what its initialiser reads
        for sname, sdecl in m.sets.items():
            for p in sdecl.props:
                if p.init is not None:
                    r = self._reads(p.init)
                    x = ("prop", sname, p.name)
                    self.deps.setdefault(x, set()).update(r - {x})
                    self.read_any |= r
        self.init_done: set = set()  # ("prop", set, P) written for every particle so far
        # the values declared without an initial value: the only reads _use notes (L007)
        self.uninit = frozenset(
            [("prop", sname, p) for sname, props in m.props.items()
             for p, pdecl in props.items() if pdecl is not None and pdecl.init is None]
            + [("contact", c) for c, cdecl in m.contacts.items() if cdecl.init is None])
        for d in prog.decls:
            if isinstance(d, ir.Init):
                self._block(d.body, frozenset(), {})
        for d in prog.decls:
            if isinstance(d, ir.Timeloop):
                for e in (d.dt, d.steps, d.until):
                    self.roots |= self._reads(e)
                self._block(d.body, frozenset(), {})
        self.read_any.update(*self.let_reads)
        live = self._live()
        self._report(live)

    # ---- execution-order walk: dependencies and definite writes
    def _use(self, reads: set, node: ir.Node, through: dict, count: bool = True) -> None:
        """Reads at a point of execution: note those of values never set (L007).
        ``count=False``: the implicit read of a value by its own update (``x += 1``,
        ``∂x/∂t``), which does not make it used."""
        for x in reads:
            if x[0] == "prop":
                if x in self.init_done or x in self.first_read_unset:
                    continue
                decl = self.m.props[x[1]].get(x[2])
                if decl is None or decl.init is not None:
                    continue
                if through.get(x):
                    continue
                self.first_read_unset[x] = node
            elif x[0] == "contact":
                c = self.m.contacts[x[1]]
                if c.init is None and x not in self.init_done and x not in self.first_read_unset:
                    if not through.get(x):
                        self.first_read_unset[x] = node
        if count:
            self.read_any |= reads

    def _write(self, stmt, targets, value_reads: set, ctl: frozenset):
        deps = self.deps
        for t in targets:
            dep = deps.get(t)
            if dep is None:
                dep = deps[t] = set()
            dep |= value_reads
            if ctl:
                dep |= ctl
        self.written.update(targets)
        self.write_stmts.append((stmt, targets))

    def _block(self, stmts, ctl: frozenset, through: dict) -> set:
        """Walk a block; ``through``: props written for the current particle of a loop
        (readable through that particle only). Returns the props it writes for every
        particle of their set (definitely, on every path)."""
        done: set = set()
        m = self.m
        writes = m.writes
        expr_info = m.expr_info
        deps = self.deps
        let_deps = self.let_deps
        let_targets = self.let_targets
        let_reads = self.let_reads
        uninit = self.uninit
        for s in stmts:
            if s.__class__ is _Let:  # the most common statement: _stmt inline
                value = s.value
                info = expr_info.get(id(value)) if value is not None else None
                if info is not None and not info[1]:
                    r = info[0]  # what _reads gives for a summary without events
                else:
                    r = self._reads(value)
                if uninit and not uninit.isdisjoint(r):
                    self._use(r, s, through)
                else:
                    let_reads.append(r)  # what _use does for reads of values that have one
                targets = writes.get(id(s), ())
                for t in targets:  # _write(s, targets, r, ctl), inline
                    if ctl or t in deps or t in let_deps:  # (the last two: never, since
                        dep = deps.get(t)  # nothing writes a let's local before it)
                        if dep is None:
                            dep = deps[t] = set()
                        dep |= r
                        if ctl:
                            dep |= ctl
                    else:
                        let_deps[t] = r
                # (self.written is only asked about properties and contacts: a let
                # writes a local)
                let_targets.append(targets)
                continue
            got = self._stmt(s, ctl, through)
            if got:
                done |= got
        return done

    def _stmt(self, s, ctl: frozenset, through: dict) -> set:
        m = self.m
        if isinstance(s, ir.Let):
            r = self._reads(s.value)
            self._use(r, s, through)
            self._write(s, m.writes.get(id(s), ()), r, ctl)
            return _NOTHING
        if isinstance(s, ir.Assign):
            r = self._reads(s.value)
            targets = m.writes.get(id(s), frozenset())
            if s.op != "=":
                self._use(set(targets), s, through, count=False)
            self._use(r, s, through)
            self._write(s, targets, r - set(targets), ctl)
            # a write through the current particle of a loop over a set
            if isinstance(s.target, ir.Attr) and isinstance(s.target.value, ir.Name):
                ps = m.sym.get(id(s.target), frozenset())
                for x in ps:
                    if x[0] == "pvar":
                        b = m.bindings[x[1]]
                        if b.kind == "neighbour":
                            self.ghost_written |= {y for y in ps if y[0] == "prop"}
            for t in targets:
                if t[0] != "local":  # locals always have a value: not tracked for L007
                    through[t] = True
            return _NOTHING
        if isinstance(s, ir.If):
            r = self._reads(s.cond)
            self._use(r, s, through)
            c2 = ctl | frozenset(r)
            a = self._block(s.body, c2, dict(through))
            b = self._block(s.orelse, c2, dict(through))
            return a & b
        if isinstance(s, ir.Every):
            r = self._reads(s.interval)
            self._block(s.body, ctl | frozenset(r), dict(through))
            return set()
        if isinstance(s, ir.Foreach):
            uid = m.uid_of.get(id(s))
            b = m.bindings[uid] if uid is not None else None
            # writes seen so far in enclosing loops stay visible (the same outer particle)
            self._block(s.body, ctl, dict(through))
            if s.neighbours_of is not None:
                return set()
            # writes through the loop's particle at the body's top level cover the set, and
            # `if c: p.X = a else: p.X = b` there too
            done = set()
            if b is not None:
                pvar = ("pvar", b.uid)
                for st in s.body:
                    if st.__class__ is _Let:
                        continue  # (most statements)
                    if isinstance(st, ir.Assign):
                        if st.op == "=" and isinstance(st.target, ir.Attr):
                            syms = m.sym.get(id(st.target), frozenset())
                            if pvar in syms:
                                done |= {x for x in syms if x[0] == "prop"}
                    elif isinstance(st, ir.If) and st.orelse:
                        done |= self._both(st, b)
            self.init_done |= done
            return done
        if isinstance(s, ir.Integrate):
            eqs = [st for st in s.body if isinstance(st, ir.Equation)]
            for st in s.body:
                if not isinstance(st, ir.Equation):
                    self._stmt(st, ctl, through)
            for st in eqs:
                r = self._reads(st.rhs)
                targets = m.writes.get(id(st), frozenset())
                # the integrator updates the old value: the target is read, then written
                self._use(set(targets), st, through, count=False)
                self._use(r, st, through)
                self._write(st, targets, r - set(targets), ctl)
            return set()
        if isinstance(s, ir.Print):
            props = m.props.get(s.set, {})
            r = {("prop", s.set, p) for p in s.props if p in props}
            self._use(r, s, through)
            self.roots |= r
            return set()
        if isinstance(s, ir.Output):
            for c in s.columns:
                r = self._reads(c.value)
                self._use(r, c, through)
                self.roots |= r
            return set()
        return set()

    def _both(self, st: ir.If, b) -> set:
        def top(stmts):
            got = set()
            for x in stmts:
                if isinstance(x, ir.Assign) and x.op == "=" and isinstance(x.target, ir.Attr):
                    syms = self.m.sym.get(id(x.target), frozenset())
                    if ("pvar", b.uid) in syms:
                        got |= {y for y in syms if y[0] == "prop"}
                elif isinstance(x, ir.If) and x.orelse:
                    got |= self._both(x, b)
            return got

        return top(st.body) & top(st.orelse)

    # ---- liveness: everything the roots are made from
    def _live(self) -> set:
        # breadth first, a level at a time: the unions and differences run over whole sets
        deps, let_deps = self.deps, self.let_deps
        live = set(self.roots)
        frontier = live
        while frontier:
            reached = set()
            for x in frontier:
                d = deps.get(x)
                if d:
                    reached |= d
                d = let_deps.get(x)
                if d:
                    reached |= d
            reached -= live
            live |= reached
            frontier = reached
        return live

    # ---- findings and facts
    def _report(self, live: set) -> None:
        ctx, m = self.ctx, self.m
        src = ctx.source
        facts = LivenessFacts()
        readers = _Readers(self.deps, self.let_deps)  # who reads whom: only asked for L006 messages

        # every symbol named anywhere (only asked whether a symbol is in it)
        all_syms: set = set().union(*m.sym.values())
        all_syms |= self.read_any | self.written

        # properties
        for sname, decl in m.sets.items():
            props = m.props[sname]
            alloc, dropped, written, read, needed = [], [], [], [], []
            for p, pdecl in props.items():
                x = ("prop", sname, p)
                if x in self.written:
                    written.append(p)
                if x in self.read_any:
                    read.append(p)
                if p == "pos" or x in live:
                    needed.append(p)
                    alloc.append(p)
                    continue
                if pdecl is None:  # id: allocated when read; else runtime-internal
                    if x in self.read_any:
                        alloc.append(p)
                    continue
                # Not needed. Still allocated when some statement reads it (a statement
                # that only feeds unused values, skippable through `dead`), so that code
                # generated without skipping dead statements stays valid.
                if x in self.read_any:
                    alloc.append(p)
                else:
                    dropped.append(p)
                referenced = x in all_syms or x in self.roots
                if x in self.written:
                    why = self._why_dead(x, readers, live)
                    self.report(WrittenNeverRead(self._span(pdecl), what=f"property '{p}' of '{sname}'",
                                                why=why, data={"set": sname, "prop": p}))
                elif not referenced:
                    fixes = delete_lines_fix(src, pdecl, f"Remove unused property '{p}'") \
                        if len(decl.props) > 1 else ()
                    self.report(UnusedProperty(self._span(pdecl), prop=p, set=sname,
                                              why="never used", fixes=fixes))
                else:
                    self.report(UnusedProperty(
                        self._span(pdecl), prop=p, set=sname,
                        why="only read to compute values that are never used"))
            ghosted, reasons = [], {}
            for p in props:
                x = ("prop", sname, p)
                if x in self.across and p in alloc:  # reads in dead code too: see allocated
                    ghosted.append(p)
                    reasons[p] = self.across[x]
            facts.sets[sname] = SetLiveness(
                allocated=tuple(alloc), ghosted=tuple(ghosted), dropped=tuple(dropped),
                written=tuple(written), read=tuple(read), needed=tuple(needed),
                ghost_reasons=reasons,
                ghost_written=tuple(p for p in props if ("prop", sname, p) in self.ghost_written),
            )

        # neighbour lists: pos of their sets is ghosted for the neighbour search
        used_lists = []
        for nl in m.nlists:
            if nl in m.loop_nlist.values():
                used_lists.append(nl)
                for st in m.nlists[nl].sets:
                    sl = facts.sets.get(st)
                    if sl is not None and "pos" not in sl.ghosted:
                        sl.ghosted = ("pos",) + sl.ghosted
                    if sl is not None:
                        sl.ghost_reasons.setdefault("pos", []).append(f"neighbour search of '{nl}'")
            else:
                has_contact = any(c.nlist == nl for c in m.contacts.values())
                fixes = () if has_contact else delete_lines_fix(
                    src, m.nlists[nl], f"Remove unused neighbour list '{nl}'")
                self.report(UnusedNeighbourList(self._span(m.nlists[nl]), nlist=nl, fixes=fixes))
        facts.nlists_used = tuple(used_lists)

        # contacts
        used_contacts = []
        for cname, c in m.contacts.items():
            x = ("contact", cname)
            if x in live or x in self.read_any:  # read: needed, or read by dead statements
                used_contacts.append(cname)
            if x in live:
                pass
            elif x in self.written:
                self.report(WrittenNeverRead(self._span(c), what=f"contact state '{cname}'",
                                            why=self._why_dead(x, readers, live)))
            elif x not in all_syms:
                self.report(UnusedContact(self._span(c), contact=cname, fixes=delete_lines_fix(
                    src, c, f"Remove unused contact '{cname}'")))
            else:
                self.report(UnusedContact(self._span(c), contact=cname))
        facts.contacts_used = tuple(used_contacts)

        # params: any read counts (they cost nothing at run time, but clutter the scene)
        # (a name is a param symbol only when the program declares that param)
        used_params = {p for p in m.params if ("param", p) in all_syms}
        for pname, p in m.params.items():
            if pname not in used_params:
                self.report(UnusedParam(self._span(p), param=pname, fixes=delete_lines_fix(
                    src, p, f"Remove unused param '{pname}'")))
        facts.params_used = tuple(p for p in m.params if p in used_params)

        # externs
        called = {c.func for c in m.extern_calls}
        for ename, ex in m.externs.items():
            if ename not in called:
                self.report(UnusedExtern(self._span(ex), extern=ename, fixes=delete_lines_fix(
                    src, ex, f"Remove unused extern '{ename}'")))
        facts.externs_used = tuple(e for e in m.externs if e in called)

        # locals: read directly anywhere
        self._unused_locals()

        # read before write (of live values only: an unused one already has its finding)
        for x, node in sorted(self.first_read_unset.items(), key=lambda kv: (
                kv[1].span.line, kv[1].span.col)):
            if x not in live:
                continue
            what = f"property '{x[2]}' of '{x[1]}'" if x[0] == "prop" else f"contact '{x[1]}'"
            self.report(ReadBeforeWrite(self._reader(node, x).span, what=what))

        # dead statements
        facts.dead = self._dead_statements(live)
        ctx.facts["liveness"] = facts

    def _reader(self, stmt: ir.Node, x: tuple) -> ir.Node:
        """The expression of ``stmt`` that reads ``x`` (the statement if none does)."""
        parts = []
        if isinstance(stmt, ir.Assign):
            parts = ([stmt.target] if stmt.op != "=" else []) + [stmt.value]
        elif isinstance(stmt, (ir.Let, ir.Column)):
            parts = [stmt.value]
        elif isinstance(stmt, ir.If):
            parts = [stmt.cond]
        for e in parts:
            for n in expr_walk(e):
                if x in self.m.sym.get(id(n), ()):
                    return n
        return stmt

    def _span(self, node: ir.Node) -> Span:
        """The span of the declared name (from resolve's symbols), else the node's."""
        if self.name_spans is None:
            self.name_spans = {}
            table = self.ctx.facts.get("resolve")
            for sym in getattr(table, "symbols", ()) or ():
                sp = getattr(sym, "span", None)
                if sym.node is not None and sp is not None and sp.line:
                    self.name_spans.setdefault(id(sym.node), sp)
        return self.name_spans.get(id(node), node.span)

    def _unused_locals(self) -> None:
        m, ctx = self.m, self.ctx
        # every local is written by its let (m.writes): the written locals nothing reads,
        # in binding order
        unread = sorted(x[1] for x in set().union(*m.writes.values()) - self.read_any
                        if x[0] == "local")
        for uid in unread:
            b = m.bindings[uid]
            if b.kind != "local" or b.name.startswith("_"):
                continue
            let = b.node
            fixes = ()
            if self._pure(let.value) and self._has_siblings(let):
                fixes = delete_lines_fix(ctx.source, let, f"Remove unused local '{b.name}'")
            self.report(UnusedLocal(self._span(let), local=b.name, fixes=fixes))

    def _pure(self, e) -> bool:
        for n in expr_walk(e):
            if isinstance(n, ir.Call) and (n.func in _IMPURE or n.func in self.m.externs):
                return False
        return True

    def _has_siblings(self, let) -> bool:
        # deleting the only statement of a block would leave the block empty
        if self.block_len is None:
            self.block_len = {}
            for blk in stmt_blocks(self.m.program):
                for x in blk:
                    self.block_len[id(x)] = len(blk)
        return self.block_len.get(id(let), 0) > 1

    def _why_dead(self, x, readers, live) -> str:
        rs = [r for r in readers.get(x, ()) if r not in live]
        if not rs:
            return "written but never read"
        names = sorted(self._sym_name(r) for r in rs)
        return "written, but only used for values that are never used (" + ", ".join(names) + ")"

    def _sym_name(self, x) -> str:
        if x[0] == "prop":
            return f"{x[1]}.{x[2]}"
        if x[0] == "local":
            return self.m.bindings[x[1]].name
        return str(x[1])

    def _dead_statements(self, live: set) -> list:
        dead_ids = set()
        dead = []
        for stmt, targets in self.write_stmts:
            if targets and live.isdisjoint(targets):
                dead_ids.add(id(stmt))
        # a let writes its one local: dead when that is not live (its binding's node)
        bindings = self.m.bindings
        for x in set().union(*self.let_targets) - live:
            dead_ids.add(id(bindings[x[1]].node))
        if not dead_ids:
            return dead  # a compound statement is dead only when what it holds is
        # compound statements all of whose contents are dead are dead too
        def visit(s) -> bool:
            if id(s) in dead_ids:
                return True
            if isinstance(s, (ir.If, ir.Foreach, ir.Every, ir.Integrate)):
                kids = list(s.body) + list(getattr(s, "orelse", ()))
                results = [visit(k) for k in kids]
                if kids and all(results):
                    dead_ids.add(id(s))
                    return True
            return False

        for d in self.m.program.decls:
            if isinstance(d, (ir.Init, ir.Timeloop)):
                for s in d.body:
                    visit(s)
        for blk in stmt_blocks(self.m.program):
            for n in blk:
                if id(n) in dead_ids:
                    n.ann["dead"] = True
                    dead.append(n)
        dead.sort(key=lambda n: (n.span.line, n.span.col))
        return dead
