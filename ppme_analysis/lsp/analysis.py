"""What the language server knows about one document, and the answers it gives from it.

Nothing here talks to a client: ``analyse`` runs the linter's own entry point
(``ppme_analysis.cli.lint.lint_source``: ``pipeline.check`` up to ``STOP_LINT``, or up to
the accuracy pass when an ``A`` code is selected, then rule selection from
``[tool.ppme.lint]`` and the file's ``# ppme-lint:`` lines, then ``# noqa``), so the editor
shows exactly the findings ``ppme-lint`` prints. The functions below turn one
``Analysis`` into LSP answers (diagnostics, hover, code actions, symbols, definition,
references, completion). The server (``server.py``) only decides when to call them.

The program is never executed: the pipeline only parses and annotates it (extern modules
are named, never imported).
"""

from __future__ import annotations

import re
import textwrap

from lsprotocol import types as lsp

from .. import ir
from ..config import ConfigError
from ..diagnostics import ERROR, INFO, RULES, WARNING, Diagnostic
from .positions import UTF16, LineMap

SOURCE = "ppme"

_SEVERITY = {
    ERROR: lsp.DiagnosticSeverity.Error,
    WARNING: lsp.DiagnosticSeverity.Warning,
    INFO: lsp.DiagnosticSeverity.Information,
}

FIX_ALL_KIND = "source.fixAll.ppme"


class Analysis:
    """One analysed version of a document."""

    __slots__ = ("text", "path", "version", "result", "problems", "linemap", "_lsp_diags")

    def __init__(self, text: str, path: str, version, result, problems, encoding: str):
        self.text = text
        self.path = path
        self.version = version
        self.result = result  # cli.lint.LintResult
        self.problems = problems  # [(line, message)]: bad `# ppme-lint:` directives
        self.linemap = LineMap(text, encoding)
        self._lsp_diags: list[lsp.Diagnostic] | None = None

    @property
    def diagnostics(self) -> list[Diagnostic]:
        return self.result.diagnostics

    @property
    def ctx(self):
        return self.result.ctx

    @property
    def program(self) -> ir.Program | None:
        return self.ctx.program if self.ctx is not None else None

    @property
    def table(self):
        """The resolve pass's SymbolTable, None when the file did not get that far."""
        return self.ctx.facts.get("resolve") if self.ctx is not None else None


# ------------------------------------------------------------------ running the linter

_DIRECTIVE_LINE = re.compile(r"^(\d+):")


def analyse(text: str, path: str, settings, version=None, encoding: str = UTF16) -> Analysis:
    """Lint one document's text as ``ppme-lint`` would. Never raises.

    A malformed or unknown ``# ppme-lint:`` directive makes ``ppme-lint`` stop with a usage
    error; an editor must keep checking while the line is being typed, so the directive is
    reported on its line and the file is linted as if it were a plain comment.
    """
    from ..cli.lint import FILE_START, InternalError, LintResult, lint_source

    problems: list[tuple[int, str]] = []
    linted = text
    result = None
    for _ in range(8):
        try:
            result = lint_source(linted, path, settings)
            break
        except ConfigError as e:
            message = str(e)
            if message.startswith(path + ":"):
                message = message[len(path) + 1:]
            m = _DIRECTIVE_LINE.match(message)
            line = int(m.group(1)) if m else 0
            problems.append((line, message[m.end():].strip() if m else message))
            # Same length, so every span stays where it was.
            if m and line >= 1:
                lines = linted.split("\n")
                if line <= len(lines) and "ppme-lint:" in lines[line - 1]:
                    lines[line - 1] = lines[line - 1].replace("ppme-lint:", "ppme-lint ")
                    linted = "\n".join(lines)
                    continue
            linted = linted.replace("ppme-lint:", "ppme-lint ")
        except Exception as e:  # noqa: BLE001 - a bug outside the passes must not kill the server
            result = LintResult(path, [InternalError(FILE_START, where="ppme-lsp",
                                                     error=f"{type(e).__name__}: {e}")], [], text, None)
            break
    if result is None:
        result = LintResult(path, [], [], text, None)
    return Analysis(text, path, version, result, problems, encoding)


# ------------------------------------------------------------------ diagnostics


def _lsp_diagnostic(d: Diagnostic, lm: LineMap) -> lsp.Diagnostic:
    tags = [lsp.DiagnosticTag.Unnecessary] if d.name.startswith("unused") else None
    return lsp.Diagnostic(
        range=lm.range(d.span),
        message=d.message,
        severity=_SEVERITY.get(d.severity, lsp.DiagnosticSeverity.Error),
        code=d.code,
        source=SOURCE,
        tags=tags,
    )


def lsp_diagnostics(a: Analysis) -> list[lsp.Diagnostic]:
    """The document's findings as LSP diagnostics (same codes, spans, messages as
    ``ppme-lint``), plus the file's bad ``# ppme-lint:`` directives."""
    if a._lsp_diags is None:
        out = [_lsp_diagnostic(d, a.linemap) for d in a.diagnostics]
        for line, message in a.problems:
            start = a.linemap.position(max(line, 1), 1)
            end = a.linemap.position(max(line, 1), 10**9)
            out.append(lsp.Diagnostic(range=lsp.Range(start, end), message=message,
                                      severity=lsp.DiagnosticSeverity.Error, source="ppme-lint"))
        a._lsp_diags = out
    return a._lsp_diags


# ------------------------------------------------------------------ helpers


def _snippet(a: Analysis, span: ir.Span, limit: int = 80) -> str:
    if not span.line:
        return ""
    start = a.linemap.offset(span.line, span.col)
    end = a.linemap.offset(span.end_line, span.end_col)
    text = " ".join(a.text[start:end].split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _declared_unit(a: Analysis, node) -> str:
    spec = getattr(node, "type", None)
    unit = getattr(spec, "unit", None) if isinstance(spec, ir.TypeSpec) else None
    return _snippet(a, unit.span) if unit is not None and unit.span.line else ""


def _symbol_dim(a: Analysis, sym):
    """The symbol's inferred dimension, when it has one."""
    from .. import symbols as S

    if sym.kind in (S.PARTICLE_VAR, S.SET, S.NLIST, S.DOMAIN, S.BUILTIN, S.UNIT, S.EXTERN):
        return None
    if sym.node is not None and sym.node.ann.get("dim") is not None:
        return sym.node.ann["dim"]
    facts = a.ctx.facts.get("units") if a.ctx is not None else None
    if not isinstance(facts, dict):
        return None
    if sym.kind == S.PARAM:
        return facts.get("params", {}).get(sym.name)
    if sym.kind == S.PROPERTY:
        return facts.get("properties", {}).get(sym.owner or "", {}).get(sym.name)
    if sym.kind == S.CONTACT:
        return facts.get("contacts", {}).get(sym.name)
    return None


def _containing(a: Analysis, line: int, col: int) -> list[Diagnostic]:
    return [d for d in a.diagnostics if d.span.line and d.span.contains(line, col)]


def rule_doc(code: str) -> str:
    rule = RULES.get(code)
    return textwrap.dedent(rule.doc).strip() if rule is not None and rule.doc else ""


def _accuracy_lines(d: Diagnostic) -> list[str]:
    """The figures an accuracy finding carries (``A`` family: error bits and cost)."""
    data = d.data or {}
    out = []
    if "bits" in data:
        after = data.get("after")
        out.append(f"error: {float(data['bits']):.1f} bits" +
                   (f" → {float(after):.1f} bits" if after is not None else ""))
    if data.get("cost_before") is not None:
        cost = f"cost: {data['cost_before']}"
        if data.get("cost_after") is not None:
            cost += f" → {data['cost_after']}"
        out.append(cost)
    if data.get("rewrite"):
        out.append(f"rewrite: `{data['rewrite']}`")
    if data.get("ranges"):
        out.append(f"over: {data['ranges']}")
    return out


def _describe_accuracy(value) -> list[str]:
    """An ``ann["accuracy"]`` entry, whatever shape the accuracy pass gives it."""
    if isinstance(value, dict):
        return [f"{k}: {v}" for k, v in value.items()]
    fields = [f for f in ("bits_before", "bits_after", "cost_before", "cost_after", "rewrite")
              if hasattr(value, f)]
    if fields:
        return [f"{f.replace('_', ' ')}: {getattr(value, f)}" for f in fields]
    return [str(value)]


# ------------------------------------------------------------------ hover


def hover(a: Analysis, line: int, col: int) -> lsp.Hover | None:
    """Type and inferred unit of the name or expression at (line, col) (1-based code
    points); an accuracy finding's figures; the documentation of the rules reported there."""
    parts: list[str] = []
    span: ir.Span | None = None

    table = a.table
    sym = table.symbol_at(line, col) if table is not None else None
    if sym is not None:
        header = f"**{sym.name}** — {sym.kind_word}"
        if sym.owner:
            header += f" of `{sym.owner}`"
        parts.append(header)
        detail = []
        if sym.type is not None:
            detail.append(f"type: `{sym.type}`")
        dim = _symbol_dim(a, sym)
        if dim is not None:
            declared = _declared_unit(a, sym.node)
            detail.append(f"unit: `{dim}`" + (f" (declared `{declared}`)" if declared and declared != str(dim) else ""))
        if sym.builtin is not None and getattr(sym.builtin, "doc", ""):
            detail.append(str(sym.builtin.doc))
        doc = getattr(sym.node, "doc", None)
        if doc:
            detail.append(f"“{doc}”")
        parts.extend(detail)
        for sp in [sym.span, *sym.refs]:
            if sp.line and sp.contains(line, col):
                span = sp
                break

    program = a.program
    if program is not None:
        chain = ir.node_at(program, line, col)
        expr = next((n for n in reversed(chain) if isinstance(n, ir.Expr)
                     and ("type" in n.ann or "dim" in n.ann)), None)
        if expr is not None and not (sym is not None and isinstance(expr, (ir.Name,))):
            text = _snippet(a, expr.span)
            items = []
            if expr.ann.get("type") is not None:
                items.append(f"type: `{expr.ann['type']}`")
            if expr.ann.get("dim") is not None:
                items.append(f"unit: `{expr.ann['dim']}`")
            if items:
                if parts:
                    parts.append("---")
                parts.append(f"`{text}`" if text else "expression")
                parts.extend(items)
                span = span or expr.span
        for n in reversed(chain):
            if "accuracy" in n.ann:
                parts.append("---")
                parts.append("**accuracy**")
                parts.extend(_describe_accuracy(n.ann["accuracy"]))
                break

    for d in _containing(a, line, col):
        parts.append("---")
        parts.append(f"**{d.code}** `{d.name}` ({d.severity}): {d.message}")
        if d.code.startswith("A"):
            parts.extend(_accuracy_lines(d))
        doc = rule_doc(d.code)
        if doc:
            parts.append(doc)
        span = span or d.span

    if not parts:
        return None
    return lsp.Hover(
        contents=lsp.MarkupContent(kind=lsp.MarkupKind.Markdown, value="\n\n".join(parts)),
        range=a.linemap.range(span) if span is not None and span.line else None,
    )


# ------------------------------------------------------------------ code actions


def _text_edits(a: Analysis, edits) -> list[lsp.TextEdit]:
    return [lsp.TextEdit(range=a.linemap.range(e.span), new_text=e.new_text) for e in edits]


def _overlaps(r: lsp.Range, s: lsp.Range) -> bool:
    return (r.start.line, r.start.character) <= (s.end.line, s.end.character) and \
        (s.start.line, s.start.character) <= (r.end.line, r.end.character)


def _noqa_edit(a: Analysis, d: Diagnostic) -> lsp.TextEdit | None:
    """The edit that adds ``d.code`` to the ``# noqa`` of its line."""
    from .. import noqa

    if not d.span.line or d.span.line > len(a.linemap.lines):
        return None
    text = a.linemap._line(d.span.line - 1)
    existing = noqa.parse_line(text)
    if existing is noqa.ALL or (existing and d.code in existing):
        return None
    end = a.linemap.position(d.span.line, len(text) + 1)
    if existing:
        # "# noqa: U001" -> "# noqa: U001, L002": insert after the directive's last code
        start = noqa.comment_start(text)
        upper = text.upper()
        end_of_codes = max(upper.find(c, start) + len(c) for c in existing if upper.find(c, start) >= 0)
        pos = a.linemap.position(d.span.line, end_of_codes + 1)
        return lsp.TextEdit(range=lsp.Range(pos, pos), new_text=f", {d.code}")
    return lsp.TextEdit(range=lsp.Range(end, end), new_text=f"  # noqa: {d.code}")


def fix_all_text(a: Analysis, settings) -> str | None:
    """The text after every safe fix, exactly as ``ppme-lint --fix`` would write it
    (fix rounds until nothing applies); None when nothing changes."""
    from ..cli.lint import fix_source

    try:
        _, new_text, _, _ = fix_source(a.text, a.path, settings)
    except ConfigError:
        return None
    return new_text


def _minimal_edit(a: Analysis, new_text: str) -> lsp.TextEdit:
    """One edit replacing only the part of the text that changed."""
    old = a.text
    start = 0
    limit = min(len(old), len(new_text))
    while start < limit and old[start] == new_text[start]:
        start += 1
    end_old, end_new = len(old), len(new_text)
    while end_old > start and end_new > start and old[end_old - 1] == new_text[end_new - 1]:
        end_old -= 1
        end_new -= 1

    def pos(offset: int) -> lsp.Position:
        line = old.count("\n", 0, offset)
        line_start = old.rfind("\n", 0, offset) + 1
        return a.linemap.position(line + 1, offset - line_start + 1)

    return lsp.TextEdit(range=lsp.Range(pos(start), pos(end_old)), new_text=new_text[start:end_new])


def code_actions(a: Analysis, uri: str, rng: lsp.Range, only=None, settings=None) -> list[lsp.CodeAction]:
    """Quick fixes of the findings that touch ``rng`` (each fix of each finding, and a
    ``# noqa`` for it), and a "fix all" source action applying every safe fix."""
    wanted = [str(k) for k in only] if only else None

    def allowed(kind: str) -> bool:
        return wanted is None or any(kind == w or kind.startswith(w + ".") for w in wanted)

    actions: list[lsp.CodeAction] = []
    if allowed(lsp.CodeActionKind.QuickFix):
        for d, ld in zip(a.diagnostics, lsp_diagnostics(a)):
            if not _overlaps(ld.range, rng):
                continue
            for i, fix in enumerate(d.fixes):
                actions.append(lsp.CodeAction(
                    title=f"{fix.title} ({d.code})",
                    kind=lsp.CodeActionKind.QuickFix,
                    diagnostics=[ld],
                    is_preferred=fix.safe and i == 0,
                    edit=lsp.WorkspaceEdit(changes={uri: _text_edits(a, fix.edits)}),
                ))
            edit = _noqa_edit(a, d)
            if edit is not None:
                actions.append(lsp.CodeAction(
                    title=f"Silence {d.code} on this line (# noqa)",
                    kind=lsp.CodeActionKind.QuickFix,
                    diagnostics=[ld],
                    edit=lsp.WorkspaceEdit(changes={uri: [edit]}),
                ))
    from ..fixes import safe_fix

    if settings is not None and (allowed(FIX_ALL_KIND) or allowed(lsp.CodeActionKind.QuickFix)) \
            and any(safe_fix(d) for d in a.diagnostics):
        new_text = fix_all_text(a, settings)
        if new_text is not None and new_text != a.text:
            n = sum(1 for d in a.diagnostics if safe_fix(d))
            actions.append(lsp.CodeAction(
                title=f"Fix all safely fixable ppme findings ({n})",
                kind=FIX_ALL_KIND,
                edit=lsp.WorkspaceEdit(changes={uri: [_minimal_edit(a, new_text)]}),
            ))
    return actions


# ------------------------------------------------------------------ symbols


def _decl_symbols(a: Analysis) -> dict[int, object]:
    table = a.table
    if table is None:
        return {}
    return {id(s.node): s for s in table.symbols if s.node is not None}


def _doc_symbol(a: Analysis, name: str, kind, node, by_node, detail=None, children=None):
    rng = a.linemap.range(node.span)
    sym = by_node.get(id(node))
    sel = a.linemap.range(sym.span) if sym is not None and sym.span.line else rng
    if not (_within(sel, rng)):
        sel = rng
    return lsp.DocumentSymbol(name=name or "?", kind=kind, range=rng, selection_range=sel,
                              detail=detail or None, children=children or None)


def _within(inner: lsp.Range, outer: lsp.Range) -> bool:
    return (outer.start.line, outer.start.character) <= (inner.start.line, inner.start.character) \
        and (inner.end.line, inner.end.character) <= (outer.end.line, outer.end.character)


def document_symbols(a: Analysis) -> list[lsp.DocumentSymbol]:
    """Params, units, domains, particle sets (with their properties), neighbour lists,
    contact variables, externs, and the init and timeloop blocks."""
    program = a.program
    if program is None:
        return []
    by_node = _decl_symbols(a)
    K = lsp.SymbolKind
    out = []
    for d in program.decls:
        if not d.span.line:
            continue
        if isinstance(d, ir.ModuleDecl):
            out.append(_doc_symbol(a, d.name, K.Module, d, by_node, d.doc))
        elif isinstance(d, ir.UnitDef):
            out.append(_doc_symbol(a, d.name, K.Constant, d, by_node, "unit"))
        elif isinstance(d, ir.Param):
            sym = by_node.get(id(d))
            dim = _symbol_dim(a, sym) if sym is not None else None
            detail = " ".join(x for x in (str(sym.type) if sym is not None and sym.type else "",
                                          str(dim) if dim is not None else "") if x)
            out.append(_doc_symbol(a, d.name, K.Constant, d, by_node, detail))
        elif isinstance(d, ir.Domain):
            out.append(_doc_symbol(a, d.name, K.Namespace, d, by_node, "domain"))
        elif isinstance(d, ir.ParticleSet):
            children = []
            for p in d.props:
                if p.span.line:
                    sym = by_node.get(id(p))
                    dim = _symbol_dim(a, sym) if sym is not None else None
                    detail = " ".join(x for x in (str(sym.type) if sym is not None and sym.type else "",
                                                  str(dim) if dim is not None else "") if x)
                    children.append(_doc_symbol(a, p.name, K.Field, p, by_node, detail))
            out.append(_doc_symbol(a, d.name, K.Class, d, by_node,
                                   "particles" + (" (immobile)" if d.immobile else ""), children))
        elif isinstance(d, ir.Neighbours):
            out.append(_doc_symbol(a, d.name, K.Struct, d, by_node, "neighbours of " + ", ".join(d.sets)))
        elif isinstance(d, ir.Contact):
            out.append(_doc_symbol(a, d.name, K.Variable, d, by_node, f"contact on {d.nlist}"))
        elif isinstance(d, ir.Extern):
            out.append(_doc_symbol(a, d.name, K.Function, d, by_node, f"extern from {d.module}"))
        elif isinstance(d, ir.Init):
            out.append(_doc_symbol(a, "init", K.Event, d, by_node))
        elif isinstance(d, ir.Timeloop):
            out.append(_doc_symbol(a, "timeloop", K.Event, d, by_node))
    return out


# ------------------------------------------------------------------ definition, references


def definition(a: Analysis, uri: str, line: int, col: int) -> lsp.Location | None:
    table = a.table
    sym = table.symbol_at(line, col) if table is not None else None
    if sym is None or not sym.span.line:
        return None
    return lsp.Location(uri=uri, range=a.linemap.range(sym.span))


def references(a: Analysis, uri: str, line: int, col: int, include_declaration: bool = True) -> list[lsp.Location]:
    table = a.table
    sym = table.symbol_at(line, col) if table is not None else None
    if sym is None:
        return []
    spans = ([sym.span] if include_declaration and sym.span.line else []) + [s for s in sym.refs if s.line]
    seen, out = set(), []
    for s in spans:
        key = (s.line, s.col, s.end_line, s.end_col)
        if key not in seen:
            seen.add(key)
            out.append(lsp.Location(uri=uri, range=a.linemap.range(s)))
    return out


# ------------------------------------------------------------------ completion

_ATTR_BEFORE = re.compile(r"([^\W\d]\w*)\s*\.\s*(\w*)$")
_FOREACH = re.compile(r"^\s*foreach\s+([^\W\d]\w*)\s+in\s+(?:neighbours\s*\(\s*([^\W\d]\w*)\s*(?:,\s*([^\W\d]\w*))?\s*\)|([^\W\d]\w*))")
_REDUCTION = re.compile(r"for\s+([^\W\d]\w*)\s+in\s+([^\W\d]\w*)")


def _sets_from_text(a_text_lines: list[str], line: int, var: str, table) -> tuple[str, ...]:
    """The sets ``var`` ranges over, read from the ``foreach`` lines above ``line``: the
    fallback while the block being typed does not parse."""
    for number in range(min(line, len(a_text_lines)), 0, -1):
        text = a_text_lines[number - 1]
        m = _FOREACH.match(text)
        if m and m.group(1) == var:
            if m.group(4):
                return (m.group(4),)
            of, nlist = m.group(2), m.group(3)
            lists = [s for s in table.of_kind("nlist")] if table is not None else []
            if nlist:
                chosen = [s for s in lists if s.name == nlist]
            else:
                owner = _sets_from_text(a_text_lines, number - 1, of, table)
                chosen = [s for s in lists if s.sets and s.sets[0] in owner]
            sets: list[str] = []
            for s in chosen:
                sets += [x for x in s.sets if x not in sets]
            return tuple(sets)
    m = None
    for m in _REDUCTION.finditer(a_text_lines[line - 1] if 0 < line <= len(a_text_lines) else ""):
        if m.group(1) == var:
            return (m.group(2),)
    return ()


def _nearest_declared(table, name: str, line: int):
    best = None
    for sym in table.symbols:
        if sym.name == name and sym.span.line and sym.span.line <= line:
            if best is None or (sym.span.line, sym.span.col) > (best.span.line, best.span.col):
                best = sym
    return best


def _property_items(table, sets) -> list[lsp.CompletionItem]:
    items = []
    for name in table.properties_of(sets):
        sym = table.property(sets[0], name)
        detail = str(sym.type) if sym is not None and sym.type is not None else ""
        dim = sym.node.ann.get("dim") if sym is not None and sym.node is not None else None
        if dim is not None:
            detail += f" {dim}"
        doc = getattr(sym.node, "doc", None) if sym is not None else None
        items.append(lsp.CompletionItem(label=name, kind=lsp.CompletionItemKind.Field,
                                        detail=detail.strip() or None, documentation=doc or None))
    return items


def completion(a: Analysis, line: int, col: int, fallback: Analysis | None = None) -> list[lsp.CompletionItem]:
    """After ``p.``: the properties of the set(s) ``p`` ranges over (every set's, for a
    neighbour ``q`` of several sets: only those they all have); after a vector's ``.``,
    its components. ``fallback`` is the last analysis whose symbol table was complete,
    used while the block being typed does not parse."""
    from .. import symbols as S

    lines = a.linemap.lines
    if not (1 <= line <= len(lines)):
        return []
    prefix = a.linemap._line(line - 1)[: col - 1]
    m = _ATTR_BEFORE.search(prefix)
    if m is None:
        return []
    var = m.group(1)
    var_col = m.start(1) + 1
    for cand in (a, fallback):
        table = cand.table if cand is not None else None
        if table is None:
            continue
        scope = table.scope_at(line, var_col)
        sym = scope.lookup(var) if scope is not None else None
        if sym is None or sym.kind == S.BUILTIN:
            # The block being typed did not parse (or the cursor is past the end of the
            # block it belonged to): the nearest declaration of the name above the cursor.
            sym = _nearest_declared(table, var, line) or sym
        if cand is not a and sym is None:
            continue
        if sym is not None and sym.kind == S.PARTICLE_VAR and sym.sets:
            return _property_items(table, sym.sets)
        if sym is not None and sym.type is not None and "vector" in str(sym.type):
            axes = table.dim or 3
            return [lsp.CompletionItem(label=c, kind=lsp.CompletionItemKind.Field, detail="component")
                    for c in ("x", "y", "z")[:axes]]
        sets = _sets_from_text(lines, line, var, table)
        if sets and all(s in table.properties for s in sets):
            return _property_items(table, sets)
    return []
