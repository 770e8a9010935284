"""Physical dimensions: exponent vectors over the SI base dimensions, plus an SI scale.

A ``Dim`` is the product ``scale · m^a kg^b s^c A^d K^e mol^f cd^g`` with Fraction exponents
(so ``sqrt`` halves them exactly). The units pass works on these vectors only; pint is used
just to turn unit *names* into them (``ppme_analysis.unitdb``).

Dims are interned: ``Dim(...)`` with the same exponents and scale returns the same object,
and products, quotients and powers are memoised. A program uses a handful of distinct
dimensions, so the inference over a 10,000-line file costs dictionary look-ups, not
Fraction arithmetic.

``str(Dim)`` prints in the unit syntax of the language, ASCII exponents, base units in the
order kg m s A K mol cd: ``[m/s^2]``, ``[kg m^2/s^2]``, ``[kg/(m s^2)]``, ``[m^(1/2)]``,
``[1]``; a scale other than 1 leads: ``[0.001 m]``. The printed text parses back as a unit.
"""

from __future__ import annotations

import math
from fractions import Fraction

# Base units in pint's names of their dimensions; the order of the exponent vector.
BASE_UNITS = ("m", "kg", "s", "A", "K", "mol", "cd")
PINT_DIMENSIONS = (
    "[length]",
    "[mass]",
    "[time]",
    "[current]",
    "[temperature]",
    "[substance]",
    "[luminosity]",
)
_PRINT_ORDER = (1, 0, 2, 3, 4, 5, 6)  # kg m s A K mol cd, the usual way of writing [kg m^2/s^2]
_N = len(BASE_UNITS)
_ZERO = Fraction(0)


def _frac(x) -> Fraction:
    if isinstance(x, Fraction):
        return x
    if isinstance(x, float):
        # pint reports exponents as floats (0.5, 1.0); they are small rationals
        return Fraction(x).limit_denominator(1000)
    return Fraction(x)


class Dim:
    """An interned dimension with an SI scale factor (1 for every dimension of an expression)."""

    # _mul/_div: this Dim's memo of products and quotients, keyed by the other Dim (no
    # key tuple to build on each of the inference's many products); _pow: of its integer
    # powers, keyed by the int. The units pass reads them directly in its hot loop
    # (``d._mul.get(other)``, falling back to the operator when absent): a dict look-up
    # costs less than the operator's call of a Python-level method.
    __slots__ = ("exps", "scale", "_mul", "_div", "_pow", "__weakref__")
    _interned: dict = {}

    exps: tuple[Fraction, ...]
    scale: float

    def __new__(cls, exps=(), scale: float = 1.0):
        if isinstance(exps, dict):
            exps = tuple(_frac(exps.get(u, 0)) for u in BASE_UNITS)
        else:
            exps = tuple(_frac(e) for e in exps)
            if len(exps) < _N:
                exps = exps + (_ZERO,) * (_N - len(exps))
            elif len(exps) > _N:
                raise ValueError(f"a dimension has {_N} exponents, got {len(exps)}")
        scale = float(scale)
        key = (exps, scale)
        d = cls._interned.get(key)
        if d is None:
            d = object.__new__(cls)
            object.__setattr__(d, "exps", exps)
            object.__setattr__(d, "scale", scale)
            object.__setattr__(d, "_mul", {})
            object.__setattr__(d, "_div", {})
            object.__setattr__(d, "_pow", {})
            cls._interned[key] = d
        return d

    def __setattr__(self, name, value):
        raise AttributeError("Dim is immutable")

    def __reduce__(self):
        return (Dim, (self.exps, self.scale))

    # Equality is identity: every Dim is interned, so two Dims with the same exponents and
    # scale are one object (also after pickling, through __reduce__). The default
    # identity hash and __eq__ run in C, which matters: dims are dictionary keys of the
    # memo tables on every product the inference forms.

    def __iter__(self):
        return iter(self.exps)

    # ------------------------------------------------------------------ queries

    @property
    def base(self) -> "Dim":
        """The same dimension with scale 1 (the SI unit)."""
        return self if self.scale == 1.0 else Dim(self.exps)

    @property
    def dimensionless(self) -> bool:
        return not any(self.exps)

    def same_dimension(self, other: "Dim") -> bool:
        return self.exps == other.exps

    def exponent(self, base_unit: str) -> Fraction:
        return self.exps[BASE_UNITS.index(base_unit)]

    def as_dict(self) -> dict[str, Fraction]:
        return {u: e for u, e in zip(BASE_UNITS, self.exps) if e}

    # ------------------------------------------------------------------ arithmetic (memoised)

    def __mul__(self, other: "Dim") -> "Dim":
        r = self._mul.get(other)
        if r is None:
            r = Dim(tuple(a + b for a, b in zip(self.exps, other.exps)), self.scale * other.scale)
            self._mul[other] = r
        return r

    def __truediv__(self, other: "Dim") -> "Dim":
        r = self._div.get(other)
        if r is None:
            r = Dim(tuple(a - b for a, b in zip(self.exps, other.exps)), self.scale / other.scale)
            self._div[other] = r
        return r

    def __pow__(self, n) -> "Dim":
        # an int n: this Dim's own memo; a Fraction's own hash is Python code, so it is
        # keyed by its numerator and denominator (the result is the same interned Dim
        # either way)
        if n.__class__ is int:
            r = self._pow.get(n)
            if r is None:
                f = _frac(n)
                r = self._pow[n] = Dim(tuple(a * f for a in self.exps), _scale_pow(self.scale, f))
            return r
        key = (self, n) if n.__class__ is not Fraction else (self, n.numerator, n.denominator)
        r = _POW.get(key)
        if r is None:
            f = _frac(n)
            r = Dim(tuple(a * f for a in self.exps), _scale_pow(self.scale, f))
            _POW[key] = r
        return r

    def root(self, k: int) -> "Dim":
        """``self ** Fraction(1, k)`` (sqrt, cbrt), memoised by the int k: a Fraction
        exponent costs two Python-level property reads per power to make its key."""
        key = (self, k)
        r = _ROOT.get(key)
        if r is None:
            r = _ROOT[key] = self ** Fraction(1, k)
        return r

    def inverse(self) -> "Dim":
        return DIMENSIONLESS / self

    def with_scale(self, scale: float) -> "Dim":
        return Dim(self.exps, scale)

    # ------------------------------------------------------------------ printing

    def __str__(self) -> str:
        s = _STR.get(self)
        if s is None:
            s = "[" + self.unit_text() + "]"
            _STR[self] = s
        return s

    def __repr__(self) -> str:
        return f"Dim({str(self)})"

    def unit_text(self) -> str:
        """The text between the brackets: ``m/s^2``, ``kg/(m s^2)``, ``1``."""
        num, den = [], []
        for i in _PRINT_ORDER:
            e = self.exps[i]
            if e > 0:
                num.append(_power(BASE_UNITS[i], e))
            elif e < 0:
                den.append(_power(BASE_UNITS[i], -e))
        scale = "" if self.scale == 1.0 else _number(self.scale)
        head = " ".join(([scale] if scale else []) + num)
        if not head:
            head = "1"
        if not den:
            return head
        tail = den[0] if len(den) == 1 else "(" + " ".join(den) + ")"
        return f"{head}/{tail}"


def _scale_pow(scale: float, n: Fraction) -> float:
    if scale == 1.0:
        return 1.0
    try:
        return float(scale ** float(n))
    except (OverflowError, ValueError, ZeroDivisionError):
        return math.nan


def _power(name: str, e: Fraction) -> str:
    if e == 1:
        return name
    if e.denominator == 1:
        return f"{name}^{e.numerator}"
    return f"{name}^({e.numerator}/{e.denominator})"


def _number(x: float) -> str:
    r = repr(x)
    if r.endswith(".0"):
        r = r[:-2]
    return r


_POW: dict = {}
_ROOT: dict = {}
_STR: dict = {}

DIMENSIONLESS = Dim()
LENGTH = Dim({"m": 1})
MASS = Dim({"kg": 1})
TIME = Dim({"s": 1})
CURRENT = Dim({"A": 1})
TEMPERATURE = Dim({"K": 1})
SUBSTANCE = Dim({"mol": 1})
LUMINOSITY = Dim({"cd": 1})


def from_pint_dimensionality(dimensionality: dict, scale: float = 1.0) -> Dim | None:
    """A Dim from pint's ``{'[length]': 1, '[time]': -2.0}``; None when it names a dimension
    outside the seven SI ones (pint also knows e.g. currency)."""
    exps = [_ZERO] * _N
    for name, e in dict(dimensionality).items():
        try:
            i = PINT_DIMENSIONS.index(name)
        except ValueError:
            return None
        exps[i] = _frac(e)
    return Dim(tuple(exps), scale)


def to_json(d: Dim) -> list:
    """``[scale, ["1", "-1/2", ...]]``: exact exponents as strings."""
    return [d.scale, [str(e) for e in d.exps]]


def from_json(data) -> Dim:
    scale, exps = data
    return Dim(tuple(Fraction(e) for e in exps), float(scale))
