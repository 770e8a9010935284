"""Real-valued expressions: the tree the accuracy engine rewrites, its parsers and printer.

An expression is a nested tuple, hashable and cheap to compare, so candidates share
sub-trees and every cache (float values, exact values, costs) can key on them:

  ("num", Fraction)          an exact rational constant (``0.1`` is the real 1/10)
  ("const", "PI" | "E")      a transcendental constant
  ("var", name)              an input (in a rule: a pattern variable)
  (op, arg, ...)             an operation of OPS, a comparison of COMPARES, and/or/not
  ("if", cond, then, else)   a regime branch

Two front ends build it: ``parse`` reads the Python-operator syntax of ``ppme-opt --expr``
(through Python's own ``ast`` module) and ``read_fpcore`` reads FPBench's FPCore.
``to_source`` prints the Python-operator syntax back; ``parse(to_source(e)) == e``.
"""

from __future__ import annotations

import ast
import math
import re
from dataclasses import dataclass, field
from fractions import Fraction

# name -> arity. Every operation here has a float64 (numpy), exact (mpmath), numba and
# sympy meaning (see evaluate.py, oracle.py, cost.py, series.py).
OPS: dict[str, int] = {
    "+": 2, "-": 2, "*": 2, "/": 2, "neg": 1, "pow": 2,
    "sqrt": 1, "cbrt": 1, "exp": 1, "expm1": 1, "log": 1, "log1p": 1, "log2": 1,
    "log10": 1, "exp2": 1, "hypot": 2, "fma": 3, "sin": 1, "cos": 1, "tan": 1, "asin": 1,
    "acos": 1, "atan": 1, "atan2": 2, "sinh": 1, "cosh": 1, "tanh": 1, "asinh": 1,
    "acosh": 1, "atanh": 1, "fabs": 1, "fmin": 2, "fmax": 2, "copysign": 2,
}
COMPARES = ("<", "<=", ">", ">=", "==", "!=")
LOGIC = {"and": 2, "or": 2, "not": 1}
CALLS = {k for k in OPS if k[0].isalpha() and k != "neg"}
ALIASES = {"abs": "fabs", "arcsin": "asin", "arccos": "acos", "arctan": "atan", "min": "fmin",
           "max": "fmax", "arcsinh": "asinh", "arccosh": "acosh", "arctanh": "atanh"}


class ExprError(ValueError):
    """Bad input text; ``col`` is the 1-based column in the expression (0 if unknown)."""

    def __init__(self, message: str, col: int = 0):
        super().__init__(message)
        self.col = col


# --------------------------------------------------------------------------- builders


def num(v) -> tuple:
    return ("num", Fraction(v))


def var(name: str) -> tuple:
    return ("var", name)


ZERO, ONE, TWO, HALF = num(0), num(1), num(2), num(Fraction(1, 2))


def is_num(e) -> bool:
    return e[0] == "num"


def size(e) -> int:
    if e[0] in ("num", "var", "const"):
        return 1
    return 1 + sum(size(a) for a in e[1:])


def free_vars(e, out=None) -> list[str]:
    """The variables of ``e`` in first-appearance order."""
    out = [] if out is None else out
    if e[0] == "var":
        if e[1] not in out:
            out.append(e[1])
    elif e[0] not in ("num", "const"):
        for a in e[1:]:
            free_vars(a, out)
    return out


def subterms(e, path=()):
    """Every (path, sub-expression) pair, pre-order; a path is the tuple of child indexes."""
    yield path, e
    if e[0] not in ("num", "var", "const"):
        for i, a in enumerate(e[1:], 1):
            yield from subterms(a, path + (i,))


def at(e, path):
    for i in path:
        e = e[i]
    return e


def replace_at(e, path, new):
    if not path:
        return new
    i = path[0]
    return e[:i] + (replace_at(e[i], path[1:], new),) + e[i + 1:]


def substitute(e, env: dict):
    """Replace variables by expressions (``env``: name -> expression)."""
    if e[0] == "var":
        return env.get(e[1], e)
    if e[0] in ("num", "const"):
        return e
    return (e[0],) + tuple(substitute(a, env) for a in e[1:])


# --------------------------------------------------------------------------- Python syntax

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "pow"}
_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
_CONSTS = {"pi": ("const", "PI"), "PI": ("const", "PI"), "e": None, "E": ("const", "E")}


def parse(text: str, consts: bool = True) -> tuple:
    """Parse the ``--expr`` syntax: Python operators, calls of OPS, numbers, ``a if c else b``.

    ``pi``/``PI`` and ``E`` are the constants when ``consts`` (rule patterns pass False so
    every name is a pattern variable). Raises ExprError with a column on bad input.
    """
    text = text.strip()
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ExprError(f"syntax error: {exc.msg}", exc.offset or 0) from None
    global _SOURCE
    _SOURCE = text
    return _from_ast(tree.body, consts)


_SOURCE = ""


def _from_ast(n, consts: bool) -> tuple:
    col = getattr(n, "col_offset", -1) + 1
    if isinstance(n, ast.Constant):
        if isinstance(n.value, bool) or not isinstance(n.value, (int, float)):
            raise ExprError(f"unsupported constant {n.value!r}", col)
        return ("num", _exact(n.value, n))
    if isinstance(n, ast.Name):
        if consts and n.id in ("pi", "PI"):
            return ("const", "PI")
        if consts and n.id == "E":
            return ("const", "E")
        return ("var", n.id)
    if isinstance(n, ast.UnaryOp):
        a = _from_ast(n.operand, consts)
        if isinstance(n.op, ast.USub):
            return ("num", -a[1]) if a[0] == "num" else ("neg", a)
        if isinstance(n.op, ast.UAdd):
            return a
        if isinstance(n.op, ast.Not):
            return ("not", a)
        raise ExprError("unsupported unary operator", col)
    if isinstance(n, ast.BinOp):
        op = _BINOPS.get(type(n.op))
        if op is None:
            raise ExprError(f"unsupported operator {type(n.op).__name__}", col)
        left, right = _from_ast(n.left, consts), _from_ast(n.right, consts)
        if op == "/" and left[0] == "num" and right[0] == "num" and right[1] != 0:
            # 1/3 is the real one third; a double evaluation rounds it the same way
            return ("num", left[1] / right[1])
        return (op, left, right)
    if isinstance(n, ast.BoolOp):
        op = "and" if isinstance(n.op, ast.And) else "or"
        args = [_from_ast(v, consts) for v in n.values]
        out = args[0]
        for a in args[1:]:
            out = (op, out, a)
        return out
    if isinstance(n, ast.Compare):
        left = _from_ast(n.left, consts)
        parts = []
        for op, right in zip(n.ops, n.comparators):
            r = _from_ast(right, consts)
            parts.append((_CMPOPS[type(op)], left, r))
            left = r
        out = parts[0]
        for p in parts[1:]:
            out = ("and", out, p)
        return out
    if isinstance(n, ast.IfExp):
        return ("if", _from_ast(n.test, consts), _from_ast(n.body, consts),
                _from_ast(n.orelse, consts))
    if isinstance(n, ast.Call):
        if not isinstance(n.func, ast.Name) or n.keywords:
            raise ExprError("only calls of named functions are allowed", col)
        name = ALIASES.get(n.func.id, n.func.id)
        if name not in CALLS:
            raise ExprError(f"unknown function {n.func.id!r}", col)
        args = tuple(_from_ast(a, consts) for a in n.args)
        if len(args) != OPS[name]:
            raise ExprError(f"{name} takes {OPS[name]} argument(s), got {len(args)}", col)
        return (name,) + args
    raise ExprError(f"unsupported syntax {type(n).__name__}", col)


def _exact(value, node) -> Fraction:
    # A literal is the real number written, not the double nearest to it: 0.1 is 1/10.
    if isinstance(value, int):
        return Fraction(value)
    if not math.isfinite(value):
        _bad_literal(node)
    text = ast.get_source_segment(_SOURCE, node) or ""
    try:
        return Fraction(text.replace("_", ""))
    except ValueError:
        return Fraction(repr(value))


def _bad_literal(node):
    raise ExprError("non-finite literal", getattr(node, "col_offset", -1) + 1)


# --------------------------------------------------------------------------- printer

_PREC = {"if": 0, "or": 1, "and": 2, "not": 3, "<": 4, "<=": 4, ">": 4, ">=": 4, "==": 4,
         "!=": 4, "+": 5, "-": 5, "*": 6, "/": 6, "neg": 7, "pow": 8}
_ATOM = 10


def format_number(q: Fraction) -> str:
    """Shortest exact spelling: an integer, a terminating decimal, or ``p/q``."""
    if q.denominator == 1:
        digits = str(abs(q.numerator))
        mant = digits.rstrip("0")
        if len(digits) - len(mant) >= 6:  # 1e+16, not 10000000000000000 (still exact)
            sign = "-" if q < 0 else ""
            frac = f".{mant[1:]}" if len(mant) > 1 else ""
            return f"{sign}{mant[0]}{frac}e+{len(digits) - 1}"
        return str(q.numerator)
    d = q.denominator
    while d % 2 == 0:
        d //= 2
    while d % 5 == 0:
        d //= 5
    if d == 1:
        f = float(q)
        if Fraction(repr(f)) == q:
            return repr(f)
        return _decimal(q)  # an exact decimal that repr(float) would round
    return f"{q.numerator}/{q.denominator}"


def _decimal(q: Fraction) -> str:
    sign = "-" if q < 0 else ""
    q = abs(q)
    k = 0
    while (q * 10**k).denominator != 1:
        k += 1
    digits = str((q * 10**k).numerator).rjust(k + 1, "0")
    return f"{sign}{digits[:-k]}.{digits[-k:]}"


def _prec_of(e) -> int:
    if e[0] == "num":
        s = format_number(e[1])
        if "/" in s:
            return 6
        return 7 if e[1] < 0 else _ATOM
    if e[0] in ("var", "const") or e[0] in CALLS:
        return _ATOM
    return _PREC[e[0]]


def to_source(e) -> str:
    """Print in the ``--expr`` syntax, with the fewest parentheses Python needs."""
    op = e[0]
    if op == "num":
        return format_number(e[1])
    if op == "var":
        return e[1]
    if op == "const":
        return "pi" if e[1] == "PI" else "E"
    if op in CALLS:
        return f"{op}({', '.join(to_source(a) for a in e[1:])})"

    def wrap(a, min_prec):
        s = to_source(a)
        return f"({s})" if _prec_of(a) < min_prec else s

    p = _PREC[op]
    if op == "if":
        return f"{wrap(e[2], 1)} if {wrap(e[1], 1)} else {wrap(e[3], 0)}"
    if op == "neg":
        return "-" + wrap(e[1], 7 if e[1][0] != "neg" else 8)
    if op == "not":
        return "not " + wrap(e[1], 3)
    if op == "pow":
        return f"{wrap(e[1], _ATOM)} ** {wrap(e[2], 7)}"
    if op in COMPARES:
        return f"{wrap(e[1], 5)} {op} {wrap(e[2], 5)}"
    if op in ("and", "or"):
        return f"{wrap(e[1], p)} {op} {wrap(e[2], p + 1)}"
    # + - * /: left-associative, the right operand binds one level tighter
    return f"{wrap(e[1], p)} {op} {wrap(e[2], p + 1)}"


# --------------------------------------------------------------------------- FPCore


@dataclass
class FPCore:
    """One FPCore: its arguments, body and the properties the benchmark harness needs."""

    args: list[str]
    body: tuple
    name: str = ""
    pre: tuple | None = None
    alts: list[tuple] = field(default_factory=list)
    precision: str = "binary64"
    line: int = 0


_TOKEN = re.compile(r"\s*(?:(;[^\n]*)|([()\[\]])|(\"(?:[^\"\\]|\\.)*\")|([^\s()\[\]\";]+))")

_FP_OPS = {"+": "+", "-": "-", "*": "*", "/": "/", "pow": "pow", "fabs": "fabs"}
_FP_CONSTS = {"PI": ("const", "PI"), "E": ("const", "E"), "M_PI": ("const", "PI")}


def _tokens(text: str):
    pos, line = 0, 1
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            if text[pos:].strip() == "":
                return
            raise ExprError(f"bad character at line {line}")
        start = m.start(2) if m.group(2) else m.start(3) if m.group(3) else m.start(4)
        line += text.count("\n", pos, max(start, pos))
        pos = m.end()
        if m.group(1) is not None:
            continue
        tok = m.group(2) or m.group(3) or m.group(4)
        if tok is None:
            return
        yield tok, line


def _sexprs(text: str):
    """Nested Python lists of atoms (strings); each top-level item with its line."""
    stack: list[list] = []
    lines: list[int] = []
    out = []
    for tok, line in _tokens(text):
        if tok in "([":
            stack.append([])
            lines.append(line)
        elif tok in ")]":
            if not stack:
                raise ExprError(f"unbalanced ')' at line {line}")
            done = stack.pop()
            start = lines.pop()
            if stack:
                stack[-1].append(done)
            else:
                out.append((done, start))
        else:
            if stack:
                stack[-1].append(tok)
            else:
                out.append((tok, line))
    if stack:
        raise ExprError("unbalanced '(' at end of file")
    return out


def read_fpcore(text: str) -> list[FPCore]:
    """Every FPCore of an FPBench file (``let``/``let*`` are inlined, ``!`` dropped)."""
    cores = []
    for item, line in _sexprs(text):
        if not isinstance(item, list) or not item or item[0] != "FPCore":
            continue
        rest = item[1:]
        if rest and isinstance(rest[0], str):  # FPCore 2.0 named core
            rest = rest[1:]
        if not rest or not isinstance(rest[0], list):
            raise ExprError(f"FPCore at line {line}: missing argument list")
        args = []
        for a in rest[0]:
            if isinstance(a, list):  # (! :precision binary64 x) or dimensioned argument
                a = a[-1]
            args.append(a)
        props, i = {}, 1
        alts = []
        while i + 1 < len(rest) and isinstance(rest[i], str) and rest[i].startswith(":"):
            if rest[i] == ":alt":
                alts.append(rest[i + 1])
            else:
                props[rest[i]] = rest[i + 1]
            i += 2
        if i >= len(rest):
            raise ExprError(f"FPCore at line {line}: missing body")
        name = props.get(":name", "")
        name = name[1:-1] if isinstance(name, str) and name.startswith('"') else str(name)
        core = FPCore(args=args, body=_fp_expr(rest[i], {}, line), name=name, line=line)
        core.precision = str(props.get(":precision", "binary64"))
        if ":pre" in props:
            core.pre = _fp_expr(props[":pre"], {}, line)
        for alt in alts:
            try:
                core.alts.append(_fp_expr(alt, {}, line))
            except ExprError:
                pass  # a target using an operation we do not model is just not compared
        cores.append(core)
    return cores


def _fold(op, args):
    out = args[0]
    for a in args[1:]:
        out = (op, out, a)
    return out


def _fp_number(tok: str):
    try:
        if "/" in tok:
            return ("num", Fraction(tok))
        return ("num", Fraction(tok))
    except (ValueError, ZeroDivisionError):
        pass
    m = re.fullmatch(r"\(?\s*digits\s+(-?\d+)\s+(-?\d+)\s+(\d+)\s*\)?", tok)
    if m:
        return ("num", Fraction(int(m.group(1))) * Fraction(int(m.group(3))) ** int(m.group(2)))
    if re.fullmatch(r"[-+]?0[xX][0-9a-fA-F.]+(p[-+]?\d+)?", tok):
        return ("num", Fraction(float.fromhex(tok)))
    return None


def _fp_expr(s, env: dict, line: int):
    if isinstance(s, str):
        if s in env:
            return env[s]
        n = _fp_number(s)
        if n is not None:
            return n
        if s in _FP_CONSTS:
            return _FP_CONSTS[s]
        if s in ("TRUE", "FALSE", "INFINITY", "NAN"):
            raise ExprError(f"FPCore at line {line}: constant {s} is not supported")
        return ("var", s)
    if not s:
        raise ExprError(f"FPCore at line {line}: empty expression")
    head, args = s[0], s[1:]
    if head == "!":
        return _fp_expr(args[-1], env, line)
    if head in ("let", "let*"):
        new = dict(env)
        for name, val in args[0]:
            new[name] = _fp_expr(val, new if head == "let*" else env, line)
        return _fp_expr(args[1], new, line)
    if head == "digits":
        return ("num", Fraction(int(args[0])) * Fraction(int(args[2])) ** int(args[1]))
    xs = [_fp_expr(a, env, line) for a in args]
    if head == "-" and len(xs) == 1:
        return ("num", -xs[0][1]) if xs[0][0] == "num" else ("neg", xs[0])
    if head in ("+", "*") and len(xs) == 1:
        return xs[0]
    if head in ("+", "-", "*", "/") and len(xs) >= 2:
        return _fold(head, xs)
    if head in COMPARES or head == "==":
        if head == "!=":
            parts = [("!=", a, b) for i, a in enumerate(xs) for b in xs[i + 1:]]
        else:
            parts = [(head, a, b) for a, b in zip(xs, xs[1:])]
        return _fold("and", parts)
    if head in ("and", "or"):
        return _fold(head, xs)
    if head == "not":
        return ("not", xs[0])
    if head == "if":
        return ("if", xs[0], xs[1], xs[2])
    name = ALIASES.get(head, head)
    if name in OPS and OPS[name] == len(xs):
        return (name,) + tuple(xs)
    raise ExprError(f"FPCore at line {line}: operation {head!r} is not supported")
