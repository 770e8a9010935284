"""SARIF 2.1.0 (the OASIS static-analysis format GitHub code scanning reads): one run with
the full rule table (every registered rule) and one result per finding, with regions and
the safe fixes. Columns are Unicode code points, as ppme's spans are."""

from __future__ import annotations

import inspect
import json
import os
from pathlib import Path
from urllib.parse import quote

from . import end, start

SCHEMA = "https://json.schemastore.org/sarif-2.1.0.json"
LEVEL = {"error": "error", "warning": "warning", "info": "note"}


def _doc(rule) -> str:
    return inspect.cleandoc(rule.doc or "") or rule.template or rule.name


def _first_paragraph(text: str) -> str:
    return " ".join(text.strip().split("\n\n", 1)[0].split())


def rule_descriptor(rule) -> dict:
    doc = _doc(rule)
    short = _first_paragraph(doc).split(". ")[0].rstrip(".") or rule.name
    return {
        "id": rule.code,
        "name": rule.name,
        "shortDescription": {"text": short},
        "fullDescription": {"text": _first_paragraph(doc)},
        "help": {"text": doc, "markdown": doc},
        "defaultConfiguration": {"level": LEVEL.get(rule.severity, "error")},
        "properties": {"severity": rule.severity},
    }


def _uri(path: str) -> tuple[str, str | None]:
    """An artifact URI: relative paths relative to %SRCROOT% (the working folder)."""
    posix = Path(path).as_posix()
    if os.path.isabs(path):
        return Path(path).as_uri(), None
    return quote(posix), "%SRCROOT%"


def _region(line: int, col: int, end_line: int, end_col: int) -> dict:
    return {"startLine": line, "startColumn": col, "endLine": end_line, "endColumn": end_col}


def _location(path: str) -> dict:
    uri, base = _uri(path)
    loc = {"uri": uri}
    if base:
        loc["uriBaseId"] = base
    return loc


def result(path: str, d, rule_index: int) -> dict:
    line, col = start(d)
    end_line, end_col = end(d)
    out = {
        "ruleId": d.code,
        "ruleIndex": rule_index,
        "level": LEVEL.get(d.severity, "error"),
        "message": {"text": d.message},
        "locations": [
            {
                "physicalLocation": {
                    "artifactLocation": _location(path),
                    "region": _region(line, col, end_line, end_col),
                }
            }
        ],
    }
    fixes = [
        {
            "description": {"text": f.title},
            "artifactChanges": [
                {
                    "artifactLocation": _location(path),
                    "replacements": [
                        {
                            "deletedRegion": _region(
                                max(e.span.line, 1), max(e.span.col, 1),
                                max(e.span.end_line, 1), max(e.span.end_col, 1),
                            ),
                            "insertedContent": {"text": e.new_text},
                        }
                        for e in f.edits
                    ],
                }
            ],
        }
        for f in d.fixes
        if f.safe and f.edits
    ]
    if fixes:
        out["fixes"] = fixes
    return out


def document(reports, rules=None) -> dict:
    from .. import __version__

    if rules is None:
        from ..diagnostics import all_rules

        rules = all_rules()
    descriptors = [rule_descriptor(r) for r in rules]
    index = {r["id"]: i for i, r in enumerate(descriptors)}
    results = []
    for rep in reports:
        for d in rep.diagnostics:
            if d.code not in index:  # a rule the registry does not know (defensive)
                index[d.code] = len(descriptors)
                descriptors.append(
                    {
                        "id": d.code,
                        "name": d.name,
                        "shortDescription": {"text": d.name or d.code},
                        "fullDescription": {"text": d.name or d.code},
                        "help": {"text": d.name or d.code},
                        "defaultConfiguration": {"level": LEVEL.get(d.severity, "error")},
                    }
                )
            results.append(result(rep.path, d, index[d.code]))
    return {
        "$schema": SCHEMA,
        "version": "2.1.0",
        "runs": [
            {
                "tool": {
                    "driver": {
                        "name": "ppme-lint",
                        "version": __version__,
                        "semanticVersion": __version__,
                        "rules": descriptors,
                    }
                },
                "originalUriBaseIds": {"%SRCROOT%": {"uri": Path.cwd().as_uri() + "/"}},
                "columnKind": "unicodeCodePoints",
                "results": results,
            }
        ],
    }


def render(reports) -> str:
    return json.dumps(document(reports), indent=2, ensure_ascii=False) + "\n"
