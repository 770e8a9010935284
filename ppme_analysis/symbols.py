"""Symbols and scopes: what every name in a ppme program stands for.

The ``resolve`` pass builds one ``SymbolTable`` per program (``ctx.facts["resolve"]``) and
puts the ``Symbol`` a name refers to in ``node.ann["symbol"]``. Later passes and tools read
it: ``types`` and ``units`` look up declarations, the language server answers hover,
go-to-definition (``Symbol.span``) and find-references (``Symbol.refs``, filled when first
read).

Namespaces. Global value names (params, particle sets, neighbour lists, domains, contact
variables, extern functions) share one namespace; user units (``unit lj_sigma = ...``) have
their own, since they are only written inside ``[...]``. Each particle set has a namespace
of properties, including the built-in ``pos`` and ``id``. Statement blocks open nested
scopes for locals and loop variables. Builtins sit behind everything the program declares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import ir
from .types import Type

PARAM = "param"
LOCAL = "local"
PROPERTY = "property"
CONTACT = "contact"
PARTICLE_VAR = "particle-var"
SET = "set"
NLIST = "nlist"
DOMAIN = "domain"
EXTERN = "extern"
UNIT = "unit"
BUILTIN = "builtin"

SYMBOL_KINDS = (PARAM, LOCAL, PROPERTY, CONTACT, PARTICLE_VAR, SET, NLIST, DOMAIN, EXTERN, UNIT, BUILTIN)

# How messages name each kind ("'dt' is a parameter").
KIND_WORDS = {
    PARAM: "parameter",
    LOCAL: "local variable",
    PROPERTY: "property",
    CONTACT: "contact variable",
    PARTICLE_VAR: "loop variable",
    SET: "particle set",
    NLIST: "neighbour list",
    DOMAIN: "domain",
    EXTERN: "extern function",
    UNIT: "unit",
    BUILTIN: "builtin",
}


@dataclass(eq=False)
class Symbol:
    """One declared name.

    ``node`` is the declaring IR node (``Param``, ``Let``, ``Property``, ``Foreach``,
    ``Reduction``, ``ParticleSet`` ...; ``None`` for builtins and the built-in properties).
    ``span`` is the span of the name itself where it is declared. ``type`` is filled by
    ``resolve`` where the declaration states it and by ``types`` where it is inferred
    (locals, params without a kind). ``owner`` is the set of a property, the neighbour list
    of a contact variable; ``sets`` the sets a loop variable ranges over. ``refs`` and
    the span of a local or a ``foreach`` variable are found when first read (see
    ``__getattr__``).
    """

    name: str
    kind: str
    node: ir.Node | None = None
    type: Type | None = None
    span: ir.Span = ir.NOSPAN
    owner: str | None = None
    sets: tuple[str, ...] = ()
    builtin: object = None  # the builtins.Builtin record for kind == BUILTIN
    refs: list[ir.Span] = field(default_factory=list)  # every use, for find-references

    def __getattr__(self, name: str):
        # Reached only for an attribute the instance lacks. The symbols resolve makes have
        # no ``refs`` (and a local or loop variable no ``span``) until asked for: the pass
        # keeps where it found each name in ``_uses`` (resolve.Uses), and turns that into
        # the lists only when a tool (the language server) reads them, not in every lint
        # run.
        uses = self.__dict__.get("_uses")
        if uses is not None:
            if name == "refs":
                uses.fill_refs()
                return self.__dict__.setdefault("refs", [])  # (a symbol never used: none)
            if name == "span":
                span = self.span = uses.span_of(self)
                return span
        raise AttributeError(f"'Symbol' object has no attribute '{name}'")

    @property
    def kind_word(self) -> str:
        if self.kind == BUILTIN and self.builtin is not None and getattr(self.builtin, "kind", "") == "function":
            return "builtin function"
        return KIND_WORDS[self.kind]

    @property
    def is_function(self) -> bool:
        return self.kind == EXTERN or (
            self.kind == BUILTIN and getattr(self.builtin, "kind", "") == "function"
        )

    def __repr__(self) -> str:
        where = f" of {self.owner}" if self.owner else ""
        return f"<Symbol {self.kind} {self.name}{where} {self.type}>"


# ``span``'s default stays in the generated __init__; without the class attribute a missing
# span (a local's, found when first read) reaches __getattr__, and reads of a present one
# are plain instance loads.
del Symbol.span


_new_object = object.__new__


def new_symbol(name: str, kind: str, node: ir.Node | None = None, type: Type | None = None,
               span: ir.Span | None = ir.NOSPAN, owner: str | None = None, sets: tuple[str, ...] = (),
               builtin: object = None, uses=None) -> Symbol:
    """``Symbol(name, kind, node, type, span, owner, sets, builtin)`` for resolve's hot
    paths (a symbol per ``let``, the builtins of every run): calling the class goes
    through the type's init slot to the generated ``__init__`` and costs about twice
    setting the fields here, in the same order (so the instance is laid out as
    ``__init__`` lays it out). With ``uses`` (resolve's record of the program's names)
    the symbol's ``refs`` come from that record when first read (see ``__getattr__``),
    and so does its span if ``span`` is None (a local's or a loop variable's)."""
    sym = _new_object(Symbol)
    sym.name = name
    sym.kind = kind
    sym.node = node
    sym.type = type
    if span is not None:
        sym.span = span
    elif uses is None:
        sym.span = ir.NOSPAN
    # (else no span yet: __getattr__ finds it when first read)
    sym.owner = owner
    sym.sets = sets
    sym.builtin = builtin
    if uses is None:
        sym.refs = []
    else:
        sym._uses = uses
    return sym


@dataclass(eq=False)
class Scope:
    """A block's names. ``node`` is the IR node that opens it (``None`` for the globals)."""

    kind: str  # global | init | timeloop | block | foreach | integrate | reduction | set
    parent: "Scope | None" = None
    node: ir.Node | None = None
    symbols: dict[str, Symbol] = field(default_factory=dict)
    # names a later `let` of this block declares: name -> that Let (for "used before let")
    pending: dict[str, ir.Let] = field(default_factory=dict)

    def lookup(self, name: str) -> Symbol | None:
        s: Scope | None = self
        while s is not None:
            sym = s.symbols.get(name)
            if sym is not None:
                return sym
            s = s.parent
        return None

    def pending_let(self, name: str) -> ir.Let | None:
        """The later ``let`` of ``name`` in this block or an enclosing one, if any."""
        s: Scope | None = self
        while s is not None:
            if name in s.symbols:
                return None
            if name in s.pending:
                return s.pending[name]
            s = s.parent
        return None

    def visible_names(self) -> list[str]:
        out: list[str] = []
        s: Scope | None = self
        while s is not None:
            out.extend(n for n in s.symbols if n not in out)
            s = s.parent
        return out


class SymbolTable:
    """Everything ``resolve`` found: globals, per-set properties, units, scopes."""

    def __init__(self) -> None:
        self.builtins = Scope("builtins")
        self.globals = Scope("global", parent=self.builtins)
        self.units: dict[str, Symbol] = {}
        self.properties: dict[str, dict[str, Symbol]] = {}  # set name -> property -> symbol
        self.scopes: list[Scope] = [self.builtins, self.globals]
        self.symbols: list[Symbol] = []  # every symbol declared by the program, in order
        self.dim: int | None = None  # the scene's number of axes, when the domains agree

    # ---- building
    def new_scope(self, kind: str, parent: Scope, node: ir.Node | None = None) -> Scope:
        s = Scope(kind, parent=parent, node=node)
        self.scopes.append(s)
        return s

    def add(self, scope: Scope, sym: Symbol) -> Symbol | None:
        """Declare ``sym`` in ``scope``; returns the earlier symbol of that name if any."""
        first = scope.symbols.get(sym.name)
        if first is not None:
            return first
        scope.symbols[sym.name] = sym
        if sym.kind != BUILTIN:
            self.symbols.append(sym)
        return None

    # ---- queries
    def lookup(self, name: str, scope: Scope | None = None) -> Symbol | None:
        return (scope or self.globals).lookup(name)

    def of_kind(self, kind: str) -> list[Symbol]:
        return [s for s in self.globals.symbols.values() if s.kind == kind]

    def sets(self) -> list[str]:
        return list(self.properties)

    def property(self, set_name: str, prop: str) -> Symbol | None:
        return self.properties.get(set_name, {}).get(prop)

    def properties_of(self, set_names) -> list[str]:
        """Properties every one of ``set_names`` has (what ``q.`` may be followed by)."""
        names: list[str] | None = None
        for s in set_names:
            props = list(self.properties.get(s, {}))
            names = props if names is None else [p for p in names if p in props]
        return names or []

    def set_symbol(self, name: str) -> Symbol | None:
        s = self.globals.symbols.get(name)
        return s if s is not None and s.kind == SET else None

    def scope_at(self, line: int, col: int) -> Scope:
        """The innermost scope whose block holds (line, col) (for completion): the names
        it and its parents declare are the ones visible there, once declared."""
        best, best_size = self.globals, None
        for s in self.scopes:
            sp = s.node.span if s.node is not None else None
            if sp is None or not sp.line or not sp.contains(line, col):
                continue
            size = (sp.end_line - sp.line, sp.end_col - sp.col if sp.end_line == sp.line else 0)
            if best_size is None or size <= best_size:
                best, best_size = s, size
        return best

    def symbol_at(self, line: int, col: int) -> Symbol | None:
        """The symbol declared or used at a position (for hover and go-to-definition)."""
        for sym in self.symbols:
            for sp in [sym.span, *sym.refs]:
                if sp.line and sp.contains(line, col):
                    return sym
        return None
