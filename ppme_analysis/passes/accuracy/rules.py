"""The rewrite database: loading, validating and applying the rules in ``rules/``.

A rule file holds one rule per line (see ``rules/README.md``)::

    name: pattern => replacement
    name: pattern => replacement  if condition
    name: pattern <=> replacement                 # both directions

Patterns use the ``--expr`` syntax; every name is a pattern variable except ``PI`` and
``E``. Rules are validated at load: both sides parse, the replacement and the condition
use only the pattern's variables, and names are unique. A rule is an identity of real
numbers wherever its condition holds; the search does not trust conditions blindly (it
measures every candidate against the oracle), but the tests prove every rule.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from .expr import COMPARES, LOGIC, OPS, ExprError, free_vars, parse, size, substitute


class RuleError(ValueError):
    def __init__(self, path: str, line: int, message: str):
        super().__init__(f"{path}:{line}: {message}")
        self.path, self.line = path, line


@dataclass(frozen=True)
class RewriteRule:
    name: str
    lhs: tuple
    rhs: tuple
    cond: tuple | None
    source: str  # file:line
    group: str  # the file's stem: algebra, fractions, ...

    @property
    def shrinks(self) -> bool:
        """Strictly smaller right side: safe to apply to a fixpoint (the simplifier)."""
        return size(self.rhs) < size(self.lhs)

    def text(self) -> str:
        from .expr import to_source

        s = f"{to_source(self.lhs)} => {to_source(self.rhs)}"
        return s + (f"  if {to_source(self.cond)}" if self.cond else "")


def rules_dir() -> Path:
    import ppme_analysis

    here = Path(ppme_analysis.__file__).parent.parent / "rules"
    if here.is_dir() and any(here.glob("*.rules")):
        return here
    return Path(str(importlib.resources.files("ppme_rules")))


def _pattern(text: str, path: str, line: int) -> tuple:
    try:
        e = parse(text, consts=False)
    except ExprError as exc:
        raise RuleError(path, line, f"cannot parse {text!r}: {exc}") from None
    return substitute(e, {"PI": ("const", "PI"), "E": ("const", "E")})


def _check_ops(e, path, line):
    op = e[0]
    if op in ("num", "var", "const"):
        return
    if op not in OPS and op not in COMPARES and op not in LOGIC and op != "if":
        raise RuleError(path, line, f"unknown operation {op}")
    for a in e[1:]:
        _check_ops(a, path, line)


def parse_rules(text: str, path: str = "<rules>") -> list[RewriteRule]:
    group = Path(path).stem
    out: list[RewriteRule] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, body = line.partition(":")
        name = name.strip()
        if not sep or not name or " " in name:
            raise RuleError(path, lineno, "expected 'name: pattern => replacement'")
        cond_text = None
        if " if " in body:
            body, cond_text = body.split(" if ", 1)
        both = "<=>" in body
        parts = body.split("<=>" if both else "=>")
        if len(parts) != 2:
            raise RuleError(path, lineno, "expected exactly one '=>' or '<=>'")
        lhs = _pattern(parts[0], path, lineno)
        rhs = _pattern(parts[1], path, lineno)
        cond = _pattern(cond_text, path, lineno) if cond_text else None
        for e in (lhs, rhs) + ((cond,) if cond else ()):
            _check_ops(e, path, lineno)
        pairs = [(name, lhs, rhs)] + ([(name + "-rev", rhs, lhs)] if both else [])
        for nm, left, right in pairs:
            if left[0] == "var":
                raise RuleError(path, lineno, f"{nm}: a pattern cannot be a bare variable")
            lv = set(free_vars(left))
            extra = set(free_vars(right)) - lv
            if cond is not None:
                extra |= set(free_vars(cond)) - set(free_vars(lhs)) - set(free_vars(rhs))
            if extra:
                raise RuleError(path, lineno, f"{nm}: variables {sorted(extra)} are not bound "
                                "by the pattern")
            out.append(RewriteRule(nm, left, right, cond, f"{path}:{lineno}", group))
    return out


@lru_cache(maxsize=4)
def load_rules(directory: str | None = None) -> tuple[RewriteRule, ...]:
    """Every rule of every ``*.rules`` file, validated; names must be unique."""
    d = Path(directory) if directory else rules_dir()
    rules: list[RewriteRule] = []
    seen: dict[str, str] = {}
    for f in sorted(d.glob("*.rules")):
        for r in parse_rules(f.read_text(encoding="utf-8"), str(f)):
            if r.name in seen:
                raise RuleError(str(f), int(r.source.rsplit(":", 1)[1]),
                                f"rule name {r.name} already used at {seen[r.name]}")
            seen[r.name] = r.source
            rules.append(r)
    return tuple(rules)


# --------------------------------------------------------------------------- matching


def match(pat, term, env: dict) -> dict | None:
    """Bindings that make ``pat`` equal ``term`` (extending ``env``), or None."""
    op = pat[0]
    if op == "var":
        bound = env.get(pat[1])
        if bound is None:
            env = dict(env)
            env[pat[1]] = term
            return env
        return env if bound == term else None
    if op != term[0] or len(pat) != len(term):
        return None
    if op in ("num", "const"):
        return env if pat[1] == term[1] else None
    for p, t in zip(pat[1:], term[1:]):
        env = match(p, t, env)
        if env is None:
            return None
    return env


def by_root(rules) -> dict[str, list[RewriteRule]]:
    idx: dict[str, list[RewriteRule]] = {}
    for r in rules:
        idx.setdefault(r.lhs[0], []).append(r)
    return idx


def apply_at_root(term, index: dict) -> list[tuple[str, tuple]]:
    """(rule name, result) for every rule whose pattern matches ``term`` at its root."""
    out = []
    for r in index.get(term[0], ()):
        env = match(r.lhs, term, {})
        if env is not None:
            if r.cond is not None and _surely_false(substitute(r.cond, env)):
                continue
            out.append((r.name, substitute(r.rhs, env)))
    return out


def _surely_false(cond) -> bool:
    # Conditions on constants are decided here; any other condition is left to the
    # oracle-measured error (a rewrite that is wrong on the samples never wins).
    if free_vars(cond):
        return False
    try:
        from .oracle import Invalid, exact

        return not exact(cond, {})
    except (Invalid, KeyError, TypeError):
        return True
