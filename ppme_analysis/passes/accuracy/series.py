"""Taylor and asymptotic series of sub-expressions (sympy), and the exact rational normal
forms used by the simplifier. sympy is imported inside functions: it is slow to load
and the lint pipeline must stay fast when there is nothing to rewrite."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from fractions import Fraction

from .expr import free_vars, size

_SYM_FUNCS = None


class Timeout(Exception):
    pass


@contextmanager
def time_limit(seconds: float):
    """Abort slow sympy calls (series of nested transcendental functions can take
    minutes); only in the main thread, where signals are delivered."""
    if threading.current_thread() is not threading.main_thread() or seconds <= 0:
        yield
        return

    def handler(signum, frame):
        # Raise only inside the guarded computation (sympy or ppme code). A signal that
        # lands in foreign code, e.g. a garbage-collector callback of a test library,
        # would turn into an "unraisable" exception and be lost: try again in 1 ms.
        mod = (frame.f_globals.get("__name__", "") if frame is not None else "") or ""
        if mod.startswith(("sympy", "ppme_analysis", "mpmath")):
            raise Timeout()
        signal.setitimer(signal.ITIMER_REAL, 0.001)

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _funcs():
    global _SYM_FUNCS
    if _SYM_FUNCS is None:
        import sympy as sp

        _SYM_FUNCS = {
            # principal cube root: right for the positive arguments series are taken at
            "sqrt": sp.sqrt, "cbrt": sp.cbrt,
            "exp": sp.exp, "expm1": lambda a: sp.exp(a) - 1, "log": sp.log,
            "log1p": lambda a: sp.log(1 + a), "log2": lambda a: sp.log(a, 2),
            "log10": lambda a: sp.log(a, 10), "exp2": lambda a: 2 ** a, "sin": sp.sin,
            "cos": sp.cos, "tan": sp.tan, "asin": sp.asin, "acos": sp.acos, "atan": sp.atan,
            "atan2": sp.atan2, "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
            "asinh": sp.asinh, "acosh": sp.acosh, "atanh": sp.atanh, "fabs": sp.Abs,
            "hypot": lambda a, b: sp.sqrt(a * a + b * b), "fma": lambda a, b, c: a * b + c,
            "pow": lambda a, b: a ** b, "fmin": sp.Min, "fmax": sp.Max,
        }
    return _SYM_FUNCS


def to_sympy(e, symbols: dict | None = None, opaque: dict | None = None):
    """The sympy expression of ``e``. With ``opaque`` (a dict), every sub-term that is not
    a rational operation becomes a fresh symbol (recorded in ``opaque``: symbol -> term),
    so ``cancel`` sees a rational function of symbols."""
    import sympy as sp

    symbols = {} if symbols is None else symbols
    op = e[0]
    if op == "num":
        return sp.Rational(e[1].numerator, e[1].denominator)
    if op == "var":
        if e[1] not in symbols:
            symbols[e[1]] = sp.Symbol(e[1], real=True)
        return symbols[e[1]]
    if op == "const":
        return sp.pi if e[1] == "PI" else sp.E
    rational = op in ("+", "-", "*", "/", "neg") or (
        op == "pow" and e[2][0] == "num" and e[2][1].denominator == 1)
    if opaque is not None and not rational:
        for s, t in opaque.items():
            if t == e:
                return s
        s = sp.Symbol(f"_op{len(opaque)}", real=True)
        opaque[s] = e
        return s
    args = [to_sympy(a, symbols, opaque) for a in e[1:]]
    if op == "+":
        return args[0] + args[1]
    if op == "-":
        return args[0] - args[1]
    if op == "*":
        return args[0] * args[1]
    if op == "/":
        return args[0] / args[1]
    if op == "neg":
        return -args[0]
    if op in ("if", "<", "<=", ">", ">=", "==", "!=", "and", "or", "not", "copysign"):
        raise ValueError(f"no sympy form for {op}")
    return _funcs()[op](*args)


def from_sympy(s, opaque: dict | None = None):
    """Our tree of a sympy expression (negative powers become divisions)."""
    import sympy as sp

    opaque = opaque or {}
    if s in opaque:
        return opaque[s]
    if s.is_Rational:
        return ("num", Fraction(int(s.p), int(s.q)))
    if s.is_Float:
        return ("num", Fraction(repr(float(s))))
    if s is sp.pi:
        return ("const", "PI")
    if s is sp.E:
        return ("const", "E")
    if s.is_Symbol:
        return ("var", s.name)
    if s.is_Add:
        terms = sorted(s.args, key=lambda t: sp.default_sort_key(t))
        out = from_sympy(terms[0], opaque)
        for t in terms[1:]:
            c, rest = t.as_coeff_Mul()
            if c < 0:
                out = ("-", out, from_sympy(-t, opaque))
            else:
                out = ("+", out, from_sympy(t, opaque))
        return out
    if s.is_Mul:
        c, rest = s.as_coeff_Mul()
        if c < 0:
            return ("neg", from_sympy(-s, opaque))
        num_f, den_f = [], []
        for f in sp.Mul.make_args(s):
            b, ex = f.as_base_exp()
            if ex.is_Rational and ex < 0:
                den_f.append(b ** (-ex))
            else:
                num_f.append(f)
        top = _product([from_sympy(f, opaque) for f in num_f]) if num_f else ("num", Fraction(1))
        if not den_f:
            return top
        return ("/", top, _product([from_sympy(f, opaque) for f in den_f]))
    if s.is_Pow:
        b, ex = s.args
        if ex == sp.Rational(1, 2):
            return ("sqrt", from_sympy(b, opaque))
        if ex == sp.Rational(1, 3):
            return ("cbrt", from_sympy(b, opaque))
        if ex.is_Rational and ex < 0:
            return ("/", ("num", Fraction(1)), from_sympy(b ** (-ex), opaque))
        if b is sp.E:
            return ("exp", from_sympy(ex, opaque))
        if ex == 2:
            x = from_sympy(b, opaque)
            return ("*", x, x)
        return ("pow", from_sympy(b, opaque), from_sympy(ex, opaque))
    name = {sp.exp: "exp", sp.log: "log", sp.sin: "sin", sp.cos: "cos", sp.tan: "tan",
            sp.asin: "asin", sp.acos: "acos", sp.atan: "atan", sp.sinh: "sinh",
            sp.cosh: "cosh", sp.tanh: "tanh", sp.Abs: "fabs", sp.asinh: "asinh",
            sp.acosh: "acosh", sp.atanh: "atanh", sp.atan2: "atan2"}.get(s.func)
    if name is None:
        raise ValueError(f"cannot convert {s.func}")
    if name == "log" and len(s.args) == 2:
        return ("/", ("log", from_sympy(s.args[0], opaque)), ("log", from_sympy(s.args[1], opaque)))
    return (name,) + tuple(from_sympy(a, opaque) for a in s.args)


def _product(fs):
    out = fs[0]
    for f in fs[1:]:
        out = ("*", out, f)
    return out


def rational_forms(e, seconds: float = 0.5) -> list:
    """``e`` with its rational skeleton put over one denominator and cancelled, in the
    expanded (``cancel``) and the factored (``factor``) spelling; opaque sub-terms are kept
    as they are."""
    import sympy as sp

    opaque: dict = {}
    out = []
    try:
        with time_limit(seconds):
            s = to_sympy(e, {}, opaque)
            c = sp.cancel(sp.together(s))
            forms = [c, sp.factor(c), sp.expand(c)]
            n, d = sp.fraction(c)
            forms.append(sp.horner(n) / sp.horner(d) if n.is_polynomial() and d.is_polynomial() else c)
            for f in forms:
                try:
                    t = from_sympy(f, opaque)
                except ValueError:
                    continue
                if t not in out and t != e and size(t) <= 3 * size(e) + 10:
                    out.append(t)
    except Exception:  # a time-out, or one of sympy's many internal errors: no form
        pass
    return out


def series_forms(e, var: str, where: str, terms=(1, 2, 3, 5), seconds: float = 1.0) -> list:
    """Truncated series of ``e`` in ``var`` around 0 (``where="0"``), +inf or -inf, with
    the given numbers of terms; other variables stay symbolic. Polynomials come back in
    Horner form."""
    import sympy as sp

    if var not in free_vars(e):
        return []
    out = []
    try:
        with time_limit(seconds):
            syms: dict = {}
            s = to_sympy(e, syms)
            x = syms[var]
            t = sp.Symbol("_t", positive=True)
            if where == "0":
                target, back = s, None
            elif where == "inf":
                target, back = s.subs(x, 1 / t), 1 / x
            else:
                target, back = s.subs(x, -1 / t), -1 / x
            z = x if where == "0" else t
            sums = []
            try:
                lead = target.as_leading_term(z)
                sums.append(sp.cancel(lead) if lead.is_rational_function() else lead)
                ser = target.series(z, 0, 6).removeO()
                terms_list = sorted(sp.Add.make_args(sp.expand(ser)),
                                    key=lambda term: term.as_coeff_exponent(z)[1])
                for k in terms:
                    if k <= len(terms_list):
                        sums.append(sp.Add(*terms_list[:k]))
            except Timeout:
                pass  # keep the leading term when the full series is too slow
            for ser in sums:
                if back is not None:
                    ser = ser.subs(t, back)
                if ser.has(sp.Order) or ser.has(sp.zoo) or ser.has(sp.nan) or ser.has(t):
                    continue
                ser = _nice(ser, x)
                try:
                    f = from_sympy(ser)
                except ValueError:
                    continue
                if f not in out:
                    out.append(f)
    except Timeout:
        pass
    except Exception:  # sympy's series machinery fails in many ways; skip the form
        pass
    return out


def _nice(ser, x):
    import sympy as sp

    try:
        if ser.is_polynomial(x):
            return sp.horner(sp.expand(ser), x)
    except Exception:
        pass
    return ser
