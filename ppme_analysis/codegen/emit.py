"""IR → a readable Python module with numba kernels that runs on ``ppme_runtime``.

The generated module has three parts:

* ``make_params(overrides)``: every param in SI, computed from its declaration (so a
  ``--param`` override of ``γn`` also moves ``γt = γn/2``);
* one ``@njit`` kernel per particle loop (``foreach p in set`` with its neighbour loops,
  per-particle initial values, the right sides of an integrator block, each reduction).
  Vectors are scalarised: ``let n = rij / r`` becomes ``l_n_0, l_n_1, l_n_2``;
* ``class Simulation``: builds the ``rt.Scene`` (only the properties liveness keeps,
  ghosting only those read across neighbours), runs ``init``, then per step the timeloop's
  statements; ``every`` blocks run after the step (and once at step 0).

It uses the analyses: ``node.ann["type"]`` (scalar/vector), ``ann["si_factor"]`` (units of
literals), ``facts["liveness"]`` (allocation, ghosts), ``facts["operators"]`` (each operator
application computed once per stage into a derived field), ``ann["hoist"]`` (invariants
evaluated once, outside the loop).
"""

from __future__ import annotations

import contextlib
import hashlib
from dataclasses import dataclass, field

from .. import ir
from .names import Namer, ascii_name

KERNEL_DECORATOR = '@njit(cache=True, error_model="numpy")'

MATH = {
    "sqrt": "math.sqrt", "exp": "math.exp", "expm1": "math.expm1", "log": "math.log",
    "log1p": "math.log1p", "log2": "math.log2", "log10": "math.log10", "sin": "math.sin",
    "cos": "math.cos", "tan": "math.tan", "asin": "math.asin", "acos": "math.acos",
    "atan": "math.atan", "atan2": "math.atan2", "sinh": "math.sinh", "cosh": "math.cosh",
    "tanh": "math.tanh", "hypot": "math.hypot", "cbrt": "np.cbrt", "abs": "abs",
    "fabs": "abs", "floor": "math.floor", "ceil": "math.ceil",
}

# what a PairSplit body may call: pure functions that LLVM runs on several pairs at once
# (numba has no vector libm here: exp, log, pow... stay one pair at a time, unsplit)
_SPLIT_CALLS = frozenset({"sqrt", "abs", "fabs", "vec", "dot", "cross", "norm", "normalize",
                          "min", "max", "fma"})


def _small_int_power(ex) -> bool:
    """An exponent that ExprEmitter._power writes as products."""
    if isinstance(ex, ir.Unary) and ex.op == "-":
        ex = ex.operand
    return isinstance(ex, ir.Num) and ex.unit is None and float(ex.value).is_integer() \
        and abs(float(ex.value)) <= 4


class CodegenError(Exception):
    def __init__(self, node: ir.Node | None, message: str):
        super().__init__(message)
        self.span = node.span if node is not None else ir.NOSPAN
        self.message = message


# --------------------------------------------------------------------------- building blocks


class Lines:
    def __init__(self, level: int = 0):
        self.lines: list[str] = []
        self.level = level

    def add(self, text: str) -> None:
        self.lines.append("    " * self.level + text)

    def indent(self):
        lines = self

        class _Ctx:
            def __enter__(self):
                lines.level += 1

            def __exit__(self, *a):
                lines.level -= 1

        return _Ctx()

    def text(self) -> str:
        return "\n".join(self.lines)


@dataclass
class V:
    """An emitted value: one Python expression per component."""

    comps: list[str]
    vector: bool = False

    @property
    def s(self) -> str:
        return self.comps[0]


_ATOM = None


def _atomic(code: str) -> bool:
    """A name, a number or a plain subscript: cheap to repeat, no temporary needed."""
    import re

    global _ATOM
    if _ATOM is None:
        _ATOM = re.compile(r"^(?:[A-Za-z_]\w*(?:\[[\w, ]+\])?|\(?-?[0-9.e+-]+\)?)$")
    return bool(_ATOM.match(code))


@dataclass
class Binding:
    """A particle variable bound to one concrete set at an index variable."""

    set: str
    index: str


@dataclass
class PairSplit:
    """A neighbour loop's body written between two passes (ModuleGen._pair_split): the
    neighbour's properties are read from rows gathered before it (``_g_*``), the particle's
    from locals loaded before it (``_p_*``), and each accumulation ``p.X += v`` stores v in
    a row (``_a_*``, 0 where the body does not reach it) that a pass after it adds to p and,
    with Newton's third law, to q. The body then reads and writes contiguous rows only:
    numba (LLVM) runs it on several pairs at once (SIMD)."""

    key: str
    source: Binding
    target: Binding
    accs: dict  # id(Assign) -> (property, its Assign), in statement order
    max_row: str
    alloc: Lines  # the kernel's lines: the rows are allocated once, at its start
    gathered: dict = field(default_factory=dict)  # property -> (row names, loads)
    loaded: dict = field(default_factory=dict)  # property -> (local names, loads)
    acc_names: dict = field(default_factory=dict)  # id(Assign) -> local names

    def _names(self, em: "ExprEmitter", stem: str, prop: str, vector: bool) -> list[str]:
        base = f"{stem}_{ascii_name(prop)}"
        names = [f"{base}_{a}_{self.key}" for a in range(em.gen.dim)] if vector \
            else [f"{base}_{self.key}"]
        em.namer.used.update(names)
        return names

    def read(self, em: "ExprEmitter", b: Binding, prop: str) -> V | None:
        vector = em.gen.is_vector_prop(b.set, prop)
        if b == self.target:
            if prop not in self.gathered:
                arr = em.array(b.set, prop)
                rows = self._names(em, "_g", prop, vector)
                loads = [f"{arr}[j, {a}]" for a in range(len(rows))] if vector else [f"{arr}[j]"]
                self.gathered[prop] = (rows, loads)
                for r in rows:
                    self.alloc.lines.insert(0, f"    {r} = np.empty({self.max_row})")
            return V([f"{r}[_q_{self.key}]" for r in self.gathered[prop][0]], vector)
        if b == self.source:
            if prop not in self.loaded:
                arr = em.array(b.set, prop)
                names = self._names(em, "_p", prop, vector)
                loads = [f"{arr}[i, {a}]" for a in range(len(names))] if vector else [f"{arr}[i]"]
                self.loaded[prop] = (names, loads)
            return V(list(self.loaded[prop][0]), vector)
        return None

    def accumulate(self, em: "ExprEmitter", s: ir.Assign) -> None:
        v = em.expr(s.value)
        names = self.acc_names[id(s)]
        if len(names) > 1 and not v.vector:
            v = em.vec_of(v)
        for n, c in zip(names, v.comps):
            em.lines.add(f"{n} = {c}")


@dataclass
class Args:
    """A kernel's arguments: name in the kernel → Python expression in the driver."""

    items: dict[str, str] = field(default_factory=dict)

    def add(self, name: str, driver: str) -> str:
        self.items.setdefault(name, driver)
        return name


@dataclass
class Kernel:
    name: str
    doc: str
    args: Args
    body: Lines
    returns: str | None = None
    decorator: str = KERNEL_DECORATOR

    def source(self) -> str:
        params = ", ".join(self.args.items)
        out = [self.decorator, f"def {self.name}({params}):"]
        if self.doc:
            out.append(f'    """{self.doc}"""')
        out.append(self.body.text() or "    pass")
        if self.returns:
            out.append(f"    return {self.returns}")
        return "\n".join(out)

    def call(self) -> str:
        return f"{self.name}({', '.join(self.args.items.values())})"


# --------------------------------------------------------------------------- expressions


class ExprEmitter:
    """Emits expressions and statements inside one kernel (or the driver, ``kernel=None``)."""

    def __init__(self, gen: "ModuleGen", lines: Lines, args: Args | None):
        self.gen = gen
        self.lines = lines
        self.args = args  # None: driver code
        self.scopes: list[dict[str, V]] = [{}]
        self.particles: dict[str, Binding] = {}
        self.bare: Binding | None = None  # bare property names (integrator blocks, inits)
        self.contacts: dict[str, tuple[str, str]] = {}  # contact name -> (array arg, k var)
        self.derived: list[tuple[ir.Diff, str, str]] = []  # (node, buffer arg, index)
        self.outer: dict[str, V] = {}  # driver locals visible inside the kernel
        # properties of the loop particle kept in locals during its iteration
        self.cached: dict[tuple[str, str, str], V] = {}
        # inside a half-list loop: id(Assign) -> (parity, neighbour binding, owned count)
        self.half_reaction: dict[int, tuple] = {}
        self.pair_buffers: set[str] = set()  # neighbour loops' scratch rows in this kernel
        self.pair_mode: str | None = None  # how neighbour loops are written (neighbour_loop)
        self.split: PairSplit | None = None  # a pair body written as compute between passes
        self.where_called: str | None = None  # the driver method calling this kernel
        # kernels name their locals on their own, so equal loops give equal kernels
        self.namer = Namer() if args is not None else gen.namer
        if args is not None:
            self.namer.used |= {c for cs in gen.param_comps.values() for c in cs}

    # ---- helpers
    @property
    def in_kernel(self) -> bool:
        return self.args is not None

    def tmp(self, v: V, base: str = "t") -> V:
        if not v.vector:
            if _atomic(v.s):
                return v
            name = self.namer.fresh(f"_{base}")
            self.lines.add(f"{name} = {v.s}")
            return V([name])
        names = []
        stem = self.namer.fresh(f"_{base}")
        for a, c in enumerate(v.comps):
            if _atomic(c):
                names.append(c)
                continue
            nm = f"{stem}_{a}"
            self.namer.used.add(nm)
            self.lines.add(f"{nm} = {c}")
            names.append(nm)
        return V(names, True)

    def reserve_outer(self) -> None:
        for v in self.outer.values():
            self.namer.used.update(v.comps)

    def lookup(self, name: str) -> V | None:
        for sc in reversed(self.scopes):
            if name in sc:
                return sc[name]
        if name in self.outer:
            v = self.outer[name]
            if self.in_kernel:
                for c in v.comps:
                    self.args.add(c, c)
            return v
        return None

    def param(self, name: str) -> V:
        comps = self.gen.param_comps[name]
        if self.in_kernel:
            for c in comps:
                self.args.add(c, c)
        return V(list(comps), len(comps) > 1 or self.gen.param_is_vector[name])

    def array(self, set_name: str, prop: str) -> str:
        name = f"A_{ascii_name(set_name)}_{ascii_name(prop)}"
        if self.in_kernel:
            self.args.add(name, f"S[{set_name!r}].arrays[{prop!r}]")
        return name

    def prop(self, b: Binding, prop: str, node: ir.Node) -> V:
        if prop not in self.gen.allocated(b.set) and prop != "pos":
            raise CodegenError(node, f"property {prop!r} of {b.set!r} is not allocated")
        cached = self.cached.get((b.set, b.index, prop))
        if cached is not None:
            return cached
        if self.split is not None:
            v = self.split.read(self, b, prop)
            if v is not None:
                return v
        arr = self.array(b.set, prop)
        if self.gen.is_vector_prop(b.set, prop):
            return V([f"{arr}[{b.index}, {a}]" for a in range(self.gen.dim)], True)
        return V([f"{arr}[{b.index}]"])

    def vec_of(self, v: V) -> V:
        if v.vector:
            return v
        s = self.tmp(v)
        return V([s.s] * self.gen.dim, True)

    # ---- expressions
    def expr(self, e: ir.Expr) -> V:
        hoisted = self.gen.hoisted_value(e, self)
        if hoisted is not None:
            return hoisted
        m = getattr(self, "_e_" + type(e).__name__, None)
        if m is None:
            raise CodegenError(e, f"cannot generate code for {type(e).__name__}")
        return m(e)

    def _e_Num(self, e: ir.Num) -> V:
        factor = e.ann.get("si_factor", 1.0) if e.unit is not None else 1.0
        t = e.ann.get("type")
        if isinstance(e.value, int) and factor == 1.0 and t is not None and t.kind == "integer":
            return V([str(e.value)])
        return V([repr(float(e.value) * float(factor))])

    def _e_Name(self, e: ir.Name) -> V:
        sym = e.ann.get("symbol")
        kind = getattr(sym, "kind", None)
        v = self.lookup(e.id)
        if v is not None and kind in (None, "local"):
            return v
        if kind == "param":
            return self.param(e.id)
        if kind == "property":
            if self.bare is None:
                raise CodegenError(e, f"property {e.id!r} used outside an integrator block")
            return self.prop(self.bare, e.id, e)
        if kind == "contact":
            if e.id not in self.contacts:
                raise CodegenError(e, f"contact {e.id!r} used outside a neighbour loop")
            arr, k = self.contacts[e.id]
            comps = self.gen.contact_components[e.id]
            if comps > 1:
                return V([f"{arr}[{k}, {a}]" for a in range(comps)], True)
            return V([f"{arr}[{k}, 0]"])
        if kind == "builtin" or (sym is None and e.id in ("time", "step")):
            if e.id == "pi":
                return V([repr(3.141592653589793)])
            if e.id == "time":
                return V([self.args.add("t_now", "self.time") if self.in_kernel else "self.time"])
            if e.id == "step":
                return V([self.args.add("step_no", "self.step") if self.in_kernel else "self.step"])
        if v is not None:
            return v
        raise CodegenError(e, f"cannot use {e.id!r} here")

    def _e_Attr(self, e: ir.Attr) -> V:
        if isinstance(e.value, ir.Name) and e.value.id in self.particles:
            b = self.particles[e.value.id]
            if e.attr == "id":
                return V([f"{self.array(b.set, 'id')}[{b.index}]"])
            return self.prop(b, e.attr, e)
        base = self.expr(e.value)
        if not base.vector or e.attr not in "xyz" or len(e.attr) != 1:
            raise CodegenError(e, f"no component {e.attr!r} here")
        a = "xyz".index(e.attr)
        if a >= len(base.comps):
            raise CodegenError(e, f"no component {e.attr!r} in a {len(base.comps)}-d vector")
        return V([base.comps[a]])

    def _e_Unary(self, e: ir.Unary) -> V:
        v = self.expr(e.operand)
        if e.op == "-":
            return V([f"(-{c})" for c in v.comps], v.vector)
        if e.op == "not":
            return V([f"(not {v.s})"])
        return v

    def _e_BinOp(self, e: ir.BinOp) -> V:
        op = e.op
        if op in ("and", "or"):
            a, b = self.expr(e.left), self.expr(e.right)
            return V([f"({a.s} {op} {b.s})"])
        if op in ir.COMPARE_OPS:
            a, b = self.expr(e.left), self.expr(e.right)
            return V([f"({a.s} {op} {b.s})"])
        if op == "^":
            return self._power(e)
        a, b = self.expr(e.left), self.expr(e.right)
        if op == "·":
            a, b = self.tmp(a), self.tmp(b)
            return V(["(" + " + ".join(f"{x} * {y}" for x, y in zip(a.comps, b.comps)) + ")"])
        if op == "×":
            a, b = self.tmp(a), self.tmp(b)
            x, y = a.comps, b.comps
            if len(x) == 2:
                return V([f"({x[0]} * {y[1]} - {x[1]} * {y[0]})"])
            return V([f"({x[1]} * {y[2]} - {x[2]} * {y[1]})",
                      f"({x[2]} * {y[0]} - {x[0]} * {y[2]})",
                      f"({x[0]} * {y[1]} - {x[1]} * {y[0]})"], True)
        if a.vector or b.vector:
            if not a.vector:
                a = self.tmp(a)
            if not b.vector:
                b = self.tmp(b)
            n = len(a.comps) if a.vector else len(b.comps)
            ac = a.comps if a.vector else [a.s] * n
            bc = b.comps if b.vector else [b.s] * n
            return self.tmp(V([f"({x} {op} {y})" for x, y in zip(ac, bc)], True))
        return V([f"({a.s} {op} {b.s})"])

    def _power(self, e: ir.BinOp) -> V:
        base = self.expr(e.left)
        ex = e.right
        n = None
        if isinstance(ex, ir.Num) and ex.unit is None and float(ex.value).is_integer():
            n = int(ex.value)
        elif isinstance(ex, ir.Unary) and ex.op == "-" and isinstance(ex.operand, ir.Num) \
                and float(ex.operand.value).is_integer():
            n = -int(ex.operand.value)
        if n is not None and -4 <= n <= 4:
            if n == 0:
                return V(["1.0"])
            b = self.tmp(base)
            prod = " * ".join([b.s] * abs(n))
            return V([f"({prod})" if n > 0 else f"(1.0 / ({prod}))"])
        p = self.expr(ex)
        return V([f"({base.s} ** {p.s})"])

    def _e_IfExp(self, e: ir.IfExp) -> V:
        c = self.tmp(self.expr(e.cond))
        a, b = self.expr(e.then), self.expr(e.orelse)
        if a.vector or b.vector:
            a, b = self.vec_of(a), self.vec_of(b)
            return self.tmp(V([f"({x} if {c.s} else {y})" for x, y in zip(a.comps, b.comps)], True))
        return V([f"({a.s} if {c.s} else {b.s})"])

    def _e_Call(self, e: ir.Call) -> V:
        f = e.func
        sym = e.ann.get("symbol")
        if getattr(sym, "kind", None) == "extern" or f in self.gen.externs:
            # vectors go in and come out as tuples; the function is jitted at run time
            args = [self.expr(a) for a in e.args]
            text = ", ".join(f"({', '.join(a.comps)},)" if a.vector else a.s for a in args)
            call = f"X_{ascii_name(f)}({text})"
            x = self.gen.externs[f]
            if x.result is not None and x.result.kind == "vector":
                name = self.namer.fresh("_ext")
                self.lines.add(f"{name} = {call}")
                return V([f"{name}[{a}]" for a in range(self.gen.dim)], True)
            return V([call])
        if f == "vec":
            comps = [self.expr(a).s for a in e.args]
            return self.tmp(V(comps, True))
        if f in ("dot", "cross"):
            return self._e_BinOp(ir.BinOp(op="·" if f == "dot" else "×", left=e.args[0],
                                          right=e.args[1], span=e.span))
        if f == "norm":
            v = self.tmp(self.expr(e.args[0]))
            return V(["math.sqrt(" + " + ".join(f"{c} * {c}" for c in v.comps) + ")"])
        if f == "normalize":
            v = self.tmp(self.expr(e.args[0]))
            nrm = self.tmp(V(["math.sqrt(" + " + ".join(f"{c} * {c}" for c in v.comps) + ")"]))
            return self.tmp(V([f"({c} / {nrm.s})" for c in v.comps], True))
        if f == "random":
            return V(["np.random.random()"])
        if f == "gauss":
            return V(["np.random.standard_normal()"])
        if f in ("min", "max"):
            args = [self.expr(a).s for a in e.args]
            return V([f"{f}({', '.join(args)})"])
        if f == "pow":
            a, b = self.expr(e.args[0]), self.expr(e.args[1])
            return V([f"({a.s} ** {b.s})"])
        if f == "fma":
            a, b, c = (self.expr(x).s for x in e.args)
            return V([f"({a} * {b} + {c})"])  # numba has no fused multiply-add in math
        if f in ("floor", "ceil"):
            return V([f"float({MATH[f]}({self.expr(e.args[0]).s}))"])
        if f in MATH:
            args = [self.expr(a).s for a in e.args]
            return V([f"{MATH[f]}({', '.join(args)})"])
        if f in ("removed", "count") and not self.in_kernel:
            return self.gen.driver_scene_call(e)
        raise CodegenError(e, f"cannot generate code for a call of {f!r} here")

    def _e_Diff(self, e: ir.Diff) -> V:
        for node, buf, index in self.derived:
            if node == e and index == "inline":
                return V([buf])
            if node == e:
                if self.gen.diff_is_vector(e):
                    return V([f"{buf}[{index}, {a}]" for a in range(self.gen.dim)], True)
                return V([f"{buf}[{index}]"])
        raise CodegenError(e, "a differential operator is only available in an integrator "
                              "block or a particle loop over its set")

    def _e_Reduction(self, e: ir.Reduction) -> V:
        if self.in_kernel:
            raise CodegenError(e, "a reduction inside a particle loop is not supported; "
                                  "compute it with `let` before the loop")
        return self.gen.reduction_call(e, self)

    # ---- statements
    def stmts(self, body) -> None:
        for s in body:
            if s.ann.get("dead"):
                continue  # liveness: its value reaches nothing the scene observes
            self.gen.comment(self.lines, s)
            m = getattr(self, "_s_" + type(s).__name__, None)
            if m is None:
                raise CodegenError(s, f"`{type(s).__name__.lower()}` is not allowed here")
            m(s)

    def _s_Let(self, s: ir.Let) -> None:
        v = self.expr(s.value)
        base = self.namer.fresh(f"l_{s.name}")
        if v.vector:
            names = [f"{base}_{a}" for a in range(len(v.comps))]
            self.namer.used.update(names)
            for n, c in zip(names, v.comps):
                self.lines.add(f"{n} = {c}")
            self.scopes[-1][s.name] = V(names, True)
        else:
            self.lines.add(f"{base} = {v.s}")
            self.scopes[-1][s.name] = V([base])

    def _target(self, t: ir.Expr) -> V | None:
        if isinstance(t, ir.Name):
            sym = t.ann.get("symbol")
            kind = getattr(sym, "kind", None)
            if kind == "contact":
                return self._e_Name(t)
            for sc in reversed(self.scopes):
                if t.id in sc:
                    return sc[t.id]
            raise CodegenError(t, f"cannot assign {t.id!r} here (an outer variable of a loop)")
        if isinstance(t, ir.Attr) and isinstance(t.value, ir.Name):
            b = self.particles.get(t.value.id)
            if b is None:
                raise CodegenError(t, "only a property of a loop particle can be assigned")
            if b.index != "i":
                raise CodegenError(t, f"writing a property of the neighbour {t.value.id!r} is "
                                      "not supported: write to the particle of the outer loop")
            if t.attr not in self.gen.allocated(b.set):
                return None  # dropped by liveness: written but never read
            return self.prop(b, t.attr, t)
        raise CodegenError(t, "cannot assign to this expression")

    def _s_Assign(self, s: ir.Assign) -> None:
        prop = self.gen.observation_only().get(id(s)) if self.in_kernel else None
        if prop is not None:
            flag = self.args.add(f"obs_{ascii_name(prop)}",
                                 self.gen.observe_flag(prop, self.where_called))
            self.lines.add(f"if {flag}:  # read by `every` blocks only: on their steps")
            with self.lines.indent():
                self._assign(s)
            return
        self._assign(s)

    def _assign(self, s: ir.Assign) -> None:
        if self.split is not None and id(s) in self.split.accs:
            self.split.accumulate(self, s)
            return
        target = self._target(s.target)
        if target is None:
            self.lines.add("pass  # property never read: not allocated")
            return
        v = self.expr(s.value)
        if target.vector and not v.vector:
            v = self.vec_of(v)
        half = self.half_reaction.get(id(s))
        v = self.tmp(v, "rhs") if (s.op == "=" and target.vector) or half else v
        op = s.op
        for tc, c in zip(target.comps, v.comps):
            self.lines.add(f"{tc} {op} {c}")
        if half:
            # Newton's third law: the pair is visited once, q gets the mirrored term
            parity, qb, n_owned = half
            qv = self.prop(qb, s.target.attr, s)
            sign = "" if parity > 0 else "-"
            if s.target.attr in self.gen.ghosted(qb.set):
                # a ghost copy that neighbours read must keep its owner's value
                self.lines.add(f"if {qb.index} < {n_owned}:")
                with self.lines.indent():
                    for qc, c in zip(qv.comps, v.comps):
                        self.lines.add(f"{qc} {op} {sign}{c}")
            else:
                # a ghost slot of a property nobody reads across neighbours is scratch
                # (ppme_runtime/neighbours.py): no branch per pair
                for qc, c in zip(qv.comps, v.comps):
                    self.lines.add(f"{qc} {op} {sign}{c}")

    def _s_If(self, s: ir.If) -> None:
        c = self.expr(s.cond)
        self.lines.add(f"if {c.s}:")
        with self.lines.indent():
            self.scopes.append({})
            self.stmts(s.body) if s.body else self.lines.add("pass")
            self.scopes.pop()
        if s.orelse:
            self.lines.add("else:")
            with self.lines.indent():
                self.scopes.append({})
                self.stmts(s.orelse)
                self.scopes.pop()

    def _s_Foreach(self, s: ir.Foreach) -> None:
        if s.neighbours_of is None:
            raise CodegenError(s, "a particle loop inside a particle loop is not supported "
                                  "(use a neighbour loop)")
        self.gen.neighbour_loop(self, s)


# --------------------------------------------------------------------------- the module


class ModuleGen:
    def __init__(self, ctx, path: str = "<string>"):
        self.ctx = ctx
        self.program: ir.Program = ctx.program
        self.path = path
        self.namer = Namer()
        self.kernels: list[Kernel] = []
        self.source_lines = ctx.source.splitlines()
        live = ctx.facts.get("liveness")
        self.live_sets = getattr(live, "sets", {}) or {}
        self.resolve = ctx.facts.get("resolve")
        ops = ctx.facts.get("operators")
        self.hoisted_nodes = list(getattr(ops, "hoisted", []) or [])
        self.sets = {s.name: s for s in self.program.of(ir.ParticleSet)}
        self.props = {s.name: {p.name: p for p in s.props} for s in self.sets.values()}
        self.nlists = {n.name: n for n in self.program.of(ir.Neighbours)}
        self.contacts_decl = {c.name: c for c in self.program.of(ir.Contact)}
        self.externs = {x.name: x for x in self.program.of(ir.Extern)}
        self.params = self.program.of(ir.Param)
        domains = self.program.of(ir.Domain)
        if len(domains) != 1:
            raise CodegenError(domains[1] if domains else None,
                               "a runnable scene needs exactly one domain")
        self.domain = domains[0]
        self.dim = len(self.domain.axes)
        self.param_comps: dict[str, list[str]] = {}
        self.param_is_vector: dict[str, bool] = {}
        for p in self.params:
            vec = self._is_vector_type(p)
            base = self.namer.fresh(f"P_{p.name}")
            self.param_is_vector[p.name] = vec
            if vec:
                comps = [f"{base}_{a}" for a in range(self.dim)]
                self.namer.used.update(comps)
                self.param_comps[p.name] = comps
            else:
                self.param_comps[p.name] = [base]
        self.contact_components = {
            c.name: (self.dim if (c.type and c.type.kind == "vector") else 1)
            for c in self.contacts_decl.values()
        }
        self.buffers: dict[str, str] = {}  # name -> numpy allocation expression (driver)
        self.sources_of: dict[str, set[str]] = {}  # nlist -> sets used as p in its loops
        self.grid_sets: set[str] = {
            s.name for s in self.sets.values() if len(s.layouts) == 1 and s.layouts[0].kind == "grid"
        }
        self.dcpse_sets: set[str] = set()
        self.state_props: dict[str, list[str]] = {}
        self.prime_lines = Lines(2)
        self.inline_stencil = False
        self.sweeps: list[tuple[str, tuple[str, ...]]] = []  # grid sweeps: (set, properties)
        self.flush_kernels = 0  # grid sweeps that take the opt-in flush_subnormals (fpenv)
        self._analyse_symmetry()
        self.hoist_values: list[tuple[ir.Expr, str, V]] = []

    # ---- Newton's third law
    def _analyse_symmetry(self) -> None:
        """Which neighbour lists can be half lists (see codegen/symmetry.py)."""
        from .symmetry import analyse

        self.loop_symmetry: dict[int, object] = {}
        verdicts: dict[str, list[bool]] = {}
        for loop in self.program.walk():
            if not isinstance(loop, ir.Foreach) or loop.set is None:
                continue
            for i, inner in enumerate(loop.body):
                if not (isinstance(inner, ir.Foreach) and inner.neighbours_of == loop.var):
                    continue
                try:
                    nl = self._nlist_of(inner, loop.set)
                except (CodegenError, KeyError):
                    continue
                if loop.set not in nl.sets:
                    continue
                contacts = [c.name for c in self.contacts_decl.values() if c.nlist == nl.name]
                sym = analyse(inner, contacts)
                pre_ok = all(isinstance(x, ir.Assign) and isinstance(x.target, ir.Attr)
                             for x in loop.body[:i])
                nested = sum(isinstance(x, ir.Foreach) for x in loop.body) == 1
                ok = sym.ok and pre_ok and nested and not self.sets[loop.set].immobile
                self.loop_symmetry[id(inner)] = sym
                verdicts.setdefault(nl.name, []).append(ok)
        self.half_lists = {name: all(v) for name, v in verdicts.items()}
        self.contact_sign: dict[str, float] = {}
        for name, half in self.half_lists.items():
            if half:
                for inner_id, sym in self.loop_symmetry.items():
                    for c, sign in sym.contacts.items():
                        self.contact_sign[c] = float(sign)

    def is_half(self, loop: ir.Foreach, nl: ir.Neighbours) -> bool:
        return self.half_lists.get(nl.name, False) and id(loop) in self.loop_symmetry

    # ---- facts
    def _is_vector_type(self, p: ir.Param) -> bool:
        if p.type is not None and p.type.kind == "vector":
            return True
        sym = self.resolve.globals.symbols.get(p.name) if self.resolve is not None else None
        t = getattr(sym, "type", None)
        if t is not None and t.kind == "vector":
            return True
        vt = p.value.ann.get("type") if p.value is not None else None
        return vt is not None and vt.kind == "vector"

    def allocated(self, set_name: str) -> tuple[str, ...]:
        s = self.live_sets.get(set_name)
        if s is not None:
            return tuple(s.allocated)
        return ("pos",) + tuple(self.props[set_name])

    def ghosted(self, set_name: str) -> tuple[str, ...]:
        s = self.live_sets.get(set_name)
        if s is not None:
            return tuple(x for x in s.ghosted if x not in ("pos", "id"))
        return tuple(self.props[set_name])

    def is_vector_prop(self, set_name: str, prop: str) -> bool:
        if prop == "pos":
            return True
        if prop == "id":
            return False
        p = self.props[set_name].get(prop)
        return p is not None and p.type is not None and p.type.kind == "vector"

    def diff_is_vector(self, e: ir.Diff) -> bool:
        return e.op == "grad"

    def comment(self, lines: Lines, node: ir.Node) -> None:
        ln = node.span.line
        if 0 < ln <= len(self.source_lines):
            text = self.source_lines[ln - 1].strip()
            if text:
                lines.add(f"# {ln}: {text}")

    # ---- hoisted invariants: evaluated once in the driver, passed to the kernel
    def hoisted_value(self, e: ir.Expr, em: ExprEmitter) -> V | None:
        if not em.in_kernel or "hoist" not in e.ann:
            return None
        for node, name, v in self.hoist_values:
            if node is e:
                for c in v.comps:
                    em.args.add(c, c)
                return v
        return None

    def prepare_hoists(self, body, driver: ExprEmitter) -> None:
        """Evaluate the invariants of a loop body that read only params, before the loop."""
        for node in self._walk(body):
            if isinstance(node, ir.Expr) and "hoist" in node.ann and self._params_only(node):
                if any(n is node for n, _, _ in self.hoist_values):
                    continue
                v = driver.tmp(driver.expr(node), "inv")
                if not v.vector and _atomic(v.s) and not v.s.startswith("_"):
                    name = self.namer.fresh("_inv")
                    driver.lines.add(f"{name} = {v.s}")
                    v = V([name])
                self.hoist_values.append((node, "", v))

    def _params_only(self, e: ir.Expr) -> bool:
        for n in e.walk():
            if isinstance(n, ir.Name):
                if getattr(n.ann.get("symbol"), "kind", None) != "param":
                    return False
            elif isinstance(n, (ir.Attr, ir.Diff, ir.Reduction)):
                return False
            elif isinstance(n, ir.Call) and n.func in ("random", "gauss"):
                return False
        return True

    @staticmethod
    def _walk(body):
        for s in body:
            yield from s.walk()

    # ---- kernels
    def new_kernel(self, base: str, doc: str) -> tuple[Kernel, ExprEmitter]:
        k = Kernel(self.namer.fresh(f"k_{base}"), doc, Args(), Lines(1))
        em = ExprEmitter(self, k.body, k.args)
        self.kernels.append(k)
        return k, em

    def particle_loop(self, driver: ExprEmitter, s: ir.Foreach, what: str) -> None:
        """A top-level ``foreach p in set`` → one kernel, called from the driver."""
        if s.set not in self.sets:
            raise CodegenError(s, f"unknown particle set {s.set!r}")
        self.prepare_hoists(s.body, driver)
        if not self._has_neighbour_loop(s.body):
            call, em = self._particle_kernel(driver, s, what, None)
            if em.derived:
                driver.lines.add("self._sync()")
                self._compute_derived_for_loop(driver, s)
            driver.lines.add(call)
            return
        # two kernels, the neighbour loops written two ways (see neighbour_loop); the run
        # picks by the list's rows at run time and numba compiles only the one it calls
        gather, _ = self._particle_kernel(driver, s, what, "gather")
        branch, em = self._particle_kernel(driver, s, what, "branch")
        driver.lines.add("self._sync()")
        self._compute_derived_for_loop(driver, s)
        nl = self._nlist_of(next(n for n in self._walk(s.body)
                                 if isinstance(n, ir.Foreach) and n.neighbours_of), s.set)
        driver.lines.add(f"if self.scene.lists[{nl.name!r}].long_rows:")
        driver.lines.add(f"    {gather}")
        driver.lines.add("else:")
        driver.lines.add(f"    {branch}")

    def _particle_kernel(self, driver: ExprEmitter, s: ir.Foreach, what: str,
                         pair_mode: str | None) -> tuple[str, ExprEmitter]:
        """The kernel of a particle loop and its call; ``pair_mode`` says how its neighbour
        loops are written ("gather" or "branch", see ``neighbour_loop``)."""
        k, em = self.new_kernel(f"{what}_{s.set}", f"line {s.span.line}: foreach {s.var} in {s.set}")
        em.pair_mode = pair_mode
        em.where_called = getattr(driver, "where", None)
        em.outer = self._visible(driver)
        em.reserve_outer()
        n = k.args.add(f"n_{ascii_name(s.set)}", f"S[{s.set!r}].n_local")
        em.particles[s.var] = Binding(s.set, "i")
        em.derived = self._derived_for_loop(s, em)
        body = s.body
        split = self._half_split(s)
        if split:
            # every particle's own start (p.F = m g) before any pair adds to it
            pre, body = s.body[:split], s.body[split:]
            k.body.add(f"for i in range({n}):")
            with k.body.indent():
                em.stmts(pre)
        k.body.add(f"for i in range({n}):")
        with k.body.indent():
            # the particle's own properties that the loop writes live in locals during its
            # iteration (written back at its end): no aliasing stores in the neighbour loop
            written = self._written_props(s)
            if written and self._has_neighbour_loop(s.body):
                stores = []
                for prop in written:
                    v = em.prop(em.particles[s.var], prop, s)
                    names = [f"p_{ascii_name(prop)}" + (f"_{a}" if v.vector else "")
                             for a in range(len(v.comps))]
                    for nm, c in zip(names, v.comps):
                        k.body.add(f"{nm} = {c}")
                        stores.append(f"{c} = {nm}")
                    em.namer.used.update(names)
                    em.cached[(s.set, "i", prop)] = V(names, v.vector)
                em.stmts(body)
                for st in stores:
                    k.body.add(st)
            else:
                em.stmts(body)
        return k.call(), em

    def observation_only(self) -> dict[int, str]:
        """The assignments of the timeloop to properties that only ``every`` blocks read
        (the per-particle potential energy): {id(Assign): property}. A kernel computes them
        only on the steps whose observe() runs such a block, as LAMMPS computes energies
        only on thermo steps (eflag); the other steps' values would never be seen. A
        property qualifies when, outside ``every`` blocks, it is only assigned, to the loop
        particle of a top-level ``foreach``, from values without random draws, never read
        (a neighbour's value, a right side, a ``print``, a condition), never integrated."""
        if getattr(self, "_observation_only", None) is not None:
            return self._observation_only
        assigns: dict[int, str] = {}
        spoiled: set[str] = set()
        readers: dict[str, list] = {}

        def reads(e, out):
            for n in e.walk():
                if isinstance(n, ir.Attr):
                    out.add(n.attr)
                elif isinstance(n, ir.Name):
                    out.add(n.id)

        def visit(stmts, loop_var):
            for st in stmts:
                if isinstance(st, ir.Every):
                    names: set[str] = set()
                    for n in st.walk():
                        if isinstance(n, ir.Print):
                            names.update(n.props)
                        elif isinstance(n, ir.Expr):
                            reads(n, names)
                    for nm in names:
                        readers.setdefault(nm, []).append(st)
                    continue
                if isinstance(st, ir.Assign) and isinstance(st.target, ir.Attr):
                    t = st.target
                    rnd = any(isinstance(n, ir.Call) and n.func in ("random", "gauss")
                              for n in st.value.walk())
                    if isinstance(t.value, ir.Name) and t.value.id == loop_var and not rnd:
                        assigns[id(st)] = t.attr
                    else:
                        spoiled.add(t.attr)
                    used: set[str] = set()
                    reads(st.value, used)
                    spoiled.update(used)
                    continue
                if isinstance(st, ir.Equation):
                    spoiled.add(st.target)
                if isinstance(st, ir.Print):
                    spoiled.update(st.props)
                if isinstance(st, ir.Foreach):
                    inner = st.var if (st.set and loop_var is None) else loop_var
                    visit(st.body, inner)
                    continue
                for field_name in ("cond", "rhs", "value", "interval", "dt"):
                    e = getattr(st, field_name, None)
                    if isinstance(e, ir.Expr):
                        used = set()
                        reads(e, used)
                        spoiled.update(used)
                for field_name in ("body", "orelse"):
                    visit(getattr(st, field_name, ()) or (), loop_var)

        for tl in self.program.of(ir.Timeloop):
            visit(tl.body, None)
        self._observation_only = {k: p for k, p in assigns.items()
                                  if p not in spoiled and p in readers}
        self.observed_by = readers
        return self._observation_only

    def observe_flag(self, prop: str, where: str | None) -> str:
        """Driver code: whether the observe() after this kernel runs an ``every`` block that
        reads ``prop`` (prime() runs before step 0's observe, a step before the next)."""
        step = "self.step" if where == "prime" else "(self.step + 1)"
        tests = [f"{step} % {_every_interval(self, e)} == 0" for e in self.observed_by[prop]]
        return "(" + " or ".join(dict.fromkeys(tests)) + ")"

    def _half_split(self, s: ir.Foreach) -> int:
        """Where a particle loop with a half-list neighbour loop splits (0: it does not)."""
        for i, inner in enumerate(s.body):
            if isinstance(inner, ir.Foreach) and inner.neighbours_of == s.var:
                try:
                    nl = self._nlist_of(inner, s.set)
                except CodegenError:
                    return 0
                return i if self.is_half(inner, nl) and i > 0 else 0
        return 0

    def _written_props(self, s: ir.Foreach) -> list[str]:
        out: list[str] = []
        for n in self._walk(s.body):
            if isinstance(n, ir.Assign) and isinstance(n.target, ir.Attr) \
                    and isinstance(n.target.value, ir.Name) and n.target.value.id == s.var:
                prop = n.target.attr
                if prop not in out and prop in self.allocated(s.set) and prop != "pos":
                    out.append(prop)
        return out

    def _visible(self, em: ExprEmitter) -> dict[str, V]:
        out = dict(em.outer)
        for sc in em.scopes:
            out.update(sc)
        return out

    def _has_neighbour_loop(self, body) -> bool:
        return any(isinstance(n, ir.Foreach) and n.neighbours_of for n in self._walk(body))

    def neighbour_loop(self, em: ExprEmitter, s: ir.Foreach) -> None:
        outer = em.particles.get(s.neighbours_of)
        if outer is None or outer.index != "i":
            raise CodegenError(s, "a neighbour loop must be directly inside a particle loop")
        nl = self._nlist_of(s, outer.set)
        self.sources_of.setdefault(nl.name, set()).add(outer.set)
        cut2 = em.args.add(f"cut2_{ascii_name(nl.name)}", f"self.cut2[{nl.name!r}]")
        contacts = [c for c in self.contacts_decl.values() if c.nlist == nl.name]
        for t in nl.sets:
            key = f"{ascii_name(outer.set)}_{ascii_name(t)}"
            blk = f"self.scene.lists[{nl.name!r}].blocks[({outer.set!r}, {t!r})]"
            start = em.args.add(f"nb_start_{key}", f"{blk}.start")
            index = em.args.add(f"nb_index_{key}", f"{blk}.index")
            half = t == outer.set and self.is_half(s, nl)
            em.lines.add(f"# neighbours of {s.neighbours_of} in {t}" +
                         (" (half list: each pair once, Newton's third law)" if half else ""))
            if em.pair_mode != "gather":
                self._pair_loop_branch(em, s, outer, t, key, start, index, cut2, contacts)
                continue
            # "gather": two passes, the entries within the cut-off gathered first
            # (branch-free), then the body on them alone. Within or not is a coin flip for
            # an entry in the skin: as a branch around the body it mispredicts about one in
            # three, a third of the LJ kernel's time. On short rows (grains: ~3 entries)
            # the second loop costs more than it saves: "branch" (NeighbourList.long_rows)
            sel = f"_sel_{key}"
            nsel = f"_nsel_{key}"
            em.namer.used.update({sel, nsel, f"_q_{key}", f"_r2_{key}", f"_in_{key}"})
            if sel not in em.pair_buffers:
                # one scratch row per kernel call, sized to the block's longest row
                max_row = em.args.add(f"nb_maxrow_{key}", f"{blk}.max_row")
                dtype = "np.int64" if contacts else "np.int32"  # entries, or target slots
                em.lines.lines.insert(0, f"    {sel} = np.empty({max_row}, {dtype})")
                em.pair_buffers.add(sel)
            pi = em.array(outer.set, "pos")
            pj = em.array(t, "pos")
            em.lines.add(f"{nsel} = 0")
            for a in range(self.dim):
                em.namer.used.add(f"_x{a}_{key}")
                em.lines.add(f"_x{a}_{key} = {pi}[i, {a}]")
            first = f"{start}[i]"
            if not contacts:
                # a row's leading entries were within cutoff - skin at the build: within the
                # cut-off until the next rebuild, taken without a test (Block.inner)
                inner = em.args.add(f"nb_inner_{key}", f"{blk}.inner")
                em.lines.add(f"for k_{key} in range({start}[i], {inner}[i]):")
                with em.lines.indent():
                    em.lines.add(f"{sel}[{nsel}] = {index}[k_{key}]")
                    em.lines.add(f"{nsel} += 1")
                first = f"{inner}[i]"
            em.lines.add(f"for k_{key} in range({first}, {start}[i + 1]):")
            with em.lines.indent():
                em.lines.add(f"j = {index}[k_{key}]")
                for a in range(self.dim):
                    em.lines.add(f"_r2_{key} {'+' if a else ''}= (_x{a}_{key} - {pj}[j, {a}]) ** 2")
                em.lines.add(f"_in_{key} = _r2_{key} < {cut2}")
                for c in contacts:
                    arr, touch, init = self._contact_args(em, c, outer.set, t, key)
                    # a contact ends beyond the cut-off: back to init (an entry that is not
                    # touching already holds init, so only an ending contact is written)
                    em.lines.add(f"if {touch}[k_{key}] and not _in_{key}:")
                    with em.lines.indent():
                        for a in range(self.contact_components[c.name]):
                            em.lines.add(f"{arr}[k_{key}, {a}] = {init}[{a}]")
                    em.lines.add(f"{touch}[k_{key}] = _in_{key}")
                # the entry (for its contact state) or straight the target slot
                em.lines.add(f"{sel}[{nsel}] = {f'k_{key}' if contacts else 'j'}")
                em.lines.add(f"{nsel} += np.int64(_in_{key})")
            accs = None if contacts else self._split_accumulations(s, outer, t)
            if accs is not None:
                max_row = em.args.add(f"nb_maxrow_{key}", f"{blk}.max_row")
                self._pair_split(em, s, outer, t, nl, key, sel, nsel, accs, max_row)
                continue
            em.lines.add(f"for _q_{key} in range({nsel}):")
            with em.lines.indent():
                if contacts:
                    em.lines.add(f"k_{key} = {sel}[_q_{key}]")
                    em.lines.add(f"j = {index}[k_{key}]")
                else:
                    em.lines.add(f"j = {sel}[_q_{key}]")
                saved_contacts = dict(em.contacts)
                for c in contacts:
                    arr = f"C_{ascii_name(c.name)}_{key}"
                    em.contacts[c.name] = (arr, f"k_{key}")
                self._pair_body(em, s, outer, t, nl)
                em.contacts = saved_contacts

    def _double_prop(self, set_name: str, prop: str) -> bool:
        """A float64 property (what PairSplit's rows hold)."""
        if prop == "pos":
            return True
        p = self.props[set_name].get(prop)
        return p is not None and not (p.type and (p.type.kind == "integer"
                                                  or p.type.precision == "single"))

    def _split_accumulations(self, s: ir.Foreach, outer: Binding, t: str) -> dict | None:
        """{id(Assign): (property, Assign)} when a neighbour loop's body can be written as
        gather, compute, scatter (PairSplit), else None: the body only computes (lets,
        ifs, locals, arithmetic, math functions) and adds to properties of p, each by one
        statement, none of them read in the body (so deferring the sums to the pass after
        it changes no value), and every property it touches is a float64."""
        accs: dict = {}
        targets: set[int] = set()
        for n in self._walk(s.body):
            if isinstance(n, (ir.Diff, ir.Reduction)) or (
                    isinstance(n, ir.Stmt) and not isinstance(n, (ir.Let, ir.Assign, ir.If))):
                return None
            if isinstance(n, ir.Call) and (n.func in self.externs or n.func not in _SPLIT_CALLS):
                return None  # random draws, extern functions, libm calls (not SIMD here)
            if isinstance(n, ir.BinOp) and n.op == "^" and not _small_int_power(n.right):
                return None  # a pow call
            if not isinstance(n, ir.Assign):
                continue
            tg = n.target
            if isinstance(tg, ir.Name):
                if getattr(tg.ann.get("symbol"), "kind", None) == "contact":
                    return None
                continue
            if not (isinstance(tg, ir.Attr) and isinstance(tg.value, ir.Name)
                    and tg.value.id == s.neighbours_of and n.op in ("+=", "-=")):
                return None
            targets.add(id(tg))
            if n.ann.get("dead"):
                continue
            prop = tg.attr
            if prop == "pos" or prop not in self.allocated(outer.set) \
                    or any(prop == p for p, _ in accs.values()):
                return None
            accs[id(n)] = (prop, n)
        summed = {p for p, _ in accs.values()}
        for n in self._walk(s.body):
            if isinstance(n, ir.Attr) and isinstance(n.value, ir.Name) and id(n) not in targets \
                    and n.value.id in (s.var, s.neighbours_of):
                if n.attr in summed:
                    return None
                if not self._double_prop(t if n.value.id == s.var else outer.set, n.attr):
                    return None
        if not accs or not all(self._double_prop(outer.set, p) for p in summed):
            return None
        return accs

    def _pair_split(self, em: ExprEmitter, s: ir.Foreach, outer: Binding, t: str,
                    nl: ir.Neighbours, key: str, sel: str, nsel: str, accs: dict,
                    max_row: str) -> None:
        """The selected pairs in three passes (PairSplit): gather the neighbours' values,
        the body (SIMD: rows in, rows out), then add the stored terms to p and, by
        Newton's third law, to q: the same terms added in the same order as the one-pass
        loop (a pair the body does not reach adds 0.0)."""
        L = em.lines
        src, tgt = Binding(outer.set, "i"), Binding(t, "j")
        sp = PairSplit(key, src, tgt, accs, max_row, L)
        rows_of = {}
        for aid, (prop, _) in accs.items():
            vector = self.is_vector_prop(outer.set, prop)
            sp.acc_names[aid] = sp._names(em, "_s", prop, vector)
            rows_of[aid] = sp._names(em, "_a", prop, vector)
            for r in rows_of[aid]:
                L.lines.insert(0, f"    {r} = np.empty({max_row})")
        body = Lines(L.level + 1)
        em.lines, em.split = body, sp
        for names in sp.acc_names.values():
            for n in names:
                body.add(f"{n} = 0.0")
        self._pair_body(em, s, outer, t, nl)
        for aid, names in sp.acc_names.items():
            for n, r in zip(names, rows_of[aid]):
                body.add(f"{r}[_q_{key}] = {n}")
        em.lines, em.split = L, None
        for names, loads in sp.loaded.values():
            for n, ld in zip(names, loads):
                L.add(f"{n} = {ld}")
        if sp.gathered:
            L.add(f"for _q_{key} in range({nsel}):")
            with L.indent():
                L.add(f"j = {sel}[_q_{key}]")
                for rows, loads in sp.gathered.values():
                    for r, ld in zip(rows, loads):
                        L.add(f"{r}[_q_{key}] = {ld}")
        L.add(f"for _q_{key} in range({nsel}):")
        L.lines.extend(body.lines)
        half: dict = {}
        if t == outer.set and self.is_half(s, nl):
            half = self.loop_symmetry[id(s)].accumulations
            n_owned = em.args.add(f"n_{ascii_name(t)}", f"S[{t!r}].n_local")
        L.add(f"for _q_{key} in range({nsel}):")
        with L.indent():
            L.add(f"j = {sel}[_q_{key}]")
            for aid, (prop, node) in accs.items():
                vals = [f"{r}[_q_{key}]" for r in rows_of[aid]]
                observed = self.observation_only().get(aid)
                guard = contextlib.nullcontext()
                if observed is not None:
                    flag = em.args.add(f"obs_{ascii_name(observed)}",
                                       self.observe_flag(observed, em.where_called))
                    L.add(f"if {flag}:  # read by `every` blocks only: on their steps")
                    guard = L.indent()
                with guard:
                    for tc, c in zip(em.prop(src, prop, node).comps, vals):
                        L.add(f"{tc} {node.op} {c}")
                    parity = half.get(aid)
                    if parity is None:
                        continue
                    sign = "" if parity > 0 else "-"
                    mirrored = [f"{qc} {node.op} {sign}{c}"
                                for qc, c in zip(em.prop(tgt, prop, node).comps, vals)]
                    if prop in self.ghosted(t):
                        # a ghost copy that neighbours read must keep its owner's value
                        L.add(f"if j < {n_owned}:")
                        with L.indent():
                            for m in mirrored:
                                L.add(m)
                    else:
                        for m in mirrored:
                            L.add(m)

    def _contact_args(self, em: ExprEmitter, c, source: str, target: str, key: str):
        """The kernel arguments of one contact state on a (source, target) block: its
        values, its touching flags (per list entry) and its initial value."""
        name = ascii_name(c.name)
        where = f"[({source!r}, {target!r})]"
        return (em.args.add(f"C_{name}_{key}", f"self.scene.contacts[{c.name!r}].values{where}"),
                em.args.add(f"T_{name}_{key}", f"self.scene.contacts[{c.name!r}].touch{where}"),
                em.args.add(f"I_{name}", f"self.scene.contacts[{c.name!r}].init"))

    def _pair_body(self, em: ExprEmitter, s: ir.Foreach, outer: Binding, t: str,
                   nl: ir.Neighbours) -> None:
        """The neighbour loop's statements for the pair (i, j), j a slot of set t."""
        em.particles[s.var] = Binding(t, "j")
        em.scopes.append({})
        saved_half = em.half_reaction
        if t == outer.set and self.is_half(s, nl):
            sym = self.loop_symmetry[id(s)]
            n_owned = em.args.add(f"n_{ascii_name(t)}", f"S[{t!r}].n_local")
            em.half_reaction = {k: (par, em.particles[s.var], n_owned)
                                for k, par in sym.accumulations.items()}
        em.stmts(s.body)
        em.half_reaction = saved_half
        em.scopes.pop()
        del em.particles[s.var]

    def _fusable_update(self, s: ir.Integrate, eqs) -> bool:
        """Whether the equations can share one pass over the particles (each particle's
        update sees its own earlier equations' results, as the pass-per-equation order
        does): right sides without operators, reductions or random draws (those see the
        whole set, or draw in another order), and the walls, which act after the drift on
        the whole set, applied after the last equation only."""
        if self._derived_nodes(eqs):
            return False
        for eq in eqs:
            for n in eq.rhs.walk():
                if isinstance(n, (ir.Reduction, ir.Diff)) or (
                        isinstance(n, ir.Call) and n.func in ("random", "gauss")):
                    return False
        walls = any(b == "wall" for b in self._boundaries())
        return not (walls and any(eq.target == "pos" for eq in eqs[:-1]))

    def _fused_update(self, driver: ExprEmitter, s: ir.Integrate, items, tag: str,
                      sweep: bool = False) -> None:
        """One kernel for ``y += factor·dt·rhs`` of several equations, in order, per
        particle; ``items`` are (equation, factor, buffer): with a buffer "read" the rhs is
        the one stored there (verlet's first half-kick), "store" stores it there too. The
        same operations as a right-side kernel and ``drv.axpy`` per equation, so the same
        values to the bit, in one pass instead of two per equation. ``sweep``: the kernel
        updates the block's whole state and counts the non-finite values it stored, so
        that check() can skip its own pass (``self.sweeps``, _check_method)."""
        k, em = self.new_kernel(f"{tag}_{s.set}", f"line {items[0][0].span.line}: {s.method} "
                                                  f"{s.set}, the equations in one pass")
        em.outer = self._visible(driver)
        em.reserve_outer()
        n = k.args.add(f"n_{ascii_name(s.set)}", f"S[{s.set!r}].n_local")
        em.bare = Binding(s.set, "i")
        stored: list[str] = []
        if sweep:
            k.body.add("_nonfinite = 0")
            k.returns = "_nonfinite"
        k.body.add(f"for i in range({n}):")
        with k.body.indent():
            for eq, factor, buf in items:
                self.comment(k.body, eq)
                vector = self.is_vector_prop(s.set, eq.target)
                dt = k.args.add(f"dt_{ascii_name(eq.target)}", f"{factor} * P_dt_step")
                target = em.prop(em.bare, eq.target, eq)
                if buf is not None and buf[1] == "read":
                    arr = k.args.add(buf[0], f"self.buf[{buf[0]!r}]")
                    v = V([f"{arr}[i, {a}]" for a in range(self.dim)], True) if vector \
                        else V([f"{arr}[i]"])
                else:
                    v = em.expr(eq.rhs)
                    v = em.vec_of(v) if vector else v
                    if buf is not None:  # "store": the next step's first half-kick reads it
                        self.buffers[buf[0]] = (s.set, self.dim if vector else 1)
                        arr = k.args.add(buf[0], f"self.buf[{buf[0]!r}]")
                        v = em.tmp(v, "rhs")
                        for a, c in enumerate(v.comps):
                            k.body.add(f"{arr}[{f'i, {a}' if vector else 'i'}] = {c}")
                for tc, c in zip(target.comps, v.comps):
                    k.body.add(f"{tc} += {dt} * {c}")
                stored.extend(target.comps)
            if sweep:
                ok = " and ".join(f"math.isfinite({c})" for c in stored)
                k.body.add(f"if not ({ok}):")
                k.body.add("    _nonfinite += 1")
        if not sweep:
            driver.lines.add(k.call())
            return
        self.counted_update(driver.lines, s.set, [eq.target for eq, _, _ in items], k.call())

    def counted_update(self, D: Lines, set_name: str, props, call: str) -> None:
        """Call a kernel that updates ``props`` of a set and returns how many non-finite
        values it stored; record a clean call for this step, so that ``check()`` can skip
        its pass over the state (see _check_method)."""
        self.sweeps.append((set_name, tuple(props)))
        D.add(f"_nonfinite = {call}")
        D.add("_swept = self.flags.get('swept_finite', (-1, 0))")
        D.add("self.flags['swept_finite'] = (self.step, (_swept[1] if _swept[0] == self.step else 0) "
              "+ (_nonfinite == 0))")

    def _pair_loop_branch(self, em: ExprEmitter, s: ir.Foreach, outer: Binding, t: str,
                          key: str, start: str, index: str, cut2: str, contacts) -> None:
        """One pass over the entries, the body behind a cut-off branch ("branch" mode)."""
        nl = self._nlist_of(s, outer.set)
        em.lines.add(f"for k_{key} in range({start}[i], {start}[i + 1]):")
        with em.lines.indent():
            em.lines.add(f"j = {index}[k_{key}]")
            pi = em.array(outer.set, "pos")
            pj = em.array(t, "pos")
            d2 = " + ".join(f"({pi}[i, {a}] - {pj}[j, {a}]) ** 2" for a in range(self.dim))
            em.lines.add(f"if {d2} >= {cut2}:")
            with em.lines.indent():
                for c in contacts:
                    arr, touch, init = self._contact_args(em, c, outer.set, t, key)
                    em.lines.add(f"{touch}[k_{key}] = 0  # the contact ends")
                    for a in range(self.contact_components[c.name]):
                        em.lines.add(f"{arr}[k_{key}, {a}] = {init}[{a}]")
                em.lines.add("continue")
            saved_contacts = dict(em.contacts)
            for c in contacts:
                arr = f"C_{ascii_name(c.name)}_{key}"
                em.lines.add(f"T_{ascii_name(c.name)}_{key}[k_{key}] = 1")
                em.contacts[c.name] = (arr, f"k_{key}")
            self._pair_body(em, s, outer, t, nl)
            em.contacts = saved_contacts

    def _nlist_of(self, s: ir.Foreach, set_name: str) -> ir.Neighbours:
        if s.nlist:
            return self.nlists[s.nlist]
        cands = [n for n in self.nlists.values() if set_name in n.sets]
        if len(cands) != 1:
            raise CodegenError(s, f"name the neighbour list of {set_name!r}")
        return cands[0]

    # ---- derived operator fields
    def _derived_nodes(self, body) -> list[ir.Diff]:
        out: list[ir.Diff] = []
        for n in self._walk(body):
            if isinstance(n, ir.Diff) and not any(n == m for m in out):
                out.append(n)
        return out

    def _operand_prop(self, d: ir.Diff) -> str:
        o = d.operand
        if isinstance(o, ir.Name):
            return o.id
        if isinstance(o, ir.Attr):
            return o.attr
        raise CodegenError(d, "a differential operator applies to a property")

    def _buffer_for(self, d: ir.Diff, set_name: str) -> str:
        key = (d.op, self._operand_prop(d), d.axis, set_name)
        name = f"D_{d.op}_{ascii_name(key[1])}" + (f"_{d.axis}" if d.axis else "")
        name = f"{name}_{ascii_name(set_name)}"
        self.buffers[name] = (set_name, self.dim if d.op == "grad" else 1)
        return name

    def _derived_for_loop(self, s: ir.Foreach, em: ExprEmitter):
        out = []
        for d in self._derived_nodes(s.body):
            buf = self._buffer_for(d, s.set)
            em.args.add(buf, f"self.buf[{buf!r}]")
            out.append((d, buf, "i"))
        return out

    def _compute_derived_for_loop(self, driver: ExprEmitter, s: ir.Foreach) -> None:
        for d in self._derived_nodes(s.body):
            self._compute_derived(driver, d, s.set)

    def _compute_derived(self, driver: ExprEmitter, d: ir.Diff, set_name: str) -> None:
        buf = self._buffer_for(d, set_name)
        prop = self._operand_prop(d)
        op = self._operator_object(set_name)
        u = f"S[{set_name!r}].arrays[{prop!r}]"
        if d.op == "lap":
            driver.lines.add(f"{op}.laplacian({u}, self.buf[{buf!r}])")
        elif d.op == "grad":
            driver.lines.add(f"{op}.gradient({u}, self.buf[{buf!r}])")
        elif d.op == "partial":
            driver.lines.add(f"{op}.diff({u}, {'xyz'.index(d.axis or 'x')}, self.buf[{buf!r}])")
        else:
            raise CodegenError(d, f"the operator {d.op!r} is not supported by the runtime yet")

    def _operator_object(self, set_name: str) -> str:
        if set_name not in self.grid_sets:
            self.dcpse_sets.add(set_name)
        return f"self.ops[{set_name!r}]"

    # ---- reductions (driver)
    def reduction_call(self, e: ir.Reduction, driver: ExprEmitter) -> V:
        if e.op == "count":
            return V([f"rt.count(S[{e.set!r}], self.comm)"])
        k, em = self.new_kernel(f"{e.op}_{e.set}", f"line {e.span.line}: {e.op} over {e.set}")
        em.outer = self._visible(driver)
        em.reserve_outer()
        n = k.args.add(f"n_{ascii_name(e.set)}", f"S[{e.set!r}].n_local")
        em.particles[e.var] = Binding(e.set, "i")
        body = Lines(2)
        em.lines = body
        v = em.expr(e.expr)
        ncomp = len(v.comps)
        acc = [f"acc_{a}" for a in range(ncomp)]
        for a in acc:
            init = {"sum": "0.0", "mean": "0.0", "min": "np.inf", "max": "-np.inf"}[e.op]
            k.body.add(f"{a} = {init}")
        k.body.add(f"for i in range({n}):")
        k.body.lines.extend(body.lines)
        with k.body.indent():
            for a, c in zip(acc, v.comps):
                if e.op in ("sum", "mean"):
                    k.body.add(f"{a} += {c}")
                else:
                    k.body.add(f"{a} = {e.op}({a}, {c})")
        k.returns = ", ".join(acc) + ("," if ncomp == 1 else "")
        res = self.namer.fresh("_red")
        driver.lines.add(f"{res} = drv.allreduce_tuple({k.call()}, {e.op!r}, self.comm)")
        if e.op == "mean":
            driver.lines.add(f"{res} = tuple(x / max(rt.count(S[{e.set!r}], self.comm), 1) for x in {res})")
        if ncomp == 1:
            return V([f"{res}[0]"])
        return V([f"{res}[{a}]" for a in range(ncomp)], True)

    def driver_scene_call(self, e: ir.Call) -> V:
        arg = e.args[0] if e.args else None
        name = arg.id if isinstance(arg, ir.Name) else None
        if e.func == "removed" and name in self.sets:
            return V([f"rt.removed(S[{name!r}], self.comm)"])
        raise CodegenError(e, f"cannot generate code for {e.func!r} here")

    # ---- integrators
    def integrate(self, driver: ExprEmitter, s: ir.Integrate) -> None:
        if s.set not in self.sets:
            raise CodegenError(s, f"unknown particle set {s.set!r}")
        eqs = [x for x in s.body if isinstance(x, ir.Equation)]
        stmts = [x for x in s.body if not isinstance(x, ir.Equation)]
        if not eqs:
            raise CodegenError(s, "an integrator block needs at least one equation")
        st = self.state_props.setdefault(s.set, [])
        for eq in eqs:
            if eq.target not in st:
                st.append(eq.target)
        m = s.method
        if m == "euler":
            sweep = self._grid_sweep_ok(s, stmts, eqs)
            if sweep:  # one pass over the rows; the kernels below under MPI
                self._grid_sweep(driver, s, eqs, "euler")
                driver.lines.add("else:")
            with driver.lines.indent() if sweep else contextlib.nullcontext():
                self._run_stmts(driver, stmts)
                rhs = self._rhs_kernel(driver, s, eqs, "euler")
                for eq in eqs:
                    self._axpy(driver, s.set, eq.target, rhs[eq.target], "P_dt_step")
        elif m == "leapfrog" and self._fusable_update(s, eqs):
            self._run_stmts(driver, stmts)
            self._fused_update(driver, s, [(eq, "1.0", None) for eq in eqs], "leapfrog", sweep=True)
        elif m == "leapfrog":
            self._run_stmts(driver, stmts)
            for eq in eqs:
                rhs = self._rhs_kernel(driver, s, [eq], "leapfrog")
                self._axpy(driver, s.set, eq.target, rhs[eq.target], "P_dt_step")
                if eq.target == "pos":
                    self._after_drift(driver, s.set)
        elif m == "rk4":
            self._rk4(driver, s, stmts, eqs)
        elif m == "verlet":
            self._verlet(driver, s, stmts, eqs)
        else:
            raise CodegenError(s, f"unknown integrator {m!r}")

    def _run_stmts(self, driver: ExprEmitter, stmts) -> None:
        driver.stmts(stmts)

    def _rhs_kernel(self, driver: ExprEmitter, s: ir.Integrate, eqs, tag: str,
                    fused: bool = False) -> dict[str, str]:
        k, em = self.new_kernel(f"rhs_{s.set}", f"line {eqs[0].span.line}: right sides of {s.method} {s.set}")
        em.outer = self._visible(driver)
        em.reserve_outer()
        n = k.args.add(f"n_{ascii_name(s.set)}", f"S[{s.set!r}].n_local")
        em.bare = Binding(s.set, "i")
        derived = []
        inline: list[str] = []  # each application once per particle and stage, into a local
        grid_loop = None
        for d in self._derived_nodes(eqs):
            if self._inline_stencil(d, s.set):
                # the 5-point stencil evaluated in the kernel: no derived field to stream
                prop = self._operand_prop(d)
                u = em.array(s.set, prop)
                nx = em.args.add(f"gnx_{ascii_name(s.set)}", f"S[{s.set!r}].grid_shape[0]")
                ny = em.args.add(f"gny_{ascii_name(s.set)}", f"S[{s.set!r}].grid_shape[1]")
                ihx2 = em.args.add(f"ihx2_{ascii_name(s.set)}", f"S[{s.set!r}].grid_spacing[0] ** -2")
                ihy2 = em.args.add(f"ihy2_{ascii_name(s.set)}", f"S[{s.set!r}].grid_spacing[1] ** -2")
                local = em.namer.fresh(f"d_lap_{prop}")
                inline.append(f"{local} = ({u}[i_xm] - 2.0 * {u}[i] + {u}[i_xp]) * {ihx2} + "
                              f"({u}[i_ym] - 2.0 * {u}[i] + {u}[i_yp]) * {ihy2}")
                grid_loop = (nx, ny)
                em.derived.append((d, local, "inline"))
                self.inline_stencil = True
                continue
            derived.append(d)
            buf = self._buffer_for(d, s.set)
            em.args.add(buf, f"self.buf[{buf!r}]")
            em.derived.append((d, buf, "i"))
        out = {}
        if grid_loop:
            # a periodic grid: walk rows and columns so the neighbours' slots need no division
            nx, ny = grid_loop
            k.body.add(f"for ix in range({nx}):")
            k.body.level += 1
            k.body.add(f"row_m = ((ix - 1 + {nx}) % {nx}) * {ny}")
            k.body.add(f"row_p = ((ix + 1) % {nx}) * {ny}")
            k.body.add(f"for iy in range({ny}):")
            k.body.level += 1
            k.body.add(f"i = ix * {ny} + iy")
            k.body.add("i_xm = row_m + iy")
            k.body.add("i_xp = row_p + iy")
            k.body.add(f"i_ym = i - 1 if iy > 0 else i + {ny} - 1")
            k.body.add(f"i_yp = i + 1 if iy < {ny} - 1 else i - {ny} + 1")
            k.body.level -= 1
            k.body.level -= 1
            header_level = 1  # the `with` below adds the level of the column loop's body
        else:
            k.body.add(f"for i in range({n}):")
            header_level = 0
        k.body.level += header_level
        with k.body.indent():
            for line in inline:
                k.body.add(line)
            for eq in eqs:
                self.comment(k.body, eq)
                v = em.expr(eq.rhs)
                buf = f"R_{ascii_name(eq.target)}_{ascii_name(s.set)}"
                vector = self.is_vector_prop(s.set, eq.target)
                if not fused:
                    self.buffers[buf] = (s.set, self.dim if vector else 1)
                    k.args.add(buf, f"self.buf[{buf!r}]")
                if fused:
                    self._fused_rk4_update(em, k, s.set, eq.target, v, vector)
                elif vector:
                    v = em.vec_of(v)
                    for a, c in enumerate(v.comps):
                        k.body.add(f"{buf}[i, {a}] = {c}")
                else:
                    k.body.add(f"{buf}[i] = {v.s}")
                out[eq.target] = buf
        k.body.level -= header_level
        if derived and any(self._needs_sync(s.set) for _ in [0]):
            driver.lines.add("self._sync()")
        for d in derived:
            self._compute_derived(driver, d, s.set)
        if fused:
            for eq in eqs:  # the right sides read the stage's state, not the step's start
                name = f"A_{ascii_name(s.set)}_{ascii_name(eq.target)}"
                if name in k.args.items:
                    k.args.items[name] = f"cur[{eq.target!r}]"
        if grid_loop:
            # under MPI: the halo rows of what the stencil reads (a no-op on one rank)
            driver.lines.add(f"self._sync_grid({s.set!r}{', cur' if fused else ''})")
        driver.lines.add(k.call())
        return out

    def _fused_rk4_update(self, em: ExprEmitter, k: Kernel, set_name: str, prop: str,
                          v: V, vector: bool) -> None:
        """One rk4 stage in the right-side kernel: accumulate k_s and write the next
        stage's state (or, at the last stage, the step's result) without extra passes."""
        tag = f"{ascii_name(prop)}_{ascii_name(set_name)}"
        acc = k.args.add(f"K_{tag}", f"self.buf['K_{tag}']")
        y0 = k.args.add(f"Y0_{tag}", f"S[{set_name!r}].arrays[{prop!r}]")
        nxt = k.args.add(f"N_{tag}", f"nxt[{prop!r}]")
        for name in ("w", "cdt", "final", "dt6"):
            k.args.add(f"rk_{name}", f"rk_{name}")
        comps = self.dim if vector else 1
        for b in ("K", "Y1", "Y2"):
            self.buffers[f"{b}_{tag}"] = (set_name, comps)
        v = em.vec_of(v) if vector else em.tmp(v, "r")
        for a, c in enumerate(v.comps):
            ix = f"i, {a}" if vector else "i"
            r = em.namer.fresh("_r")
            k.body.add(f"{r} = {c}")
            k.body.add(f"{acc}[{ix}] = {r} if rk_w == 1.0 and not rk_final else {acc}[{ix}] + rk_w * {r}")
            k.body.add("if rk_final:")
            k.body.add(f"    {y0}[{ix}] += rk_dt6 * {acc}[{ix}]")
            k.body.add("else:")
            k.body.add(f"    {nxt}[{ix}] = {y0}[{ix}] + rk_cdt * {r}")

    def _inline_stencil(self, d: ir.Diff, set_name: str) -> bool:
        """∇² on a periodic 2-d grid set: fused into the kernel with the runtime's stencil."""
        return (d.op == "lap" and set_name in self.grid_sets and self.dim == 2
                and all(b == "periodic" for b in self._boundaries()))

    def _needs_sync(self, set_name: str) -> bool:
        return set_name not in self.grid_sets

    def _axpy(self, driver: ExprEmitter, set_name: str, prop: str, buf: str, dt: str,
              factor: str = "1.0") -> None:
        n = f"S[{set_name!r}].n_local"
        driver.lines.add(f"drv.axpy(S[{set_name!r}].arrays[{prop!r}], self.buf[{buf!r}], "
                         f"{factor} * {dt}, {n})")

    def _after_drift(self, driver: ExprEmitter, set_name: str) -> None:
        if any(b == "wall" for b in self._boundaries()):
            driver.lines.add(f"self.scene.apply_walls({set_name!r}, "
                             f"{'v' if 'v' in self.allocated(set_name) else None!r})")

    def _boundaries(self) -> tuple[str, ...]:
        b = tuple(self.domain.boundaries)
        return tuple((x or "open") for x in b) if b else ("open",) * self.dim

    def _rk4(self, driver: ExprEmitter, s: ir.Integrate, stmts, eqs, sweep: bool = True) -> None:
        L = driver.lines
        targets = [eq.target for eq in eqs]
        if sweep and self._grid_sweep_ok(s, stmts, eqs):
            self._grid_sweep(driver, s, eqs, "rk4")
            L.add("else:")  # under MPI (halo rows per stage) or on fewer than 4 rows
            with L.indent():
                self._rk4(driver, s, stmts, eqs, sweep=False)
            return
        if not stmts and "pos" not in targets and all(
                self._inline_stencil(d, s.set) for d in self._derived_nodes(eqs)):
            # one pass per stage: state buffers y0 -> Y1 -> Y2 -> Y1 -> y0 (the result)
            tags = {t: f"{ascii_name(t)}_{ascii_name(s.set)}" for t in targets}
            L.add(f"y0 = {{{', '.join(f'{t!r}: S[{s.set!r}].arrays[{t!r}]' for t in targets)}}}")
            L.add(f"y1 = {{{', '.join(f'{t!r}: self.buf[{chr(39)}Y1_{tags[t]}{chr(39)}]' for t in targets)}}}")
            L.add(f"y2 = {{{', '.join(f'{t!r}: self.buf[{chr(39)}Y2_{tags[t]}{chr(39)}]' for t in targets)}}}")
            L.add("for cur, nxt, rk_w, c_next in ((y0, y1, 1.0, 0.5), (y1, y2, 2.0, 0.5), "
                  "(y2, y1, 2.0, 1.0), (y1, y0, 1.0, 0.0)):")
            with L.indent():
                L.add("rk_final = nxt is y0")
                L.add("rk_cdt = c_next * P_dt_step")
                L.add("rk_dt6 = P_dt_step / 6.0")
                self._rhs_kernel(driver, s, eqs, "rk4", fused=True)
            return
        L.add(f"ps = S[{s.set!r}]")
        L.add("n = ps.n_local")
        L.add(f"y0 = {{name: ps.arrays[name][:n].copy() for name in {targets!r}}}")
        L.add(f"acc = {{name: np.zeros_like(y0[name]) for name in {targets!r}}}")
        L.add("for stage, (c_in, w) in enumerate(drv.RK4_TABLEAU):")
        with L.indent():
            L.add("if stage > 0:")
            with L.indent():
                for t in targets:
                    rbuf = "R_" + ascii_name(t) + "_" + ascii_name(s.set)
                    L.add(f"drv.lincomb(ps.arrays[{t!r}], y0[{t!r}], self.buf[{rbuf!r}], "
                          f"c_in * P_dt_step, n)")
            self._run_stmts(driver, stmts)
            rhs = self._rhs_kernel(driver, s, eqs, "rk4")
            for t in targets:
                L.add(f"drv.axpy(acc[{t!r}], self.buf[{rhs[t]!r}], w, n)")
        for t in targets:
            L.add(f"drv.lincomb(ps.arrays[{t!r}], y0[{t!r}], acc[{t!r}], P_dt_step / 6.0, n)")
        if "pos" in targets:
            self._after_drift(driver, s.set)

    # ---- grids: rk4 / euler as row kernels and one row-pipelined sweep per step
    def _grid_sweep_ok(self, s: ir.Integrate, stmts, eqs) -> bool:
        """A block that the row kernels can run: a periodic 2-d grid set, scalar equations
        of its own properties, operators (∇², ∇, ∂/∂x) applied to its scalar properties."""
        if stmts or s.set not in self.grid_sets or self.dim != 2:
            return False
        if not all(b == "periodic" for b in self._boundaries()):
            return False
        for eq in eqs:
            if eq.target == "pos" or self.is_vector_prop(s.set, eq.target) \
                    or eq.target not in self.allocated(s.set):
                return False
        for d in self._derived_nodes(eqs):
            if d.op not in ("lap", "grad", "partial") or (d.op == "partial" and d.axis not in ("x", "y")):
                return False
            try:
                prop = self._operand_prop(d)
            except CodegenError:
                return False
            if prop not in self.props[s.set] or self.is_vector_prop(s.set, prop):
                return False
        return True

    def _grid_row_kernel(self, driver: ExprEmitter, s: ir.Integrate, eqs, method: str):
        """The right sides and the stage update on one grid row, from rows given by index:
        columns 0 and ny-1 first (the periodic wrap), then a branch-free loop over the interior
        columns that LLVM vectorises. rk4 modes: 0 stage 1 (acc = k, out = y0 + a k),
        1 stages 2-3 (acc += 2 k, out = y0 + a k), 2 stage 4 (y0 += a (acc + k) in place);
        euler: out = y0 + a k."""
        k, _ = self.new_kernel(f"{method}_row_{s.set}", f"line {eqs[0].span.line}: {method} {s.set}, "
                                                        "one grid row of one stage")
        # inlined by numba into the sweep's one call site: no call, and no reference counts
        # for the arrays it is given (LLVM declined to inline it once it took 5 arrays)
        k.decorator = KERNEL_DECORATOR[:-1] + ', inline="always")'
        em = GridRowEmitter(self, k.body, k.args, s.set)
        em.outer = self._visible(driver)
        em.reserve_outer()
        em.bare = Binding(s.set, "iy")
        coef = {"ihx2": f"S[{s.set!r}].grid_spacing[0] ** -2", "ihy2": f"S[{s.set!r}].grid_spacing[1] ** -2",
                "i2hx": f"0.5 / S[{s.set!r}].grid_spacing[0]", "i2hy": f"0.5 / S[{s.set!r}].grid_spacing[1]"}
        used_coef: dict[str, str] = {}
        ops: list[str] = []  # each operator application once per point and stage (placeholders L/R)
        for d in self._derived_nodes(eqs):
            p = ascii_name(self._operand_prop(d))
            em.operands.setdefault(self._operand_prop(d), None)
            m, c, pp = f"rm_{p}", f"rc_{p}", f"rp_{p}"
            dx = f"({pp}[iy] - {m}[iy]) * i2hx"
            dy = f"({c}[@R@] - {c}[@L@]) * i2hy"
            if d.op == "lap":
                used_coef.update(ihx2=coef["ihx2"], ihy2=coef["ihy2"])
                local = em.namer.fresh(f"d_lap_{p}")
                ops.append(f"{local} = ({m}[iy] - 2.0 * {c}[iy] + {pp}[iy]) * ihx2 + "
                           f"({c}[@L@] - 2.0 * {c}[iy] + {c}[@R@]) * ihy2")
                em.ops.append((d, V([local])))
                continue
            comps = []
            for axis, text in (("x", dx), ("y", dy)):
                if d.op == "partial" and d.axis != axis:
                    continue
                used_coef[f"i2h{axis}"] = coef[f"i2h{axis}"]
                local = em.namer.fresh(f"d_{d.op}_{p}_{axis}")
                ops.append(f"{local} = {text}")
                comps.append(local)
            em.ops.append((d, V(comps, d.op == "grad")))
        for name in ("mode", "rk_a", "ny", "iy", "iyl", "iyr", "e", "bad"):
            em.namer.used.add(name)
        body = Lines(0)
        em.lines = body
        results = []
        for eq in eqs:
            self.comment(body, eq)
            v = em.expr(eq.rhs)
            r = em.namer.fresh(f"_k_{ascii_name(eq.target)}")
            body.add(f"{r} = {v.s}")
            results.append((ascii_name(eq.target), r))
        # the arguments: mode, the arrays (WS: the sweep's workspace, stage rows and acc; S_*:
        # where an integrated property's rows r-1, r, r+1 are read, the scene's matrix in stage
        # 1 and WS after; Y_*: where its y0 row is, updated in place by the last stage; G_*: the
        # other properties read), then one row index per use (operands: rows r-1, r, r+1; other
        # reads: row r; each equation's y0, (rk4) acc and out rows). Few array arguments: each
        # costs an atomic refcount per call.
        state_ascii = {t for t, _ in results}
        read_ascii = {ascii_name(pr) for pr in em.row_props()}
        views = []
        for prop in em.row_props():
            p = ascii_name(prop)
            views += [f"rm_{p}", f"rc_{p}", f"rp_{p}"] if prop in em.operands else [f"rc_{p}"]
        for t, _ in results:
            views += [f"y0_{t}"] + ([f"acc_{t}"] if method == "rk4" else []) + [f"out_{t}"]
        others = [ascii_name(pr) for pr in em.row_props() if ascii_name(pr) not in state_ascii]
        passthrough = dict(k.args.items)
        k.args.items = {"mode": "", "rk_a": "", "ny": "", "WS": ""}
        for t, _ in results:
            if t in read_ascii:
                k.args.items[f"S_{t}"] = ""
        for t, _ in results:
            k.args.items[f"Y_{t}"] = ""
        for o_ in others:
            k.args.items[f"G_{o_}"] = ""
        for v_ in views:
            k.args.items[f"j_{v_}"] = ""
        for c_ in used_coef:
            k.args.items[c_] = used_coef[c_]
        k.args.items.update(passthrough)

        def block(lo: str, hi: str) -> list[str]:
            return [ln.replace("@L@", lo).replace("@R@", hi) for ln in ops + body.lines]

        def update(mode: int, t: str, r: str) -> list[str]:
            if mode == 0:
                return [f"acc_{t}[iy] = {r}", f"out_{t}[iy] = y0_{t}[iy] + rk_a * {r}"]
            if mode == 1:
                return [f"acc_{t}[iy] = acc_{t}[iy] + 2.0 * {r}", f"out_{t}[iy] = y0_{t}[iy] + rk_a * {r}"]
            # the step's values: counted when not finite (x - x is 0 for finite x only)
            if mode == 2:  # in place: one array read and written at the same index
                return [f"y0_{t}[iy] = y0_{t}[iy] + rk_a * (acc_{t}[iy] + 1.0 * {r})",
                        f"bad += (y0_{t}[iy] - y0_{t}[iy]) != 0.0"]
            return [f"out_{t}[iy] = y0_{t}[iy] + rk_a * {r}", f"bad += (out_{t}[iy] - out_{t}[iy]) != 0.0"]

        modes = (0, 1, 2) if method == "rk4" else (3,)
        L = k.body
        L.add("bad = 0  # how many of the step's values are not finite")
        k.returns = "bad"
        L.add("# the first and the last column: the periodic wrap")
        L.add("for e in range(2 if ny > 1 else 1):")
        with L.indent():
            L.add("iy = 0 if e == 0 else ny - 1")
            L.add("iyl = iy - 1 if iy > 0 else ny - 1")
            L.add("iyr = iy + 1 if iy < ny - 1 else 0")
            for ln in block("iyl", "iyr"):
                L.add(ln)
            for j, mode in enumerate(modes):
                if len(modes) > 1:
                    L.add(("if" if j == 0 else "elif" if j < len(modes) - 1 else "else") +
                          (f" mode == {mode}:" if j < len(modes) - 1 else ":"))
                with L.indent() if len(modes) > 1 else contextlib.nullcontext():
                    for t, r in results:
                        for ln in update(mode, t, r):
                            L.add(ln)
        L.add("# the interior columns: no branch, contiguous rows (vectorised)")
        for j, mode in enumerate(modes):
            if len(modes) > 1:
                L.add(("if" if j == 0 else "elif" if j < len(modes) - 1 else "else") +
                      (f" mode == {mode}:" if j < len(modes) - 1 else ":"))
            with L.indent() if len(modes) > 1 else contextlib.nullcontext():
                L.add("for iy in range(1, ny - 1):")
                with L.indent():
                    for ln in block("iy - 1", "iy + 1"):
                        L.add(ln)
                    for t, r in results:
                        for ln in update(mode, t, r):
                            L.add(ln)
        import re

        row_ref = re.compile(r"\b(rm|rc|rp|y0|acc|out)_(\w+)\[")

        def to_row(m_) -> str:
            use, prop = m_.group(1), m_.group(2)
            if prop not in state_ascii:
                arr = f"G_{prop}"
            else:
                arr = "WS" if use in ("acc", "out") else f"Y_{prop}" if use == "y0" else f"S_{prop}"
            return f"{arr}[j_{use}_{prop}, "

        L.lines = [row_ref.sub(to_row, ln) for ln in L.lines]
        return k, em, [t for t, _ in results], views, list(used_coef) + list(passthrough), \
            {**used_coef, **passthrough}

    def _copy_row_kernel(self) -> str:
        """``_copy_row(dst, i, src, j)``: dst[i, :] = src[j, :] (an explicit loop compiles
        faster than numba's slice assignment)."""
        if not any(k.name == "_copy_row" for k in self.kernels):
            k = Kernel("_copy_row", "dst[i, :] = src[j, :]", Args(), Lines(1))
            for a_ in ("dst", "i", "src", "j"):
                k.args.items[a_] = a_
            k.body.add("for c in range(dst.shape[1]):")
            k.body.add("    dst[i, c] = src[j, c]")
            self.namer.used.add("_copy_row")
            self.kernels.append(k)
        return "_copy_row"

    def _grid_sweep(self, driver: ExprEmitter, s: ir.Integrate, eqs, method: str) -> None:
        """Emit the row kernel and the sweep of a whole step in one pass over the rows (one
        rank, >= 4 rows; the caller emits the stage-by-stage code for the other cases).

        rk4: stage 1 reads y0 straight from the scene's matrices and the last stage writes the
        step's result into them in place (row r's y0 is last read by that stage, 3 rows after
        stage 1 read it); only row 0 of y0 goes through a copy, since the last row still
        reads it across the periodic seam. Every other row lives in one workspace ``WS`` (few
        array arguments per row call). Block of rows per property (rk4, 20 rows): 0-11 the
        stage 1-3 result rings (4 rows each, row r at r % 4), 12-15 acc ring, 16-18 row 0 of
        the stage 1-3 results, 19 row 0 of y0 (stored into the matrix after the step). euler
        (6 rows): 0-3 y0 ring, 4 the new row, 5 row 0 of y0."""
        row, em, targets, views, tail, tail_driver = self._grid_row_kernel(driver, s, eqs, method)
        sn = ascii_name(s.set)
        by_ascii = {ascii_name(eq.target): eq.target for eq in eqs}
        state = [by_ascii[t] for t in targets]
        props = em.row_props() + [t for t in state if t not in em.row_props()]
        others = [p for p in em.row_props() if p not in state]
        vec = {p: self.is_vector_prop(s.set, p) for p in props}
        line = eqs[0].span.line
        per = 20 if method == "rk4" else 6
        base = {p: per * f for f, p in enumerate(state)}

        def mat(p: str, src: str) -> str:
            shape = "(nx, ny, %d)" % self.dim if vec[p] else "(nx, ny)"
            return f"{src}[:nx * ny].reshape({shape})"

        A = {p: f"A_{sn}_{ascii_name(p)}" for p in props}
        M = {p: f"M_{ascii_name(p)}" for p in props}

        def ws(p: str, rel: str) -> str:
            return f"{base[p]} + {rel}" if base[p] else rel

        k = Kernel(self.namer.fresh(f"k_{method}_sweep_{s.set}"),
                   f"line {line}: {method} {s.set}, one step in one pass over the rows", Args(), Lines(1))
        self.kernels.append(k)
        k.args.items["nx"] = f"S[{s.set!r}].grid_shape[0]"
        k.args.items["ny"] = f"S[{s.set!r}].grid_shape[1]"
        k.args.items["rk_dt"] = "P_dt_step"
        for p in props:
            k.args.items[A[p]] = f"S[{s.set!r}].arrays[{p!r}]"
        for n_ in tail:
            k.args.items[n_] = tail_driver[n_]
        k.args.items["fp_flush"] = "bool(getattr(self, 'flush_subnormals', False))"
        self.flush_kernels += 1
        k.returns = "nonfinite"
        L = k.body
        L.add("vector_width.wide_vectors()  # 512-bit SIMD where the CPU has it (same results)")
        L.add("nonfinite = 0")
        L.add("# opt-in (flush_subnormals): subnormals read and stored as 0 in this kernel only")
        L.add("fp_saved = fpenv.begin(fp_flush)")
        for p in props:
            L.add(f"{M[p]} = {mat(p, A[p])}")
        L.add(f"WS = np.empty(({per * len(state)}, ny))")

        def call(rows: dict, y0: dict, acc: dict, out: dict, src: dict, yarr: dict) -> None:
            """rows: property -> row index at r-1, r, r+1; y0/acc/out: state -> row index;
            src/yarr: state -> the array of its operand rows / of its y0 row. Computed
            indices go to locals first (numba takes no conditional expressions among many
            call arguments)."""
            parts = ["mode_", "rk_a", "ny", "WS"] + [src[p] for p in state if p in em.row_props()] \
                + [yarr[p] for p in state] + [M[p] for p in others]
            idx = []
            for p in em.row_props():
                m, c, pp = rows[p]
                idx += [m, c, pp] if p in em.operands else [c]
            for t in state:
                idx += [y0[t]] + ([acc[t]] if method == "rk4" else []) + [out[t]]
            seen: dict[str, str] = {}
            for x in idx:
                if x.isidentifier() or x.isdigit():
                    parts.append(x)
                    continue
                if x not in seen:
                    seen[x] = f"j{len(seen)}"
                    L.add(f"{seen[x]} = {x}")
                parts.append(seen[x])
            L.add(f"nonfinite += {row.name}({', '.join(parts + tail)})")

        def wrap_rows(q: str):
            """Rows q-1, q, q+1 (periodic) of a property the step does not change."""
            return (f"{q} - 1 if {q} > 0 else nx - 1", q, f"{q} + 1 if {q} < nx - 1 else 0")

        copy = self._copy_row_kernel()
        if method == "rk4":
            L.add("# row 0 of y0: the last row reads it across the seam after row 0's step is done")
            for p in state:
                L.add(f"{copy}(WS, {ws(p, '19')}, {M[p]}, 0)")
            L.add("# at time t stage st works on row t - st: it reads rows r-1..r+1 of the stage")
            L.add("# before, done at t - 1 or t; rows -3..-1 (the rows nx-3..nx-1 at the start of")
            L.add("# the step) give the later stages their rows -1 across the seam")
            L.add("for t in range(-3, nx + 3):")
            with L.indent():
                L.add("for st in range(4):  # one call site: numba inlines the row kernel once")
                with L.indent():
                    L.add("r = t - st")
                    L.add("if r < st - 3 or r >= nx:")
                    L.add("    continue")
                    L.add("q = r + nx if r < 0 else r")
                    L.add("if st == 0:  # stage 1 reads y0's rows from the matrices (not yet updated)")
                    L.add("    mode_ = 0")
                    L.add("    rk_a = 0.5 * rk_dt")
                    L.add("    wb = 0  # the row indices are the matrices', not the workspace's")
                    L.add("    im = q - 1 if q > 0 else nx - 1")
                    L.add("    ic = q")
                    L.add("    ip = q + 1 if q < nx - 1 else 0")
                    L.add("    io = r & 3")
                    L.add("else:  # stage st + 1 reads the ring of the stage before (row nx: its row 0)")
                    L.add("    mode_ = 1 if st < 3 else 2")
                    L.add("    rk_a = 0.5 * rk_dt if st == 1 else (1.0 * rk_dt if st == 2 else rk_dt / 6.0)")
                    L.add("    wb = 1")
                    L.add("    im = 4 * st - 4 + ((r - 1) & 3)")
                    L.add("    ic = 4 * st - 4 + (r & 3)")
                    L.add("    ip = 4 * st - 4 + ((r + 1) & 3) if r + 1 < nx else 15 + st")
                    L.add("    io = 4 * st + (r & 3) if st < 3 else 0  # stage 4: y0 in place")
                    L.add("# y0 of row 0 from its copy (its result goes to the matrix after the step)")
                    L.add("yb = 1 if r == 0 else 0")
                    L.add("iy0 = 19 if r == 0 else q")
                    L.add("ia = 12 + (r & 3)")
                    src, yarr = {}, {}
                    for p in state:
                        if p in em.row_props():
                            src[p] = f"s_{ascii_name(p)}"
                            L.add(f"{src[p]} = {M[p]} if st == 0 else WS")
                        yarr[p] = f"y_{ascii_name(p)}"
                        L.add(f"{yarr[p]} = WS if r == 0 else {M[p]}")
                    rows = {}
                    for p in em.row_props():
                        if p in state:
                            rows[p] = tuple(f"{base[p]} * wb + {i}" if base[p] else i for i in ("im", "ic", "ip"))
                        else:
                            rows[p] = wrap_rows("q")
                    call(rows, {p: (f"{base[p]} * yb + iy0" if base[p] else "iy0") for p in state},
                         {p: ws(p, "ia") for p in state}, {p: ws(p, "io") for p in state}, src, yarr)
                    L.add("if st < 3 and r == 0:  # row 0 of the stage's result, for the last row's wrap")
                    with L.indent():
                        for p in state:
                            L.add(f"{copy}(WS, {ws(p, '16 + st')}, WS, {ws(p, '4 * st')})")
            L.add("# row 0's result, now that the last row has read its y0")
            for p in state:
                L.add(f"{copy}({M[p]}, 0, WS, {ws(p, '19')})")
        else:
            L.add("# y0 rows -1 and 0 start the ring; row 0 kept for the wrap of the last row")
            for p in state:
                L.add(f"{copy}(WS, {ws(p, '5')}, {M[p]}, 0)")
                L.add(f"{copy}(WS, {ws(p, '3')}, {M[p]}, nx - 1)")
                L.add(f"{copy}(WS, {ws(p, '0')}, {M[p]}, 0)")
            L.add("mode_ = 3")
            L.add("rk_a = 1.0 * rk_dt")
            L.add("for r in range(nx):")
            with L.indent():
                L.add("u = r + 1")
                for p in state:
                    L.add(f"{copy}(WS, {ws(p, '(u & 3)')}, {M[p]} if u < nx else WS, u if u < nx else {ws(p, '5')})")
                rows = {}
                for p in em.row_props():
                    rows[p] = ((ws(p, "((r - 1) & 3)"), ws(p, "(r & 3)"), ws(p, "((r + 1) & 3)"))
                               if p in state else wrap_rows("r"))
                call(rows, {p: ws(p, "(r & 3)") for p in state}, {}, {p: ws(p, "4") for p in state},
                     {p: "WS" for p in state}, {p: "WS" for p in state})
                for p in state:
                    L.add(f"{copy}({M[p]}, r, WS, {ws(p, '4')})")
        L.add("fpenv.end(fp_flush, fp_saved)  # the caller's MXCSR")
        sweep_call = k.call()
        D = driver.lines
        D.add(f"if not self.parallel and S[{s.set!r}].grid_shape[0] >= 4:")
        with D.indent():
            D.add("# one pass over the rows: each stage a few rows behind the one before")
            self.counted_update(D, s.set, state, sweep_call)

    def _verlet(self, driver: ExprEmitter, s: ir.Integrate, stmts, eqs) -> None:
        drift = [eq for eq in eqs if eq.target == "pos"]
        kicks = [eq for eq in eqs if eq.target != "pos"]
        if len(drift) != 1 or not kicks:
            raise CodegenError(s, "verlet needs `∂pos/∂t = v` and at least one `∂v/∂t = …`")
        L = driver.lines
        flag = f"verlet_ready_{ascii_name(s.set)}"
        # prime(): the accelerations at the initial positions, before step 0's output
        pe = DriverEmitter(self, self.prime_lines, "prime")
        pe.outer = self._visible(driver)
        self.prime_lines.add(f"if not self.flags.get({flag!r}):")
        with self.prime_lines.indent():
            self._run_stmts(pe, stmts)
            acc = self._rhs_kernel(pe, s, kicks, "verlet")
            self.prime_lines.add(f"self.flags[{flag!r}] = True")
        L.add(f"if not self.flags.get({flag!r}):")
        with L.indent():
            L.add("self.prime()")
        fuse = self._fusable_update(s, kicks + drift)
        if fuse:  # half-kick and drift in one pass, from the accelerations of the last step
            self._fused_update(driver, s, [(eq, "0.5", (acc[eq.target], "read")) for eq in kicks]
                               + [(drift[0], "1.0", None)], "verlet")
        else:
            for eq in kicks:
                self._axpy(driver, s.set, eq.target, acc[eq.target], "P_dt_step", "0.5")
            rhs = self._rhs_kernel(driver, s, drift, "verlet")
            self._axpy(driver, s.set, "pos", rhs["pos"], "P_dt_step")
        self._after_drift(driver, s.set)
        self._run_stmts(driver, stmts)
        if fuse:  # the new accelerations (kept for the next step) and the second half-kick
            self._fused_update(driver, s, [(eq, "0.5", (acc[eq.target], "store")) for eq in kicks],
                               "verlet")
        else:
            acc = self._rhs_kernel(driver, s, kicks, "verlet")
            for eq in kicks:
                self._axpy(driver, s.set, eq.target, acc[eq.target], "P_dt_step", "0.5")


# --------------------------------------------------------------------------- driver statements


def _check_method(gen: "ModuleGen") -> list[str]:
    """``check()`` without the pass over the state when every integrated property was
    computed in this step by a sweep that found all the values it stored finite; else (a
    stage-by-stage run, a sweep that saw a NaN, step 0) the full check, which names the step,
    the particle and the property."""
    blocks = [n for tl in gen.program.of(ir.Timeloop) for n in tl.body if isinstance(n, ir.Integrate)]
    every = [n for n in gen.program.walk() if isinstance(n, ir.Integrate)]
    swept = {(sn, p) for sn, props in gen.sweeps for p in props}
    state = {(sn, p) for sn, props in gen.state_props.items() for p in props}
    if not gen.sweeps or len(blocks) != len(every) or len(gen.sweeps) != len(blocks) or swept != state:
        return []
    return ["    def check(self):",
            '        """Skipped after a step whose sweeps stored only finite values."""',
            "        if not self.parallel and self.flags.get('swept_finite') == "
            f"(self.step - 1, {len(gen.sweeps)}):",
            "            return",
            "        super().check()",
            ""]


class GridRowEmitter(ExprEmitter):
    """Expressions on one row of a grid set: a property is read from its row (``rc_U[iy]``,
    rewritten to ``WS[j_rc_U, iy]`` once the kernel is complete), an operator application
    is the local computed before the equations."""

    def __init__(self, gen: ModuleGen, lines: Lines, args: Args, set_name: str):
        super().__init__(gen, lines, args)
        self.set_name = set_name
        self.operands: dict[str, None] = {}  # properties read at rows r-1, r, r+1
        self.ops: list[tuple[ir.Diff, V]] = []
        self.read: dict[str, None] = {}  # properties read at the point

    def array(self, set_name: str, prop: str) -> str:
        if set_name != self.set_name:
            raise CodegenError(None, f"set {set_name!r} read in a grid row kernel of {self.set_name!r}")
        self.read.setdefault(prop, None)
        return f"rc_{ascii_name(prop)}"

    def row_props(self) -> list[str]:
        return list(dict.fromkeys([*self.operands, *self.read]))

    def _e_Diff(self, e: ir.Diff) -> V:
        for node, v in self.ops:
            if node == e:
                return v
        raise CodegenError(e, "a differential operator is only available in an integrator "
                              "block or a particle loop over its set")


class DriverEmitter(ExprEmitter):
    """Statements at the level of ``init`` and ``timeloop`` (Python, not numba)."""

    def __init__(self, gen: ModuleGen, lines: Lines, where: str):
        super().__init__(gen, lines, None)
        self.where = where

    def _s_Foreach(self, s: ir.Foreach) -> None:
        if s.neighbours_of is not None:
            raise CodegenError(s, "a neighbour loop must be inside a particle loop")
        self.gen.particle_loop(self, s, self.where)

    def _s_Integrate(self, s: ir.Integrate) -> None:
        self.gen.integrate(self, s)

    def _s_Every(self, s: ir.Every) -> None:
        self.gen.every_blocks.append(s)

    def _s_Print(self, s: ir.Print) -> None:
        self.lines.add(f"self._frame({s.to!r}, {s.set!r}, {tuple(s.props)!r})")

    def _s_Output(self, s: ir.Output) -> None:
        cols = []
        for c in s.columns:
            v = self.expr(c.value)
            cols.append(f"{c.name!r}: " + (f"({', '.join(v.comps)})" if v.vector else v.s))
        self.lines.add(f"self._row({s.to!r}, {{{', '.join(cols)}}})")

    def _s_Assign(self, s: ir.Assign) -> None:
        if isinstance(s.target, ir.Name):
            return super()._s_Assign(s)
        raise CodegenError(s, "assign properties inside `foreach p in set`")

    def _s_Equation(self, s: ir.Equation) -> None:
        raise CodegenError(s, "an equation belongs in an integrator block")


def _every_interval(gen: ModuleGen, e: ir.Every) -> str:
    em = DriverEmitter(gen, Lines(), "every")
    v = em.expr(e.interval)
    return f"max(1, int(round({v.s})))"


# --------------------------------------------------------------------------- module text


def generate(ctx, path: str = "<string>") -> str:
    """The Python module for a checked program (``ctx`` after the pipeline)."""
    if ctx.program is None:
        raise CodegenError(None, "nothing to generate: the program did not parse")
    gen = ModuleGen(ctx, path)
    gen.every_blocks = []
    prog = gen.program
    out: list[str] = []
    mod = prog.module
    name = mod.name if mod else "scene"
    digest = hashlib.sha256(ctx.source.encode("utf-8", "replace")).hexdigest()[:16]

    params_fn = _make_params(gen)
    init = _init_method(gen)
    step = _step_method(gen)
    observe = _observe_method(gen)
    build = _build_scene(gen)  # last: the loops above decide lists, buffers and operators

    loops = prog.of(ir.Timeloop)
    steps_default = "0"
    dt_code = "1.0"
    if loops:
        tl = loops[0]
        dem = DriverEmitter(gen, Lines(), "tl")
        dt_code = dem.expr(tl.dt).s
        if tl.steps is not None:
            steps_default = f"int(round({dem.expr(tl.steps).s}))"
        elif tl.until is not None:
            steps_default = f"int(math.ceil({dem.expr(tl.until).s} / ({dt_code})))"

    out.append(f'"""{name}: generated by ppme from {path} (source sha256 {digest}).')
    if mod and mod.doc:
        out.append("")
        out.append(mod.doc.replace('"""', "'''"))
    out.append("")
    out.append("Do not edit: regenerate with `ppme compile`. Run with `python THIS.py --help`.")
    out.append('"""')
    out.append("")
    out.append("import math")
    out.append("")
    out.append("import numpy as np")
    out.append("from numba import njit")
    out.append("")
    out.append("import ppme_runtime as rt")
    out.append("from ppme_runtime import driver as drv")
    if gen.flush_kernels:
        out.append("from ppme_runtime import fpenv, vector_width")
    out.append("")
    out.append(f"NAME = {name!r}")
    out.append(f"SOURCE_SHA256 = {digest!r}")
    out.append(f"DIM = {gen.dim}")
    out.append("")
    for x in gen.externs.values():
        out.append(f"X_{ascii_name(x.name)} = None  # {x.module}.{x.name}, jitted at run time")
    if gen.externs:
        out.append("")
        out.append("")
        out.append("def _load_externs():")
        out.append("    global " + ", ".join(f"X_{ascii_name(x)}" for x in gen.externs))
        out.append("    import importlib")
        for x in gen.externs.values():
            out.append(f"    X_{ascii_name(x.name)} = njit(getattr(importlib.import_module({x.module!r}), {x.name!r}))")
    out.append("")
    out.append(params_fn)
    out.append("")
    out.append("")
    out.append(KERNEL_DECORATOR)
    out.append("def _seed(seed):")
    out.append("    np.random.seed(seed)")
    seen: dict[str, str] = {}
    for k in gen.kernels:
        body = k.source().split("\n", 2)[2]  # without the decorator and def line
        key = ", ".join(k.args.items) + "\n" + body.split('"""', 2)[-1]
        out.append("")
        out.append("")
        if key in seen:
            out.append(f"{k.name} = {seen[key]}  # the same kernel")
            continue
        seen[key] = k.name
        out.append(k.source())
    out.append("")
    out.append("")
    out.append("class Simulation(drv.SimulationBase):")
    out.append(f'    """{name}: the scene, its init block and one step of its timeloop."""')
    out.append("")
    out.append(f"    name = NAME")
    out.append(f"    state = {dict(gen.state_props)!r}")
    out.append(f"    dcpse_sets = {sorted(gen.dcpse_sets)!r}")
    out.append(f"    buffers = {{{', '.join(f'{k!r}: {v!r}' for k, v in gen.buffers.items())}}}")
    out.append("")
    out.append("    def make_params(self, overrides):")
    out.append("        return make_params(overrides)")
    out.append("")
    out.append("    def default_steps(self):")
    out.append(f"        {_bind_params(gen, 'self.P')}")
    out.append(f"        return {steps_default}")
    out.append("")
    out.append("    def time_step(self):")
    out.append(f"        {_bind_params(gen, 'self.P')}")
    out.append(f"        return {dt_code}")
    out.append("")
    if gen.externs:
        out.append("    def load_externs(self):")
        out.append("        _load_externs()")
        out.append("")
    out.append("    def seed(self, seed):")
    out.append("        _seed(seed)")
    out.append("")
    out.append(build)
    out.append("")
    out.append(init)
    out.append("")
    out.append(step)
    out.append("")
    out.append(observe)
    out.append("")
    out.extend(_check_method(gen))
    out.append("    def prime(self):")
    out.append('        """What the first step needs before step 0 is observed (verlet forces)."""')
    out.append("        " + _bind_params(gen, "self.P"))
    out.extend(gen.prime_lines.lines or ["        pass"])
    out.append("")
    out.append("")
    out.append('if __name__ == "__main__":')
    out.append("    drv.main(Simulation)")
    out.append("")
    return "\n".join(out)


def _bind_params(gen: ModuleGen, src: str, indent: str = "        ") -> str:
    lines = [f"S = self.scene.sets if self.scene is not None else {{}}"]
    for p in gen.params:
        comps = gen.param_comps[p.name]
        if len(comps) > 1:
            lines.append(f"{', '.join(comps)} = {src}[{p.name!r}]")
        else:
            lines.append(f"{comps[0]} = {src}[{p.name!r}]")
    lines.append("P_dt_step = self.dt")
    return ("\n" + indent).join(lines)


def _make_params(gen: ModuleGen) -> str:
    L = Lines(1)
    em = DriverEmitter(gen, L, "params")
    for p in gen.params:
        comps = gen.param_comps[p.name]
        gen.comment(L, p)
        if p.value is None:
            L.add(f"if {p.name!r} not in o:")
            L.add(f"    raise drv.SceneSetupError('param {p.name} has no value: give it with --param {p.name}=VALUE')")
            if len(comps) > 1:
                L.add(f"{', '.join(comps)} = o[{p.name!r}]")
            else:
                L.add(f"{comps[0]} = float(o[{p.name!r}])")
        else:
            v = em.expr(p.value)
            if p.type is not None and p.type.unit is not None and _unscaled_literal(p.value):
                # a bare number is in the declared unit: `param R: [mm] = 60` is 0.06 m
                f = _unit_factor(gen, p.type.unit)
                if f != 1.0:
                    v = V([f"({c} * {f!r})" for c in v.comps], v.vector)
            if len(comps) > 1:
                v = em.vec_of(v)
                L.add(f"{', '.join(comps)} = tuple(float(x) for x in o.get({p.name!r}, ({', '.join(v.comps)},)))")
            else:
                L.add(f"{comps[0]} = float(o.get({p.name!r}, {v.s}))")
        L.add(f"P[{p.name!r}] = " + (f"({', '.join(comps)})" if len(comps) > 1 else comps[0]))
    head = ["def make_params(overrides=None):",
            '    """Every param in SI; ``overrides`` maps names to SI values."""',
            "    o = dict(overrides or {})",
            "    P = {}"]
    return "\n".join(head + L.lines + ["    return P"])


def _build_scene(gen: ModuleGen) -> str:
    L = Lines(2)
    em = DriverEmitter(gen, L, "setup")
    d = gen.domain
    lo, hi = [], []
    factor = d.ann.get("si_factor") or _unit_factor(gen, d.unit)
    for ax in d.axes:
        lo.append(f"{em.expr(ax.lo).s} * {factor!r}")
        hi.append(f"{em.expr(ax.hi).s} * {factor!r}")
    bcs = gen._boundaries()
    L.add(f"domain = rt.Domain([{', '.join(lo)}], [{', '.join(hi)}], {bcs!r})")
    L.add(f"scene = self.new_scene(domain, sort_by_cell={not _rk4_moves_pos(gen)!r})")
    first_id = "0"
    for s in gen.sets.values():
        gen.comment(L, s)
        pts = []
        grid_shape = None
        for lay in s.layouts:
            if lay.kind == "grid":
                counts = [f"int(round({em.expr(a).s}))" for a in lay.args]
                L.add(f"pts_{ascii_name(s.name)}, spacing_{ascii_name(s.name)} = rt.grid(domain.lo, domain.hi, [{', '.join(counts)}])")
                pts.append(f"pts_{ascii_name(s.name)}")
                grid_shape = f"tuple([{', '.join(counts)}])"
            elif lay.kind == "lattice":
                a = em.expr(lay.args[0]).s
                pts.append(f"rt.lattice(domain.lo, domain.hi, {lay.lattice!r}, {a})")
            elif lay.kind == "box":
                r = lay.region
                f = _unit_factor(gen, r.unit) if r is not None else 1.0
                rlo = [f"{em.expr(ax.lo).s} * {f!r}" for ax in r.axes]
                rhi = [f"{em.expr(ax.hi).s} * {f!r}" for ax in r.axes]
                sp = em.expr(lay.args[0]).s
                pts.append(f"rt.box([{', '.join(rlo)}], [{', '.join(rhi)}], {sp})")
        pos = pts[0] if len(pts) == 1 else f"np.vstack([{', '.join(pts)}])"
        props = []
        for p in s.props:
            if p.name not in gen.allocated(s.name):
                continue
            kind = p.type.kind if p.type and p.type.kind else "scalar"
            dtype = "float32" if (p.type and p.type.precision == "single") else "float64"
            props.append(f"{p.name!r}: rt.PropSpec({kind!r}, {dtype!r})")
        extra = ""
        if grid_shape and len(s.layouts) == 1:
            extra = f", grid_shape={grid_shape}, grid_spacing=spacing_{ascii_name(s.name)}"
        L.add(f"ps = rt.ParticleSet({s.name!r}, {gen.dim}, {{{', '.join(props)}}}, {pos}, "
              f"immobile={s.immobile!r}, ghosted={gen.ghosted(s.name)!r}, first_id={first_id}{extra})")
        L.add("scene.add_set(ps)")
        first_id = "ps.next_id"
    for nl in gen.nlists.values():
        if nl.name not in gen.sources_of:
            continue  # no loop walks it: not built
        cut = em.expr(nl.cutoff).s
        skin = em.expr(nl.skin).s if nl.skin is not None else "0.0"
        sources = sorted(gen.sources_of.get(nl.name, set())) or None
        half = gen.half_lists.get(nl.name, False)
        L.add(f"scene.neighbour_list({nl.name!r}, {list(nl.sets)!r}, {cut}, {skin}, half={half!r}, "
              f"sources={sources!r})")
        L.add(f"self.cut2[{nl.name!r}] = ({cut}) ** 2")
    for c in gen.contacts_decl.values():
        if c.nlist not in gen.sources_of:
            continue
        init = "0.0"
        if c.init is not None:
            v = em.expr(c.init)
            init = f"({', '.join(v.comps)},)" if v.vector else v.s
        dtype = "float32" if (c.type and c.type.precision == "single") else "float64"
        sign = gen.contact_sign.get(c.name, 1.0) if gen.half_lists.get(c.nlist) else 1.0
        L.add(f"scene.contact({c.name!r}, {c.nlist!r}, components={gen.contact_components[c.name]}, "
              f"init={init}, dtype={dtype!r}, swap_sign={sign!r})")
    for sname in sorted(gen.dcpse_sets):
        L.add(f"self.add_dcpse_list(scene, {sname!r})")
    L.add("return scene")
    head = ["    def build_scene(self):",
            '        """Domain, particle sets (only the properties the scene reads), lists."""',
            "        " + _bind_params(gen, "self.P")]
    return "\n".join(head + L.lines)


def _unscaled_literal(e: ir.Expr) -> bool:
    from ..scene import _unscaled_literal as f

    return f(e)


def _rk4_moves_pos(gen: ModuleGen) -> bool:
    for n in gen.program.walk():
        if isinstance(n, ir.Integrate) and n.method == "rk4":
            if any(isinstance(e, ir.Equation) and e.target == "pos" for e in n.body):
                return True
    return False


def _unit_factor(gen: ModuleGen, unit: ir.Unit | None) -> float:
    if unit is None:
        return 1.0
    f = unit.ann.get("si_factor")
    if f is not None:
        return float(f)
    from ..scene import unit_factor

    return float(unit_factor(unit))


def _scaled(gen: ModuleGen, em: ExprEmitter, e: ir.Expr, t: ir.TypeSpec | None) -> V:
    """An initial value: a bare number is in the declared unit."""
    v = em.expr(e)
    if t is not None and t.unit is not None and _unscaled_literal(e):
        f = _unit_factor(gen, t.unit)
        if f != 1.0:
            v = V([f"({c} * {f!r})" for c in v.comps], v.vector)
    return v


def _init_method(gen: ModuleGen) -> str:
    L = Lines(2)
    em = DriverEmitter(gen, L, "init")
    # initial values of properties
    for s in gen.sets.values():
        consts, per_particle = [], []
        for p in s.props:
            if p.init is None or p.name not in gen.allocated(s.name):
                continue
            (consts if gen._params_only(p.init) else per_particle).append(p)
        for p in consts:
            v = _scaled(gen, em, p.init, p.type)
            val = f"({', '.join(v.comps)},)" if v.vector else v.s
            L.add(f"S[{s.name!r}].arrays[{p.name!r}][: S[{s.name!r}].n_local] = {val}")
        if per_particle:
            k, kem = gen.new_kernel(f"initial_{s.name}", f"initial values of {s.name}")
            n = k.args.add(f"n_{ascii_name(s.name)}", f"S[{s.name!r}].n_local")
            kem.bare = Binding(s.name, "i")
            k.body.add(f"for i in range({n}):")
            with k.body.indent():
                for p in per_particle:
                    gen.comment(k.body, p)
                    v = _scaled(gen, kem, p.init, p.type)
                    tgt = kem.prop(kem.bare, p.name, p)
                    if tgt.vector:
                        v = kem.vec_of(v)
                    for tc, c in zip(tgt.comps, v.comps):
                        k.body.add(f"{tc} = {c}")
            L.add(k.call())
    for blk in gen.program.of(ir.Init):
        em.stmts(blk.body)
    head = ["    def init(self):",
            '        """Initial values, then the program\'s init block."""',
            "        " + _bind_params(gen, "self.P")]
    return "\n".join(head + (L.lines or ["        pass"]))


def _step_method(gen: ModuleGen) -> str:
    L = Lines(2)
    em = DriverEmitter(gen, L, "step")
    for tl in gen.program.of(ir.Timeloop):
        em.stmts(tl.body)
    head = ["    def advance(self):",
            '        """One step of the timeloop (without its `every` blocks)."""',
            "        " + _bind_params(gen, "self.P")]
    return "\n".join(head + (L.lines or ["        pass"]))


def _observe_method(gen: ModuleGen) -> str:
    L = Lines(2)
    for e in gen.every_blocks:
        em = DriverEmitter(gen, L, "every")
        iv = _every_interval(gen, e)
        gen.comment(L, e)
        L.add(f"if self.step % {iv} == 0:")
        with L.indent():
            em.lines = L
            em.stmts(e.body)
            L.add("pass")
    head = ["    def observe(self):",
            '        """The `every` blocks, after each step and at step 0."""',
            "        " + _bind_params(gen, "self.P")]
    return "\n".join(head + (L.lines or ["        pass"]))
