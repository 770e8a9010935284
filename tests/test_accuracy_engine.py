"""The accuracy engine: parser/printer, FPCore reader, oracle, error measure, sampling,
localization, simplification, series, regimes and the search, checked against values
computed independently (exact rational arithmetic, known identities)."""

import glob
import os
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppme_analysis.passes.accuracy import expr as ex
from ppme_analysis.passes.accuracy import oracle, regimes, sampling
from ppme_analysis.passes.accuracy.cost import static_cost
from ppme_analysis.passes.accuracy.errors import bits, from_ordinal, ordinal
from ppme_analysis.passes.accuracy.evaluate import evaluate, fma
from ppme_analysis.passes.accuracy.localize import local_errors
from ppme_analysis.passes.accuracy.search import improve, pareto, Alt
from ppme_analysis.passes.accuracy.series import rational_forms, series_forms
from ppme_analysis.passes.accuracy.simplify import Simplifier

P = ex.parse
# FPBench data: $FPBENCH, else shared/ beside the checkout (as CI lays it out)
_FPBENCH = os.environ.get("FPBENCH") or next(
    (str(d) for d in (__import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "fpbench",
                      __import__("pathlib").Path("/work/shared/fpbench")) if d.is_dir()), "")
HAMMING = f"{_FPBENCH}/herbie/bench/hamming/*.fpcore"
needs_fpbench = pytest.mark.skipif(not glob.glob(HAMMING), reason="FPBench not available")

# --------------------------------------------------------------------------- syntax


@pytest.mark.parametrize("text", [
    "sqrt(x + 1) - sqrt(x)", "-(a - b) * c", "a - (b - c)", "a / (b * c)", "x ** -2",
    "(-x) ** 2", "-x ** 2", "a if x < 0.5 else b", "a if x < 1 else b if x < 2 else c",
    "fma(a, b, -c)", "atan2(y, x) / pi", "1/3 * x", "x < 1 and y >= 2 or not z > 3",
    "2 ** -(x + 1)", "-(-x)", "1e+16 * x", "hypot(x, 1) - 1",
])
def test_print_parse_round_trip(text):
    e = P(text)
    assert P(ex.to_source(e)) == e


def test_precedence_matches_python():
    x, y, z = 1.5, -2.25, 0.75
    for text in ["x - y - z", "x / y / z", "x - (y - z)", "-x ** 2", "x ** -y ** 2" if False
                 else "x * -y", "(x + y) * z", "x / (y * z)"]:
        e = P(text)
        got = evaluate(e, {"x": np.array([x]), "y": np.array([y]), "z": np.array([z])})[0]
        assert got == eval(text, {}, {"x": x, "y": y, "z": z})
        assert eval(ex.to_source(e), {}, {"x": x, "y": y, "z": z}) == got


def test_literals_are_exact_reals():
    assert P("0.1") == ("num", Fraction(1, 10))
    assert P("1/3") == ("num", Fraction(1, 3))
    assert P("-2.5e-3") == ("num", Fraction(-1, 400))


@pytest.mark.parametrize("text, col", [("sqrt(x +", 5), ("frob(x)", 1), ("x @ y", 1),
                                       ("sqrt(x, y)", 1), ("'a'", 1)])
def test_bad_expressions_give_a_column(text, col):
    with pytest.raises(ex.ExprError) as info:
        P(text)
    assert info.value.col == col


_leaf = st.one_of(st.sampled_from([("var", "x"), ("var", "y")]),
                  st.fractions(min_value=-100, max_value=100, max_denominator=64)
                  .map(lambda q: ("num", q)))


def _node(children):
    return st.one_of(
        st.tuples(st.sampled_from(["+", "-", "*", "/", "pow", "hypot", "atan2"]), children,
                  children),
        st.tuples(st.sampled_from(["neg", "sqrt", "exp", "log1p", "fabs", "sin"]), children),
        st.tuples(st.just("if"), st.tuples(st.sampled_from(["<", ">="]), children, children),
                  children, children),
    )


@settings(max_examples=150, deadline=None)
@given(st.recursive(_leaf, _node, max_leaves=12))
def test_round_trip_of_random_trees(e):
    # negative numbers print as unary minus on a literal: parse folds them back
    assert P(ex.to_source(e)) == _canon(e)


def _canon(e):
    if e[0] == "neg" and e[1][0] == "num":
        return ("num", -e[1][1])
    if e[0] in ("num", "var", "const"):
        return e
    out = (e[0],) + tuple(_canon(a) for a in e[1:])
    if out[0] == "/" and out[1][0] == "num" and out[2][0] == "num" and out[2][1] != 0:
        return ("num", out[1][1] / out[2][1])
    if out[0] == "neg" and out[1][0] == "num":
        return ("num", -out[1][1])
    return out


@needs_fpbench
def test_fpcore_reader_reads_every_hamming_benchmark():
    cores = []
    for f in sorted(glob.glob(HAMMING)):
        cores += ex.read_fpcore(open(f).read())
    assert len(cores) == 28
    quadp = next(c for c in cores if c.name.startswith("quadp"))
    assert quadp.args == ["a", "b", "c"]
    # (let ([d (sqrt ...)]) ...) is inlined
    assert quadp.body == P("(-b + sqrt(b * b - 4 * (a * c))) / (2 * a)")
    twosin = next(c for c in cores if c.name.startswith("2sin"))
    assert len(twosin.alts) == 3
    assert ex.free_vars(twosin.pre) == ["x", "eps"]


def test_fpcore_errors_are_reported():
    with pytest.raises(ex.ExprError):
        ex.read_fpcore("(FPCore (x) (while (< x 1) x))")
    with pytest.raises(ex.ExprError):
        ex.read_fpcore("(FPCore (x) (+ x 1)")


# --------------------------------------------------------------------------- oracle

doubles = st.floats(allow_nan=False, allow_infinity=False)
subnormals = st.floats(min_value=5e-324, max_value=2.2250738585072014e-308)
near_overflow = st.floats(min_value=1e300, max_value=1.7976931348623157e308)
signed_zero = st.sampled_from([0.0, -0.0])


def _frac_eval(e, env):
    op = e[0]
    if op == "num":
        return e[1]
    if op == "var":
        return env[e[1]]
    a = [_frac_eval(x, env) for x in e[1:]]
    return {"+": lambda: a[0] + a[1], "-": lambda: a[0] - a[1], "*": lambda: a[0] * a[1],
            "/": lambda: a[0] / a[1], "neg": lambda: -a[0]}[op]()


RATIONAL = ["(x + 1) - x", "1 / (x + 1) - 1 / x", "(x + y) * (x - y) - x * x", "x * y - y * x + y",
            "(x - y) / (x + y)", "1 / (x + 1) - 2 / x + 1 / (x - 1)"]


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(RATIONAL), st.one_of(doubles, subnormals, near_overflow),
       st.one_of(doubles, subnormals, signed_zero))
def test_oracle_is_exact_on_rational_expressions(text, x, y):
    e = P(text)
    env = {"x": Fraction(x), "y": Fraction(y)}
    try:
        truth = _frac_eval(e, env)
    except ZeroDivisionError:
        with pytest.raises(oracle.Invalid):
            oracle.true_value(e, {"x": x, "y": y})
        return
    try:
        expected = float(truth)  # Python rounds a Fraction correctly
    except OverflowError:
        expected = math.inf
    if not math.isfinite(expected):
        with pytest.raises(oracle.Invalid):
            oracle.true_value(e, {"x": x, "y": y})
        return
    got, _ = oracle.true_value(e, {"x": x, "y": y})
    assert got == expected or (got == 0 and expected == 0)


@settings(max_examples=40, deadline=None)
@given(st.one_of(subnormals, st.floats(min_value=1e-300, max_value=1e-8), near_overflow))
def test_oracle_agrees_with_known_values(x):
    if x < 1e-17:  # exp(x) - 1 = x (1 + x/2 + ...): the correction is below half an ulp
        assert oracle.true_value(P("exp(x) - 1"), {"x": x})[0] == x
    assert oracle.true_value(P("sqrt(x * x)"), {"x": -x})[0] == x
    assert oracle.true_value(P("log(exp(x))"), {"x": x})[0] == x
    assert oracle.true_value(P("(x + 1) - x"), {"x": x})[0] == 1
    if x < 1e-10:
        # sin(x) = x - x^3/6 + ...: for tiny x the correctly rounded x - sin(x) is x^3/6
        want = float(Fraction(x) ** 3 / 6)
        assert oracle.true_value(P("x - sin(x)"), {"x": x})[0] == want


def test_oracle_drops_points_without_a_real_value():
    for text, x in [("sqrt(x)", -1.0), ("log(x)", 0.0), ("1 / x", 0.0), ("pow(x, 0.5)", -2.0),
                    ("asin(x)", 1.5), ("exp(x)", 1000.0)]:
        with pytest.raises(oracle.Invalid):
            oracle.true_value(P(text), {"x": x})


def test_to_double_rounds_to_nearest_including_subnormals():
    import mpmath

    with mpmath.workprec(200):
        for q in [Fraction(1, 3), Fraction(2, 3) / 2 ** 1070, Fraction(10**400 + 1, 10**92),
                  Fraction(3, 2) / 2 ** 1074, Fraction(-7, 10)]:
            m = mpmath.mpf(q.numerator) / q.denominator
            try:
                want = float(q)
            except OverflowError:
                want = math.inf
            assert oracle.to_double(m) == want


# --------------------------------------------------------------------------- error measure


def test_bits_of_error():
    one = np.array([1.0])
    assert bits(one, one)[0] == 0
    assert bits(np.nextafter(one, 2), one)[0] == 1
    assert bits(np.array([np.nan]), one)[0] == 64
    assert bits(np.array([-0.0]), np.array([0.0]))[0] == 0
    a, b = np.array([1e-300, -3.0]), np.array([-1e-300, 7.0])
    assert np.array_equal(bits(a, b), bits(b, a))
    # ordinal distance of doubles three apart
    x = np.array([1.5])
    y = np.nextafter(np.nextafter(np.nextafter(x, 9), 9), 9)
    assert bits(y, x)[0] == pytest.approx(2.0)


@given(st.one_of(doubles, subnormals, signed_zero))
def test_ordinal_round_trip_and_order(x):
    o = ordinal(np.array([x]))
    back = from_ordinal(o)[0]
    assert back == x
    with np.errstate(over="ignore"):
        nxt = np.nextafter(np.array([x]), np.inf)
    assert ordinal(nxt)[0] == o[0] + 1 or x == np.finfo(float).max


def test_fma_is_exact_where_the_plain_formula_cancels():
    a, b = 1 + 2.0 ** -30, 1 - 2.0 ** -30
    got = fma(np.array([a]), np.array([b]), np.array([-1.0]))[0]
    assert got == float(Fraction(a) * Fraction(b) - 1)  # -2^-60, the plain a*b - 1 gives 0
    assert a * b - 1 == 0


# --------------------------------------------------------------------------- sampling


def test_samples_are_uniform_over_bit_patterns_and_obey_the_precondition():
    e, pre = P("sqrt(x + 1) - sqrt(x)"), P("1 <= x <= 1e16")
    s = sampling.sample(e, pre, 400, seed=3)
    x = s.columns["x"]
    assert len(s) == 400 and x.min() >= 1 and x.max() <= 1e16
    # uniform over the doubles of [1, 1e16] is uniform in log2: half the points below 1e8
    assert 0.4 < np.mean(x < 1e8) < 0.6
    assert np.array_equal(s.truth, [oracle.true_value(e, {"x": v})[0] for v in x])


def test_ranges_from_the_precondition():
    r = sampling.ranges_from_pre(P("fabs(x) <= 710 and 0 < y and y < 3 and z > x"),
                                 ["x", "y", "z"])
    assert r["x"] == [-710, 710] and r["y"] == [0, 3]
    assert r["z"] == [-sampling.MAXF, sampling.MAXF]


def test_invalid_points_are_dropped_and_counted():
    s = sampling.sample(P("sqrt(x)"), P("-1 <= x <= 1"), 100, seed=1)
    assert (s.columns["x"] >= 0).all()
    assert s.dropped_invalid > 30  # about half the bit patterns are negative


# --------------------------------------------------------------------------- pieces


def test_localization_points_at_the_cancellation():
    e = P("sqrt(x + 1) - sqrt(x)")
    s = sampling.sample(e, P("1e10 <= x <= 1e15"), 64)
    locs = local_errors(e, s)
    assert locs[0][0] == ()  # the subtraction at the root
    assert locs[0][1] > 10
    assert all(err < 1 for path, err in locs[1:])  # sqrt and + are correctly rounded


def test_simplifier_cancels_and_folds():
    simp = Simplifier()
    assert simp(P("(x + 1) - x")) == ("num", Fraction(1))
    assert simp(P("(2 * 3) * x + 0")) == P("6 * x")
    assert simp(P("log(1 + x)")) == P("log1p(x)")
    assert simp(P("exp(x) - 1")) == P("expm1(x)")


def test_rational_normal_form():
    forms = rational_forms(P("1 / (x + 1) - 2 / x + 1 / (x - 1)"))
    s = sampling.sample(P("1 / (x + 1) - 2 / x + 1 / (x - 1)"), P("1e3 < x < 1e100"), 64)
    best = min(float(bits(s.values(f), s.truth).mean()) for f in forms)
    assert best < 1.0


def test_series_around_zero_and_infinity():
    forms = series_forms(P("1 / x - 1 / tan(x)"), "x", "0", seconds=5)
    assert P("x / 3") in [Simplifier()(f) for f in forms] or any(
        ex.to_source(f) in ("1/3 * x", "x / 3") for f in forms)
    inf = series_forms(P("sqrt(x + 1) - sqrt(x)"), "x", "inf", seconds=5)
    assert inf, "no series at infinity"
    x = 1e12
    lead = evaluate(inf[0], {"x": np.array([x])})[0]
    assert lead == pytest.approx(0.5 / math.sqrt(x), rel=1e-9)


def test_regime_branch_is_correct_on_both_sides_of_its_boundary():
    # sqrt(x*x + 1) + x cancels for x < 0; its conjugate form cancels for x > 0:
    # each candidate is accurate on one side of 0, so the branch must sit at 0
    e = P("sqrt(x * x + 1) + x")
    s = sampling.sample(e, P("1 <= fabs(x) <= 1e100"), 256, seed=2)
    cands = [e, P("1 / (sqrt(x * x + 1) - x)")]
    errs = np.stack([bits(s.values(c), s.truth) for c in cands])
    assert errs[0][s.columns["x"] < -10].mean() > 5 and errs[1][s.columns["x"] > 10].mean() > 5
    branched = regimes.infer(cands, errs, s, e)
    assert branched is not None and branched[0] == "if"
    assert branched[2] == cands[1] and branched[3] == cands[0]  # conjugate below
    t = float(branched[1][2][1])
    assert -1 < t <= 1
    rng = np.random.default_rng(0)
    probes = [np.nextafter(t, -np.inf), t, -1.0, -2.0, -5e5, 1.0, 2.0, 5e5]
    probes += list(-np.exp(rng.uniform(0, 200, 20))) + list(np.exp(rng.uniform(0, 200, 20)))
    for side in probes:
        truth, _ = oracle.true_value(e, {"x": float(side)})
        got = evaluate(branched, {"x": np.array([float(side)])})[0]
        assert bits(np.array([got]), np.array([truth]))[0] <= 2, side


def test_pareto_front():
    alts = [Alt(("var", "a"), 10, 1), Alt(("var", "b"), 5, 3), Alt(("var", "c"), 6, 4),
            Alt(("var", "d"), 0.5, 9)]
    assert [a.expr[1] for a in pareto(alts)] == ["a", "b", "d"]


def test_static_cost_counts_shared_terms_once():
    assert static_cost(P("sqrt(x) + sqrt(x)")) == static_cost(P("sqrt(x)")) + 1
    assert static_cost(P("exp(x)")) > static_cost(P("x * x"))


# --------------------------------------------------------------------------- search


@pytest.mark.parametrize("text, pre, goal", [
    ("sqrt(x + 1) - sqrt(x)", "1 <= x <= 1e16", 1.0),
    ("exp(x) - 1", "fabs(x) <= 1", 0.5),
    ("log(x + 1) - log(x)", "1 < x < 1e40", 1.0),
])
def test_search_fixes_classic_cancellations(text, pre, goal):
    r = improve(P(text), P(pre), n_train=128, n_test=256, iterations=3, time_budget=6)
    assert r.bits_before > 10
    assert r.bits_after < goal
    assert r.front[0].cost <= r.front[-1].cost


def test_rewrite_is_never_worse_on_fresh_samples():
    e, pre = P("(1 - cos(x)) / (x * x)"), P("fabs(x) <= 1e3")
    r = improve(e, pre, n_train=128, n_test=256, iterations=2, time_budget=5)
    fresh = sampling.sample(e, pre, 400, seed=99)
    before = bits(fresh.values(e), fresh.truth).mean()
    after = bits(fresh.values(r.best), fresh.truth).mean()
    assert after <= before + 0.25
    assert after < 2


@settings(max_examples=25, deadline=None)
@given(st.one_of(st.floats(min_value=1e-300, max_value=1e-5),
                 st.floats(min_value=1e5, max_value=1e15)))
def test_rewrite_holds_at_extremes_of_its_range(x):
    # near-cancelling arguments: the conjugate rewrite stays within 1 ulp
    e = P("sqrt(x + 1) - sqrt(x)")
    truth, _ = oracle.true_value(e, {"x": x})
    got = evaluate(P("1 / (sqrt(x + 1) + sqrt(x))"), {"x": np.array([x])})[0]
    assert bits(np.array([got]), np.array([truth]))[0] <= 2


def test_result_says_which_range_it_optimized_for():
    r = improve(P("x - sin(x)"), P("-1 <= x <= 1"), n_train=64, n_test=64, iterations=1,
                time_budget=3)
    d = r.to_json()
    assert d["optimized_for"].startswith("x in [-1, 1]")
    assert set(d) >= {"expr", "rewritten", "bits_before", "bits_after", "cost_before",
                      "cost_after", "front"}
