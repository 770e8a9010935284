"""``path:line:col: CODE message``, one finding a line (ruff's concise format)."""

from __future__ import annotations

from . import start


def line(path: str, d) -> str:
    ln, col = start(d)
    # A message must stay on its line: the format is parsed line by line by editors.
    message = d.message.replace("\r", " ").replace("\n", " ")
    return f"{path}:{ln}:{col}: {d.code} {message}"


def render(reports) -> str:
    return "".join(line(r.path, d) + "\n" for r in reports for d in r.diagnostics)


def statistics(reports) -> str:
    """Count per code, most frequent first, ruff style: ``  3  U001  unit-mismatch``."""
    counts: dict[str, list] = {}
    for r in reports:
        for d in r.diagnostics:
            counts.setdefault(d.code, [0, d.name])[0] += 1
    if not counts:
        return ""
    rows = sorted(counts.items(), key=lambda kv: (-kv[1][0], kv[0]))
    width = max(len(str(n)) for _, (n, _) in rows)
    code_width = max(len(c) for c in counts)
    return "".join(
        f"{n:>{width + 2}}  {code:<{code_width}}  {name}\n" for code, (n, name) in rows
    )
