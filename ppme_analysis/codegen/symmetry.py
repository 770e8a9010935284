"""Newton's third law for generated neighbour loops: when may a loop use a half list?

A neighbour loop ``foreach q in neighbours(p, nb)`` over a set and itself visits every
pair twice. If the loop only *accumulates* into p (``p.F += e``, ``p.E -= e``) and every
accumulated ``e(p, q)`` is symmetric (``e(q, p) = e(p, q)``, an energy) or antisymmetric
(``e(q, p) = -e(p, q)``, a force), the pair can be visited once: p gets ``e`` and q gets
``±e`` (LAMMPS' ``newton on`` within a rank, ``newton off`` across ghosts).

``parity(e)`` is +1 (symmetric), -1 (antisymmetric), 0 (zero: both) or None (unknown)
under swapping p and q: ``p.x - q.x`` is -1, ``p.x + q.x`` +1, products multiply parities,
sums need equal ones, functions of a symmetric value are symmetric, ``norm`` of a known one
is symmetric. Conditions must be symmetric (both visits take the same branch). Contact state
gets the parity that makes its updates consistent (the DEM ``u_t`` is antisymmetric).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .. import ir

# functions f with f(x) symmetric when x is (every pure scalar function)
_PURE = {"sqrt", "cbrt", "exp", "expm1", "log", "log1p", "log2", "log10", "sin", "cos", "tan",
         "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "hypot", "pow", "min", "max",
         "floor", "ceil", "fma"}


@dataclass
class LoopSymmetry:
    ok: bool
    why: str = ""
    accumulations: dict[int, int] = field(default_factory=dict)  # id(Assign) -> parity
    contacts: dict[str, int] = field(default_factory=dict)  # contact -> parity (swap sign)


def _mul(a, b):
    if a is None or b is None:
        return None
    if a == 0 or b == 0:
        return 0
    return a * b


def _add(a, b):
    if a is None or b is None:
        return None
    if a == 0:
        return b
    if b == 0:
        return a
    return a if a == b else None


class _Analysis:
    def __init__(self, p: str, q: str, contacts: dict[str, int]):
        self.p, self.q = p, q
        self.env: dict[str, int | None] = {}
        self.contacts = contacts
        self.acc: dict[int, int] = {}
        self.contact_writes: list[tuple[str, int | None]] = []
        self.written_props: set[str] = set()
        self.read_props: set[str] = set()
        self.fail = ""

    def expr(self, e: ir.Expr):
        if isinstance(e, ir.Num):
            return 0 if e.value == 0 else 1
        if isinstance(e, ir.Name):
            sym = getattr(e.ann.get("symbol"), "kind", None)
            if e.id in self.env:
                return self.env[e.id]
            if sym == "contact" or e.id in self.contacts:
                return self.contacts.get(e.id)
            if sym in ("param", "builtin") or sym is None:
                return 1
            return None  # a property by bare name, a loop variable ...
        if isinstance(e, ir.Attr):
            base = e.value
            if isinstance(base, ir.Name) and base.id in (self.p, self.q):
                self.read_props.add(e.attr)
                return None  # one side alone has no parity
            return self.expr(base)  # a component keeps its vector's parity
        if isinstance(e, ir.Unary):
            if e.op == "not":
                return self.expr(e.operand)
            return self.expr(e.operand)
        if isinstance(e, ir.BinOp):
            pair = self._pair(e)
            if pair is not None:
                return pair
            a, b = self.expr(e.left), self.expr(e.right)
            if e.op in ("+", "-"):
                return _add(a, b)
            if e.op in ("*", "/", "·", "×"):
                return _mul(a, b)
            if e.op == "^":
                r = e.right
                if isinstance(r, ir.Num) and float(r.value).is_integer():
                    n = int(r.value)
                    return a if a in (0, 1) or n % 2 else (None if a is None else 1)
                return 1 if a in (0, 1) and b in (0, 1) else None
            if e.op in ir.COMPARE_OPS or e.op in ir.BOOL_OPS:
                return 1 if (a in (0, 1) and b in (0, 1)) else None
            return None
        if isinstance(e, ir.Call):
            args = [self.expr(x) for x in e.args]
            if e.func in ("norm", "abs", "fabs"):
                return 1 if args and args[0] is not None else None
            if e.func in ("dot", "cross"):
                return _mul(args[0], args[1]) if len(args) == 2 else None
            if e.func == "vec":
                out = 0
                for a in args:
                    out = _add(out, a)
                return out
            if e.func == "normalize":
                return args[0] if args else None
            if e.func in _PURE:
                return 1 if all(a in (0, 1) for a in args) else None
            return None  # random, externs: unknown
        if isinstance(e, ir.IfExp):
            c = self.expr(e.cond)
            if c not in (0, 1):
                return None
            return _add(self.expr(e.then), self.expr(e.orelse))
        return None

    def _pair(self, e: ir.BinOp):
        """``p.x - q.x`` (-1) and ``p.x + q.x`` (+1), either order."""
        if e.op not in ("+", "-"):
            return None
        l, r = e.left, e.right
        if not (isinstance(l, ir.Attr) and isinstance(r, ir.Attr)):
            return None
        if not (isinstance(l.value, ir.Name) and isinstance(r.value, ir.Name)) or l.attr != r.attr:
            return None
        if {l.value.id, r.value.id} != {self.p, self.q}:
            return None
        self.read_props.add(l.attr)
        return 1 if e.op == "+" else -1

    def stmts(self, body) -> None:
        for s in body:
            if self.fail:
                return
            if isinstance(s, ir.Let):
                self.env[s.name] = self.expr(s.value)
            elif isinstance(s, ir.Assign):
                v = self.expr(s.value)
                t = s.target
                if isinstance(t, ir.Attr) and isinstance(t.value, ir.Name) and t.value.id == self.p:
                    if s.op not in ("+=", "-=") or v is None:
                        self.fail = f"`{t.attr}` is not accumulated with a (anti)symmetric value"
                        return
                    self.acc[id(s)] = 1 if v == 0 else v
                    self.written_props.add(t.attr)
                elif isinstance(t, ir.Name) and t.id in self.contacts:
                    if s.op in ("*=", "/="):
                        v = _mul(self.contacts[t.id], v)
                    self.contact_writes.append((t.id, v))
                elif isinstance(t, ir.Name):
                    old = self.env.get(t.id, 0)
                    if s.op in ("*=", "/="):
                        v = _mul(old, v)
                    # '=' joins with the earlier value: a branch may or may not have run
                    self.env[t.id] = _add(old, v)
                else:
                    self.fail = "the loop writes a neighbour"
                    return
            elif isinstance(s, ir.If):
                if self.expr(s.cond) not in (0, 1):
                    self.fail = "a condition is not symmetric in p and q"
                    return
                self.stmts(s.body)
                self.stmts(s.orelse)
            else:
                self.fail = f"`{type(s).__name__.lower()}` in the loop"
                return


def analyse(loop: ir.Foreach, contact_names: list[str]) -> LoopSymmetry:
    """Can ``loop`` (a neighbour loop over its own set) use a half list?"""
    p, q = loop.neighbours_of, loop.var
    # try the contact parities: antisymmetric first (displacements), then symmetric
    choices = [{}] if not contact_names else [
        {c: s for c in contact_names} for s in (-1, 1)]
    last = "no consistent parity"
    for contacts in choices:
        a = _Analysis(p, q, dict(contacts))
        for _ in range(2):  # reassigned locals settle in two passes
            a.env.clear()
            a.acc.clear()
            a.contact_writes.clear()
            a.fail = ""
            a.stmts(loop.body)
        if a.fail:
            last = a.fail
            continue
        bad = [c for c, v in a.contact_writes if v is None or (v != 0 and v != contacts[c])]
        if bad:
            last = f"contact `{bad[0]}` has no consistent parity"
            continue
        clash = a.written_props & a.read_props
        if clash:
            return LoopSymmetry(False, f"`{sorted(clash)[0]}` is read and accumulated in the loop")
        return LoopSymmetry(True, "", dict(a.acc), dict(contacts))
    return LoopSymmetry(False, last)
