"""Mutation fuzzing of the front end: >= 10,000 damaged inputs through the pipeline's parse
stage. None may raise; every diagnostic must carry a code and a position inside the text.

Inputs are the examples' items (and, less often, whole examples) with random damage:
deleted, duplicated or swapped spans, inserted tokens, stray bytes, NULs, bad UTF-8,
re-indentation, truncation. A fixed seed keeps failures reproducible; the failing input
is shown in the assertion message.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

from ppme_analysis import ir
from ppme_analysis.diagnostics import RULES
from ppme_analysis.passes.parse import decode_source
from ppme_analysis.pipeline import check

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [p.read_text(encoding="utf-8") for p in sorted((ROOT / "examples").glob("*.ppme"))]

# fragments that make interesting damage: brackets, operators, layout, keywords, notation
FRAGMENTS = [
    "(", ")", "[", "]", ":", ",", "=", "+=", "-", "*", "/", "^", "**", "²", "⁻¹", "∇²", "∇", "∇·",
    "∂", "√", "·", "×", "≤", "≠", '"', "#", "\n", "\n    ", "    ", "\t", "\r", "\x00", ".", ".5",
    "1e999", "1e-4", " [m/s^2]", " [", "if ", "else", "elif x:", "for ", " in ", "not ", "and",
    "let ", "foreach p in c:", "param ", "domain ", "particles ", "timeloop step dt for 1:",
    "init:", "x", "box", "step", "sum(", "count(p in c)", "d(U)/dt = ", "∂U/∂t = ", "γ", "\ufeff",
    "$", "@", ";", "\\", "'", "{", "}",
]


def _pieces(src: str) -> list[str]:
    lines = src.split("\n")
    starts = [i for i, ln in enumerate(lines) if ln and ln[0] not in " \t#"]
    return ["\n".join(lines[a:b]) for a, b in zip(starts, starts[1:] + [len(lines)])]


PIECES = [p for s in SOURCES for p in _pieces(s)]


def _mutate(rng: random.Random, text: str) -> bytes | str:
    for _ in range(rng.randint(1, 4)):
        n = len(text)
        i = rng.randint(0, n)
        j = min(n, i + rng.randint(0, 12))
        op = rng.randrange(8)
        if op == 0:
            text = text[:i] + text[j:]
        elif op == 1:
            text = text[:i] + rng.choice(FRAGMENTS) + text[i:]
        elif op == 2:
            text = text[:i] + text[i:j] * rng.randint(2, 5) + text[i:]
        elif op == 3 and n > 1:
            k = rng.randint(0, n - 1)
            chars = list(text)
            chars[i % n], chars[k] = chars[k], chars[i % n]
            text = "".join(chars)
        elif op == 4:
            text = text[: rng.randint(0, n)]
        elif op == 5:
            text = text[:i] + chr(rng.randrange(0x20, 0x3000)) + text[j:]
        elif op == 6:  # re-indent a line
            text = text.replace("\n    ", "\n" + " " * rng.choice((0, 2, 3, 5, 8)), 1)
        else:
            text = text[:i] + rng.choice(FRAGMENTS) * rng.randint(1, 60) + text[i:]
    data = text.encode("utf-8")
    r = rng.random()
    if r < 0.05:
        k = rng.randint(0, len(data))
        return data[:k] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 4))) + data[k:]
    if r < 0.08:
        return text.encode("latin-1", "replace")
    if r < 0.10:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 80)))
    return data if r < 0.5 else text


def _check_one(data):
    ctx = check(data, stop_after="parse")
    text = decode_source(data)[0]
    nlines = text.count("\n") + 1
    for d in ctx.diagnostics:
        assert d.code in RULES and d.code.startswith("P") and d.name and d.message, d
        assert "internal parser error" not in d.message, d.message
        sp = d.span
        assert 1 <= sp.line <= nlines and sp.col >= 1, d
        assert (sp.line, sp.col) <= (sp.end_line, sp.end_col) and sp.end_line <= nlines, d
    if ctx.program is not None:
        for node in ctx.program.walk():
            sp = node.span
            assert sp is not ir.NOSPAN and 1 <= sp.line <= sp.end_line <= nlines, node
    return ctx


def test_mutation_fuzz_ten_thousand_inputs():
    rng = random.Random(20261213)
    start = time.perf_counter()
    n = 0
    with_errors = 0
    while n < 10_000:
        base = rng.choice(SOURCES) if rng.random() < 0.02 else rng.choice(PIECES)
        data = _mutate(rng, base)
        try:
            ctx = _check_one(data)
        except AssertionError as e:
            raise AssertionError(f"input {data!r}: {e}") from None
        except Exception as e:  # pragma: no cover - the point of the test
            raise AssertionError(f"input {data!r} raised {type(e).__name__}: {e}") from e
        with_errors += bool(ctx.diagnostics)
        n += 1
    elapsed = time.perf_counter() - start
    # the damage must really produce errors most of the time, or the test tests nothing
    assert with_errors > n // 2
    assert elapsed < 120, f"{n} inputs took {elapsed:.1f} s"
