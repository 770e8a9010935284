"""The types of ppme values, as the ``types`` pass records them in ``node.ann["type"]``.

A value is a ``scalar`` (a float), an ``integer``, a ``boolean`` (only from comparisons and
``and``/``or``/``not``) or a ``vector`` with as many components as its domain has axes.
Names that are not values still get a type so that tools can show what they are: a loop
variable is a ``particle`` of one or more sets (``q`` in a neighbour loop ranges over every
set of the list), and a particle set, neighbour list, domain or function has a type of that
kind. Physical units are not part of the type: the ``units`` pass tracks them separately.

Types are small frozen values; compare them with ``==``. ``Type.dim`` is ``None`` for a
vector whose dimension the program does not fix (several domains of different dimension,
or none); such a vector agrees with a vector of any dimension.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import ir

SCALAR, VECTOR, INTEGER, BOOLEAN = ir.SCALAR, ir.VECTOR, ir.INTEGER, ir.BOOLEAN
PARTICLE = "particle"
SET = "set"
NLIST = "nlist"
DOMAIN = "domain"
FUNCTION = "function"

VALUE_KINDS = (SCALAR, VECTOR, INTEGER, BOOLEAN)
NUMERIC_KINDS = (SCALAR, INTEGER)  # real numbers; integers promote to scalars


@dataclass(frozen=True, slots=True)
class Type:
    """One type. ``dim`` only for vectors, ``sets`` only for particles, ``precision``
    (``single``/``double``) only where the program asks for one (``None``: the default)."""

    kind: str
    dim: int | None = None
    sets: tuple[str, ...] = ()
    precision: str | None = None

    # ---- predicates the checks read
    @property
    def is_value(self) -> bool:
        return self.kind in VALUE_KINDS

    @property
    def is_numeric(self) -> bool:
        """A real number: scalar or integer."""
        return self.kind in NUMERIC_KINDS

    @property
    def is_vector(self) -> bool:
        return self.kind == VECTOR

    @property
    def is_boolean(self) -> bool:
        return self.kind == BOOLEAN

    @property
    def is_particle(self) -> bool:
        return self.kind == PARTICLE

    def without_precision(self) -> "Type":
        return make(self.kind, self.dim, self.sets) if self.precision else self

    def __str__(self) -> str:
        if self.kind == VECTOR:
            return "vector" if self.dim is None else f"{self.dim}-component vector"
        if self.kind == PARTICLE:
            return f"particle of {', '.join(self.sets)}"
        if self.kind == SET:
            return "particle set"
        if self.kind == NLIST:
            return "neighbour list"
        return self.kind

    def describe(self) -> str:
        """With an article, for messages: 'a scalar', 'an integer'."""
        s = str(self)
        return ("an " if s[0] in "aeiou" else "a ") + s


SCALAR_T = Type(SCALAR)
INTEGER_T = Type(INTEGER)
BOOLEAN_T = Type(BOOLEAN)
SET_T = Type(SET)
NLIST_T = Type(NLIST)
DOMAIN_T = Type(DOMAIN)
FUNCTION_T = Type(FUNCTION)


# The shared value of each kind without dimension, sets or precision: what from_spec()
# gives for such a declaration, so that the passes can tell the usual plain scalar by
# identity (an equal Type made elsewhere is the same type, only not found as fast).
_PLAIN = {SCALAR: SCALAR_T, INTEGER: INTEGER_T, BOOLEAN: BOOLEAN_T}


def make(kind: str, dim: int | None = None, sets: tuple[str, ...] = (), precision: str | None = None) -> Type:
    """``Type(kind, dim, sets, precision)``: the shared one where there is one."""
    if dim is None and not sets and precision is None:
        t = _PLAIN.get(kind)
        if t is not None:
            return t
    return Type(kind, dim, sets, precision)


def vector(dim: int | None) -> Type:
    return Type(VECTOR, dim=dim)


def particle(sets) -> Type:
    return Type(PARTICLE, sets=tuple(sets))


def from_spec(spec: ir.TypeSpec | None, dim: int | None, default: Type | None = SCALAR_T):
    """The type a declaration states: ``vector [m/s]`` in a 3-D scene is a 3-vector.

    A typespec without a kind (``[1/s]``) states no kind: returns ``default`` (with the
    stated precision), so the caller can infer the kind from the value instead.
    """
    if spec is None or spec.kind is None:
        if default is None:
            return None
        prec = spec.precision if spec is not None else None
        return make(default.kind, default.dim, default.sets, prec)
    if spec.kind == VECTOR:
        return Type(VECTOR, dim=dim, precision=spec.precision)
    return make(spec.kind, precision=spec.precision)


def same_shape(a: Type, b: Type) -> bool:
    """Same kind, and for vectors the same dimension (unknown dimensions agree)."""
    if a.kind != b.kind:
        return False
    if a.kind == VECTOR:
        return a.dim is None or b.dim is None or a.dim == b.dim
    return True


def join_numeric(a: Type, b: Type) -> Type:
    """The type of ``a op b`` for two real numbers: integer only when both are."""
    return INTEGER_T if a.kind == INTEGER and b.kind == INTEGER else SCALAR_T


def join_dims(a: Type, b: Type) -> int | None:
    return a.dim if a.dim is not None else b.dim


def assignable(target: Type, value: Type, value_is_zero: bool = False) -> bool:
    """Whether a value of type ``value`` may be stored where ``target`` is declared.

    Integers widen to scalars (not the other way: that would truncate silently). The
    literal ``0`` may initialise or assign a vector: it means the zero vector.
    """
    if target.kind == VECTOR:
        if value_is_zero:
            return True
        return same_shape(target, value)
    if target.kind == SCALAR:
        return value.kind in NUMERIC_KINDS
    if target.kind == INTEGER:
        return value.kind == INTEGER
    if target.kind == BOOLEAN:
        return value.kind == BOOLEAN
    return False


def is_zero_literal(e: ir.Expr | None) -> bool:
    """``0``, ``0.0`` or ``0 [m/s]``: the one literal that also stands for a zero vector."""
    while isinstance(e, ir.Unary) and e.op in "+-":
        e = e.operand
    return isinstance(e, ir.Num) and e.value == 0
