"""The typed IR of a ppme program.

Every node is a dataclass. Two nodes compare equal when their content is equal: the source
span and the annotations the passes add (``ann``) take no part in the comparison, so
``parse(print(ir)) == ir`` holds although the printed text has other positions.

Passes never rebuild the tree; they record what they find in ``node.ann`` (for example
``ann["type"]``, ``ann["unit"]``, ``ann["symbol"]``) and in the pipeline context.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Iterator, Union


@dataclass(frozen=True, slots=True)
class Span:
    """A source range: 1-based lines and columns; the end column is exclusive."""

    line: int
    col: int
    end_line: int
    end_col: int

    def contains(self, line: int, col: int) -> bool:
        if (line, col) < (self.line, self.col):
            return False
        return (line, col) < (self.end_line, self.end_col) or (
            (line, col) == (self.end_line, self.end_col) and self.line == self.end_line == line
        )

    def cover(self, other: "Span") -> "Span":
        start = min((self.line, self.col), (other.line, other.col))
        end = max((self.end_line, self.end_col), (other.end_line, other.end_col))
        return Span(start[0], start[1], end[0], end[1])


NOSPAN = Span(0, 0, 0, 0)


class _SpanDraft:
    __slots__ = Span.__slots__


def new_span(line: int, col: int, end_line: int, end_col: int) -> Span:
    """``Span(line, col, end_line, end_col)`` for the hot paths (the parser makes a span per
    node, resolve one per local, call and p.U): the frozen dataclass's ``__init__`` sets
    each field through ``object.__setattr__`` and costs more than the rest of building a
    node. A plain slotted object of the same layout is filled and then becomes a Span
    (CPython allows the class change between identical slot layouts)."""
    sp = _SpanDraft()  # (a call of the class beats object.__new__(_SpanDraft): no attribute look-up)
    sp.line = line
    sp.col = col
    sp.end_line = end_line
    sp.end_col = end_col
    sp.__class__ = Span
    return sp

# the content fields of each node class, looked up once (passes walk the tree a lot)
_CHILD_FIELDS: dict[type, tuple[str, ...]] = {}


def _span() -> Span:
    return field(default=NOSPAN, compare=False, repr=False, kw_only=True)


def _ann() -> dict:
    return field(default_factory=dict, compare=False, repr=False, kw_only=True)


@dataclass(eq=True)
class Node:
    span: Span = _span()
    ann: dict = _ann()

    def children(self) -> Iterator["Node"]:
        """The direct child nodes, in source order."""
        return iter(self._child_list())

    def _child_list(self) -> list["Node"]:
        # a list built in one go: cheaper than a generator for walk(), which runs a lot
        names = _CHILD_FIELDS.get(type(self))
        if names is None:
            names = _CHILD_FIELDS[type(self)] = tuple(
                f.name for f in fields(self) if f.name not in ("span", "ann"))
        out = []
        for name in names:
            v = getattr(self, name)
            if isinstance(v, Node):
                out.append(v)
            elif isinstance(v, tuple):
                for x in v:
                    if isinstance(x, Node):
                        out.append(x)
                    elif isinstance(x, tuple):
                        out.extend(y for y in x if isinstance(y, Node))
        return out

    def walk(self) -> Iterator["Node"]:
        """Pre-order traversal without recursion (programs may nest deeply)."""
        stack = [self]
        pop, extend = stack.pop, stack.extend
        while stack:
            n = pop()
            yield n
            kids = n._child_list()
            if kids:
                kids.reverse()
                extend(kids)


# The dataclass leaves the span's default (NOSPAN) on the class as a class attribute; the
# generated __init__ keeps its own copy of the default. A plain (non-descriptor) class
# attribute of the same name keeps CPython 3.11 from specialising ``node.span`` reads as
# instance-attribute loads (~3x slower), and every pass reads spans, so it is removed.
del Node.span


# --------------------------------------------------------------------------- units


@dataclass(eq=True)
class Unit(Node):
    """A unit as written: a product of named units with rational exponents.

    ``[kg m^2/s^2]`` is ``(("kg", 1), ("m", 2), ("s", -2))``; ``[1]`` is ``()``. Terms are
    kept in the order written and are not merged, so the printer reproduces the IR exactly.
    ``scale`` is a leading number (``[1e-3 m]``), 1 when absent.
    """

    terms: tuple[tuple[str, Fraction], ...] = ()
    scale: float = 1.0


# --------------------------------------------------------------------------- types


SCALAR, VECTOR, INTEGER, BOOLEAN = "scalar", "vector", "integer", "boolean"
KINDS = (SCALAR, VECTOR, INTEGER)


@dataclass(eq=True)
class TypeSpec(Node):
    """``scalar single [m/s]``: any part may be absent (``None``)."""

    kind: str | None = None  # scalar | vector | integer
    precision: str | None = None  # single | double
    unit: Unit | None = None


# --------------------------------------------------------------------------- expressions


@dataclass(eq=True)
class Expr(Node):
    pass


@dataclass(eq=True)
class Num(Expr):
    """A number literal, optionally with a unit: ``2.5``, ``0.5 [m]``, ``3``.

    ``value`` is never negative: ``-1`` is ``Unary("-", Num(1))``.
    """

    value: float | int = 0
    unit: Unit | None = None


@dataclass(eq=True)
class Name(Expr):
    id: str = ""


@dataclass(eq=True)
class Attr(Expr):
    """``p.U`` (a property of particle p), ``v.x`` (a component), ``p.pos``."""

    value: Expr = None  # type: ignore[assignment]
    attr: str = ""


@dataclass(eq=True)
class Unary(Expr):
    op: str = "-"  # "-" | "+" | "not"
    operand: Expr = None  # type: ignore[assignment]


ARITH_OPS = ("+", "-", "*", "/", "^")
COMPARE_OPS = ("<", "<=", ">", ">=", "==", "!=")
BOOL_OPS = ("and", "or")
VECTOR_OPS = ("·", "×")  # infix dot and cross; ASCII spelling dot(a, b), cross(a, b)


@dataclass(eq=True)
class BinOp(Expr):
    """Binary operation; ``op`` in ARITH_OPS, COMPARE_OPS, BOOL_OPS or ``·``/``×``.

    Juxtaposition (``rate U V²``) is ``*``; ``V²`` is ``V ^ 2``.
    """

    op: str = "+"
    left: Expr = None  # type: ignore[assignment]
    right: Expr = None  # type: ignore[assignment]


@dataclass(eq=True)
class Call(Expr):
    """A function call: builtins (sqrt, exp, norm, vec, random, ...) and extern functions."""

    func: str = ""
    args: tuple[Expr, ...] = ()


@dataclass(eq=True)
class Diff(Expr):
    """A differential operator applied to a field.

    ``op``: ``lap`` (∇²), ``grad`` (∇), ``div`` (∇·), ``partial`` (∂/∂x, with ``axis``).
    The operand is a property: ``Name("U")`` inside an integrator block, ``Attr(p, "U")``
    inside a ``foreach p`` loop.
    """

    op: str = "lap"
    operand: Expr = None  # type: ignore[assignment]
    axis: str | None = None  # x | y | z for partial


@dataclass(eq=True)
class Reduction(Expr):
    """``sum(expr for p in set)``; ``op`` in sum, mean, min, max, count."""

    op: str = "sum"
    expr: Expr | None = None  # None only for count
    var: str = ""
    set: str = ""


@dataclass(eq=True)
class IfExp(Expr):
    """``a if cond else b`` (regimes from the accuracy rewriter)."""

    cond: Expr = None  # type: ignore[assignment]
    then: Expr = None  # type: ignore[assignment]
    orelse: Expr = None  # type: ignore[assignment]


# --------------------------------------------------------------------------- statements


@dataclass(eq=True)
class Stmt(Node):
    pass


@dataclass(eq=True)
class Let(Stmt):
    """``let name (: type)? = value``: a new local, visible to the end of its block."""

    name: str = ""
    type: TypeSpec | None = None
    value: Expr = None  # type: ignore[assignment]


@dataclass(eq=True)
class Assign(Stmt):
    """``target op value``; ``op`` in ``=``, ``+=``, ``-=``, ``*=``, ``/=``.

    ``target`` is a ``Name`` (a local) or an ``Attr`` (``p.F``), or a Name that is a
    contact variable inside a neighbour loop.
    """

    target: Expr = None  # type: ignore[assignment]
    op: str = "="
    value: Expr = None  # type: ignore[assignment]


@dataclass(eq=True)
class If(Stmt):
    """``if cond: body (elif ...)* (else: orelse)?``; elif is an If inside orelse."""

    cond: Expr = None  # type: ignore[assignment]
    body: tuple[Stmt, ...] = ()
    orelse: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Foreach(Stmt):
    """``foreach p in grains:`` (``set`` given) or ``foreach q in neighbours(p)`` /
    ``neighbours(p, nb)`` (``neighbours_of`` given, ``nlist`` optional)."""

    var: str = ""
    set: str | None = None
    neighbours_of: str | None = None
    nlist: str | None = None
    body: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Equation(Stmt):
    """``∂U/∂t = rhs`` (ASCII ``d(U)/dt = rhs``) inside an integrator block."""

    target: str = ""
    rhs: Expr = None  # type: ignore[assignment]


INTEGRATORS = ("euler", "rk4", "leapfrog", "verlet")


@dataclass(eq=True)
class Integrate(Stmt):
    """``rk4 c:`` block: statements run at every stage, then the equations advance ``set``.

    euler and rk4 evaluate every right side at the stage's state; leapfrog applies the
    equations in the order written, each seeing the values already updated (kick, then
    drift); verlet is velocity Verlet over a ``∂x/∂t = v`` and ``∂v/∂t = a`` pair.
    """

    method: str = "euler"
    set: str = ""
    body: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Every(Stmt):
    """``every 100 steps:`` block."""

    interval: Expr = None  # type: ignore[assignment]
    body: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Print(Stmt):
    """``print grains (v, ω) to "avalanche"``: a VTK frame of the listed properties."""

    set: str = ""
    props: tuple[str, ...] = ()
    to: str = ""


@dataclass(eq=True)
class Column(Node):
    name: str = ""
    value: Expr = None  # type: ignore[assignment]


@dataclass(eq=True)
class Output(Stmt):
    """``output "observables":`` block of ``name = expr`` columns: one CSV row per call."""

    to: str = ""
    columns: tuple[Column, ...] = ()


# --------------------------------------------------------------------------- declarations


@dataclass(eq=True)
class Decl(Node):
    pass


@dataclass(eq=True)
class ModuleDecl(Decl):
    name: str = ""
    doc: str | None = None


@dataclass(eq=True)
class UnitDef(Decl):
    """``unit lj_sigma = 3.4e-10 [m]``: a user unit (handed to pint as a definition)."""

    name: str = ""
    value: Num = None  # type: ignore[assignment]


@dataclass(eq=True)
class Param(Decl):
    """``param kn: [N/m] = 7.849 "normal elastic constant"``."""

    name: str = ""
    type: TypeSpec | None = None
    value: Expr | None = None
    doc: str | None = None


BOUNDARIES = ("periodic", "wall", "open")
AXES = ("x", "y", "z")


@dataclass(eq=True)
class Interval(Node):
    lo: Expr = None  # type: ignore[assignment]
    hi: Expr = None  # type: ignore[assignment]


@dataclass(eq=True)
class Domain(Decl):
    """``domain box = [0, 8.4] x [0, 3.0] x [0, 3.18] [m]`` with boundaries.

    ``boundaries`` has one entry per axis (``None`` where the program says nothing, which
    means ``open``). A single trailing boundary applies to every axis; the block form
    names each axis.
    """

    name: str = ""
    axes: tuple[Interval, ...] = ()
    unit: Unit | None = None
    boundaries: tuple[str | None, ...] = ()


LAYOUTS = ("grid", "lattice", "box")
LATTICES = ("sc", "bcc", "fcc")


@dataclass(eq=True)
class Region(Node):
    axes: tuple[Interval, ...] = ()
    unit: Unit | None = None


@dataclass(eq=True)
class Layout(Node):
    """Where a set's particles start.

    ``grid(256, 256)``: cell-centred points filling the domain; ``lattice(fcc, a)``: a
    lattice of constant ``a`` filling the domain; ``box([..] x [..], spacing)``: a simple
    cubic arrangement of the given spacing inside a region.
    """

    kind: str = "grid"
    args: tuple[Expr, ...] = ()
    lattice: str | None = None  # for lattice
    region: Region | None = None  # for box


@dataclass(eq=True)
class Property(Node):
    """``v: vector [m/s] = 0 "velocity"`` inside a particle set."""

    name: str = ""
    type: TypeSpec = None  # type: ignore[assignment]
    init: Expr | None = None
    doc: str | None = None


@dataclass(eq=True)
class ParticleSet(Decl):
    name: str = ""
    layouts: tuple[Layout, ...] = ()
    domain: str = ""
    immobile: bool = False
    props: tuple[Property, ...] = ()
    doc: str | None = None


@dataclass(eq=True)
class Neighbours(Decl):
    """``neighbours nb of grains, walls cutoff 2 R skin 0.4 R``: a Verlet list of the
    particles within ``cutoff`` (kept with ``skin``) of each particle of the first set."""

    name: str = ""
    sets: tuple[str, ...] = ()
    cutoff: Expr = None  # type: ignore[assignment]
    skin: Expr | None = None


@dataclass(eq=True)
class Contact(Decl):
    """``contact ut: vector [m] = 0 on nb``: state of each touching pair of ``nlist``:
    set to ``init`` when a pair comes within the cut-off, dropped when it leaves."""

    name: str = ""
    type: TypeSpec = None  # type: ignore[assignment]
    init: Expr | None = None
    nlist: str = ""
    doc: str | None = None


@dataclass(eq=True)
class ExternParam(Node):
    name: str = ""
    type: TypeSpec = None  # type: ignore[assignment]


@dataclass(eq=True)
class Extern(Decl):
    """``extern drag(v: vector [m/s]) -> vector [N] from "mylib.forces"``.

    The linter checks the declaration and its calls; it never imports the module.
    """

    name: str = ""
    params: tuple[ExternParam, ...] = ()
    result: TypeSpec = None  # type: ignore[assignment]
    module: str = ""


@dataclass(eq=True)
class Init(Decl):
    body: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Timeloop(Decl):
    """``timeloop step dt for 5000:`` or ``timeloop step dt until 10 [s]:``."""

    dt: Expr = None  # type: ignore[assignment]
    steps: Expr | None = None
    until: Expr | None = None
    body: tuple[Stmt, ...] = ()


@dataclass(eq=True)
class Program(Node):
    decls: tuple[Decl, ...] = ()

    def of(self, kind: type) -> list:
        return [d for d in self.decls if isinstance(d, kind)]

    @property
    def module(self) -> ModuleDecl | None:
        m = self.of(ModuleDecl)
        return m[0] if m else None


AnyNode = Union[Expr, Stmt, Decl, Program]

# The direct sub-expressions of each expression class, for passes that walk expressions
# many times (a plain tuple per node is cheaper than the generic ``children()``).
EXPR_CHILDREN = {
    Num: lambda n: (),
    Name: lambda n: (),
    Attr: lambda n: (n.value,),
    Unary: lambda n: (n.operand,),
    BinOp: lambda n: (n.left, n.right),
    Call: lambda n: n.args,
    Diff: lambda n: (n.operand,),
    Reduction: lambda n: (n.expr,) if n.expr is not None else (),
    IfExp: lambda n: (n.cond, n.then, n.orelse),
}


def expr_children(n: Node) -> tuple:
    """The sub-expressions of an expression node, in source order."""
    f = EXPR_CHILDREN.get(type(n))
    if f is not None:
        return f(n)
    return tuple(c for c in n.children() if isinstance(c, Expr))


def node_at(root: Node, line: int, col: int) -> list[Node]:
    """The chain of nodes whose span holds (line, col), outermost first."""
    chain: list[Node] = []
    node = root
    while True:
        chain.append(node)
        nxt = None
        for c in node.children():
            if c.span is not NOSPAN and c.span.line and c.span.contains(line, col):
                nxt = c
                break
        if nxt is None:
            return chain
        node = nxt
