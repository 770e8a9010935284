"""Diagnostics: the findings every pass reports, in one shape for every tool.

Each kind of finding is a tiny class (as in pyflakes' ``messages.py``) with a stable
``code`` (family letter + three digits), a kebab-case ``name``, a ``severity``, a message
``template`` and ``doc`` (the rule's documentation, with a bad and a fixed example).
Defining the class registers the rule. A pass reports ``Rule(span, **args)``; the
``Diagnostic`` it returns carries the code, span, message and optional fixes.

Families:
  P  syntax and input (parser)          N  names and scopes (resolve)
  T  types (types)                      U  units and dimensions (units)
  O  redundant operator applications    S  numerical stability
  L  liveness                           A  floating-point accuracy
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from .ir import NOSPAN, Span

ERROR, WARNING, INFO = "error", "warning", "info"
SEVERITIES = (ERROR, WARNING, INFO)

RULES: dict[str, type["Rule"]] = {}


@dataclass(frozen=True)
class TextEdit:
    """Replace the text in ``span`` (1-based, end column exclusive) by ``new_text``."""

    span: Span
    new_text: str


@dataclass(frozen=True)
class Fix:
    title: str
    edits: tuple[TextEdit, ...]
    safe: bool = True  # only safe fixes are applied by ``ppme-lint --fix``


@dataclass
class Diagnostic:
    code: str
    name: str
    severity: str
    span: Span
    message: str
    fixes: tuple[Fix, ...] = ()
    pass_name: str = ""
    data: dict = field(default_factory=dict)  # structured extras (figures, units)

    def sort_key(self):
        return (self.span.line, self.span.col, self.code)

    def to_dict(self) -> dict:
        return {
            "code": self.code,
            "name": self.name,
            "severity": self.severity,
            "message": self.message,
            "location": {"line": self.span.line, "column": self.span.col},
            "end_location": {"line": self.span.end_line, "column": self.span.end_col},
            "fixes": [
                {
                    "title": f.title,
                    "safe": f.safe,
                    "edits": [
                        {
                            "location": {"line": e.span.line, "column": e.span.col},
                            "end_location": {"line": e.span.end_line, "column": e.span.end_col},
                            "content": e.new_text,
                        }
                        for e in f.edits
                    ],
                }
                for f in self.fixes
            ],
        }


class Rule:
    """Base of every diagnostic kind. Subclasses set code, name, severity, template, doc."""

    code: ClassVar[str] = ""
    name: ClassVar[str] = ""
    severity: ClassVar[str] = ERROR
    template: ClassVar[str] = ""
    doc: ClassVar[str] = ""

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if cls.code:
            other = RULES.get(cls.code)
            if other is not None and other.__qualname__ != cls.__qualname__:
                raise ValueError(f"diagnostic code {cls.code} used twice: {other} and {cls}")
            RULES[cls.code] = cls

    def __new__(cls, span: Span | None = None, *, fixes=(), data=None, severity=None, **args):
        return Diagnostic(
            code=cls.code,
            name=cls.name,
            severity=severity or cls.severity,
            span=span or NOSPAN,
            message=cls.template.format(**args),
            fixes=tuple(fixes),
            data=dict(data or {}, **{k: v for k, v in args.items() if _plain(v)}),
        )


def _plain(v) -> bool:
    return isinstance(v, (str, int, float, bool)) or v is None


def rule(code: str) -> type[Rule]:
    return RULES[code]


def all_rules() -> list[type[Rule]]:
    _load_all_passes()
    return [RULES[c] for c in sorted(RULES)]


def _load_all_passes() -> None:
    # Rules are defined next to the pass that reports them; importing the passes
    # registers them all (for docs, SARIF rule tables and --select validation).
    from . import passes

    passes.load_all()
