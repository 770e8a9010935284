"""IR -> source text, the inverse of the parser: ``parse(to_source(p)) == p``.

Parentheses are added only where precedence requires them. Numbers print so that they
parse back to the same value (``repr`` of floats, ints as ints). With ``unicode=True`` the
mathematical notation is used (``∇²U``, ``∂U/∂t``, ``a · b``, ``x²``, ``√x``, ``≤``);
otherwise plain ASCII spellings (``lap(U)``, ``d(U)/dt``, ``dot(a, b)``, ``x^2``,
``sqrt(x)``, ``<=``). Names are printed as they are (a Greek name stays Greek).

The expression printer is iterative (an explicit stack), so deep trees print without
recursion.
"""

from __future__ import annotations

from fractions import Fraction

from .. import ir

# Precedence levels, as in the grammar (higher binds tighter).
IFEXP, OR, AND, NOT, CMP, ADD, MUL, UNARY, POW, PRIMARY = 1, 2, 3, 4, 5, 6, 7, 8, 9, 10
# ∇²U, ∇U, ∇·U, √U: atoms, but their operand would swallow a following .name, so they
# need parentheses before one (only there); every other atom is CLOSED
CLOSED = 11

_BIN_PREC = {
    "or": OR, "and": AND,
    "<": CMP, "<=": CMP, ">": CMP, ">=": CMP, "==": CMP, "!=": CMP,
    "+": ADD, "-": ADD,
    "*": MUL, "/": MUL, "·": MUL, "×": MUL,
    "^": POW,
}
_UNICODE_OPS = {"<=": "≤", ">=": "≥", "!=": "≠"}
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_DIFF_UNICODE = {"lap": "∇²", "grad": "∇", "div": "∇·"}


def _num(v) -> str:
    if isinstance(v, bool):  # never produced by the parser; print as an int
        return str(int(v))
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def _str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t").replace("\r", "\\r") + '"'


def _exp(e: Fraction, unicode: bool) -> str:
    e = Fraction(e)
    if e.denominator == 1:
        if unicode:
            return str(e.numerator).translate(_SUP)
        return "^" + str(e.numerator)
    return f"^({e.numerator}/{e.denominator})"


def unit_to_source(unit: ir.Unit, unicode: bool = False) -> str:
    """``[kg m^2/s^2]``: terms in order, a negative exponent printed after ``/``."""
    parts: list[str] = []
    scale = unit.scale
    need_scale = scale != 1 or not unit.terms or Fraction(unit.terms[0][1]) < 0
    if need_scale:
        parts.append("1" if scale == 1 else _num(scale))
    for k, (name, e) in enumerate(unit.terms):
        e = Fraction(e)
        if e < 0:
            text = "/" + name + ("" if e == -1 else _exp(-e, unicode))
        else:
            text = name + ("" if e == 1 else _exp(e, unicode))
            if parts:
                text = " " + text
        parts.append(text)
    return "[" + "".join(parts) + "]"


def typespec_to_source(t: ir.TypeSpec, unicode: bool = False) -> str:
    parts = [p for p in (t.kind, t.precision) if p]
    if t.unit is not None:
        parts.append(unit_to_source(t.unit, unicode))
    return " ".join(parts)


def _prec(e: ir.Expr, unicode: bool) -> int:
    """The precedence level of the text printed for e."""
    t = type(e)
    if t is ir.BinOp:
        if not unicode and e.op in ("·", "×"):
            return CLOSED  # dot(a, b)
        return _BIN_PREC.get(e.op, MUL)
    if unicode and (
        (t is ir.Diff and e.op != "partial") or (t is ir.Call and e.func == "sqrt" and len(e.args) == 1)
    ):
        return PRIMARY
    if t is ir.Unary:
        return NOT if e.op == "not" else UNARY
    if t is ir.IfExp:
        return IFEXP
    return CLOSED


def _is_superscript_exp(e: ir.BinOp) -> str | None:
    """The superscript for ``x^n`` with a literal integer n (or -n, n > 0), else None.
    ``x^-0`` keeps its caret: ``x⁻⁰`` reads back as ``x^0`` (the superscript is one
    integer, and -0 is 0), which is not the same tree."""
    r = e.right
    if type(r) is ir.Num and r.unit is None and isinstance(r.value, int) and not isinstance(r.value, bool):
        return str(r.value).translate(_SUP)
    if (
        type(r) is ir.Unary and r.op == "-" and type(r.operand) is ir.Num and r.operand.unit is None
        and isinstance(r.operand.value, int) and not isinstance(r.operand.value, bool)
        and r.operand.value > 0
    ):
        return "⁻" + str(r.operand.value).translate(_SUP)
    return None


def expr_to_source(expr: ir.Expr, unicode: bool = False) -> str:
    """The source text of an expression, minimally parenthesised."""
    out: list[str] = []
    # work items: a node to print with the minimum precedence its context allows, or a
    # literal string to emit
    stack: list = [(expr, IFEXP)]
    while stack:
        item = stack.pop()
        if type(item) is str:
            out.append(item)
            continue
        e, min_prec = item
        p = _prec(e, unicode)
        if p < min_prec:
            stack.append(")")
            stack.append((e, IFEXP))
            out.append("(")
            continue
        todo = _expand(e, unicode)
        stack.extend(reversed(todo))
    return "".join(out)


def _expand(e: ir.Expr, unicode: bool) -> list:
    """The pieces of e: strings and (child, min_prec) pairs, in print order."""
    t = type(e)
    if t is ir.Num:
        s = _num(e.value)
        return [s + " " + unit_to_source(e.unit, unicode)] if e.unit is not None else [s]
    if t is ir.Name:
        return [e.id]
    if t is ir.Attr:
        if type(e.value) is ir.Num:  # "2.x" would lex as the number "2." and a name
            return ["(", (e.value, IFEXP), ")." + e.attr]
        return [(e.value, CLOSED), "." + e.attr]
    if t is ir.Unary:
        if e.op == "not":
            return ["not ", (e.operand, NOT)]
        return [e.op, (e.operand, UNARY)]
    if t is ir.BinOp:
        op = e.op
        if op in ("·", "×") and not unicode:
            return ["dot(" if op == "·" else "cross(", (e.left, IFEXP), ", ", (e.right, IFEXP), ")"]
        if op == "^":
            if unicode:
                sup = _is_superscript_exp(e)
                if sup is not None:
                    return [(e.left, PRIMARY), sup]
            return [(e.left, PRIMARY), "^", (e.right, UNARY)]
        p = _BIN_PREC.get(op, MUL)
        shown = _UNICODE_OPS.get(op, op) if unicode else op
        if p == CMP:
            return [(e.left, ADD), f" {shown} ", (e.right, ADD)]
        return [(e.left, p), f" {shown} ", (e.right, p + 1)]
    if t is ir.Call:
        if unicode and e.func == "sqrt" and len(e.args) == 1:
            return ["√", (e.args[0], PRIMARY)]
        parts: list = [e.func + "("]
        for k, a in enumerate(e.args):
            if k:
                parts.append(", ")
            parts.append((a, IFEXP))
        parts.append(")")
        return parts
    if t is ir.Diff:
        if e.op == "partial":
            if unicode:
                return ["∂", (e.operand, PRIMARY), f"/∂{e.axis}"]
            return ["diff(", (e.operand, IFEXP), f", {e.axis})"]
        if unicode:
            return [_DIFF_UNICODE[e.op], (e.operand, PRIMARY)]
        return [e.op + "(", (e.operand, IFEXP), ")"]
    if t is ir.Reduction:
        if e.op == "count" or e.expr is None:
            return [f"count({e.var} in {e.set})"]
        return [e.op + "(", (e.expr, IFEXP), f" for {e.var} in {e.set})"]
    if t is ir.IfExp:
        return [(e.then, OR), " if ", (e.cond, OR), " else ", (e.orelse, IFEXP)]
    raise TypeError(f"not an expression: {e!r}")


# --------------------------------------------------------------------------- statements


class _Writer:
    def __init__(self, unicode: bool):
        self.unicode = unicode
        self.lines: list[str] = []

    def x(self, e: ir.Expr) -> str:
        return expr_to_source(e, self.unicode)

    def ts(self, t: ir.TypeSpec) -> str:
        return typespec_to_source(t, self.unicode)

    def emit(self, indent: int, text: str) -> None:
        self.lines.append("    " * indent + text)

    def block(self, body, indent: int) -> None:
        # explicit stack: blocks may nest as deep as the parser allows
        stack = [(s, indent) for s in reversed(body)]
        while stack:
            s, ind = stack.pop()
            if isinstance(s, tuple):  # a deferred header line
                self.emit(ind, s[0])
                continue
            pending = self.stmt(s, ind)
            for child in reversed(pending):
                stack.append(child)

    def stmt(self, s: ir.Stmt, ind: int) -> list:
        """Emit the statement's first line; return the (node | (line,), indent) to do next."""
        t = type(s)
        u = self.unicode
        if t is ir.Let:
            ty = f": {self.ts(s.type)}" if s.type is not None else ""
            self.emit(ind, f"let {s.name}{ty} = {self.x(s.value)}")
            return []
        if t is ir.Assign:
            self.emit(ind, f"{self.x(s.target)} {s.op} {self.x(s.value)}")
            return []
        if t is ir.If:
            self.emit(ind, f"if {self.x(s.cond)}:")
            todo = [(b, ind + 1) for b in s.body]
            node = s
            while node.orelse:
                if len(node.orelse) == 1 and type(node.orelse[0]) is ir.If:
                    node = node.orelse[0]
                    todo.append(((f"elif {self.x(node.cond)}:",), ind))
                    todo.extend((b, ind + 1) for b in node.body)
                else:
                    todo.append((("else:",), ind))
                    todo.extend((b, ind + 1) for b in node.orelse)
                    break
            return todo
        if t is ir.Foreach:
            if s.neighbours_of is not None:
                extra = f", {s.nlist}" if s.nlist else ""
                self.emit(ind, f"foreach {s.var} in neighbours({s.neighbours_of}{extra}):")
            else:
                self.emit(ind, f"foreach {s.var} in {s.set}:")
            return [(b, ind + 1) for b in s.body]
        if t is ir.Integrate:
            self.emit(ind, f"{s.method} {s.set}:")
            return [(b, ind + 1) for b in s.body]
        if t is ir.Equation:
            lhs = f"∂{s.target}/∂t" if u else f"d({s.target})/dt"
            self.emit(ind, f"{lhs} = {self.x(s.rhs)}")
            return []
        if t is ir.Every:
            self.emit(ind, f"every {self.x(s.interval)} steps:")
            return [(b, ind + 1) for b in s.body]
        if t is ir.Print:
            self.emit(ind, f"print {s.set} ({', '.join(s.props)}) to {_str(s.to)}")
            return []
        if t is ir.Output:
            self.emit(ind, f"output {_str(s.to)}:")
            for c in s.columns:
                self.emit(ind + 1, f"{c.name} = {self.x(c.value)}")
            return []
        raise TypeError(f"not a statement: {s!r}")

    def decl(self, d: ir.Decl) -> None:
        t = type(d)
        u = self.unicode
        if t is ir.ModuleDecl:
            self.emit(0, f"module {d.name}" + (f" {_str(d.doc)}" if d.doc is not None else ""))
        elif t is ir.UnitDef:
            self.emit(0, f"unit {d.name} = {self.x(d.value)}")
        elif t is ir.Param:
            line = f"param {d.name}"
            if d.type is not None:
                line += f": {self.ts(d.type)}"
            if d.value is not None:
                line += f" = {self.x(d.value)}"
            if d.doc is not None:
                line += f" {_str(d.doc)}"
            self.emit(0, line)
        elif t is ir.Domain:
            line = f"domain {d.name} = {self._intervals(d.axes)}"
            if d.unit is not None:
                line += " " + unit_to_source(d.unit, u)
            bcs = tuple(d.boundaries)
            if bcs and all(b is None for b in bcs):
                self.emit(0, line)
            elif bcs and bcs[0] is not None and all(b == bcs[0] for b in bcs):
                self.emit(0, f"{line} {bcs[0]}")
            elif not bcs:
                self.emit(0, line)
            else:
                self.emit(0, line + ":")
                for axis, b in zip(ir.AXES, bcs):
                    if b is not None:
                        self.emit(1, f"{axis}: {b}")
        elif t is ir.ParticleSet:
            layouts = " + ".join(self._layout(l) for l in d.layouts)
            line = f"particles {d.name} on {layouts} in {d.domain}"
            if d.immobile:
                line += " immobile"
            if d.doc is not None:
                line += f" {_str(d.doc)}"
            if d.props:
                line += ":"
            self.emit(0, line)
            for p in d.props:
                pl = f"{p.name}: {self.ts(p.type)}"
                if p.init is not None:
                    pl += f" = {self.x(p.init)}"
                if p.doc is not None:
                    pl += f" {_str(p.doc)}"
                self.emit(1, pl)
        elif t is ir.Neighbours:
            line = f"neighbours {d.name} of {', '.join(d.sets)} cutoff {self.x(d.cutoff)}"
            if d.skin is not None:
                line += f" skin {self.x(d.skin)}"
            self.emit(0, line)
        elif t is ir.Contact:
            line = f"contact {d.name}: {self.ts(d.type)}"
            if d.init is not None:
                line += f" = {self.x(d.init)}"
            line += f" on {d.nlist}"
            doc = getattr(d, "doc", None)
            if doc is not None:
                line += f" {_str(doc)}"
            self.emit(0, line)
        elif t is ir.Extern:
            params = ", ".join(f"{p.name}: {self.ts(p.type)}" for p in d.params)
            self.emit(0, f"extern {d.name}({params}) -> {self.ts(d.result)} from {_str(d.module)}")
        elif t is ir.Init:
            self.emit(0, "init:")
            self.block(d.body, 1)
        elif t is ir.Timeloop:
            if d.until is not None:
                head = f"timeloop step {self.x(d.dt)} until {self.x(d.until)}:"
            else:
                head = f"timeloop step {self.x(d.dt)} for {self.x(d.steps)}:"
            self.emit(0, head)
            self.block(d.body, 1)
        else:
            raise TypeError(f"not a declaration: {d!r}")

    def _intervals(self, axes) -> str:
        return " x ".join(f"[{self.x(i.lo)}, {self.x(i.hi)}]" for i in axes)

    def _layout(self, l: ir.Layout) -> str:
        if l.kind == "lattice":
            return f"lattice({l.lattice}, {self.x(l.args[0])})"
        if l.kind == "box":
            r = l.region
            reg = self._intervals(r.axes) + (" " + unit_to_source(r.unit, self.unicode) if r.unit is not None else "")
            return f"box({reg}, {self.x(l.args[0])})"
        return f"grid({', '.join(self.x(a) for a in l.args)})"


def to_source(program: ir.Program, unicode: bool = False) -> str:
    """The source text of a program (one declaration per line or block)."""
    w = _Writer(unicode)
    prev_block = False
    for k, d in enumerate(program.decls):
        is_block = type(d) in (ir.Init, ir.Timeloop) or (type(d) is ir.ParticleSet and d.props) or (
            type(d) is ir.Domain and len(set(d.boundaries)) > 1
        )
        if k and (is_block or prev_block):
            w.lines.append("")
        w.decl(d)
        prev_block = is_block
    return "\n".join(w.lines) + "\n"


def stmt_to_source(stmt: ir.Stmt, unicode: bool = False, indent: int = 0) -> str:
    w = _Writer(unicode)
    w.block((stmt,), indent)
    return "\n".join(w.lines) + "\n"
