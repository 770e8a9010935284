"""The accuracy rewriter's answers come out in their textbook forms: as accurate as the
textbook rewrite on fresh samples and no more complicated (a Herbie user would not accept
sqrt(x + 1) spelled through a sum-of-cubes identity). Each form is checked structurally
(up to the order of + and * operands) and its bits on fresh points, drawn with another
seed than the search's, are compared with the textbook formula's."""

import pytest

from ppme_analysis.passes.accuracy import expr as ex
from ppme_analysis.passes.accuracy import sampling
from ppme_analysis.passes.accuracy.cost import static_cost
from ppme_analysis.passes.accuracy.errors import bits
from ppme_analysis.passes.accuracy.search import SAME_BITS, Alt, improve, pareto, respell_like
from ppme_analysis.passes.accuracy.simplify import Simplifier, cancel_rational_parts

P = ex.parse


def canon(e):
    """``e`` up to the order of the operands of + and *, with -1/d spelled -(1/d)."""
    if e[0] in ("num", "var", "const"):
        return e
    args = tuple(canon(a) for a in e[1:])
    if e[0] == "/" and args[0] == ("num", -1):
        return ("neg", ("/", ("num", 1), args[1]))
    if e[0] in ("+", "*"):
        args = tuple(sorted(args, key=repr))
    return (e[0],) + args


def fresh_bits(e, original, pre, n=512):
    pts = sampling.sample(original, pre, n, seed=1234)
    return float(bits(pts.values(e), pts.truth).mean())


CLASSICS = [
    # (input, precondition, accepted textbook forms)
    ("sqrt(x + 1) - sqrt(x)", "1 <= x <= 1e16", ["1 / (sqrt(x + 1) + sqrt(x))"]),
    ("1 / (x + 1) - 1 / x", "1 <= x <= 1e15",
     ["-1 / (x * (x + 1))", "-1 / (x * x + x)", "-(1 / x) / (x + 1)", "-(1 / (x + 1)) / x"]),
    ("exp(x) - 1", "fabs(x) <= 1", ["expm1(x)"]),
    ("log(x + 1) - log(x)", "1 <= x <= 1e15", ["log1p(1 / x)"]),
]


@pytest.mark.parametrize("text, pre, forms", CLASSICS, ids=[c[0] for c in CLASSICS])
def test_classic_rewrites_come_out_in_textbook_form(text, pre, forms):
    e, p = P(text), P(pre)
    r = improve(e, p, n_train=256, n_test=512, time_budget=6)
    assert canon(r.best) in {canon(P(f)) for f in forms}, ex.to_source(r.best)
    textbook = P(forms[0])
    ours, theirs, before = (fresh_bits(r.best, e, p), fresh_bits(textbook, e, p),
                            fresh_bits(e, e, p))
    assert before > 10
    assert ours < 1.0 and ours <= theirs + SAME_BITS
    # nothing on the reported front is a costlier spelling at the same accuracy
    costlier = [a for a in r.front if a.cost > r.cost_after]
    assert all(a.bits < r.bits_after - SAME_BITS for a in costlier)


def test_one_minus_cos_over_square_becomes_a_series_or_sine_form():
    # for small x: 1/2 - x^2/24 + ... or 2 sin(x/2)^2 / x^2, never the cancelling cosine
    e, p = P("(1 - cos(x)) / (x * x)"), P("fabs(x) <= 1e-2 and x != 0")
    r = improve(e, p, n_train=256, n_test=512, time_budget=6)
    ops = {t[0] for _, t in ex.subterms(r.best)}
    assert "cos" not in ops or "sin" in ops, ex.to_source(r.best)
    assert ops <= {"+", "-", "*", "/", "neg", "num", "var", "sin", "pow"}
    assert fresh_bits(e, e, p) > 30
    assert fresh_bits(r.best, e, p) < 1.0
    assert static_cost(r.best) <= static_cost(e)


def test_the_simpler_equivalent_dominates_on_the_front():
    # the example of the bug report: 1/(sqrt(x + 1) + sqrt(x)) has cost 18, the
    # sum-of-cubes spelling 28 at the same accuracy; the former must be chosen
    r = improve(P("sqrt(x + 1) - sqrt(x)"), P("1 <= x <= 1e16"), n_train=256, n_test=512,
                time_budget=6)
    assert r.cost_after == static_cost(P("1 / (sqrt(x + 1) + sqrt(x))")) == 18
    # spelled as the user wrote the input's sub-terms (x + 1, not sympy's 1 + x)
    assert ex.to_source(r.best) == "1 / (sqrt(x + 1) + sqrt(x))"
    assert r.best in [a.expr for a in r.front]
    for a in r.front:
        assert "pow" not in ex.to_source(a.expr) and ex.size(a.expr) <= ex.size(r.best)


def test_sympy_cancellation_undoes_a_sum_of_cubes_spelling():
    # (x^3 + 1) / (x^2 - x + 1) = x + 1 and (x^2 - 1) / (x - 1) = x + 1: an identity
    # the shrinking rules do not see (it needs expansion first)
    simp = Simplifier()
    got = simp(cancel_rational_parts(P("1 / (sqrt((1 + x) * (1 - (x - x * x)) / "
                                       "(x * x - (x - 1))) + sqrt(x))")))
    assert canon(got) == canon(P("1 / (sqrt(x + 1) + sqrt(x))"))
    got = cancel_rational_parts(P("exp((x * x - 1) / (x - 1))"))
    assert canon(got) == canon(P("exp(x + 1)"))
    # already simplest: left alone, spelling included
    for text in ("sqrt(x + 1) - sqrt(x)", "log1p(1 / x)", "x * x - 1"):
        assert cancel_rational_parts(P(text)) == P(text)


def test_pareto_front_with_tolerance_drops_costlier_spellings_of_one_accuracy():
    alts = [Alt(("var", "a"), 25.0, 14), Alt(("var", "b"), 0.36, 18),
            Alt(("var", "c"), 0.35, 28), Alt(("var", "d"), 0.1, 40)]
    assert [a.expr[1] for a in pareto(alts)] == ["a", "b", "c", "d"]
    assert [a.expr[1] for a in pareto(alts, tol=SAME_BITS)] == ["a", "b", "d"]


def test_respelling_keeps_the_users_operand_order_and_the_float_function():
    original = P("sqrt(x + 1) - sqrt(x) * y")
    got = respell_like(P("1 / (sqrt(1 + x) + sqrt(x)) + y * sqrt(x) - (1 + y)"), original)
    assert got == P("1 / (sqrt(x + 1) + sqrt(x)) + sqrt(x) * y - (1 + y)")
    # only commutation of + and * is undone (exact in IEEE arithmetic); 1 + y is not a
    # sub-term of the input and stays as it is
    assert respell_like(P("(x + 1) - 1"), P("(1 + x) - 1")) == P("(1 + x) - 1")
    assert respell_like(P("x * (y * 2)"), P("(x * y) * 2")) == P("x * (y * 2)")
