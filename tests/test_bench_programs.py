"""The programs bench/lint_speed.py times: the generated scene lints clean, and its Python
twin (the reference CPython parses) is the same program line for line."""

import ast
import importlib.util
from pathlib import Path

from ppme_analysis.cli import lint

ROOT = Path(__file__).resolve().parent.parent


def _bench():
    spec = importlib.util.spec_from_file_location("_lint_speed_programs", ROOT / "bench" / "lint_speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generated_scene_lints_clean_and_has_the_lines_asked_for():
    source = _bench().generated_program(500)
    assert source.count("\n") == 496  # 16 lines of scene, then whole loops of 20 lines
    result = lint.lint_source(source.encode(), "generated.ppme", lint.settings_for(str(ROOT / "generated.ppme")))
    assert [d.code for d in result.diagnostics] == []


def test_python_twin_matches_the_scene_line_for_line():
    bench = _bench()
    ppme = bench.generated_program(500).splitlines()
    python = bench.generated_program(500, python=True).splitlines()
    assert len(python) == len(ppme)
    tree = ast.parse("\n".join(python))
    # every `let x = ...` of the scene is an assignment to x on the same line in Python
    assigned = {n.lineno: n.targets[0].id for n in ast.walk(tree)
                if isinstance(n, ast.Assign) and isinstance(n.targets[0], ast.Name)}
    for number, line in enumerate(ppme, start=1):
        if line.lstrip().startswith("let "):
            assert assigned.get(number) == line.split()[1], (number, line)
