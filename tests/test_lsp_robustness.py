"""ppme-lsp robustness, through the server's analysis functions (the stdio connection is
tested on a sample in tests/test_lsp.py): every prefix of each example, cut at every line
and at 200 random characters, gives diagnostics with codes and valid ranges, not an
exception; and the position conversion is checked against Python's own encoders."""

from __future__ import annotations

import pathlib
import random

import pytest
from lsprotocol import types as lsp

from ppme_analysis.cli.lint import lint_source, settings_for
from ppme_analysis.ir import Span
from ppme_analysis.lsp import analysis as A
from ppme_analysis.lsp.positions import LineMap

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
SCENES = sorted(EXAMPLES.glob("*.ppme"))


def _cuts(text: str, seed: int) -> list[int]:
    lines = text.split("\n")
    at_lines = [len("\n".join(lines[:i])) for i in range(len(lines) + 1)]
    rnd = random.Random(seed)
    return at_lines + [rnd.randrange(len(text) + 1) for _ in range(200)]


def _check_ranges(diags, text: str) -> None:
    lines = text.split("\n")
    for d in diags:
        assert d.code and isinstance(d.code, str), d
        assert d.message
        r = d.range
        assert 0 <= r.start.line < len(lines) and 0 <= r.end.line < len(lines), d
        assert (r.start.line, r.start.character) <= (r.end.line, r.end.character), d
        assert r.end.character <= len(lines[r.end.line].encode("utf-16-le")) // 2, d


@pytest.mark.parametrize("scene", SCENES, ids=lambda p: p.stem)
def test_every_prefix_gives_diagnostics(scene: pathlib.Path):
    text = scene.read_text(encoding="utf-8")
    settings = settings_for(str(scene))
    rnd = random.Random(scene.stem)
    for i, cut in enumerate(_cuts(text, seed=len(text))):
        prefix = text[:cut]
        a = A.analyse(prefix, str(scene), settings)
        diags = A.lsp_diagnostics(a)
        _check_ranges(diags, prefix)
        # A pass that raised shows up as P900 (the linter survives it); none may.
        assert not [d.message for d in a.diagnostics if d.code == "P900"], cut
        # The requests an editor sends while typing must answer, whatever the text.
        lm = LineMap(prefix)
        end = lm.position(10**6, 1)
        for pos in (end, lsp.Position(rnd.randrange(end.line + 1), rnd.randrange(40))):
            line, col = a.linemap.ppme_position(pos)
            A.hover(a, line, col)
            A.completion(a, line, col)
            A.definition(a, "file:///x.ppme", line, col)
            A.references(a, "file:///x.ppme", line, col)
        A.document_symbols(a)
        if i % 25 == 0:  # code actions run the fixer too: a sample
            A.code_actions(a, "file:///x.ppme", lsp.Range(lsp.Position(0, 0), end), None, settings)
        if i % 10 == 0:  # the same findings as ppme-lint
            want = lint_source(prefix, str(scene), settings).diagnostics
            assert [(d.code, d.message) for d in want] == [(d.code, d.message) for d in diags]


def test_bad_examples_cut_at_a_few_lines():
    """The bad examples too (a sample of cuts each, to keep the suite fast)."""
    for path in sorted((EXAMPLES / "bad").glob("*.ppme")):
        # One bad example is deliberately not UTF-8; an editor sends what it decoded.
        text = path.read_bytes().decode("utf-8", "replace")
        lines = text.split("\n")
        settings = settings_for(str(path))
        for k in range(1, 5):
            cut = len("\n".join(lines[: len(lines) * k // 4]))
            a = A.analyse(text[:cut], str(path), settings)
            _check_ranges(A.lsp_diagnostics(a), text[:cut])
            assert not [d for d in a.diagnostics if d.code == "P900"], (path.name, cut)
            A.document_symbols(a)


def test_bad_directive_is_reported_and_the_rest_still_checked():
    text = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    text = "# ppme-lint: extend-select = NOPE9\n" + text
    a = A.analyse(text, "bad.ppme", settings_for("bad.ppme"))
    diags = A.lsp_diagnostics(a)
    assert [(d.code, d.range.start.line) for d in diags if d.code] == [("L002", 4)]
    problem = [d for d in diags if not d.code]
    assert len(problem) == 1 and problem[0].range.start.line == 0 and "NOPE9" in problem[0].message


SAMPLE = "param γn: [1/s] = 3 \"𝜈 and ∇²U\" # é\n  x𝜈y = 1\r\nlast"


@pytest.mark.parametrize("encoding,codec", [("utf-16", "utf-16-le"), ("utf-8", "utf-8"), ("utf-32", "utf-32-le")])
def test_positions_agree_with_python_encoders(encoding, codec):
    width = {"utf-16-le": 2, "utf-8": 1, "utf-32-le": 4}[codec]
    lm = LineMap(SAMPLE, encoding)
    for li, line in enumerate(SAMPLE.split("\n")):
        body = line[:-1] if line.endswith("\r") else line
        for col in range(1, len(body) + 2):
            want = len(body[: col - 1].encode(codec)) // width
            pos = lm.position(li + 1, col)
            assert pos == lsp.Position(li, want)
            assert lm.ppme_position(pos) == (li + 1, col)  # round trip
    # A span converts both ends; a span past the end of the text is clamped to it.
    r = lm.range(Span(1, 7, 1, 9))
    assert (r.start.character, r.end.character) == (6, 8 if encoding != "utf-8" else 9)  # γ is two UTF-8 bytes
    assert lm.range(Span(9, 1, 9, 5)).start == lsp.Position(2, 4)


def test_position_inside_a_surrogate_pair_lands_on_its_character():
    lm = LineMap("a𝜈b", "utf-16")
    assert lm.ppme_position(lsp.Position(0, 2)) == (1, 2)  # between the two halves of 𝜈
    assert lm.ppme_position(lsp.Position(0, 3)) == (1, 3)  # b
