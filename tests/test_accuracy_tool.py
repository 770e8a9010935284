"""``ppme-opt`` in its three modes, the numba-measured cost, and the pipeline pass."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ppme_analysis.cli import opt
from ppme_analysis.passes.accuracy import expr as ex
from ppme_analysis.passes.accuracy.cost import measured_ns, measured_values
from ppme_analysis.passes.accuracy.evaluate import evaluate

# the bad example of A001: a rate that subtracts two nearly equal square roots
CANCEL = (Path(__file__).resolve().parent.parent / "examples" / "bad" /
          "A001_cancellation.ppme").read_text(encoding="utf-8")
LINE = next(i for i, t in enumerate(CANCEL.split("\n"), 1) if "sqrt(U + 1) - sqrt(U)" in t)

FAST = ["--samples", "128", "--test-samples", "256", "--time", "4"]


def run(capsys, *args):
    rc = opt.main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_expr_json_has_the_specified_fields(capsys):
    rc, out, _ = run(capsys, "--expr", "sqrt(x + 1) - sqrt(x)", "--pre", "1 <= x <= 1e16",
                     "--json", "--no-measure", *FAST)
    assert rc == 0
    d = json.loads(out)
    assert set(d) >= {"expr", "rewritten", "bits_before", "bits_after", "cost_before",
                      "cost_after", "front"}
    assert d["expr"] == "sqrt(x + 1) - sqrt(x)"
    assert d["bits_before"] > 15 and d["bits_after"] < 1
    assert d["optimized_for"].startswith("x in [1, 1e+16]")
    for f in d["front"]:
        assert set(f) >= {"expr", "bits", "cost"}
        ex.parse(f["expr"])  # every expression is in the --expr syntax
    # the rewrite really computes the same function, with fewer bits lost
    x = np.array([1e3, 1e9, 3e15])
    new = evaluate(ex.parse(d["rewritten"]), {"x": x})
    assert np.allclose(new, 1 / (np.sqrt(x + 1) + np.sqrt(x)), rtol=1e-14)


def test_expr_text_output_states_the_range(capsys):
    rc, out, _ = run(capsys, "--expr", "exp(x) - 1", "--pre", "fabs(x) <= 1", "--no-measure",
                     *FAST)
    assert rc == 0
    assert "optimized for x in [-1, 1]" in out
    assert "expm1(x)" in out


@pytest.mark.parametrize("args, where", [
    (["--expr", "sqrt(x +"], "--expr:1:5: A002"),
    (["--expr", "frob(x)"], "--expr:1:1: A002"),
    (["--expr", "x + 1", "--pre", "0 < y"], "--pre:1:1: A002"),
    (["--fpcore", "/nonexistent.fpcore"], "/nonexistent.fpcore:1:1: A002"),
])
def test_bad_input_gives_a_coded_message_not_a_traceback(capsys, args, where):
    rc, _, err = run(capsys, *args)
    assert rc == 2
    assert err.startswith(where)
    assert "Traceback" not in err


def test_fpcore_mode(tmp_path, capsys):
    f = tmp_path / "two.fpcore"
    f.write_text("""
(FPCore (x) :name "expm1" :pre (<= (fabs x) 1) (- (exp x) 1))
(FPCore (N) :name "2log" :pre (and (> N 1) (< N 1e+40)) (- (log (+ N 1)) (log N)))
(FPCore (x) :name "single" :precision binary32 (+ x 1))
""")
    rc, out, _ = run(capsys, "--fpcore", str(f), "--json", "--no-measure", *FAST)
    assert rc == 0
    d = json.loads(out)
    assert [c["name"] for c in d] == ["expm1", "2log", "single"]
    assert d[0]["rewritten"] == "expm1(x)"
    assert d[1]["bits_after"] < 1 < d[1]["bits_before"]
    assert "binary64 only" in d[2]["error"]


def test_accuracy_mode_diff_and_atomic_write(tmp_path, capsys):
    f = tmp_path / "cancel.ppme"
    f.write_text(CANCEL, encoding="utf-8")
    rc, out, _ = run(capsys, "--accuracy", str(f), "--no-measure", *FAST)
    assert rc == 0
    assert f"cancel.ppme:{LINE}:17: F * (sqrt(U + 1) - sqrt(U)) ->" in out
    assert "bits " in out and "U in [1e+06, 1.001e+09]" in out
    assert "\n-        ∂U/∂t = F (sqrt(U + 1) - sqrt(U))" in out
    assert f.read_text(encoding="utf-8") == CANCEL  # no --write: untouched
    rc, out, _ = run(capsys, "--accuracy", str(f), "--json", "--no-measure", *FAST)
    rw = json.loads(out)["rewrites"]
    assert len(rw) == 1 and rw[0]["bits_before"] > 15 and rw[0]["bits_after"] < 2
    rc, _, _ = run(capsys, "--accuracy", str(f), "--write", "--no-measure", *FAST)
    new = f.read_text(encoding="utf-8")
    assert new != CANCEL and "sqrt(U + 1) - sqrt(U)" not in new
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ppme-opt-")]
    # the rewritten program still checks clean, and nothing is left to rewrite
    from ppme_analysis.pipeline import check

    ctx = check(new, str(f), stop_after="liveness")
    assert not [d for d in ctx.diagnostics if d.severity == "error"], ctx.diagnostics
    rc, out, _ = run(capsys, "--accuracy", str(f), "--no-measure", *FAST)
    assert "no expression loses more than" in out


def test_budget_caps_cost_growth(tmp_path, capsys):
    f = tmp_path / "cancel.ppme"
    f.write_text(CANCEL, encoding="utf-8")
    rc, out, _ = run(capsys, "--accuracy", str(f), "--json", "--budget", "1.0",
                     "--no-measure", *FAST)
    for r in json.loads(out)["rewrites"]:
        assert r["cost_after"] <= r["cost_before"]


def test_pass_reports_a001_with_a_fix():
    from ppme_analysis.pipeline import check

    ctx = check(CANCEL, "cancel.ppme", stop_after="accuracy")
    found = [d for d in ctx.diagnostics if d.code == "A001"]
    assert len(found) == 1
    d = found[0]
    assert (d.span.line, d.span.col) == (LINE, 17)
    assert "loses" in d.message and "`ppme-opt` gets it to" in d.message
    edit = d.fixes[0].edits[0]
    assert "sqrt(U + 1) - sqrt(U)" not in edit.new_text


def test_pass_is_cheap_and_light_when_there_is_nothing_to_find():
    # a fresh interpreter: importing and running the pass on a program without risky
    # expressions must not import sympy or numba
    code = (
        "import sys, time\n"
        "from ppme_analysis.pipeline import check\n"
        "src = open('examples/gray_scott.ppme').read().replace('F (1 - U)', 'F')\n"
        "t = time.time(); ctx = check(src, 'g.ppme', stop_after='accuracy')\n"
        "print(time.time() - t, 'sympy' in sys.modules, 'numba' in sys.modules)\n")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    secs, sympy_loaded, numba_loaded = out.stdout.split()
    assert sympy_loaded == "False" and numba_loaded == "False"
    assert float(secs) < 10  # a quick sample of each expression, no search


def test_importing_the_pass_imports_nothing_heavy():
    code = ("import sys; import ppme_analysis.passes.accuracy, ppme_analysis.cli.opt; "
            "print(sorted(m for m in ('sympy', 'numba', 'mpmath', 'numpy') if m in sys.modules))")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                         text=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_measured_cost_is_numba_compiled_and_agrees_with_numpy():
    e = ex.parse("1 / (sqrt(x + 1) + sqrt(x)) if x < 10 else fma(x, 0.5, -1)")
    x = np.array([0.5, 3.0, 12.0, 1e10])
    np.testing.assert_array_equal(measured_values(e, {"x": x}), evaluate(e, {"x": x}))
    ns = measured_ns(ex.parse("exp(x) - 1"), {"x": np.linspace(0, 1, 64)}, repeats=3,
                     min_points=5000)
    assert 0.1 < ns < 10000
