"""The rewrite database: it loads, it is large and general, and every rule is an identity
of real numbers wherever its condition holds (sympy proves what it can; every rule is
also checked at sampled points with mpmath at 400 bits)."""

import glob
import os
import random

import mpmath
import pytest

from ppme_analysis.passes.accuracy import expr as ex
from ppme_analysis.passes.accuracy.oracle import Invalid, exact
from ppme_analysis.passes.accuracy.rules import (RuleError, load_rules, match, parse_rules,
                                                 rules_dir)
from ppme_analysis.passes.accuracy.series import Timeout, time_limit, to_sympy

RULES = load_rules()
# FPBench data: $FPBENCH, else shared/ beside the checkout (as CI lays it out)
_FPBENCH = os.environ.get("FPBENCH") or next(
    (str(d) for d in (__import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "fpbench",
                      __import__("pathlib").Path("/work/shared/fpbench")) if d.is_dir()), "")
HAMMING = f"{_FPBENCH}/herbie/bench/hamming/*.fpcore"
needs_fpbench = pytest.mark.skipif(not glob.glob(HAMMING), reason="FPBench not available")


def test_database_is_large_and_covers_every_family():
    assert len(RULES) >= 150
    groups = {r.group for r in RULES}
    assert {"algebra", "fractions", "roots", "explog", "trig"} <= groups
    ops = {t[0] for r in RULES for _, t in ex.subterms(r.rhs)}
    assert {"expm1", "log1p", "hypot", "fma", "atan2", "cbrt"} <= ops
    assert len({r.name for r in RULES}) == len(RULES)


def test_rules_directory_is_the_repository_one():
    assert (rules_dir() / "README.md").exists()
    assert len(list(rules_dir().glob("*.rules"))) >= 5


@pytest.mark.parametrize("text, message", [
    ("bad rule", "expected 'name: pattern => replacement'"),
    ("r1: a + b => a + c", "not bound"),
    ("r1: a + => a", "cannot parse"),
    ("r1: a => a + 0", "bare variable"),
    ("r1: a + b => b + a if c > 0", "not bound"),
    ("r1: frob(a) => a", "cannot parse"),
    ("r1: a + b => b + a => a", "exactly one"),
])
def test_bad_rules_are_rejected_with_their_line(text, message):
    with pytest.raises(RuleError) as info:
        parse_rules("# header\n" + text, "x.rules")
    assert message in str(info.value)
    assert "x.rules:2" in str(info.value)


def test_both_directions():
    rs = parse_rules("swap: a - b <=> -(b - a)", "t.rules")
    assert [r.name for r in rs] == ["swap", "swap-rev"]
    assert rs[1].lhs == rs[0].rhs


def _values(rng):
    kind = rng.random()
    if kind < 0.4:
        return rng.uniform(-3, 3)
    if kind < 0.7:
        return rng.choice([-1, 1]) * mpmath.exp(rng.uniform(-4, 4))
    if kind < 0.85:
        return rng.uniform(-0.99, 0.99)
    return rng.choice([-3, -2, -1, 1, 2, 3, 0.5])


def _sampled_identity(rule, points=40):
    rng = random.Random(hash(rule.name) & 0xFFFF)
    names = ex.free_vars(rule.lhs)
    checked = 0
    with mpmath.workprec(400):
        for _ in range(points * 4):
            env = {n: mpmath.mpf(_values(rng)) for n in names}
            try:
                if rule.cond is not None and not exact(rule.cond, env):
                    continue
                left = exact(rule.lhs, env)
            except Invalid:
                continue
            try:
                right = exact(rule.rhs, env)
            except Invalid:
                return f"replacement undefined at {env} where the pattern is {left}"
            if abs(left - right) > mpmath.mpf(2) ** -150 * max(1, abs(left)):
                return f"differs at {env}: {left} vs {right}"
            checked += 1
            if checked >= points:
                break
    return None if checked >= 8 else f"only {checked} points satisfy the condition"


def _sympy_proves(rule) -> bool:
    import sympy as sp

    try:
        with time_limit(0.3):
            syms: dict = {}
            d = to_sympy(rule.lhs, syms) - to_sympy(rule.rhs, syms)
            return sp.cancel(sp.expand(d)) == 0
    except (Timeout, Exception):
        return False


def test_every_rule_is_an_identity_where_its_condition_holds():
    failures = []
    proved = 0
    for r in RULES:
        if _sympy_proves(r):
            proved += 1
        problem = _sampled_identity(r)
        if problem:
            failures.append(f"{r.name} ({r.source}): {problem}")
    assert not failures, "\n".join(failures)
    # the algebraic rules are proved symbolically; the transcendental ones by sampling
    assert proved >= 60


def test_a_wrong_rule_is_caught_by_the_check():
    wrong = parse_rules("bad-sqrt: sqrt(a * b) => sqrt(a) * sqrt(b)\n"
                        "bad-sin: sin(a + b) => sin(a) + sin(b)", "w.rules")
    assert _sampled_identity(wrong[0]) is not None  # undefined for a, b < 0
    assert "differs" in _sampled_identity(wrong[1])


@needs_fpbench
def test_no_rule_is_a_benchmark_expression():
    bodies = []
    for f in glob.glob(HAMMING):
        bodies += [c.body for c in ex.read_fpcore(open(f).read())]
    assert len(bodies) == 28
    for r in RULES:
        for body in bodies:
            if ex.size(body) < 6:
                continue
            env = match(r.lhs, body, {})
            # a pattern that matches a benchmark with every variable bound to an input
            # variable would be that benchmark written as a rule
            assert env is None or any(v[0] != "var" for v in env.values()), (r.name, body)
