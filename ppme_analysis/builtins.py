"""The builtin functions and names of the ppme language.

One ``Builtin`` record per name: how many arguments it takes, what kind each argument must
be, what it returns, and where it may be used. ``resolve`` uses the table to tell a call of
a builtin from an undefined name, ``types`` to check arguments and compute result types.
Other passes extend a record instead of keeping a table of their own: the units pass sets
``BUILTINS[name].units`` (the dimension rule of that function); anything else goes into
``record.extra``. Names the program declares shadow builtins.

Argument kinds:
  ``real``    a scalar or an integer
  ``vector``  a vector of the scene's dimension
  ``set``     the name of a particle set (``removed(grains)``)

Result kinds:
  ``scalar``, ``integer``, ``vector``
  ``same``     the type of the arguments: integer if every argument is, else scalar
               (``abs``, ``min``, ``max``)
  ``vec``      a vector with one component per argument
  ``cross``    a vector in 3-D; in 2-D the cross product is the scalar z-component
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from . import types as T

FUNCTION, NAME = "function", "name"
REAL, VECTOR, SET = "real", "vector", "set"


@dataclass
class Builtin:
    name: str
    kind: str  # FUNCTION or NAME
    args: tuple[str, ...] = ()  # the kind of each argument (the last repeats when variadic)
    min_args: int = 0
    max_args: int | None = 0  # None: any number (min, max)
    result: str = "scalar"
    init_only: bool = False  # random(), gauss(): only where a scene is set up
    doc: str = ""
    units: Any = None  # the units pass's rule for this builtin (it owns the format)
    extra: dict = field(default_factory=dict)  # room for other passes (cost, accuracy, ...)

    def arg_kind(self, i: int) -> str:
        if not self.args:
            return REAL
        return self.args[i] if i < len(self.args) else self.args[-1]

    def accepts(self, n: int) -> bool:
        return n >= self.min_args and (self.max_args is None or n <= self.max_args)

    def arity_text(self) -> str:
        if self.max_args is None:
            return f"at least {self.min_args} argument{'s' * (self.min_args != 1)}"
        if self.min_args == self.max_args:
            n = self.min_args
            return f"{n} argument{'s' * (n != 1)}"
        return f"{self.min_args} to {self.max_args} arguments"

    def result_type(self, arg_types: list[T.Type], dim: int | None) -> T.Type:
        r = self.result
        if r == "scalar":
            return T.SCALAR_T
        if r == "integer":
            return T.INTEGER_T
        if r == "vector":
            vec_dims = [a.dim for a in arg_types if a.is_vector and a.dim is not None]
            return T.vector(vec_dims[0] if vec_dims else dim)
        if r == "same":
            return T.INTEGER_T if arg_types and all(a.kind == T.INTEGER for a in arg_types) else T.SCALAR_T
        if r == "vec":
            return T.vector(len(arg_types))
        if r == "cross":
            d = next((a.dim for a in arg_types if a.dim is not None), dim)
            return T.SCALAR_T if d == 2 else T.vector(d)
        raise ValueError(f"unknown result kind {r!r} of builtin {self.name}")


def _fn(name, n, result="scalar", args=(REAL,), doc="", max_args=-1, **kw) -> Builtin:
    return Builtin(
        name, FUNCTION, tuple(args), n, n if max_args == -1 else max_args, result, doc=doc, **kw
    )


_TABLE = [
    # scalar math (math module semantics; numba compiles each to one call)
    _fn("sqrt", 1, doc="square root"),
    _fn("cbrt", 1, doc="cube root"),
    _fn("exp", 1, doc="e to the power x"),
    _fn("expm1", 1, doc="exp(x) - 1, accurate for small x"),
    _fn("log", 1, doc="natural logarithm"),
    _fn("log1p", 1, doc="log(1 + x), accurate for small x"),
    _fn("log2", 1, doc="base-2 logarithm"),
    _fn("log10", 1, doc="base-10 logarithm"),
    _fn("pow", 2, doc="x to the power y"),
    _fn("hypot", 2, doc="sqrt(x² + y²) without overflow"),
    _fn("fma", 3, doc="x·y + z with one rounding"),
    _fn("sin", 1, doc="sine (radians)"),
    _fn("cos", 1, doc="cosine (radians)"),
    _fn("tan", 1, doc="tangent (radians)"),
    _fn("asin", 1, doc="arc sine"),
    _fn("acos", 1, doc="arc cosine"),
    _fn("atan", 1, doc="arc tangent"),
    _fn("atan2", 2, doc="angle of the point (x, y): atan2(y, x)"),
    _fn("sinh", 1, doc="hyperbolic sine"),
    _fn("cosh", 1, doc="hyperbolic cosine"),
    _fn("tanh", 1, doc="hyperbolic tangent"),
    _fn("abs", 1, result="same", doc="absolute value (integer for an integer)"),
    _fn("fabs", 1, doc="absolute value as a scalar"),
    _fn("min", 2, result="same", max_args=None, doc="smallest argument"),
    _fn("max", 2, result="same", max_args=None, doc="largest argument"),
    _fn("floor", 1, result="integer", doc="largest integer ≤ x"),
    _fn("ceil", 1, result="integer", doc="smallest integer ≥ x"),
    # vectors
    _fn("vec", 2, result="vec", max_args=3, doc="the vector of the given components (one per axis)"),
    _fn("dot", 2, args=(VECTOR, VECTOR), doc="dot product (also written a · b)"),
    _fn("cross", 2, result="cross", args=(VECTOR, VECTOR), doc="cross product (also a × b)"),
    _fn("norm", 1, args=(VECTOR,), doc="Euclidean length of a vector"),
    _fn("normalize", 1, result="vector", args=(VECTOR,), doc="the unit vector along v"),
    # randomness: only while the scene is set up, so runs stay reproducible step by step
    _fn("random", 0, init_only=True, doc="uniform random number in [0, 1)"),
    _fn("gauss", 0, init_only=True, doc="standard normal random number"),
    # the scene
    _fn("removed", 1, result="integer", args=(SET,), doc="particles of a set removed at open boundaries"),
    # names
    Builtin("time", NAME, result="scalar", doc="the current simulated time"),
    Builtin("step", NAME, result="integer", doc="the current step number"),
    Builtin("pi", NAME, result="scalar", doc="π"),
]

BUILTINS: dict[str, Builtin] = {b.name: b for b in _TABLE}

# Properties every particle set has without declaring them.
BUILTIN_PROPERTIES = {
    "pos": "position of the particle (a vector of the domain's unit)",
    "id": "identity of the particle (an integer that survives reordering)",
}
READ_ONLY_PROPERTIES = ("id",)


def functions() -> list[str]:
    return [n for n, b in BUILTINS.items() if b.kind == FUNCTION]


def names() -> list[str]:
    return [n for n, b in BUILTINS.items() if b.kind == NAME]


def name_type(b: Builtin) -> T.Type:
    """The value type of a builtin name (``time``, ``step``, ``pi``)."""
    return b.result_type([], None)
