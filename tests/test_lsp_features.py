"""ppme-lsp answers computed from one analysis (no connection): accuracy figures in hover
and the accuracy rewrite as a code action, completion while typing, noqa actions, and a
check that an extern module is never imported."""

from __future__ import annotations

import pathlib

from lsprotocol import types as lsp

from ppme_analysis.cli.lint import lint_source, settings_for
from ppme_analysis.lsp import analysis as A

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"

ACCURACY_SCENE = """\
# ppme-lint: extend-select = A001
module acc "cancellation"
param dt: [s] = 1
domain box = [0, 1] [m] periodic
particles c on grid(8) in box:
    x: scalar [1] = 1e8
    y: scalar [1] = 0
timeloop step dt for 10:
    foreach p in c:
        p.y = sqrt(p.x + 1) - sqrt(p.x)
    every 5 steps:
        print c (y) to "acc"
"""


def _apply(text: str, edits) -> str:
    lines = text.split("\n")

    def offset(p: lsp.Position) -> int:  # ASCII text here: UTF-16 units are characters
        return sum(len(l) + 1 for l in lines[: p.line]) + p.character

    for e in sorted(edits, key=lambda e: offset(e.range.start), reverse=True):
        text = text[: offset(e.range.start)] + e.new_text + text[offset(e.range.end):]
    return text


def test_accuracy_figures_in_hover_and_rewrite_action(tmp_path):
    path = str(tmp_path / "acc.ppme")
    settings = settings_for(path)
    a = A.analyse(ACCURACY_SCENE, path, settings)
    found = [d for d in a.diagnostics if d.code == "A001"]
    assert len(found) == 1
    d = found[0]
    # `sqrt(p.x + 1) - sqrt(p.x)` at p.x = 1e8 cancels: about 26-27 of 53 bits are lost
    # (the two square roots agree in their first log2(2 sqrt(1e8)) ≈ 14.3 bits, and the
    # rounding of p.x + 1 costs the rest); the figures shown are the finding's own.
    assert 20 < d.data["bits"] < 40
    h = A.hover(a, d.span.line, d.span.col + 1)
    text = h.contents.value
    assert f"error: {d.data['bits']:.1f} bits → {d.data['after']:.1f} bits" in text
    assert f"cost: {d.data['cost_before']} → {d.data['cost_after']}" in text
    assert d.data["rewrite"] in text and "accuracy-loss" in text

    # The rewrite is offered (not as a safe fix: fix-all leaves it out) and, applied, the
    # expression no longer loses bits.
    diag_range = A.lsp_diagnostics(a)[a.diagnostics.index(d)].range
    actions = A.code_actions(a, "file:///acc.ppme", diag_range, None, settings)
    rewrite = [x for x in actions if x.title.startswith("rewrite to")]
    assert len(rewrite) == 1 and not rewrite[0].is_preferred
    assert not [x for x in actions if x.kind == A.FIX_ALL_KIND]
    new = _apply(ACCURACY_SCENE, rewrite[0].edit.changes["file:///acc.ppme"])
    assert d.data["rewrite"] in new
    after = lint_source(new, path, settings).diagnostics
    assert not [x for x in after if x.code == "A001"]
    assert not [x for x in after if x.severity == "error"]


def test_vector_component_completion_and_local_hover(tmp_path):
    text = (
        "module v\nparam dt: [s] = 1\ndomain box = [0, 1] x [0, 1] [m] periodic\n"
        "particles c on grid(4, 4) in box:\n    v: vector [m/s] = 0\n"
        "timeloop step dt for 1:\n    foreach p in c:\n        let w = p.v dt\n"
        "        p.v = p.v + w / dt\n"
    )
    a = A.analyse(text, "v.ppme", settings_for("v.ppme"))
    # Typing `w.` on a new last line: the loop no longer parses; the last good analysis
    # knows w is a vector, and a 2-D scene's vectors have x and y.
    typed = A.analyse(text + "        let z = w.\n", "v.ppme", settings_for("v.ppme"))
    assert any(d.code.startswith("P") for d in typed.diagnostics)
    items = A.completion(typed, 10, len("        let z = w.") + 1, fallback=a)
    assert [i.label for i in items] == ["x", "y"]
    # And `p.` there: the properties of c (v and the built-in pos and id).
    typed = A.analyse(text + "        let z = p.\n", "v.ppme", settings_for("v.ppme"))
    items = A.completion(typed, 10, len("        let z = p.") + 1, fallback=a)
    assert sorted(i.label for i in items) == ["id", "pos", "v"]
    h = A.hover(a, 8, len("        let w") )
    assert "local variable" in h.contents.value and "[m]" in h.contents.value


def test_extern_module_is_never_imported(tmp_path, monkeypatch):
    # A module whose import would leave a mark: the server must check the program
    # without running any of it.
    marker = tmp_path / "imported.txt"
    (tmp_path / "ppme_probe_forces.py").write_text(
        f"open({str(marker)!r}, 'w').write('imported')\ndef drag(v):\n    return v\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = (
        'module probe\nextern drag(v: vector [m/s]) -> vector [m/s] from "ppme_probe_forces"\n'
        "param dt: [s] = 1\ndomain box = [0, 1] x [0, 1] [m] periodic\n"
        "particles c on grid(4, 4) in box:\n    v: vector [m/s] = 0\n"
        "timeloop step dt for 1:\n    foreach p in c:\n        p.v = drag(p.v)\n"
    )
    a = A.analyse(text, str(tmp_path / "probe.ppme"), settings_for(str(tmp_path / "probe.ppme")))
    A.hover(a, 9, 16)
    A.code_actions(a, "file:///probe.ppme", lsp.Range(lsp.Position(0, 0), lsp.Position(9, 0)), None,
                   settings_for(str(tmp_path / "probe.ppme")))
    assert a.program is not None and not [d for d in a.diagnostics if d.severity == "error"]
    assert not marker.exists()
    import sys

    assert "ppme_probe_forces" not in sys.modules


def test_noqa_action_extends_an_existing_directive():
    path = "l002.ppme"
    base = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    text = base.replace("# expect: L002", "# noqa: U001")
    a = A.analyse(text, path, settings_for(path))
    assert [d.code for d in a.diagnostics] == ["L002"]  # U001 in the noqa does not silence it
    actions = A.code_actions(a, "file:///l002.ppme", lsp.Range(lsp.Position(3, 0), lsp.Position(3, 10)))
    noqa = [x for x in actions if "noqa" in x.title]
    assert len(noqa) == 1
    new = _apply(text, noqa[0].edit.changes["file:///l002.ppme"])
    assert new.split("\n")[3].endswith("# noqa: U001, L002")
    assert lint_source(new, path, settings_for(path)).diagnostics == []
