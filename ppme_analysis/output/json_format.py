"""A JSON list of findings, each ``Diagnostic.to_dict()`` plus its ``filename``."""

from __future__ import annotations

import json

from . import end, start


def item(path: str, d) -> dict:
    out = {"filename": path}
    out.update(d.to_dict())
    line, col = start(d)
    end_line, end_col = end(d)
    out["location"] = {"line": line, "column": col}
    out["end_location"] = {"line": end_line, "column": end_col}
    if d.pass_name:
        out["pass"] = d.pass_name
    return out


def render(reports) -> str:
    return json.dumps([item(r.path, d) for r in reports for d in r.diagnostics], indent=2, ensure_ascii=False) + "\n"


def statistics(reports) -> str:
    counts: dict[str, dict] = {}
    for r in reports:
        for d in r.diagnostics:
            counts.setdefault(d.code, {"code": d.code, "name": d.name, "count": 0})["count"] += 1
    rows = sorted(counts.values(), key=lambda c: (-c["count"], c["code"]))
    return json.dumps(rows, indent=2) + "\n"
