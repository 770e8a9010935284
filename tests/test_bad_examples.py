"""The examples/bad harness (docs/architecture.md, "Bad examples").

Every ``examples/bad/<CODE>_<name>.ppme`` has one deliberate mistake; the lines that must be
reported end with ``# expect: CODE`` (or ``# expect: U001, T002``). Linting the file must
report exactly that set of (line, code): errors and warnings, plus info codes that an
expect comment names (selecting a code explicitly shows its info findings, and an ``A``
code makes the accuracy pass run). Every registered rule has a bad example, and the
example scenes have no findings at all.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ppme_analysis import diagnostics
from ppme_analysis.cli import lint
from ppme_analysis.config import Layer

ROOT = Path(__file__).resolve().parent.parent
BAD = ROOT / "examples" / "bad"
SCENES = sorted((ROOT / "examples").glob("*.ppme"))
BAD_FILES = sorted(BAD.glob("*.ppme"))

EXPECT = re.compile(r"#\s*expect:\s*([A-Z]+[0-9]+(?:\s*,\s*[A-Z]+[0-9]+)*)\s*$")
FILE_NAME = re.compile(r"^([A-Z][0-9]{3})_[A-Za-z0-9_-]+\.ppme$")

# Rules that no program can trigger on purpose, with the reason.
NO_BAD_EXAMPLE = {
    lint.InternalError.code: "reports a bug in ppme itself, not in the program",
    "A002": "ppme-opt's error for its own command-line input (--expr, --fpcore), not a program's",
    "P007": "needs a file over 5 MB; see tests/test_parser.py::test_too_large_file_is_not_parsed",
}


def expectations(path: Path) -> set[tuple[int, str]]:
    out = set()
    # errors="replace": a bad example may hold invalid UTF-8 on purpose (P005)
    text = path.read_bytes().decode("utf-8", "replace")
    for number, line in enumerate(text.split("\n"), start=1):
        m = EXPECT.search(line)
        if m:
            out |= {(number, c.strip()) for c in m.group(1).split(",")}
    return out


def lint_as_harness(path: Path, expected_codes: set[str]):
    """What ppme-lint reports for the file with the expected codes also selected: their
    info findings are shown, and the pass that reports each runs (an A code runs the
    accuracy pass, a G code the code generator)."""
    if any(c.startswith("G") for c in expected_codes):
        # code-generation findings come from the compile pipeline (ppme compile / run),
        # which the linter stops before
        from ppme_analysis import pipeline

        return pipeline.check(path.read_bytes(), str(path), stop_after=pipeline.STOP_COMPILE,
                              skip=("accuracy",))
    settings = lint.settings_for(str(path), cli=Layer(extend_select=tuple(sorted(expected_codes))))
    return lint.lint_source(path.read_bytes(), str(path), settings)


def test_there_are_bad_examples():
    assert BAD_FILES, "examples/bad/ has no programs"


@pytest.mark.parametrize("path", BAD_FILES, ids=lambda p: p.name)
def test_bad_example_reports_exactly_its_expectations(path):
    m = FILE_NAME.match(path.name)
    assert m, f"{path.name}: bad examples are named <CODE>_<name>.ppme"
    expected = expectations(path)
    assert expected, f"{path.name}: no `# expect: CODE` comment"
    codes = {c for _, c in expected}
    assert m.group(1) in codes, f"{path.name}: the file's code {m.group(1)} is not expected in it"
    known = set(diagnostics.RULES) | {r.code for r in diagnostics.all_rules()}
    assert codes <= known, f"unknown codes in expect comments: {sorted(codes - known)}"
    result = lint_as_harness(path, codes)
    reported = {(d.span.line, d.code) for d in result.diagnostics}
    details = "\n".join(f"  {d.span.line}:{d.span.col} {d.code} {d.message}" for d in result.diagnostics)
    assert reported == expected, f"{path.name}: reported\n{details}"


def test_every_rule_has_a_bad_example():
    covered = set()
    for path in BAD_FILES:
        covered |= {c for _, c in expectations(path)}
    rules = [r.code for r in diagnostics.all_rules()]
    missing = [c for c in rules if c not in covered and c not in NO_BAD_EXAMPLE]
    assert rules, "no rules registered"
    assert missing == [], f"rules without a bad example in examples/bad/: {missing}"


def test_there_are_three_scenes():
    assert [p.name for p in SCENES] == ["dem_avalanche.ppme", "gray_scott.ppme", "lennard_jones.ppme"]


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_example_scene_has_no_findings(path):
    """Not even info findings: every rule fires on its bad example and on no scene."""
    settings = lint.settings_for(str(path), show_info=True)
    result = lint.lint_source(path.read_bytes(), str(path), settings)
    assert [f"{d.span.line}:{d.span.col} {d.code} {d.message}" for d in result.diagnostics] == []


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_example_scene_has_no_accuracy_findings(path):
    settings = lint.settings_for(str(path), cli=Layer(extend_select=("A",)), show_info=True)
    result = lint.lint_source(path.read_bytes(), str(path), settings)
    assert [f"{d.span.line}:{d.span.col} {d.code} {d.message}" for d in result.diagnostics] == []


def test_safe_fixes_remove_their_findings_and_add_none(tmp_path):
    """``ppme-lint --fix`` on a copy of every bad example with a safe fix: what had a fix
    is gone, the findings without one remain, and no new finding (a syntax error, say)
    appears."""
    from collections import Counter

    from ppme_analysis.fixes import safe_fix

    fixed_files, problems = 0, []
    for path in BAD_FILES:
        codes = {c for _, c in expectations(path)}
        before = lint_as_harness(path, codes).diagnostics
        if not any(safe_fix(d) for d in before):
            continue
        copy = tmp_path / path.name
        copy.write_bytes(path.read_bytes())
        settings = lint.settings_for(str(copy), cli=Layer(extend_select=tuple(sorted(codes))))
        result, new_text, n_fixed, _ = lint.fix_source(copy.read_bytes(), str(copy), settings)
        after = Counter(d.code for d in result.diagnostics)
        unfixable = Counter(d.code for d in before if not safe_fix(d))
        if new_text is None or n_fixed < sum(1 for d in before if safe_fix(d)) or after - unfixable:
            problems.append(f"{path.name}: fixed {n_fixed}, after the fix {dict(after)}, expected at most {dict(unfixable)}")
        fixed_files += 1
    assert problems == []
    assert fixed_files > 0, "no bad example has a safe fix"
