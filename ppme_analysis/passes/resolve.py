"""Pass ``resolve``: what every name stands for (the N family of diagnostics).

Builds the ``SymbolTable`` (``ctx.facts["resolve"]``) and puts the ``Symbol`` a name refers
to in ``ann["symbol"]`` of every ``Name``, of every ``Attr`` that reads a property, of
``Call`` nodes (the builtin or extern called), of ``Equation`` (the property it advances)
and of the declaring ``Let``/``Foreach``/``Reduction``. A name it cannot resolve gets no
symbol, so the later passes skip it and one mistake gives one finding.

Scoping rules (see docs/language.md):
- global declarations (params, sets, neighbour lists, domains, contacts, externs) are
  visible everywhere, in any order, except that a param's value may only use params
  declared before it (so definitions cannot be circular);
- ``let`` declares a local visible from the next statement to the end of its block;
- a ``foreach`` variable is visible in the loop body, a reduction's in its expression;
- bare property names mean the current particle inside an integrator block over their set
  (and inside the property initialisers of their set);
- contact variables are visible inside ``foreach q in neighbours(p, nlist)`` loops over their
  list; random() and gauss() only while the scene is set up (``init`` and initial values).
"""

from __future__ import annotations

import bisect
import itertools
import keyword
import operator
import re
from dataclasses import dataclass

from .. import builtins as B
from .. import ir
from .. import symbols as S
from .. import types as T
from ..diagnostics import Fix, Rule, TextEdit
from . import Context, Pass
from .liveness import no_gc

# --------------------------------------------------------------------------- rules


class UndefinedName(Rule):
    code = "N001"
    name = "undefined-name"
    template = "undefined {what} '{id}'{hint}"
    doc = """A name that nothing declares: no param, local, loop variable, particle set,
neighbour list, extern or builtin of that name is visible here. The message suggests the
closest visible name.

Bad:
```
param dt: [s] = 1
timeloop step dtt for 100:
```

Fixed:
```
timeloop step dt for 100:
```
"""


class DuplicateDefinition(Rule):
    code = "N002"
    name = "duplicate-definition"
    template = "duplicate definition of {what} '{id}'{owner} ({first})"
    doc = """Two declarations of one name where only one is allowed: two global
declarations (params, sets, neighbour lists, domains, contacts, externs), two properties of
one set (including the built-in `pos` and `id`), two locals in one block, two columns of one
output, two parameters of one extern, two equations for one property in one integrator.

Bad:
```
particles c on grid(16, 16) in box:
    U: scalar [1] = 1
    U: scalar [1] = 0
```

Fixed:
```
particles c on grid(16, 16) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
```
"""


class UsedBeforeDefinition(Rule):
    code = "N003"
    name = "used-before-definition"
    template = "'{id}' is used before its definition at line {line}"
    doc = """A local used before the `let` that declares it (the `let` comes later in the
block, or the value of a `let` uses the name it declares), or a param whose value uses a
param declared after it.

Bad:
```
foreach p in atoms:
    p.v *= s
    let s = 2
```

Fixed:
```
foreach p in atoms:
    let s = 2
    p.v *= s
```
"""


class AssignmentToReadOnly(Rule):
    code = "N004"
    name = "assignment-to-read-only"
    template = "cannot assign to {what} '{id}'{hint}"
    doc = """An assignment (or an equation) whose target cannot change: a param, a builtin
(`time`, `step`, `pi`), a loop variable, a particle set, or the built-in property `id`.
Params are constants of the scene; use a local or a property for a value that changes.

Bad:
```
param T0: [1] = 3.0
init:
    T0 = 2.0
```

Fixed:
```
init:
    let T1 = 2.0
```
"""


class ImmobilePositionChanged(Rule):
    code = "N005"
    name = "immobile-position-changed"
    template = "set '{set}' is immobile: its positions cannot change"
    doc = """An assignment to `p.pos`, or an equation `∂pos/∂t`, for a set declared
`immobile` (walls): the runtime neither moves nor migrates such particles.

Bad:
```
particles walls on box([0, 1] x [0, 0] [m], 0.1) in box immobile:
...
leapfrog walls:
    ∂pos/∂t = v
```

Fixed: drop the equation, or drop `immobile` if the set is meant to move.
"""


class PropertyOfOtherSet(Rule):
    code = "N006"
    name = "property-of-other-set"
    template = "{where} has no property '{prop}'{hint}"
    doc = """A property read or written on a particle whose set does not declare it. In a
neighbour loop `q` ranges over every set of the neighbour list, so `q.F` needs `F` on each of
them.

Bad:
```
neighbours nb of grains, walls cutoff 2 R
...
    foreach q in neighbours(p, nb):
        q.F -= f          # walls have no F
```

Fixed: declare `F` on walls as well, or only update `p.F`.
"""


class UnknownProperty(Rule):
    code = "N007"
    name = "unknown-property"
    template = "{where} has no property '{prop}'{hint}"
    doc = """A property that no particle set declares (a misspelling, usually), read as
`p.X`, listed in `print`, or advanced by an equation.

Bad:
```
print c (U, W) to "gs"
```

Fixed:
```
print c (U, V) to "gs"
```
"""


class PropertyOutsideLoop(Rule):
    code = "N008"
    name = "property-outside-loop"
    template = "property '{id}' of {sets} is not visible here{hint}"
    doc = """A bare property name where no particle is current: bare names mean the current
particle only inside an integrator block over the property's set (`rk4 c:`); elsewhere
read it through a loop variable, `p.U` inside `foreach p in c`.

Bad:
```
init:
    U = 1
```

Fixed:
```
init:
    foreach p in c:
        p.U = 1
```
"""


class NeighboursOfNonParticle(Rule):
    code = "N009"
    name = "neighbours-of-non-particle"
    template = "neighbours({id}): '{id}' is a {what}, not a particle loop variable"
    doc = """`neighbours(p)` needs `p` to be the variable of an enclosing `foreach p in SET`
(or of a neighbour loop).

Bad:
```
foreach q in neighbours(atoms, nb):
```

Fixed:
```
foreach p in atoms:
    foreach q in neighbours(p, nb):
```
"""


class NoNeighbourList(Rule):
    code = "N010"
    name = "no-neighbour-list"
    template = "{message}"
    doc = """A neighbour loop over a particle whose set no neighbour list is built for. A
list `neighbours nb of grains, walls` finds, for each particle of its first set (grains),
the particles of all its sets within the cut-off.

Bad:
```
neighbours nb of grains, walls cutoff 2 R
...
foreach p in walls:
    foreach q in neighbours(p, nb):
```

Fixed:
```
foreach p in grains:
    foreach q in neighbours(p, nb):
```
"""


class AmbiguousNeighbourList(Rule):
    code = "N011"
    name = "ambiguous-neighbour-list"
    template = "several neighbour lists are built for '{set}' ({lists}); name one: neighbours({var}, {first})"
    doc = """`neighbours(p)` without a list name while several lists are built for p's set.

Bad:
```
neighbours near of atoms cutoff 1.2
neighbours far of atoms cutoff 2.5
...
    foreach q in neighbours(p):
```

Fixed:
```
    foreach q in neighbours(p, far):
```
"""


class ContactOutsideNeighbourLoop(Rule):
    code = "N012"
    name = "contact-outside-neighbour-loop"
    template = "contact variable '{id}' of '{nlist}' is only defined inside a loop foreach q in neighbours(p, {nlist})"
    doc = """A contact variable holds the state of one touching pair, so it exists only in a
neighbour loop over its list.

Bad:
```
contact ut: vector [m] = 0 on nb
...
foreach p in grains:
    ut = 0
```

Fixed:
```
foreach p in grains:
    foreach q in neighbours(p, nb):
        ut = 0
```
"""


class EquationOutsideIntegrator(Rule):
    code = "N013"
    name = "equation-outside-integrator"
    template = "equation for ∂{id}/∂t outside an integrator block{hint}"
    doc = """An equation `∂U/∂t = …` says how an integrator advances a property, so it
must stand directly in an integrator block (`euler c:`, `rk4 c:`, `leapfrog c:`,
`verlet c:`), not in init, a plain timeloop or a foreach loop.

Bad:
```
timeloop step dt for 10:
    ∂U/∂t = -U
```

Fixed:
```
timeloop step dt for 10:
    euler c:
        ∂U/∂t = -U
```
"""


class EquationOnNonProperty(Rule):
    code = "N014"
    name = "equation-on-non-property"
    template = "∂{id}/∂t: {reason}"
    doc = """An equation advances a property of the integrated set; its target must be one.

Bad:
```
param k: [1/s] = 1
...
euler c:
    ∂k/∂t = -k
```

Fixed:
```
euler c:
    ∂U/∂t = -k U
```
"""


class WrongKindOfName(Rule):
    code = "N015"
    name = "wrong-kind-of-name"
    template = "'{id}' is a {what}, {expected}"
    doc = """A declared name used as something else: a param where a particle set is
expected (`foreach p in dt`), a particle set or loop variable used as a value, a unit
outside brackets, a domain where a set is expected.

Bad:
```
let n = c + 1
```

Fixed:
```
let n = count(p in c) + 1
```
"""


class NotCallable(Rule):
    code = "N016"
    name = "not-callable"
    template = "'{id}' is a {what}, not a function"
    doc = """A call of a name that is not a function (builtin or extern).

Bad:
```
param k: [1/s] = 1
let y = k(2)
```

Fixed:
```
let y = k 2        # juxtaposition is multiplication
```
"""


class FunctionUsedAsValue(Rule):
    code = "N017"
    name = "function-used-as-value"
    template = "'{id}' is a {what}; call it: {id}(...)"
    doc = """A builtin or extern function named without a call.

Bad:
```
let r = norm
```

Fixed:
```
let r = norm(rij)
```
"""


class RandomOutsideInit(Rule):
    code = "N018"
    name = "random-outside-init"
    template = "{id}() may only be used while the scene is set up (in init or an initial value)"
    doc = """random() and gauss() draw new numbers on each call; inside the time loop that
would make runs depend on the number of ranks and the evaluation order. Use them in `init`
or in a property's initial value.

Bad:
```
timeloop step dt for 10:
    foreach p in c:
        p.U += 0.01 random()
```

Fixed:
```
init:
    foreach p in c:
        p.U += 0.01 random()
```
"""


class InvalidExternModule(Rule):
    code = "N019"
    name = "invalid-extern-module"
    template = "extern '{id}': \"{module}\" is not a Python module name{hint}"
    doc = """The module of an extern function must be a dotted Python module name
(identifiers separated by dots, no keywords); the linter never imports it, but code
generation does.

Bad:
```
extern drag(v: vector [m/s]) -> vector [N] from "my-lib/forces.py"
```

Fixed:
```
extern drag(v: vector [m/s]) -> vector [N] from "mylib.forces"
```
"""


# --------------------------------------------------------------------------- helpers


class SourceIndex:
    """Finds where a name is written inside a node's span.

    The IR keeps spans of nodes, not of every identifier (``Foreach.set`` is a string), so
    diagnostics about such a name look it up as a whole word in the node's text.
    """

    def __init__(self, text: str) -> None:
        self.text = text or ""
        # the offset of each line's start (after every "\n"), as re.finditer would give
        self.lines = self.text.split("\n")  # (a short line is faster to look into)
        # each line's length and its "\n", summed (map and accumulate: no Python-level loop)
        starts = list(itertools.accumulate(map(operator.add, map(len, self.lines), itertools.repeat(1)),
                                           initial=0))
        starts.pop()
        self.starts = starts

    def offset(self, line: int, col: int) -> int:
        if line < 1 or line > len(self.starts):
            return len(self.text)
        return min(self.starts[line - 1] + col - 1, len(self.text))

    def find_after_keyword(self, span: ir.Span, keyword: str, word: str) -> ir.Span:
        """``find(span, word, after=(keyword,))`` for the usual layout, where the node's
        text starts with ``keyword``, blanks and ``word`` on one line: then the span follows
        from the node's own without searching; anything else takes the general search."""
        line = span.line
        starts = self.starts
        if line and word and line <= len(starts) and span.col >= 1:
            # The most common layout first, looked at in the node's line: `keyword word`
            # with one blank, the node on one line. (The character before the line's
            # first and after its last is a line break or nothing: no word character,
            # as the checks below find in the whole text.)
            ltext = self.lines[line - 1]
            c0 = span.col - 1
            q = c0 + len(keyword) + 1
            end = q + len(word)
            first = word[0]
            if (span.end_line == line and end < span.end_col and ltext[c0:end] == f"{keyword} {word}"
                    and (first.isalnum() or first == "_")):
                before = ltext[c0 - 1] if c0 else " "
                after = ltext[end] if end < len(ltext) else " "
                if not (before.isalnum() or before == "_" or after.isalnum() or after == "_"):
                    return _make_span(line, q + 1, line, end + 1)
            text = self.text
            lo = starts[line - 1] + span.col - 1  # the node's start, not clamped
            k = lo + len(keyword)
            size = len(text)
            if span.end_line == line:  # offset() of the end, on the same line
                hi = min(lo - span.col + span.end_col, size)
            else:
                hi = self.offset(span.end_line, span.end_col)
            if k < hi <= size and text.startswith(keyword, lo) and text[k] in " \t":
                before = text[lo - 1] if lo else " "
                q = k + 1
                while q < hi and text[q] in " \t":
                    q += 1
                end = q + len(word)
                first = word[0]
                after = text[end] if end < size else " "
                # the first whole-word `word` after the keyword: only blanks come between
                # (a word character is what \w matches: alphanumeric or "_")
                if (end <= hi and text.startswith(word, q)
                        and not (before.isalnum() or before == "_")
                        and (first.isalnum() or first == "_")
                        and not (after.isalnum() or after == "_")):
                    col = span.col + (q - lo)
                    return _make_span(line, col, line, col + len(word))
        return self.find(span, word, after=(keyword,))

    def position(self, off: int) -> tuple[int, int]:
        i = bisect.bisect_right(self.starts, off) - 1
        return i + 1, off - self.starts[i] + 1

    def find(self, span: ir.Span, word: str, after: tuple[str, ...] = (), nth: int = 0) -> ir.Span:
        """The span of the ``nth`` whole-word ``word`` in ``span`` after the words
        ``after`` (each found in turn); ``span`` itself when it is not there."""
        if not span.line or not word:
            return span
        if nth == 0 and span.line <= len(self.lines) and span.col >= 1:
            # The usual layout: the node's line starts with the words, one blank apart
            # (`foreach p in c`). Each whole-word search then finds the next of them, so
            # the answer follows without searching (what search() would find).
            phrase = " ".join(after) + " " + word if after else word
            ltext = self.lines[span.line - 1]
            c0 = span.col - 1
            if ltext.startswith(phrase, c0):
                end = c0 + len(phrase)
                before = ltext[c0 - 1] if c0 else " "  # (a line break before the line)
                next_char = ltext[end] if end < len(ltext) else " "
                if (not (before.isalnum() or before == "_" or next_char.isalnum() or next_char == "_")
                        and _is_word(word) and all(_is_word(w) for w in after)):
                    lo = self.offset(span.line, span.col)
                    hi = self.offset(span.end_line, span.end_col)
                    if hi <= lo:
                        hi = len(self.text)
                    if lo + len(phrase) <= hi:
                        return ir.Span(span.line, end - len(word) + 1, span.line, end + 1)
        return self.search(span, word, after, nth)

    def search(self, span: ir.Span, word: str, after: tuple[str, ...] = (), nth: int = 0) -> ir.Span:
        """``find`` by searching the text, word by word, with regular expressions."""
        if not span.line or not word:
            return span
        lo = self.offset(span.line, span.col)
        hi = self.offset(span.end_line, span.end_col)
        if hi <= lo:
            hi = len(self.text)
        pos = lo
        for a in after:
            m = _word(a).search(self.text, pos, hi)
            if m:
                pos = m.end()
        m = None
        for _ in range(nth + 1):
            m = _word(word).search(self.text, pos, hi)
            if not m:
                return span
            pos = m.end()
        line, col = self.position(m.start())
        end_line, end_col = self.position(m.end())
        return ir.Span(line, col, end_line, end_col)


_WORDS: dict[str, re.Pattern] = {}


_make_span = ir.new_span
_new_symbol = S.new_symbol


def _is_word(w: str) -> bool:
    """Whether ``w`` is all word characters (what \\w matches: alphanumeric or "_")."""
    return w.replace("_", "a").isalnum()


def _word(w: str) -> re.Pattern:
    p = _WORDS.get(w)
    if p is None:
        if w[:1].isalnum() or w[:1] == "_":
            p = re.compile(r"(?<![\w])" + re.escape(w) + r"(?![\w])")
        else:
            p = re.compile(re.escape(w))
        _WORDS[w] = p
    return p


_EXPR_CHILDREN = ir.EXPR_CHILDREN  # shared with the types pass


def sub_expressions(node: ir.Node):
    get = _EXPR_CHILDREN.get(type(node))
    if get is not None:
        return [c for c in get(node) if isinstance(c, ir.Expr)]
    return [c for c in node.children() if isinstance(c, ir.Expr)]


def attr_span(node: ir.Attr) -> ir.Span:
    """The span of ``.U`` 's name in ``p.U`` (the IR spans the whole ``p.U``)."""
    sp = node.span
    if sp.line and sp.end_col - len(node.attr) >= 1:
        return _make_span(sp.end_line, sp.end_col - len(node.attr), sp.end_line, sp.end_col)
    return sp


def func_span(node: ir.Call) -> ir.Span:
    sp = node.span
    if sp.line:
        return _make_span(sp.line, sp.col, sp.line, sp.col + len(node.func))
    return sp


def suggest(word: str, candidates) -> str | None:
    import difflib  # only on the error path: keeps a clean lint's start-up short
    cands = [c for c in dict.fromkeys(candidates) if c and c != word]
    m = difflib.get_close_matches(word, cands, n=1, cutoff=0.6)
    return m[0] if m else None


def is_module_name(s: str) -> bool:
    parts = s.split(".")
    return bool(s) and all(p.isidentifier() and not keyword.iskeyword(p) for p in parts)


class Uses:
    """Where resolve found the program's names, in the order it found them: what
    ``Symbol.refs`` are made of when first read (``fill_refs``), and what finds a
    local's span (``span_of``).

    Only the language server reads refs (find-references, rename, hover, symbol_at), so a
    lint run need not append a span to a list per use, nor build the spans of ``U`` in
    ``p.U`` and of ``sqrt`` in ``sqrt(x)``. The common uses are kept as their nodes,
    whose ``ann`` says what they mean: a ``Name`` is its ``ann["symbol"]`` at its span; an
    ``Attr`` (``p.U`` of a loop variable) is ``p`` 's symbol at ``p``, then each of its
    ``ann["symbols"]`` at ``U``; a ``Call`` is its ``ann["symbol"]`` at the function's
    name; a ``Foreach`` its ``ann["set_symbol"]`` at the set's name. Any other use is a
    pair (symbol, span). Each symbol's refs come out in the order the uses were found, as
    when they were appended as found. (Not read during the pass: the log is complete only
    at its end.)
    """

    __slots__ = ("log", "src", "filled")

    def __init__(self, src: SourceIndex) -> None:
        self.log: list = []
        self.src = src
        self.filled = False

    def span_of(self, sym: S.Symbol) -> ir.Span:
        """The span of a local's or a loop variable's name: after ``let`` in the ``Let``,
        after ``foreach`` in the ``Foreach`` that declares it."""
        node = sym.node
        return self.src.find_after_keyword(node.span, "let" if isinstance(node, ir.Let) else "foreach", sym.name)

    def span_at(self, loop: ir.Foreach) -> ir.Span:
        """The span of the set's name in ``foreach p in SET``."""
        return self.src.find(loop.span, loop.set or "", after=("foreach", loop.var, "in"))

    def fill_refs(self) -> None:
        """Give every symbol of the run the refs the log holds (once, after resolve: the
        log is complete then). Each symbol gets its whole list at once, so a reader in
        another thread never sees part of one (at worst it fills them again, the same)."""
        if self.filled:
            return
        found: dict[S.Symbol, list[ir.Span]] = {}  # (a Symbol hashes by identity)

        def add(sym: S.Symbol, span: ir.Span) -> None:
            found.setdefault(sym, []).append(span)

        for entry in self.log:
            c = type(entry)
            if c is tuple:
                add(*entry)
            elif c is _Name:
                add(entry.ann["symbol"], entry.span)
            elif c is _Attr:
                base = entry.value
                add(base.ann["symbol"], base.span)
                span = attr_span(entry)
                for prop in entry.ann["symbols"]:
                    add(prop, span)
            elif c is _Call:
                add(entry.ann["symbol"], func_span(entry))
            else:  # a Foreach: its set
                add(entry.ann["set_symbol"], self.span_at(entry))
        for sym, refs in found.items():
            sym.refs = refs
        self.filled = True
        self.log = []  # (the lists hold it all now)


class _Look:
    """What names mean in one block's expressions, found once per name.

    ``find()`` walks the scopes for every name; at one ``Where`` a name's answer changes
    only when the block itself declares the name (a ``let``: see ``Resolver._let``), so the
    answers that need no further check are kept here: ``plain`` for names read as values
    (locals, params, properties), ``loop_vars`` for ``p.U`` (loop variable name ->
    property name -> (loop variable, property, (property,))), ``functions`` for calls of
    builtins of value arguments. Anything else is looked up each time.
    """

    __slots__ = ("w", "symbols", "plain", "loop_vars", "functions")

    def __init__(self, w: "Where") -> None:
        self.w = w
        self.symbols = w.scope.symbols if w.scope is not None else {}  # the block's own
        self.plain: dict[str, S.Symbol] = {}
        self.loop_vars: dict[str, dict[str, tuple]] = {}
        self.functions: dict[str, S.Symbol] = {}


@dataclass(frozen=True)
class Where:
    """Where a name is used: the scope and what the enclosing blocks make visible."""

    scope: S.Scope
    integrate: str | None = None  # set of the enclosing integrator block
    in_loop: bool = False  # inside a foreach nested in that integrator block
    prop_set: str | None = None  # property initialisers of this set
    nlists: tuple[str, ...] = ()  # lists of the enclosing neighbour loops
    random_ok: bool = False
    param_index: int | None = None  # resolving the value of the param with this index
    quiet: bool = False  # the block's set is unknown: its bare names were already reported


def _replace(w: Where, **changes) -> Where:
    """``dataclasses.replace`` for ``Where``, without its per-call field introspection
    (a new Where per block and loop)."""
    new = object.__new__(Where)
    d = new.__dict__
    d.update(w.__dict__)
    d.update(changes)
    return new


# --------------------------------------------------------------------------- the pass


class ResolvePass(Pass):
    name = "resolve"
    requires = ("parse",)
    provides = "ann['symbol'] on names, properties, calls, equations; facts['resolve']: SymbolTable"

    def apply(self, ctx: Context) -> None:
        if ctx.program is None:
            return
        with no_gc():  # collections would walk the whole IR many times over
            r = Resolver(ctx)
            ctx.facts["resolve"] = r.table
            r.run()
            del r  # its working tables go while the collector is off (the source index
            # stays: the symbols' Uses find refs and spans in it when asked)


class Resolver:
    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.src = SourceIndex(ctx.source)
        self.table = S.SymbolTable()
        self._add_symbol = self.table.symbols.append
        # where each name was found, for Symbol.refs (see Uses); _log records one use
        self.uses = uses = Uses(self.src)
        self._log = uses.log.append
        self._top_look: _Look | None = None  # see expr()
        self.param_index: dict[int, int] = {}  # id(param symbol) -> declaration index
        self.set_decls: dict[str, ir.ParticleSet] = {}
        self.nlist_decls: dict[str, ir.Neighbours] = {}
        for b in B.BUILTINS.values():
            typ = B.name_type(b) if b.kind == B.NAME else T.FUNCTION_T
            self.table.add(self.table.builtins, S.new_symbol(b.name, S.BUILTIN, None, typ, builtin=b, uses=uses))
        # one (prop,) tuple per property for ann["symbols"] of p.U: fewer objects to track
        self._one_symbol: dict[int, tuple] = {}
        # looked up for every name (find)
        self._globals = self.table.globals
        self._builtins = self.table.builtins
        self._global_symbols = self.table.globals.symbols
        self._builtin_symbols = self.table.builtins.symbols

    def report(self, rule: type[Rule], span: ir.Span, **args) -> None:
        self.ctx.report(rule(span, **args))

    # ------------------------------------------------------------------ declarations
    def run(self) -> None:
        prog = self.ctx.program
        decls = [d for d in prog.decls if isinstance(d, ir.Decl)]
        dims = {len(d.axes) for d in decls if isinstance(d, ir.Domain) and d.axes}
        self.table.dim = dims.pop() if len(dims) == 1 else None
        self.domain_dims = {d.name: len(d.axes) or None for d in decls if isinstance(d, ir.Domain)}
        for d in decls:
            self.declare(d)
        top = Where(self.table.globals)
        n_params = 0
        for d in decls:
            if isinstance(d, ir.Param):
                if d.value is not None:
                    self.expr(d.value, _replace(top, param_index=n_params))
                n_params += 1
            elif isinstance(d, ir.Domain):
                for iv in d.axes:
                    self.expr(iv.lo, top)
                    self.expr(iv.hi, top)
            elif isinstance(d, ir.ParticleSet):
                self.particle_set(d, top)
            elif isinstance(d, ir.Neighbours):
                for s in d.sets:
                    self.global_ref(s, S.SET, self.src.find(d.span, s, after=("of",)), "particle set")
                self.expr(d.cutoff, top)
                if d.skin is not None:
                    self.expr(d.skin, top)
            elif isinstance(d, ir.Contact):
                nl = self.global_ref(d.nlist, S.NLIST, self.src.find(d.span, d.nlist, after=("on",)), "neighbour list")
                if d.init is not None:
                    self.expr(d.init, _replace(top, nlists=(d.nlist,) if nl else ()))
            elif isinstance(d, ir.Extern):
                self.extern(d)
            elif isinstance(d, ir.Init):
                self.block(d.body, _replace(top, random_ok=True), "init", d)
            elif isinstance(d, ir.Timeloop):
                for e in (d.dt, d.steps, d.until):
                    if e is not None:
                        self.expr(e, top)
                self.block(d.body, top, "timeloop", d)

    def declare(self, d: ir.Decl) -> None:
        t = self.table
        kind = {
            ir.Param: S.PARAM,
            ir.Domain: S.DOMAIN,
            ir.ParticleSet: S.SET,
            ir.Neighbours: S.NLIST,
            ir.Contact: S.CONTACT,
            ir.Extern: S.EXTERN,
        }.get(type(d))
        if isinstance(d, ir.UnitDef):
            sym = S.new_symbol(d.name, S.UNIT, d, None, self.src.find(d.span, d.name, after=("unit",)), uses=self.uses)
            first = t.units.get(d.name)
            if first is not None:
                self.dup(sym.span, "unit", d.name, first.span)
            else:
                t.units[d.name] = sym
                t.symbols.append(sym)
            d.ann["symbol"] = sym
            return
        if kind is None:
            return
        keyword_of = {S.PARAM: "param", S.DOMAIN: "domain", S.SET: "particles", S.NLIST: "neighbours",
                      S.CONTACT: "contact", S.EXTERN: "extern"}[kind]
        sym = S.new_symbol(d.name, kind, d, None, self.src.find(d.span, d.name, after=(keyword_of,)), uses=self.uses)
        if kind == S.PARAM:
            sym.type = T.from_spec(d.type, t.dim, default=None)
            if sym.type is None and d.value is None:
                sym.type = T.SCALAR_T
            self.param_index[id(sym)] = len(self.param_index)
        elif kind == S.DOMAIN:
            sym.type = T.DOMAIN_T
        elif kind == S.SET:
            sym.type = T.SET_T
            sym.sets = (d.name,)
        elif kind == S.NLIST:
            sym.type = T.NLIST_T
            sym.sets = tuple(d.sets)
        elif kind == S.CONTACT:
            sym.type = T.from_spec(d.type, t.dim)
            sym.owner = d.nlist
        elif kind == S.EXTERN:
            sym.type = T.FUNCTION_T
        first = t.add(t.globals, sym)
        if first is not None:
            self.dup(sym.span, sym.kind_word, d.name, first.span,
                     first.kind_word if first.kind != sym.kind else None)
            return
        d.ann["symbol"] = sym
        if kind == S.SET:
            self.set_decls[d.name] = d
            self.declare_properties(d)
        elif kind == S.NLIST:
            self.nlist_decls[d.name] = d

    def declare_properties(self, d: ir.ParticleSet) -> None:
        dim = self.domain_dims.get(d.domain, self.table.dim)
        props: dict[str, S.Symbol] = {}
        self.table.properties[d.name] = props
        props["pos"] = S.new_symbol("pos", S.PROPERTY, type=T.vector(dim), owner=d.name, uses=self.uses)
        props["id"] = S.new_symbol("id", S.PROPERTY, type=T.INTEGER_T, owner=d.name, uses=self.uses)
        for p in d.props:
            span = self.src.find(p.span, p.name)
            sym = S.new_symbol(p.name, S.PROPERTY, p, None, span, owner=d.name, uses=self.uses)
            sym.type = T.from_spec(p.type, dim, default=None)
            if sym.type is None and p.init is None:
                sym.type = T.SCALAR_T
            first = props.get(p.name)
            if first is not None:
                if first.node is None:
                    self.report(DuplicateDefinition, span, what="property", id=p.name, owner="",
                                first="every set has it built in")
                else:
                    self.dup(span, "property", p.name, first.span, owner=f" of set '{d.name}'")
                continue
            props[p.name] = sym
            p.ann["symbol"] = sym
            self.table.symbols.append(sym)

    def dup(self, span: ir.Span, what: str, name: str, first: ir.Span, first_kind: str | None = None,
            owner: str = "") -> None:
        """Report a second declaration; ``first_kind`` names what the first one was."""
        where = f"first defined at line {first.line or '?'}"
        if first_kind is not None:
            where += f" as a {first_kind}"
        self.report(DuplicateDefinition, span, what=what, id=name, owner=owner, first=where)

    def particle_set(self, d: ir.ParticleSet, top: Where) -> None:
        self.global_ref(d.domain, S.DOMAIN, self.src.find(d.span, d.domain, after=("particles", d.name, "in")), "domain")
        for lay in d.layouts:
            for a in lay.args:
                self.expr(a, top)
            if lay.region is not None:
                for iv in lay.region.axes:
                    self.expr(iv.lo, top)
                    self.expr(iv.hi, top)
        if d.name not in self.set_decls or self.set_decls[d.name] is not d:
            return  # a duplicate set: already reported
        w = _replace(top, prop_set=d.name, random_ok=True)
        for p in d.props:
            if p.init is not None:
                self.expr(p.init, w)

    def extern(self, d: ir.Extern) -> None:
        seen: dict[str, ir.ExternParam] = {}
        for p in d.params:
            if p.name in seen:
                sp = self.src.find(p.span, p.name)
                self.report(DuplicateDefinition, sp, what="parameter", id=p.name, owner=f" of extern '{d.name}'",
                            first=f"first defined at line {seen[p.name].span.line or '?'}")
            else:
                seen[p.name] = p
        if not is_module_name(d.module):
            fixed = re.sub(r"\.py$", "", d.module).replace("/", ".").replace("-", "_")
            hint = f"; did you mean \"{fixed}\"?" if is_module_name(fixed) else ""
            self.report(InvalidExternModule, self.src.find(d.span, '"' + d.module + '"') if d.module else d.span,
                        id=d.name, module=d.module, hint=hint)

    def global_ref(self, name: str, kind: str, span: ir.Span | None, what: str, quiet: bool = False,
                   use: ir.Node | None = None) -> S.Symbol | None:
        """A name written where a declaration of ``kind`` is expected (``foreach p in c``).
        ``span`` is where; or None with ``use``, the node that says where (see Uses)."""
        if not name:
            return None  # a part the parser could not read: reported as a syntax error
        sym = self.table.globals.symbols.get(name)
        if sym is not None and sym.kind == kind:
            self._log((sym, span) if use is None else use)
            return sym
        if span is None:
            span = self.uses.span_at(use)
        if sym is None:
            if not quiet:
                cands = [s.name for s in self.table.of_kind(kind)]
                self.undefined(span, name, what, cands)
            return None
        if not quiet:
            self.report(WrongKindOfName, span, id=name, what=sym.kind_word, expected=f"not a {what}")
        return None

    def undefined(self, span: ir.Span, name: str, what: str, candidates) -> None:
        best = suggest(name, candidates)
        fixes = ()
        hint = ""
        if best is not None:
            hint = f"; did you mean '{best}'?"
            fixes = (Fix(f"Replace with '{best}'", (TextEdit(span, best),), safe=False),)
        self.ctx.report(UndefinedName(span, what=what, id=name, hint=hint, fixes=fixes))

    # ------------------------------------------------------------------ statements
    def block(self, stmts, where: Where, kind: str, node: ir.Node | None, scope: S.Scope | None = None) -> S.Scope:
        if scope is None:
            scope = self.table.new_scope(kind, where.scope, node)
        pending = scope.pending
        for s in stmts:
            if (type(s) is _Let or isinstance(s, ir.Let)) and s.name not in pending:
                pending[s.name] = s
        look = _Look(_replace(where, scope=scope))
        for s in stmts:
            if type(s) is _Let:
                self._let(s, look)  # (most statements: stmt() without its dispatch)
            else:
                self.stmt(s, look.w, look)
        return scope

    def _let(self, s: ir.Let, look: _Look) -> None:
        """A let: its value, then its local into the block (visible from the next
        statement), or N002 when the block already defines the name (the let then refers
        to the first one)."""
        value = s.value
        if value is not None:
            self._expr(value, look, 0)
        name = s.name
        block_symbols = look.symbols
        first = block_symbols.get(name)
        if first is not None:
            span = self.src.find_after_keyword(s.span, "let", name)
            self.report(DuplicateDefinition, span, what=first.kind_word, id=name, owner=" in this block",
                        first=f"first defined at line {first.span.line or '?'}")
            s.ann["symbol"] = first
            return
        # (its span, of the name after `let`, is found if ever read: lint runs never read
        # it, and finding it for every let was a tenth of resolve)
        sym = _new_symbol(name, _LOCAL, s, None, None, uses=self.uses)
        typ = s.type
        if typ is not None and typ.kind is not None:
            sym.type = T.from_spec(typ, self.table.dim)
        block_symbols[name] = sym
        self._add_symbol(sym)
        s.ann["symbol"] = sym
        # from now on the name means the new local in this block's expressions
        look.plain[name] = sym
        if name in look.loop_vars:
            del look.loop_vars[name]
        if name in look.functions:
            del look.functions[name]

    def stmt(self, s: ir.Stmt, w: Where, look: _Look | None = None) -> None:
        """One statement of the block at ``w`` (``look``: that block's answers, if any)."""
        if look is None or look.w is not w:
            look = _Look(w)
        if isinstance(s, ir.Let):
            self._let(s, look)
        elif isinstance(s, ir.Assign):
            self.expr(s.value, w, look)
            self.assign_target(s, w, look)
        elif isinstance(s, ir.If):
            self.expr(s.cond, w, look)
            self.block(s.body, w, "block", s)
            if s.orelse:
                self.block(s.orelse, w, "block", s)
        elif isinstance(s, ir.Foreach):
            self.foreach(s, w)
        elif isinstance(s, ir.Integrate):
            self.integrate(s, w)
        elif isinstance(s, ir.Equation):
            self.equation(s, w, look)
        elif isinstance(s, ir.Every):
            self.expr(s.interval, w, look)
            self.block(s.body, w, "block", s)
        elif isinstance(s, ir.Print):
            self.print_(s, w)
        elif isinstance(s, ir.Output):
            seen: dict[str, ir.Column] = {}
            for c in s.columns:
                if c.name in seen:
                    self.report(DuplicateDefinition, self.src.find(c.span, c.name), what="column", id=c.name,
                                owner=f' of output "{s.to}"', first=f"first defined at line {seen[c.name].span.line or '?'}")
                else:
                    seen[c.name] = c
                self.expr(c.value, w, look)

    def assign_target(self, s: ir.Assign, w: Where, look: _Look | None = None) -> None:
        tgt = s.target
        if isinstance(tgt, ir.Name):
            sym = self.find(tgt.id, w)
            if sym is None:
                self.unresolved(tgt.id, tgt.span, w)
                return
            self.use(tgt, sym, tgt.span)
            if sym.kind == S.LOCAL:
                return
            if sym.kind == S.CONTACT:
                self.check_contact(sym, tgt.span, w)
                return
            if sym.kind == S.PROPERTY:
                self.check_writable_property([sym], tgt.span, w)
                return
            hint = ""
            if sym.kind == S.PARAM:
                hint = "; params are constants of the scene, use a local (let) or a property"
            elif sym.kind == S.PARTICLE_VAR:
                hint = "; assign to one of its properties"
            self.report(AssignmentToReadOnly, tgt.span, what=sym.kind_word, id=tgt.id, hint=hint)
            return
        # p.F, p.v.x: the property at the root of the target
        self.expr(tgt, w, look)
        node = tgt
        while isinstance(node, ir.Attr):
            syms = node.ann.get("symbols")
            if syms:
                self.check_writable_property(list(syms), attr_span(node), w)
                return
            node = node.value

    def check_writable_property(self, syms: list[S.Symbol], span: ir.Span, w: Where) -> None:
        name = syms[0].name
        if name in B.READ_ONLY_PROPERTIES:
            self.report(AssignmentToReadOnly, span, what="built-in property", id=name,
                        hint="; ids are assigned by the runtime")
        elif name == "pos":
            for sym in syms:
                decl = self.set_decls.get(sym.owner or "")
                if decl is not None and decl.immobile:
                    self.report(ImmobilePositionChanged, span, set=decl.name)
                    return

    def foreach(self, s: ir.Foreach, w: Where) -> None:
        inner = _replace(w, in_loop=w.in_loop or w.integrate is not None)
        sets: tuple[str, ...] = ()
        quiet = False
        if s.neighbours_of is None:
            # the set's span is found from the loop (Uses.span_at) if reported or asked for
            set_sym = self.global_ref(s.set or "", S.SET, None, "particle set", use=s)
            if set_sym is not None:
                sets = (set_sym.name,)
                s.ann["set_symbol"] = set_sym
            else:
                quiet = True
        else:
            nl = self.neighbour_list(s, w)
            if nl is not None:
                sets = tuple(self.nlist_decls[nl.name].sets)
                s.ann["nlist"] = nl
                inner = _replace(inner, nlists=w.nlists + (nl.name,))
            else:
                quiet = True
        scope = self.table.new_scope("foreach", w.scope, s)
        # (its span, of the name after `foreach`, is found if ever read: Uses.span_of)
        var = S.new_symbol(s.var, S.PARTICLE_VAR, s, T.particle(sets), None, sets=sets, uses=self.uses)
        if quiet:
            var.sets = ()  # its properties cannot be checked; stay silent about them
        self.table.add(scope, var)
        s.ann["symbol"] = var
        # the loop variable and the body's locals share one scope: `let p` in the body
        # of `foreach p` is a duplicate, not a shadow
        self.block(s.body, _replace(inner, scope=scope.parent), "foreach", s, scope=scope)

    def neighbour_list(self, s: ir.Foreach, w: Where) -> S.Symbol | None:
        pname = s.neighbours_of or ""
        p_span = self.src.find(s.span, pname, after=("foreach", s.var, "in", "neighbours"))
        psym = self.find(pname, w)
        if psym is None:
            self.unresolved(pname, p_span, w)
            return None
        self._log((psym, p_span))
        if psym.kind != S.PARTICLE_VAR:
            self.report(NeighboursOfNonParticle, p_span, id=pname, what=psym.kind_word)
            return None
        if not psym.sets:
            return None  # its set is unknown: reported already
        p_sets = sorted(set(psym.sets))
        if s.nlist is not None:
            nl_span = self.src.find(s.span, s.nlist, after=("foreach", s.var, "in", "neighbours", pname))
            nl = self.global_ref(s.nlist, S.NLIST, nl_span, "neighbour list")
            if nl is None:
                return None
            first = self.nlist_decls[nl.name].sets[0] if self.nlist_decls[nl.name].sets else None
            if p_sets != [first]:
                self.report(NoNeighbourList, nl_span,
                            message=f"neighbour list '{nl.name}' is built for the particles of '{first}' "
                                    f"(its first set), not of {_set_words(p_sets)}")
                return None
            return nl
        cands = [self.table.globals.symbols[n] for n, d in self.nlist_decls.items()
                 if d.sets and p_sets == [d.sets[0]]]
        if not cands:
            self.report(NoNeighbourList, p_span,
                        message=f"no neighbour list is built for the particles of {_set_words(p_sets)}; "
                                f"declare one: neighbours NAME of {p_sets[0]} cutoff ...")
            return None
        if len(cands) > 1:
            self.report(AmbiguousNeighbourList, p_span, set=p_sets[0], lists=", ".join(c.name for c in cands),
                        var=pname, first=cands[0].name)
            return None
        return cands[0]

    def integrate(self, s: ir.Integrate, w: Where) -> None:
        set_sym = self.global_ref(s.set, S.SET, self.src.find(s.span, s.set, after=(s.method,)), "particle set")
        if set_sym is not None:
            s.ann["set_symbol"] = set_sym
        inner = _replace(w, integrate=s.set if set_sym else None, in_loop=False, quiet=w.quiet or set_sym is None)
        seen: dict[str, ir.Equation] = {}
        for st in s.body:
            if isinstance(st, ir.Equation) and set_sym is not None:
                if st.target in seen:
                    self.report(DuplicateDefinition, self.target_span(st),
                                what="the equation for", id=st.target, owner=f" in this {s.method} block",
                                first=f"first at line {seen[st.target].span.line or '?'}")
                else:
                    seen[st.target] = st
        self.block(s.body, inner, "integrate", s)

    def target_span(self, s: ir.Equation) -> ir.Span:
        """The span of U in `∂U/∂t` or, in ASCII, `d(U)/dt` (skipping the operator's d)."""
        ascii_form = bool(s.span.line) and self.src.text.startswith("d(", self.src.offset(s.span.line, s.span.col))
        return self.src.find(s.span, s.target, nth=1 if ascii_form and s.target == "d" else 0)

    def equation(self, s: ir.Equation, w: Where, look: _Look | None = None) -> None:
        span = self.target_span(s)
        if w.integrate is None or w.in_loop:
            owners = [n for n, props in self.table.properties.items() if s.target in props]
            if not w.quiet:
                where = owners[0] if len(owners) == 1 else "SET"
                hint = ("; equations belong directly in the integrator block, not in a foreach loop"
                        if w.in_loop else f"; put it in an integrator block such as euler {where}:")
                self.report(EquationOutsideIntegrator, span, id=s.target, hint=hint)
            # read the right side as the integrator block it belongs in would, so its bare
            # property names do not give a finding each
            if len(owners) == 1:
                w = _replace(w, integrate=owners[0], in_loop=False)
            else:
                w = _replace(w, quiet=True)
        else:
            prop = self.table.property(w.integrate, s.target)
            if prop is None:
                other = self.find(s.target, _replace(w, integrate=None))
                if other is not None and other.kind != S.BUILTIN:
                    reason = f"'{s.target}' is a {other.kind_word}, not a property of set '{w.integrate}'"
                    self.report(EquationOnNonProperty, span, id=s.target, reason=reason)
                else:
                    best = suggest(s.target, self.table.properties.get(w.integrate, {}))
                    hint = f"; did you mean '{best}'?" if best else ""
                    if other is not None:  # a builtin such as time
                        self.report(EquationOnNonProperty, span, id=s.target,
                                    reason=f"'{s.target}' is a {other.kind_word}, not a property of set '{w.integrate}'")
                    else:
                        self.report(UnknownProperty, span, where=f"set '{w.integrate}'", prop=s.target, hint=hint)
            else:
                self._log((prop, span))
                s.ann["symbol"] = prop
                if prop.name in B.READ_ONLY_PROPERTIES:
                    self.report(AssignmentToReadOnly, span, what="built-in property", id=prop.name,
                                hint="; ids are assigned by the runtime")
                elif prop.name == "pos" and self.set_decls[w.integrate].immobile:
                    self.report(ImmobilePositionChanged, span, set=w.integrate)
        self.expr(s.rhs, w, look)

    def print_(self, s: ir.Print, w: Where) -> None:
        set_sym = self.global_ref(s.set, S.SET, self.src.find(s.span, s.set, after=("print",)), "particle set")
        syms = []
        for i, prop in enumerate(s.props):
            span = self.src.find(s.span, prop, after=("print", s.set, "("), nth=list(s.props[:i]).count(prop))
            if set_sym is None:
                continue
            found = self.property_of([s.set], prop, span, where=f"set '{s.set}'")
            if found:
                syms.append(found[0])
        s.ann["symbols"] = tuple(syms)

    # ------------------------------------------------------------------ names
    def find(self, name: str, w: Where) -> S.Symbol | None:
        """The symbol ``name`` means at ``w``: locals and loop variables, then the current
        particle's properties, then globals, then builtins."""
        scope: S.Scope | None = w.scope
        g = self._globals
        b = self._builtins
        while scope is not g and scope is not None and scope is not b:
            sym = scope.symbols.get(name)
            if sym is not None:
                return sym
            scope = scope.parent
        set_name = w.prop_set
        if set_name is not None:
            sym = self.table.properties.get(set_name, _NO_PROPS).get(name)
            if sym is not None:
                return sym
        set_name = w.integrate
        if set_name is not None and not w.in_loop:
            sym = self.table.properties.get(set_name, _NO_PROPS).get(name)
            if sym is not None:
                return sym
        sym = self._global_symbols.get(name)
        return sym if sym is not None else self._builtin_symbols.get(name)

    def unresolved(self, name: str, span: ir.Span, w: Where, what: str = "name") -> None:
        if w.quiet:
            return
        pending = w.scope.pending_let(name)
        if pending is not None:
            self.report(UsedBeforeDefinition, span, id=name, line=pending.span.line or "?")
            return
        owners = [s for s, props in self.table.properties.items() if name in props]
        if owners and what == "name":
            hint = ""
            if w.integrate is not None and w.integrate in owners and w.in_loop:
                hint = f"; inside a foreach loop read it through the loop variable (p.{name})"
            else:
                hint = (f"; use it inside an integrator block over {owners[0]} or as p.{name} "
                        f"inside foreach p in {owners[0]}")
            self.report(PropertyOutsideLoop, span, id=name, sets=_set_words(owners), hint=hint)
            return
        if name in self.table.units and what == "name":
            self.report(WrongKindOfName, span, id=name, what="unit",
                        expected=f"not a value; write it in brackets after a number: 1 [{name}]")
            return
        cands = w.scope.visible_names()
        for set_name in (w.prop_set, w.integrate):
            if set_name is not None:
                cands += list(self.table.properties.get(set_name, {}))
        if what == "function":
            cands = [n for n in cands if (self.find(n, w) or S.Symbol(n, S.LOCAL)).is_function]
        else:
            cands = [n for n in cands if not (self.find(n, w) or S.Symbol(n, S.LOCAL)).is_function]
        self.undefined(span, name, what, cands)

    def use(self, node: ir.Node, sym: S.Symbol, span: ir.Span) -> None:
        node.ann["symbol"] = sym
        self._log((sym, span))

    def check_contact(self, sym: S.Symbol, span: ir.Span, w: Where) -> None:
        if sym.owner not in w.nlists and not w.quiet:
            self.report(ContactOutsideNeighbourLoop, span, id=sym.name, nlist=sym.owner)

    def name_value(self, node: ir.Name, w: Where, look: _Look | None = None) -> None:
        """A name read as a value (a plain value's answer goes into ``look``)."""
        sym = self.find(node.id, w)
        if sym is None:
            self.unresolved(node.id, node.span, w)
            return
        kind = sym.kind
        if kind in _PLAIN_VALUES and (kind != S.PARAM or w.param_index is None):
            node.ann["symbol"] = sym
            self._log(node)  # (a Name entry: its symbol at its span)
            if look is not None:
                look.plain[node.id] = sym
            return
        if sym.kind == S.PARAM and w.param_index is not None:
            idx = self.param_index.get(id(sym), -1)
            if idx >= w.param_index:
                self.report(UsedBeforeDefinition, node.span, id=node.id, line=sym.span.line or "?")
                return
        self.use(node, sym, node.span)
        if sym.kind in (S.SET, S.NLIST, S.DOMAIN, S.PARTICLE_VAR):
            expected = {
                S.SET: f"not a value; loop over it (foreach p in {node.id}) or reduce it (count(p in {node.id}))",
                S.PARTICLE_VAR: f"not a value; read one of its properties ({node.id}.pos)",
            }.get(sym.kind, "not a value")
            self.report(WrongKindOfName, node.span, id=node.id, what=sym.kind_word, expected=expected)
            node.ann["misused"] = True
        elif sym.is_function:
            self.report(FunctionUsedAsValue, node.span, id=node.id, what=sym.kind_word)
            node.ann["misused"] = True
        elif sym.kind == S.CONTACT:
            self.check_contact(sym, node.span, w)

    def property_of(self, sets, prop: str, span: ir.Span, where: str, var: str = "p") -> list[S.Symbol] | None:
        """The property symbols of ``prop`` on every set of ``sets``; reports when missing."""
        sets = list(sets)
        missing = [s for s in sets if prop not in self.table.properties.get(s, {})]
        if not missing:
            return [self.table.properties[s][prop] for s in sets]
        owners = [s for s, props in self.table.properties.items() if prop in props]
        if owners:
            if len(sets) > 1:
                hint = f" ({where} ranges over {_set_words(sets)}, and '{missing[0]}' does not declare it)"
                self.report(PropertyOfOtherSet, span, where=f"set '{missing[0]}'", prop=prop, hint=hint)
            else:
                self.report(PropertyOfOtherSet, span, where=where, prop=prop,
                            hint=f"; '{prop}' is a property of {_set_words(owners)}")
            return None
        cands = self.table.properties_of(sets)
        best = suggest(prop, cands)
        fixes = ()
        if best:
            hint = f"; did you mean '{best}'?"
            fixes = (Fix(f"Replace with '{best}'", (TextEdit(span, best),), safe=False),)
        elif prop in ir.AXES:
            hint = f"; for a component of the position write {var}.pos.{prop}"
        else:
            hint = ""
        self.ctx.report(UnknownProperty(span, where=where, prop=prop, hint=hint, fixes=fixes))
        return None

    def attr(self, node: ir.Attr, w: Where, look: _Look | None = None) -> bool:
        """``p.U`` with ``p`` a name. Returns False when the value is an ordinary value
        (``v.x``), left to the caller to resolve as such. The answer for p.U of a loop
        variable over one set goes into ``look``."""
        base = node.value
        sym = self.find(base.id, w)
        if sym is None or sym.kind != S.PARTICLE_VAR:
            if sym is not None and sym.kind == S.SET:
                self.use(base, sym, base.span)
                self.report(WrongKindOfName, base.span, id=base.id, what="particle set",
                            expected=f"not a particle; loop over it: foreach p in {base.id}: ... p.{node.attr}")
                base.ann["misused"] = True
                return True
            return False
        base.ann["symbol"] = sym
        sets = sym.sets
        if not sets:
            self._log((sym, base.span))
            return True  # the loop's set is unknown: reported at the loop
        if len(sets) == 1:  # the usual p.U: one set, which has it
            prop = self.table.properties.get(sets[0], _NO_PROPS).get(node.attr)
            if prop is not None:
                one = self._one_symbol.get(id(prop))
                if one is None:
                    one = self._one_symbol[id(prop)] = (prop,)
                ann = node.ann
                ann["symbol"] = prop
                ann["symbols"] = one
                self._log(node)  # (an Attr entry: p, then U of each of ann["symbols"])
                if look is not None:
                    props = look.loop_vars.get(base.id)
                    if props is None:
                        props = look.loop_vars[base.id] = {}
                    props[node.attr] = (sym, prop, one)
                return True
        where = f"set '{sets[0]}'" if len(sets) == 1 else f"'{base.id}'"
        syms = self.property_of(sets, node.attr, attr_span(node), where=where, var=base.id)
        if syms:
            node.ann["symbol"] = syms[0]
            node.ann["symbols"] = tuple(syms)
            self._log(node)
        else:
            self._log((sym, base.span))
        return True

    def call(self, node: ir.Call, w: Where) -> list[tuple[ir.Expr, Where]]:
        return [(a, w) for a in self.call_args(node, w)]

    def call_args(self, node: ir.Call, w: Where, look: _Look | None = None):
        """Resolve the called name; returns the arguments that are values (to resolve).
        The answer for a builtin of value arguments goes into ``look``."""
        sym = self.find(node.func, w)
        if sym is not None and sym.kind == S.BUILTIN:
            b = sym.builtin
            if b is not None and b.kind == B.FUNCTION and not b.init_only and B.SET not in b.args:
                # the usual sqrt(x): a builtin of value arguments
                node.ann["symbol"] = sym
                self._log(node)  # (a Call entry: its symbol at the function's name)
                if look is not None:
                    look.functions[node.func] = sym
                return node.args
        span = func_span(node)
        args = list(node.args)
        if sym is None:
            self.unresolved(node.func, span, w, what="function")
        elif sym.kind == S.EXTERN or (sym.kind == S.BUILTIN and sym.is_function):
            self.use(node, sym, span)
            b = sym.builtin
            if b is not None and b.init_only and not w.random_ok:
                self.report(RandomOutsideInit, span, id=node.func)
            if b is not None:
                # set arguments (removed(grains)) are names of sets, not values
                rest = []
                for i, a in enumerate(args):
                    if b.arg_kind(i) == B.SET and isinstance(a, ir.Name):
                        local = self.find(a.id, w)
                        if local is not None and local.kind != S.SET:
                            self.use(a, local, a.span)
                            self.report(WrongKindOfName, a.span, id=a.id, what=local.kind_word,
                                        expected=f"not a particle set ({node.func} counts the particles of a set)")
                            a.ann["misused"] = True
                            continue
                        s = self.global_ref(a.id, S.SET, a.span, "particle set", quiet=w.quiet)
                        if s is not None:
                            a.ann["symbol"] = s
                    else:
                        rest.append(a)
                args = rest
        else:
            self.use(node, sym, span)
            self.report(NotCallable, span, id=node.func, what=sym.kind_word)
            node.ann["misused"] = True
        return args

    # ------------------------------------------------------------------ expressions
    def expr(self, e: ir.Expr | None, w: Where, look: _Look | None = None) -> None:
        """Resolve every name in ``e``, in source order (pre-order, left to right).
        ``look``: the answers already found for the block at ``w``, if any."""
        if e is not None:
            if look is None or look.w is not w:
                # the declarations' expressions share their Where: one look for each (the
                # globals do not change once declared)
                look = self._top_look
                if look is None or look.w is not w:
                    look = _Look(w)
                    if w.scope is self._globals:
                        self._top_look = look
            self._expr(e, look, 0)

    def _expr(self, node, look: _Look, depth: int) -> None:
        # Recursive (a call per node is cheaper than an explicit stack of pairs), with the
        # common leaves inline in their parent's loop: a name whose answer ``look`` holds
        # (a local, param or property) and p.U of a loop variable over one set; the rest
        # goes through name_value() and attr(), which fill ``look``. The parser bounds the
        # depth; a deeper hand-built tree goes to expr_iterative.
        c = type(node)  # (type(): an attribute load at a site of many classes is slower)
        if c is _BinOp:
            if depth > _MAX_RECURSION:
                self.expr_iterative(node, look.w)
                return
            kids = (node.left, node.right)
        elif c is _Name or (c is _Attr and node.value.__class__ is _Name):
            kids = (node,)  # a leaf at the top: the loop below resolves it
        elif c is _Num:
            return
        elif c is _Call:
            sym = look.functions.get(node.func)
            if sym is not None:  # the usual sqrt(x), as call_args() answers it
                node.ann["symbol"] = sym
                self._log(node)
                kids = node.args
            else:
                kids = self.call_args(node, look.w, look)
            if not kids:
                return
            if depth > _MAX_RECURSION:
                for a in kids:
                    self.expr_iterative(a, look.w)
                return
        elif c is _Attr:
            if depth > _MAX_RECURSION:
                self.expr_iterative(node, look.w)
            elif node.value is not None:
                self._expr(node.value, look, depth + 1)
            return
        elif c is _Reduction:
            for sub, where in self.reduction(node, look.w):
                if depth > _MAX_RECURSION:
                    self.expr_iterative(sub, where)
                else:
                    self._expr(sub, _Look(where), depth + 1)
            return
        elif c is _Unary or c is _IfExp:  # sub_expressions() of the two, inline
            if c is _Unary:
                kids = (node.operand,) if isinstance(node.operand, _Expr) else ()
            else:
                kids = tuple([x for x in (node.cond, node.then, node.orelse) if isinstance(x, _Expr)])
            if not kids:
                return
            if depth > _MAX_RECURSION:
                self.expr_iterative(node, look.w)
                return
        elif isinstance(node, ir.Node):
            kids = sub_expressions(node)
            if not kids:
                return
            if depth > _MAX_RECURSION:
                self.expr_iterative(node, look.w)
                return
        else:
            return
        plain = look.plain
        log = self._log  # (the entries say where each use is: see Uses)
        for k in kids:
            kc = type(k)
            if kc is _Name:
                sym = plain.get(k.id)
                if sym is not None:
                    k.ann["symbol"] = sym
                    log(k)
                else:
                    self.name_value(k, look.w, look)
            elif kc is _Attr:
                base = k.value
                if base.__class__ is _Name:
                    props = look.loop_vars.get(base.id)
                    found = props.get(k.attr) if props is not None else None
                    if found is not None:  # p.U, what attr() does when U is found
                        var, prop, one = found
                        base.ann["symbol"] = var
                        ann = k.ann
                        ann["symbol"] = prop
                        ann["symbols"] = one
                        log(k)
                    elif not self.attr(k, look.w, look):
                        self.name_value(base, look.w, look)
                else:
                    self._expr(k, look, depth + 1)
            elif kc is _Num:
                continue
            elif kc is _BinOp or c is not _BinOp or isinstance(k, _Expr):  # (a BinOp's non-Expr side: skipped)
                self._expr(k, look, depth + 1)

    def expr_iterative(self, e: ir.Expr | None, w: Where) -> None:
        """Resolve every name in ``e`` with an explicit stack (for any depth)."""
        if e is None:
            return
        Name, Attr, Call, Reduction, Num, BinOp, Expr = ir.Name, ir.Attr, ir.Call, ir.Reduction, ir.Num, ir.BinOp, ir.Expr
        stack: list[tuple[ir.Node, Where]] = [(e, w)]
        while stack:
            node, where = stack.pop()
            c = type(node)  # exact types (the IR has no subclasses of them): no isinstance chain
            if c is BinOp:  # the most common inner node
                if isinstance(node.right, Expr):
                    stack.append((node.right, where))
                if isinstance(node.left, Expr):
                    stack.append((node.left, where))
            elif c is Name:
                self.name_value(node, where)
            elif c is Attr:
                if type(node.value) is Name:
                    if not self.attr(node, where):
                        self.name_value(node.value, where)
                else:
                    stack.append((node.value, where))
            elif c is Call:
                stack.extend(reversed(self.call(node, where)))
            elif c is Reduction:
                stack.extend(reversed(self.reduction(node, where)))
            elif c is Num:
                continue
            else:
                stack.extend((c, where) for c in reversed(sub_expressions(node)))

    def reduction(self, node: ir.Reduction, w: Where) -> list[tuple[ir.Expr, Where]]:
        after = ("for", node.var, "in") if node.expr is not None else (node.op, node.var, "in")
        set_span = self.src.find(node.span, node.set, after=after)
        set_sym = self.global_ref(node.set, S.SET, set_span, "particle set", quiet=w.quiet)
        sets = (set_sym.name,) if set_sym is not None else ()
        if set_sym is not None:
            node.ann["set_symbol"] = set_sym
        var_span = self.src.find(node.span, node.var, after=("for",) if node.expr is not None else (node.op,))
        scope = self.table.new_scope("reduction", w.scope, node)
        var = S.new_symbol(node.var, S.PARTICLE_VAR, node, T.particle(sets), var_span, sets=sets, uses=self.uses)
        self.table.add(scope, var)
        node.ann["symbol"] = var
        if node.expr is None:
            return []
        return [(node.expr, _replace(w, scope=scope, quiet=w.quiet or set_sym is None))]


_NO_PROPS: dict = {}
_LOCAL, _PARTICLE_VAR = S.LOCAL, S.PARTICLE_VAR
_BinOp, _Name, _Num, _Attr, _Call, _Reduction, _Expr = (
    ir.BinOp, ir.Name, ir.Num, ir.Attr, ir.Call, ir.Reduction, ir.Expr)
_Unary, _IfExp, _Let = ir.Unary, ir.IfExp, ir.Let
# Kinds of names that are plain values: reading one needs no further check.
_PLAIN_VALUES = frozenset((S.LOCAL, S.PARAM, S.PROPERTY))
# Deeper expressions than this are resolved by the iterative walker (the parser caps the
# depth well below; hand-built IR need not).
_MAX_RECURSION = 200


def _set_words(sets) -> str:
    sets = list(sets)
    if len(sets) == 1:
        return f"'{sets[0]}'"
    return ", ".join(f"'{s}'" for s in sets[:-1]) + f" and '{sets[-1]}'"
