"""ppme-lint: selection, noqa, configuration, fixes, output formats, exit codes.

Most tests drive the real command line (``lint.main``) over a stand-in pipeline whose
findings follow from the text (each word ``bad`` is a Z001 error with a fix to ``good``,
``warn`` a Z002 warning, ``note`` a Z003 info, ``loss`` an A999 warning from the accuracy
stage), so the expected output can be written down independently of the real passes.
Tests at the end run the real pipeline and the installed console scripts.
"""

from __future__ import annotations

import io
import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import ppme_analysis
from ppme_analysis import diagnostics, passes, pipeline
from ppme_analysis.cli import lint, main as ppme_main
from ppme_analysis.config import (
    ALL,
    ConfigError,
    ConfigResolver,
    Layer,
    LintConfig,
    RuleSelection,
    is_excluded,
    parse_lint_table,
    per_file_ignores,
    split_codes,
    validate_selectors,
)
from ppme_analysis.diagnostics import ERROR, INFO, WARNING, Diagnostic, Fix, Rule, TextEdit
from ppme_analysis.fixes import EditError, apply_edits, apply_fixes, unified_diff, write_atomic
from ppme_analysis.ir import Span
from ppme_analysis import noqa
from ppme_analysis.output import FileReport, github, json_format, sarif, text

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = Path(sys.executable).parent


# ------------------------------------------------------------------ stand-in rules


class _BadWord(Rule):
    code, name, severity = "Z001", "bad-word", ERROR
    template = "found {word!r}"
    doc = "Z001: a test rule.\n\nFires on the word bad."


class _WarnWord(Rule):
    code, name, severity = "Z002", "warn-word", WARNING
    template = "found warn"
    doc = "Z002: a test rule."


class _NoteWord(Rule):
    code, name, severity = "Z003", "note-word", INFO
    template = "found note"
    doc = "Z003: a test rule."


class _LossWord(Rule):
    __module__ = "ppme_analysis.passes.accuracy"  # as if the accuracy pass defined it
    code, name, severity = "A999", "loss-word", WARNING
    template = "loses bits"
    doc = "A999: a test rule of the accuracy family."


FAKE_RULES = (_BadWord, _WarnWord, _NoteWord, _LossWord)
for _cls in FAKE_RULES:  # registered only while a test runs (see the fixture)
    diagnostics.RULES.pop(_cls.code, None)


def _words(line_no: int, line: str, word: str):
    for m in re.finditer(rf"\b{word}\b", line):
        yield Span(line_no, m.start() + 1, line_no, m.end() + 1)


def fake_check(calls):
    def check(source, path="<string>", config=None, stop_after=pipeline.STOP_LINT, skip=()):
        text_ = source.decode("utf-8", "replace") if isinstance(source, bytes) else source
        text_ = text_.removeprefix("\ufeff")
        calls.append(stop_after)
        ctx = passes.Context(source=text_, path=path, config=dict(config or {}))
        for n, line in enumerate(text_.split("\n"), start=1):
            if "boom" in line:
                raise RuntimeError("the stand-in pass exploded")
            for span in _words(n, line, "bad"):
                ctx.report(_BadWord(span, word="bad", fixes=[Fix("use good", (TextEdit(span, "good"),))]))
            for word, other in (("flip", "flop"), ("flop", "flip")):  # fixes that undo each other
                for span in _words(n, line, word):
                    ctx.report(_BadWord(span, word=word, fixes=[Fix(f"use {other}", (TextEdit(span, other),))]))
            for span in _words(n, line, "warn"):
                ctx.report(_WarnWord(span))
            for span in _words(n, line, "note"):
                ctx.report(_NoteWord(span))
            if stop_after == pipeline.STOP_ALL:
                for span in _words(n, line, "loss"):
                    ctx.report(_LossWord(span))
        ctx.diagnostics.sort(key=Diagnostic.sort_key)
        return ctx

    return check


@pytest.fixture
def fake(monkeypatch):
    for cls in FAKE_RULES:
        monkeypatch.setitem(diagnostics.RULES, cls.code, cls)
    calls: list[str] = []
    monkeypatch.setattr(pipeline, "check", fake_check(calls))
    return calls


def run_lint(capsys, *argv, stdin: bytes | None = None, monkeypatch=None):
    if stdin is not None:
        monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(stdin), encoding="utf-8"))
    rc = lint.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def diag(code="Z001", line=1, col=1, end_line=None, end_col=None, severity=ERROR, fixes=(), message="m", name="n"):
    span = Span(line, col, end_line or line, end_col or col + 1)
    return Diagnostic(code=code, name=name, severity=severity, span=span, message=message, fixes=tuple(fixes))


# ------------------------------------------------------------------ noqa


@pytest.mark.parametrize(
    "line, expected",
    [
        ("let x = 1", None),
        ("let x = 1  # noqa", noqa.ALL),
        ("let x = 1  # NOQA", noqa.ALL),
        ("let x = 1  #noqa:U001", frozenset({"U001"})),
        ("let x = 1  # noqa: U001, T002", frozenset({"U001", "T002"})),
        ("let x = 1  # noqa: U001 T002", frozenset({"U001", "T002"})),
        ("let x = 1  # (4)  # noqa: L001", frozenset({"L001"})),
        ("let x = 1  # noqa:", None),  # no usable code: silences nothing
        ('print c (U) to "# noqa"', None),  # inside a string: not a comment
        ('param a = 1 "say \\" # noqa" # noqa: N001', frozenset({"N001"})),
    ],
)
def test_noqa_directive_of_a_line(line, expected):
    assert noqa.parse_line(line) == expected


def test_noqa_silences_only_named_codes_on_the_start_line():
    source = "a\nb  # noqa: Z001\nc  # noqa\nd\n"
    ds = [diag("Z001", 2), diag("Z002", 2), diag("Z002", 3), diag("Z001", 4), diag("Z001", 1, end_line=2)]
    kept, silenced = noqa.split(ds, source)
    assert [(d.code, d.span.line) for d in kept] == [("Z002", 2), ("Z001", 4), ("Z001", 1)]
    assert [(d.code, d.span.line) for d in silenced] == [("Z001", 2), ("Z002", 3)]


# ------------------------------------------------------------------ rule selection


def sel(*layers, show_info=False):
    return RuleSelection(list(layers), show_info=show_info)


def test_default_selection_reports_errors_and_warnings_not_info():
    s = sel()
    assert s.enabled("U001", ERROR) and s.enabled("L001", WARNING)
    assert not s.enabled("U009", INFO)
    assert sel(show_info=True).enabled("U009", INFO)


def test_more_specific_selector_wins_within_a_layer():
    s = sel(Layer(select=("U",), ignore=("U001",)))
    assert not s.enabled("U001") and s.enabled("U002") and not s.enabled("T001")
    s = sel(Layer(select=("U001",), ignore=("U",)))
    assert s.enabled("U001") and not s.enabled("U002")
    s = sel(Layer(select=("U00",), ignore=("U00",)))  # a tie: ignore wins
    assert not s.enabled("U001")


def test_layers_select_starts_over_and_extend_select_adds():
    config = Layer(select=("U",), ignore=("U001",))
    assert sel(config, Layer(select=("U001",))).enabled("U001")
    assert not sel(config, Layer(select=("U001",))).enabled("U002")
    s = sel(config, Layer(extend_select=("T001",)))
    assert s.enabled("T001") and s.enabled("U002") and not s.enabled("T002") and not s.enabled("U001")
    s = sel(config, Layer(ignore=("U002",)))
    assert not s.enabled("U002") and s.enabled("U003")


def test_info_needs_explicit_selection_ALL_is_not_explicit():
    assert not sel(Layer(select=(ALL,))).enabled("U009", INFO)
    assert sel(Layer(select=("U009",))).enabled("U009", INFO)
    assert sel(Layer(extend_select=("U",))).enabled("U009", INFO)
    assert not sel(Layer(select=(ALL,), ignore=("U",))).enabled("U001")


def test_accuracy_runs_only_when_an_A_code_is_selected():
    assert not sel().explicitly_selects_family("A")
    assert not sel(Layer(select=(ALL,))).explicitly_selects_family("A")
    assert sel(Layer(extend_select=("A001",))).explicitly_selects_family("A")
    assert sel(Layer(select=("A",))).explicitly_selects_family("A")


def test_selector_validation_and_lists():
    known = ["U001", "U002", "T001"]
    assert validate_selectors(["U", "U00", "U001", "ALL", "T"], known) == []
    assert validate_selectors(["U003", "X", "T0011"], known) == ["U003", "X", "T0011"]
    assert split_codes(["U001,T", " L ,", "A"]) == ["U001", "T", "L", "A"]


# ------------------------------------------------------------------ configuration


def test_lint_table_keys_and_errors():
    cfg = parse_lint_table(
        {"select": ["U"], "extend-select": "A", "ignore": [], "per-file-ignores": {"bad/*": ["L"]},
         "exclude": ["gen"], "show_info": True}
    )
    assert cfg.select == ["U"] and cfg.extend_select == ["A"] and cfg.per_file_ignores == {"bad/*": ["L"]}
    assert cfg.exclude == ["gen"] and cfg.show_info is True
    for table, message in [
        ({"selct": ["U"]}, "unknown key `selct`"),
        ({"select": [1]}, "`select` must be a list of strings"),
        ({"show-info": "yes"}, "must be true or false"),
        ({"per-file-ignores": ["x"]}, "must be a table"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse_lint_table(table)


def test_nearest_pyproject_with_a_lint_table(tmp_path):
    (tmp_path / "pyproject.toml").write_text('[tool.ppme.lint]\nselect = ["U"]\n')
    sub = tmp_path / "sub"
    (sub / "deeper").mkdir(parents=True)
    (sub / "pyproject.toml").write_text('[project]\nname = "x"\n')  # no [tool.ppme.lint]: skipped
    other = tmp_path / "other"
    other.mkdir()
    (other / "pyproject.toml").write_text('[tool.ppme.lint]\nignore = ["T"]\n')
    r = ConfigResolver()
    cfg = r.for_path(sub / "deeper" / "a.ppme")
    assert cfg.select == ["U"] and cfg.root == tmp_path
    cfg = r.for_path(other / "b.ppme")
    assert cfg.select is None and cfg.ignore == ["T"] and cfg.root == other
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "pyproject.toml").write_text("[tool.ppme.lint\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        r.for_path(tmp_path / "broken" / "c.ppme")


def test_exclude_and_per_file_ignores_patterns(tmp_path):
    cfg = LintConfig(exclude=["generated", "old/*.ppme"], per_file_ignores={"examples/bad/*": ["L", "U001"], "*.tmp.ppme": ["T"]},
                     root=tmp_path)
    assert is_excluded(tmp_path / "a" / "generated" / "x.ppme", cfg)
    assert is_excluded(tmp_path / "old" / "x.ppme", cfg)
    assert not is_excluded(tmp_path / "a" / "old" / "x.ppme", cfg)  # relative to the root
    assert not is_excluded(tmp_path / "new" / "x.ppme", cfg)
    assert per_file_ignores(tmp_path / "examples" / "bad" / "U001_x.ppme", cfg) == ["L", "U001"]
    assert per_file_ignores(tmp_path / "w" / "a.tmp.ppme", cfg) == ["T"]
    assert per_file_ignores(tmp_path / "examples" / "a.ppme", cfg) == []


# ------------------------------------------------------------------ fixes


def edit(line, col, end_line, end_col, new):
    return TextEdit(Span(line, col, end_line, end_col), new)


def test_edits_count_columns_in_code_points():
    src = "let δ = 2 R - r\nlet ω² = 1\n"
    col_r = src.index("R") + 1  # δ is one code point although two bytes in UTF-8
    assert apply_edits(src, [edit(1, col_r, 1, col_r + 1, "Rg")]) == "let δ = 2 Rg - r\nlet ω² = 1\n"
    # two edits on different lines, and a deletion across the line break
    assert apply_edits(src, [edit(2, 5, 2, 7, "w2"), edit(1, 1, 1, 4, "var")]) == "var δ = 2 R - r\nlet w2 = 1\n"
    assert apply_edits(src, [edit(1, 16, 2, 1, " ")]) == "let δ = 2 R - r let ω² = 1\n"


def test_edits_past_the_line_end_stop_before_the_line_break():
    src = "a = 1\r\nb = 2\r\n"
    assert apply_edits(src, [edit(1, 6, 1, 99, "  # x")]) == "a = 1  # x\r\nb = 2\r\n"
    assert apply_edits(src, [edit(9, 1, 9, 1, "c = 3\n")]) == src + "c = 3\n"


def test_overlapping_edits_are_refused():
    with pytest.raises(EditError):
        apply_edits("abcdef", [edit(1, 1, 1, 4, "x"), edit(1, 3, 1, 5, "y")])
    with pytest.raises(EditError):
        apply_edits("abcdef", [edit(1, 2, 1, 2, "x"), edit(1, 2, 1, 2, "y")])
    with pytest.raises(EditError):
        apply_edits("abcdef", [edit(1, 4, 1, 2, "x")])
    # touching ranges do not overlap
    assert apply_edits("abcdef", [edit(1, 1, 1, 3, "X"), edit(1, 3, 1, 5, "Y")]) == "XYef"


def test_apply_fixes_takes_safe_non_colliding_fixes_in_order():
    src = "alpha beta gamma\n"
    first = diag("Z001", 1, 1, end_col=11, fixes=[Fix("f1", (edit(1, 1, 1, 11, "AB"),))])
    colliding = diag("Z001", 1, 7, end_col=17, fixes=[Fix("f2", (edit(1, 7, 1, 17, "BG"),))])
    unsafe = diag("Z002", 1, 12, fixes=[Fix("f3", (edit(1, 12, 1, 17, "G"),), safe=False)])
    later = diag("Z003", 1, 17, fixes=[Fix("f4", (edit(1, 17, 1, 17, "!"),))])
    new, fixed = apply_fixes(src, [later, colliding, unsafe, first])
    assert new == "AB gamma!\n"
    assert fixed == [first, later]


def test_write_atomic_keeps_mode_and_symlinks(tmp_path):
    target = tmp_path / "prog.ppme"
    target.write_bytes(b"old\n")
    os.chmod(target, 0o640)
    link = tmp_path / "link.ppme"
    link.symlink_to(target)
    write_atomic(link, "new δ\n".encode())
    assert link.is_symlink() and target.read_text(encoding="utf-8") == "new δ\n"
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.ppme", "prog.ppme"]  # no temp file left


def test_unified_diff_marks_a_missing_final_newline():
    d = unified_diff("a\nb", "a\nc", "x.ppme")
    assert d.splitlines() == [
        "--- a/x.ppme", "+++ b/x.ppme", "@@ -1,2 +1,2 @@", " a", "-b",
        "\\ No newline at end of file", "+c", "\\ No newline at end of file",
    ]


# ------------------------------------------------------------------ output formats


def reports():
    d1 = diag("Z001", 3, 5, end_col=8, message="found 'bad'", name="bad-word",
              fixes=[Fix("use good", (edit(3, 5, 3, 8, "good"),))])
    d2 = diag("Z002", 7, 1, end_col=5, severity=WARNING, message="50% done, a:b\nsecond line", name="warn-word")
    d3 = diag("Z001", 1, 2, end_col=5, message="found 'bad'", name="bad-word")
    return [FileReport("dir/a.ppme", [d1, d2]), FileReport("b.ppme", [d3])]


def test_text_format_is_ruff_style():
    assert text.render(reports()).splitlines() == [
        "dir/a.ppme:3:5: Z001 found 'bad'",
        "dir/a.ppme:7:1: Z002 50% done, a:b second line",
        "b.ppme:1:2: Z001 found 'bad'",
    ]
    assert text.statistics(reports()) == "  2  Z001  bad-word\n  1  Z002  warn-word\n"


def test_json_format():
    items = json.loads(json_format.render(reports()))
    assert [(i["filename"], i["code"], i["location"]["line"], i["location"]["column"]) for i in items] == [
        ("dir/a.ppme", "Z001", 3, 5), ("dir/a.ppme", "Z002", 7, 1), ("b.ppme", "Z001", 1, 2)]
    assert items[0]["end_location"] == {"line": 3, "column": 8}
    assert items[0]["fixes"][0]["edits"][0]["content"] == "good"


def test_sarif_document(fake):
    doc = json.loads(sarif.render(reports()))
    assert doc["version"] == "2.1.0" and "sarif-2.1.0" in doc["$schema"]
    run = doc["runs"][0]
    assert run["columnKind"] == "unicodeCodePoints"
    rules = run["tool"]["driver"]["rules"]
    ids = [r["id"] for r in rules]
    assert {"Z001", "Z002", "P900"} <= set(ids) and ids == sorted(ids)
    for r in rules:
        assert r["name"] and r["shortDescription"]["text"] and r["fullDescription"]["text"] and r["help"]["text"]
        assert r["defaultConfiguration"]["level"] in ("error", "warning", "note")
    z3 = rules[ids.index("Z003")]
    assert z3["defaultConfiguration"]["level"] == "note"
    res = run["results"]
    assert [(r["ruleId"], r["level"]) for r in res] == [("Z001", "error"), ("Z002", "warning"), ("Z001", "error")]
    assert all(rules[r["ruleIndex"]]["id"] == r["ruleId"] for r in res)
    loc = res[0]["locations"][0]["physicalLocation"]
    assert loc["artifactLocation"] == {"uri": "dir/a.ppme", "uriBaseId": "%SRCROOT%"}
    assert loc["region"] == {"startLine": 3, "startColumn": 5, "endLine": 3, "endColumn": 8}
    rep = res[0]["fixes"][0]["artifactChanges"][0]["replacements"][0]
    assert rep["insertedContent"]["text"] == "good" and rep["deletedRegion"]["startColumn"] == 5


def test_github_annotations_escape_their_fields():
    lines = github.render(reports()).splitlines()
    assert lines[0] == "::error file=dir/a.ppme,line=3,col=5,endLine=3,endColumn=8,title=Z001::found 'bad'"
    assert lines[1] == "::warning file=dir/a.ppme,line=7,col=1,endLine=7,endColumn=5,title=Z002::50%25 done, a:b%0Asecond line"
    assert github.line("a,b:c.ppme", diag(severity=INFO)).startswith("::notice file=a%2Cb%3Ac.ppme,")


# ------------------------------------------------------------------ the command line (stand-in pipeline)


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """A project folder with its own (empty) configuration, as the working folder."""
    (tmp_path / "pyproject.toml").write_text("[tool.ppme.lint]\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_clean_file_exits_0(fake, tree, capsys):
    (tree / "ok.ppme").write_text("module ok\n")
    rc, out, err = run_lint(capsys, "ok.ppme")
    assert (rc, out, err) == (0, "All checks passed!\n", "")


def test_findings_exit_1_in_ruff_format(fake, tree, capsys):
    (tree / "p.ppme").write_text("x = bad\n  warn and bad\nnote\n")
    rc, out, _ = run_lint(capsys, "p.ppme")
    assert rc == 1
    assert out.splitlines() == [
        "p.ppme:1:5: Z001 found 'bad'",
        "p.ppme:2:3: Z002 found warn",
        "p.ppme:2:12: Z001 found 'bad'",
        "Found 3 findings.",
        "[*] 2 fixable with `ppme-lint --fix`.",
    ]
    assert run_lint(capsys, "--exit-zero", "p.ppme")[0] == 0
    assert run_lint(capsys, "-q", "p.ppme")[1].splitlines()[-1] == "p.ppme:2:12: Z001 found 'bad'"


def test_select_ignore_and_info(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\nwarn\nnote\n")
    codes = lambda out: re.findall(r":\d+:\d+: (\w+) ", out)  # noqa: E731
    assert codes(run_lint(capsys, "--ignore", "Z001", "p.ppme")[1]) == ["Z002"]
    assert codes(run_lint(capsys, "--select", "Z002", "p.ppme")[1]) == ["Z002"]
    assert codes(run_lint(capsys, "--select", "Z", "--ignore", "Z00", "--extend-select", "Z001", "p.ppme")[1]) == ["Z001"]
    assert codes(run_lint(capsys, "--show-info", "p.ppme")[1]) == ["Z001", "Z002", "Z003"]
    rc, out, _ = run_lint(capsys, "--select", "Z003", "p.ppme")
    assert codes(out) == ["Z003"] and rc == 0  # info findings never fail a run
    rc, _, err = run_lint(capsys, "--select", "Z009,Q", "p.ppme")
    assert rc == 2 and "unknown rule selectors: Z009, Q" in err
    assert run_lint(capsys, "--select", "z001", "p.ppme")[0] == 2


def test_accuracy_stage_only_when_an_A_code_is_selected(fake, tree, capsys):
    (tree / "p.ppme").write_text("loss\n")
    assert run_lint(capsys, "p.ppme")[0] == 0 and fake[-1] == pipeline.STOP_LINT
    rc, out, _ = run_lint(capsys, "--extend-select", "A", "p.ppme")
    assert rc == 1 and fake[-1] == pipeline.STOP_ALL and "p.ppme:1:1: A999 loses bits" in out


def test_noqa_on_the_command_line(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad warn  # noqa: Z001\nbad  # noqa\nbad warn # noqa: Z002\n")
    rc, out, _ = run_lint(capsys, "-q", "p.ppme")
    assert out.splitlines() == ["p.ppme:1:5: Z002 found warn", "p.ppme:3:1: Z001 found 'bad'"]


def test_statistics(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad bad warn\nbad\n")
    rc, out, _ = run_lint(capsys, "--statistics", "p.ppme")
    assert rc == 1 and out == "  3  Z001  bad-word\n  1  Z002  warn-word\n"
    rows = json.loads(run_lint(capsys, "--statistics", "--output-format", "json", "p.ppme")[1])
    assert rows == [{"code": "Z001", "name": "bad-word", "count": 3}, {"code": "Z002", "name": "warn-word", "count": 1}]


def test_folders_recurse_for_ppme_files_and_honour_exclude(fake, tree, capsys):
    (tree / "pyproject.toml").write_text('[tool.ppme.lint]\nexclude = ["generated", "skip/*.ppme"]\n')
    for rel in ["a/one.ppme", "a/b/two.ppme", "a/generated/x.ppme", "skip/y.ppme", "a/.git/z.ppme", "a/notes.txt"]:
        (tree / rel).parent.mkdir(parents=True, exist_ok=True)
        (tree / rel).write_text("bad\n")
    rc, out, _ = run_lint(capsys, "-q", ".")
    assert rc == 1
    assert sorted(out.splitlines()) == ["a/b/two.ppme:1:1: Z001 found 'bad'", "a/one.ppme:1:1: Z001 found 'bad'"]
    # an excluded file named explicitly (as pre-commit does) is skipped too
    assert run_lint(capsys, "skip/y.ppme")[0] == 0
    # a file named explicitly is linted whatever its suffix
    assert run_lint(capsys, "-q", "a/notes.txt")[1] == "a/notes.txt:1:1: Z001 found 'bad'\n"


def test_missing_path_exits_2(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\n")
    rc, out, err = run_lint(capsys, "p.ppme", "nope.ppme")
    assert rc == 2 and out == "" and "path does not exist: nope.ppme" in err


def test_usage_errors_exit_2(fake, tree, capsys):
    with pytest.raises(SystemExit) as e:
        lint.main(["--output-format", "xml", "."])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        lint.main(["--fix", "--diff", "."])
    assert e.value.code == 2


def test_configuration_from_pyproject(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\nwarn\n")
    (tree / "bad").mkdir()
    (tree / "bad" / "q.ppme").write_text("bad\nwarn\n")
    (tree / "pyproject.toml").write_text('[tool.ppme.lint]\nignore = ["Z002"]\nper-file-ignores = { "bad/*" = ["Z001"] }\n')
    rc, out, _ = run_lint(capsys, "-q", "p.ppme", "bad/q.ppme")
    assert out.splitlines() == ["p.ppme:1:1: Z001 found 'bad'"]
    # the command line's --select starts over: the configured ignore no longer applies
    out = run_lint(capsys, "-q", "--select", "Z002", "p.ppme")[1]
    assert out.splitlines() == ["p.ppme:2:1: Z002 found warn"]
    (tree / "pyproject.toml").write_text('[tool.ppme.lint]\nignore = ["Z7"]\n')
    rc, _, err = run_lint(capsys, "p.ppme")
    assert rc == 2 and "pyproject.toml: unknown rule selector: Z7" in err
    (tree / "pyproject.toml").write_text('[tool.ppme.lint]\nignores = ["Z001"]\n')
    rc, _, err = run_lint(capsys, "p.ppme")
    assert rc == 2 and "unknown key `ignores`" in err and "Traceback" not in err
    (tree / "other.toml").write_text('select = ["Z002"]\n')
    assert run_lint(capsys, "-q", "--config", "other.toml", "p.ppme")[1] == "p.ppme:2:1: Z002 found warn\n"


def test_fix_rewrites_files_atomically_and_reports_what_remains(fake, tree, capsys):
    p = tree / "p.ppme"
    p.write_bytes("\ufeffδ = bad\r\nbad warn\r\n".encode())
    os.chmod(p, 0o600)
    rc, out, _ = run_lint(capsys, "--fix", "p.ppme")
    assert p.read_bytes() == "\ufeffδ = good\r\ngood warn\r\n".encode()  # BOM and CRLF kept
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert rc == 1 and out.splitlines() == ["p.ppme:2:6: Z002 found warn", "Found 3 findings (2 fixed, 1 remaining)."]
    q = tree / "q.ppme"
    q.write_text("bad\n")
    assert run_lint(capsys, "--fix", "q.ppme")[:2] == (0, "Found 1 finding (1 fixed, 0 remaining).\n")
    assert q.read_text() == "good\n"


def test_fix_leaves_undecodable_files_alone(fake, tree, capsys):
    p = tree / "p.ppme"
    p.write_bytes(b"bad \xff\n")
    rc, out, _ = run_lint(capsys, "--fix", "p.ppme")
    assert rc == 1 and p.read_bytes() == b"bad \xff\n" and "p.ppme:1:1: Z001" in out


def test_diff_prints_the_fixes_and_changes_nothing(fake, tree, capsys):
    p = tree / "p.ppme"
    p.write_text("keep\nbad\n")
    rc, out, err = run_lint(capsys, "--diff", "p.ppme")
    assert rc == 1 and p.read_text() == "keep\nbad\n"
    assert out.splitlines() == ["--- a/p.ppme", "+++ b/p.ppme", "@@ -1,2 +1,2 @@", " keep", "-bad", "+good"]
    assert "Would fix 1 finding." in err
    p.write_text("warn\n")
    assert run_lint(capsys, "--diff", "p.ppme")[:2] == (0, "")


def test_stdin(fake, tree, capsys, monkeypatch):
    rc, out, _ = run_lint(capsys, "-q", "--stdin-filename", "sub/x.ppme", "-", stdin=b"bad\n", monkeypatch=monkeypatch)
    assert (rc, out) == (1, "sub/x.ppme:1:1: Z001 found 'bad'\n")
    rc, out, _ = run_lint(capsys, "-q", "-", stdin=b"warn\n", monkeypatch=monkeypatch)
    assert (rc, out) == (1, "-:1:1: Z002 found warn\n")
    # --fix on standard input: the fixed program on stdout, what remains on stderr
    rc, out, err = run_lint(capsys, "-q", "--fix", "-", stdin=b"bad warn\n", monkeypatch=monkeypatch)
    assert (rc, out, err) == (1, "good warn\n", "-:1:6: Z002 found warn\n")


def test_formats_on_the_command_line(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\n")
    items = json.loads(run_lint(capsys, "--output-format", "json", "p.ppme")[1])
    assert [(i["filename"], i["code"]) for i in items] == [("p.ppme", "Z001")]
    doc = json.loads(run_lint(capsys, "--output-format", "sarif", "p.ppme")[1])
    assert [r["ruleId"] for r in doc["runs"][0]["results"]] == ["Z001"]
    gh = run_lint(capsys, "--output-format", "github", "p.ppme")[1]
    assert gh == "::error file=p.ppme,line=1,col=1,endLine=1,endColumn=4,title=Z001::found 'bad'\n"


def test_an_exception_in_the_pipeline_is_a_P900_finding(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\nboom\n")
    (tree / "q.ppme").write_text("bad\n")
    rc, out, err = run_lint(capsys, "-q", "p.ppme", "q.ppme")
    assert rc == 1 and "Traceback" not in out + err
    assert out.splitlines() == [
        "p.ppme:1:1: P900 internal error in the pipeline: RuntimeError: the stand-in pass exploded "
        "(a bug in ppme, not in this program; please report it)",
        "q.ppme:1:1: Z001 found 'bad'",
    ]


def test_a_failing_pass_is_reported_and_skipped_and_later_passes_still_run(monkeypatch, tree, capsys):
    """The real ``passes.run`` with three stand-in passes; the middle one raises."""
    monkeypatch.setattr(passes, "REGISTRY", {})
    monkeypatch.setattr(passes, "PIPELINE", ["parse", "explode", "after"])
    monkeypatch.setattr(pipeline, "STOP_LINT", "after")
    monkeypatch.setattr(pipeline, "decode", lambda data: (data.decode() if isinstance(data, bytes) else data, []))
    monkeypatch.setitem(diagnostics.RULES, "Z002", _WarnWord)

    class FakeParse(passes.Pass):
        name = "parse"  # the pipeline stops when the pass named parse builds no program

        def apply(self, ctx):
            ctx.program = object()

    class Explode(passes.Pass):
        name = "explode"

        def apply(self, ctx):
            raise KeyError("missing-annotation")

    class After(passes.Pass):
        name = "after"

        def apply(self, ctx):
            ctx.report(_WarnWord(Span(2, 3, 2, 7)))

    (tree / "p.ppme").write_text("line one\nline two\n")
    rc, out, err = run_lint(capsys, "-q", "p.ppme")
    assert rc == 1 and err == ""
    assert out.splitlines() == [
        "p.ppme:1:1: P900 internal error in pass 'explode': KeyError: 'missing-annotation' "
        "(a bug in ppme, not in this program; please report it)",
        "p.ppme:2:3: Z002 found warn",
    ]


def test_ppme_lint_subcommand_is_ppme_lint(fake, tree, capsys):
    (tree / "p.ppme").write_text("bad\n")
    assert ppme_main.main(["lint", "-q", "p.ppme"]) == 1
    assert capsys.readouterr().out == "p.ppme:1:1: Z001 found 'bad'\n"
    assert ppme_main.main(["lint", "--help"]) == 0
    assert "usage: ppme lint" in capsys.readouterr().out


def test_ppme_subcommand_with_a_missing_module_exits_2(monkeypatch, capsys):
    monkeypatch.setitem(ppme_main.COMMANDS, "run", ("ppme_analysis.cli.no_such_module", "run"))
    assert ppme_main.main(["run", "x.ppme"]) == 2
    err = capsys.readouterr().err
    assert "`ppme run` is not available" in err and "ppme_analysis.cli.no_such_module" in err
    assert ppme_main.main(["frobnicate"]) == 2
    assert ppme_main.main([]) == 2


def test_ppme_subcommand_passes_its_arguments(monkeypatch, capsys, tmp_path):
    mod = tmp_path / "fake_cmd_for_ppme.py"
    mod.write_text("import sys\ndef main():\n    print('args', sys.argv)\n    return 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(ppme_main.COMMANDS, "opt", ("fake_cmd_for_ppme", "opt"))
    assert ppme_main.main(["opt", "--accuracy", "f.ppme"]) == 3
    assert capsys.readouterr().out == "args ['ppme opt', '--accuracy', 'f.ppme']\n"


# ------------------------------------------------------------------ installed scripts and the real pipeline


def script(name: str) -> str:
    path = SCRIPTS / name
    return str(path) if path.exists() else name


def test_bad_flag_and_missing_path_exit_2_without_a_traceback(tmp_path):
    for argv in (["--no-such-flag", "examples"], ["does/not/exist.ppme"], ["--select"]):
        p = subprocess.run([script("ppme-lint"), *argv], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, argv
        assert "Traceback" not in p.stdout + p.stderr
    p = subprocess.run([script("ppme-lint"), "--version"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "ppme-lint 0.1.0"


def test_command_writes_all_of_a_large_output_before_it_exits(tmp_path):
    """ppme-lint ends with a hard exit (no collection of the IR at shutdown): everything
    it printed must still arrive through a pipe: 400 findings, then the summary."""
    params = "".join(f"param unused{i}: [s] = {i}\n" for i in range(400))
    (tmp_path / "many.ppme").write_text("module many\n" + params)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as usual
    for argv in ([], ["--output-format", "json"]):
        p = subprocess.run([script("ppme-lint"), *argv, "many.ppme"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
        assert p.returncode == 1, p.stderr
        if argv:
            messages = [d["message"] for d in json.loads(p.stdout) if d["code"] == "L002"]
        else:
            lines = p.stdout.splitlines()
            assert lines[-1].startswith("[*]") or lines[-1].startswith("Found"), lines[-3:]
            messages = [ln.split(" L002 ", 1)[1] for ln in lines if " L002 " in ln]
        assert sorted(messages) == sorted(f"param 'unused{i}' is never used" for i in range(400))


HEAVY = ("sympy", "numba", "pint", "rich", "matplotlib", "llvmlite", "mpmath")


def test_lint_path_imports_no_heavy_library():
    """Cold start: the lint path must not import sympy, numba, pint, rich (issue 2, Speed).
    Lint once first, so caches the passes keep (pint's unit table) exist."""
    example = str(ROOT / "examples" / "dem_avalanche.ppme")
    subprocess.run([sys.executable, "-m", "ppme_analysis.cli.lint", example], capture_output=True, timeout=120)
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "ppme_analysis.cli.lint", example],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    modules = {line.split("|")[-1].strip().split(".")[0] for line in p.stderr.splitlines() if line.startswith("import time:")}
    assert "ppme_analysis" in modules
    assert sorted(m for m in modules if m in HEAVY) == []


def test_docs_rules_md_is_up_to_date():
    p = subprocess.run([sys.executable, "-m", "ppme_analysis.rulesdoc", "--check"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr


def test_rulesdoc_lists_every_rule(tmp_path):
    from ppme_analysis import rulesdoc

    out = tmp_path / "rules.md"
    assert rulesdoc.main(["--output", str(out)]) == 0
    page = out.read_text(encoding="utf-8")
    for r in rulesdoc.rules():
        assert f"### {r.code} {r.name}" in page
    assert rulesdoc.main(["--output", str(out), "--check"]) == 0
    out.write_text(page + "edited\n", encoding="utf-8")
    assert rulesdoc.main(["--output", str(out), "--check"]) == 1


def test_explain_scene_prints_the_scene_report(fake, tree, capsys, monkeypatch):
    import types

    (tree / "p.ppme").write_text("module p\n")
    report = types.ModuleType("ppme_analysis.scene_report")
    report.explain = lambda ctx: f"scene of {ctx.path}: {len(ctx.source.splitlines())} line(s)"
    monkeypatch.setitem(sys.modules, "ppme_analysis.scene_report", report)
    import ppme_analysis

    monkeypatch.setattr(ppme_analysis, "scene_report", report, raising=False)
    assert run_lint(capsys, "--explain-scene", "p.ppme")[:2] == (0, "scene of p.ppme: 1 line(s)\n")
    rc, _, err = run_lint(capsys, "--explain-scene", "missing.ppme")
    assert rc == 2 and "no such file: missing.ppme" in err


def test_explain_scene_without_the_report_module_is_a_clear_error(fake, tree, capsys, monkeypatch):
    (tree / "p.ppme").write_text("module p\n")
    monkeypatch.setitem(sys.modules, "ppme_analysis.scene_report", None)  # import fails: not installed
    # an earlier import left the module as the package's attribute, which `from . import` would find
    monkeypatch.delattr(ppme_analysis, "scene_report", raising=False)
    rc, out, err = run_lint(capsys, "--explain-scene", "p.ppme")
    assert rc == 2 and out == "" and "needs ppme_analysis.scene_report" in err


def test_file_directives_select_rules_for_their_file(fake, tree, capsys):
    (tree / "opt_in.ppme").write_text("# ppme-lint: extend-select = A999, Z003\nloss note warn\n")
    (tree / "plain.ppme").write_text("loss note warn\n")
    rc, out, _ = run_lint(capsys, "-q", "opt_in.ppme", "plain.ppme")
    assert out.splitlines() == [
        "opt_in.ppme:2:1: A999 loses bits",
        "opt_in.ppme:2:6: Z003 found note",
        "opt_in.ppme:2:11: Z002 found warn",
        "plain.ppme:1:11: Z002 found warn",
    ]
    assert fake == [pipeline.STOP_ALL, pipeline.STOP_LINT]  # the accuracy stage for opt_in only
    # the command line comes after the file's directives: --select starts over
    assert run_lint(capsys, "-q", "--select", "Z002", "opt_in.ppme")[1] == "opt_in.ppme:2:11: Z002 found warn\n"
    (tree / "ign.ppme").write_text("bad warn\n  # ppme-lint: ignore = Z001\n")
    assert run_lint(capsys, "-q", "ign.ppme")[1] == "ign.ppme:1:5: Z002 found warn\n"


@pytest.mark.parametrize("directive, message", [
    ("# ppme-lint: extend-select A999", "bad.ppme:1: malformed directive"),
    ("# ppme-lint: enable = Z001", "bad.ppme:1: malformed directive"),
    ("# ppme-lint: ignore =", "bad.ppme:1: `# ppme-lint: ignore =` names no code"),
    ("# ppme-lint: ignore = Z777", "bad.ppme:1: unknown rule selector: Z777"),
])
def test_bad_file_directives_are_usage_errors(fake, tree, capsys, directive, message):
    (tree / "bad.ppme").write_text(f"{directive}\nbad\n")
    rc, out, err = run_lint(capsys, "bad.ppme")
    assert rc == 2 and message in err and "Traceback" not in err


def test_the_linter_never_imports_an_extern_module(tmp_path):
    """``extern ... from "module"`` is checked from its declaration: the module, which is
    importable here and would leave a mark if imported, stays untouched."""
    mark = tmp_path / "imported.txt"
    (tmp_path / "ppme_trap_forces.py").write_text(
        f"open({str(mark)!r}, 'w').write('imported')\n"
        "def drag(v):\n    return -v\n")
    program = tmp_path / "uses_extern.ppme"
    program.write_text(
        'module uses_extern "an extern force law"\n'
        "param m: [kg] = 0.001\n"
        "param dt: [s] = 1e-4\n"
        'extern drag(v: vector [m/s]) -> vector [N] from "ppme_trap_forces"\n'
        "domain box = [0, 1] x [0, 1] x [0, 1] [m] periodic\n"
        "particles c on grid(8, 8, 8) in box:\n"
        "    v: vector [m/s] = 0\n"
        "timeloop step dt for 100:\n"
        "    leapfrog c:\n"
        "        ∂v/∂t = drag(v) / m\n"
        "        ∂pos/∂t = v\n"
        "    every 10 steps:\n"
        '        print c (v) to "out"\n', encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    for argv in ([str(program)], ["--extend-select", "A", "--show-info", str(program)],
                 ["--explain-scene", str(program)]):
        p = subprocess.run([script("ppme-lint"), *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert "Traceback" not in p.stdout + p.stderr, p.stdout + p.stderr
        assert not mark.exists(), f"ppme-lint {' '.join(argv)} imported the extern module"
    # the trap works: importing the module does leave the mark
    subprocess.run([sys.executable, "-c", "import ppme_trap_forces"], env=env, check=True, timeout=60)
    assert mark.exists()


def test_fix_stops_when_fixes_undo_each_other(fake, tree, capsys):
    p = tree / "p.ppme"
    p.write_text("flip\n")
    rc, out, _ = run_lint(capsys, "--fix", "p.ppme")
    assert p.read_text() == "flop\n"
    assert rc == 1 and out.splitlines() == ["p.ppme:1:1: Z001 found 'flop'", "Found 2 findings (1 fixed, 1 remaining)."]


def test_selecting_a_later_pass_code_runs_that_pass():
    """Rules live in their pass's module; selecting one of a pass after lint's last runs it."""
    rules = {r.code: lint.rule_pass(r) for r in diagnostics.all_rules()}
    later = {code: stage for code, stage in rules.items()
             if stage in passes.PIPELINE[passes.PIPELINE.index(pipeline.STOP_LINT) + 1:]}
    for code, stage in later.items():
        assert lint.settings_for("x.ppme", LintConfig(), Layer(extend_select=(code,))).extra_passes() == [stage]
    for code, stage in rules.items():
        if code not in later:
            assert lint.settings_for("x.ppme", LintConfig(), Layer(select=(code,))).extra_passes() == []
    assert lint.settings_for("x.ppme", LintConfig(), Layer(select=(ALL,))).extra_passes() == []


def test_no_pass_crashes_on_cut_or_mutilated_programs():
    """Every example and bad example, cut at random places and with a line deleted, is
    linted (lint's passes plus the code generator) without an internal error (P900): a
    pass that raises on half-written input is a bug even though the linter survives it."""
    import random

    rng = random.Random(20261213)
    files = sorted((ROOT / "examples").glob("*.ppme")) + sorted((ROOT / "examples" / "bad").glob("*.ppme"))
    crashes, count = [], 0
    for f in files:
        data = f.read_bytes()
        lines = data.split(b"\n")
        variants = [(f"cut at {c}", data[:c]) for c in sorted(rng.sample(range(len(data)), min(6, len(data))))]
        variants += [(f"line {i + 1} deleted", b"\n".join(lines[:i] + lines[i + 1:]))
                     for i in rng.sample(range(len(lines)), min(3, len(lines)))]
        for what, variant in variants:
            settings = lint.settings_for(str(f), cli=Layer(extend_select=("G",)), show_info=True)
            try:
                result = lint.lint_source(variant, str(f), settings)
            except ConfigError as e:
                # a `# ppme-lint:` directive cut in half is a usage error of the file's own
                # settings (ppme-lint exits 2 naming the line), not a crash of a pass
                assert "malformed directive" in str(e) and b"# ppme-lint:" in variant
                count += 1
                continue
            count += 1
            crashes += [f"{f.name}, {what}: {d.message}" for d in result.diagnostics if d.code == lint.InternalError.code]
    assert count > 100
    assert crashes == []
