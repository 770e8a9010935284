"""ppme_analysis.scene: the values a scene fixes.

Interval arithmetic is checked against brute-force sampling; counts and spacings against
direct enumeration and hand arithmetic; the example scenes through the real parser.
"""

from __future__ import annotations

import math
import random
from fractions import Fraction
from pathlib import Path

import pytest

from ppme_analysis import ir, scene
from ppme_analysis.scene import Range, SceneError

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


# --------------------------------------------------------------------------- IR helpers


def unit(*terms, scale=1.0):
    return ir.Unit(terms=tuple((t, Fraction(e)) for t, e in terms), scale=scale)


def num(v, u=None):
    return ir.Num(value=v, unit=u)


def name(n):
    return ir.Name(id=n)


def op(o, a, b):
    return ir.BinOp(op=o, left=a, right=b)


def mul(*xs):
    e = xs[0]
    for x in xs[1:]:
        e = op("*", e, x)
    return e


def call(f, *args):
    return ir.Call(func=f, args=tuple(args))


def param(n, value, u=None, kind=None):
    return ir.Param(name=n, type=ir.TypeSpec(kind=kind, unit=u) if (u or kind) else None, value=value)


def box_domain(n, *extents, u=None, boundaries=None):
    axes = tuple(ir.Interval(lo=num(0), hi=num(e) if not isinstance(e, ir.Expr) else e) for e in extents)
    return ir.Domain(name=n, axes=axes, unit=u, boundaries=boundaries or (None,) * len(axes))


def pset(n, layouts, domain, props=()):
    return ir.ParticleSet(name=n, layouts=tuple(layouts), domain=domain, props=tuple(props))


def prop(n, init, kind="scalar", u=None):
    return ir.Property(name=n, type=ir.TypeSpec(kind=kind, unit=u), init=init)


# --------------------------------------------------------------------------- intervals


def _samples(r: Range, rng: random.Random, n=200):
    pts = [r.lo, r.hi] + [rng.uniform(r.lo, r.hi) for _ in range(n)]
    return pts


@pytest.mark.parametrize("seed", range(6))
def test_interval_arithmetic_contains_every_sampled_value(seed):
    rng = random.Random(seed)
    ops = {
        "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b,
        "/": lambda a, b: a / b,
    }
    for _ in range(40):
        a = sorted(rng.uniform(-5, 5) for _ in range(2))
        b = sorted(rng.uniform(-5, 5) for _ in range(2))
        A, B = Range(*a), Range(*b)
        for sym, f in ops.items():
            if sym == "/" and B.lo <= 0 <= B.hi:
                continue
            R = {"+": A + B, "-": A - B, "*": A * B, "/": A / B}[sym]
            for x in _samples(A, rng, 30):
                for y in _samples(B, rng, 30):
                    v = f(x, y)
                    assert R.lo - 1e-12 * abs(v) <= v <= R.hi + 1e-12 * abs(v), (sym, A, B, x, y)
            # tight: the ends are attained by some pair of end points
            ends = [f(x, y) for x in (A.lo, A.hi) for y in (B.lo, B.hi)]
            assert math.isclose(R.lo, min(ends)) and math.isclose(R.hi, max(ends))


@pytest.mark.parametrize("fname", ["sin", "cos", "exp", "sqrt", "log", "atan", "cosh", "abs", "tanh"])
def test_interval_functions_hold_sampled_values(fname):
    rng = random.Random(fname)
    f = {"abs": abs}.get(fname) or getattr(math, fname)
    alg = scene.INTERVAL
    for _ in range(60):
        lo, hi = sorted(rng.uniform(-7, 7) for _ in range(2))
        if fname in ("sqrt", "log"):
            lo, hi = abs(lo) + 1e-3, abs(lo) + abs(hi) + 1e-3
        R = alg.func(fname, [Range(lo, hi)])
        vals = [f(x) for x in _samples(Range(lo, hi), rng)]
        assert R.lo <= min(vals) + 1e-12 and max(vals) <= R.hi + 1e-12
        # and not loose by more than the sampling gap
        assert min(vals) - R.lo < 0.05 * (1 + abs(R.lo)) and R.hi - max(vals) < 0.05 * (1 + abs(R.hi))


def test_interval_powers():
    assert Range(-2, 3).ipow(2) == Range(0, 9)
    assert Range(-2, 3).ipow(3) == Range(-8, 27)
    assert Range(-3, -2).ipow(2) == Range(4, 9)
    assert Range(2, 4).ipow(-1) == Range(0.25, 0.5)
    r = Range(4, 9).fpow(0.5)
    assert (r.lo, r.hi) == (2, 3)
    with pytest.raises(SceneError):
        Range(-3, -1).fpow(0.5)
    assert Range(1, 2) / Range(0, 4) == Range(0.25, math.inf)


# --------------------------------------------------------------------------- params


def test_params_reference_each_other_in_any_order_and_vectors():
    deg = unit(("deg", 1))
    prog = ir.Program(decls=(
        param("I", mul(op("/", num(2), num(5)), name("m"), op("^", name("R"), num(2))), unit(("kg", 1), ("m", 2))),
        param("R", num(0.06), unit(("m", 1))),
        param("m", num(0.001), unit(("kg", 1))),
        param("meff", op("/", mul(name("m"), name("m")), op("+", name("m"), name("m")))),
        param("g", mul(num(9.81, unit(("m", 1), ("s", -2))),
                       call("vec", call("sin", num(30, deg)), num(0),
                            ir.Unary(op="-", operand=call("cos", num(30, deg))))), kind="vector"),
        param("loop", op("+", name("loop"), num(1))),
        param("open", None, unit(("m", 1))),
    ))
    sc = scene.evaluate(prog)
    assert sc.params["I"] == pytest.approx(0.4 * 0.001 * 0.06**2, rel=1e-15)
    assert sc.params["meff"] == pytest.approx(0.0005)
    g = sc.params["g"]
    assert g == pytest.approx((9.81 * 0.5, 0.0, -9.81 * math.sqrt(3) / 2), rel=1e-12)
    assert "loop" in sc.unknown and "loop" not in sc.params
    assert "open" in sc.unknown
    # the scene is cached on the program
    assert scene.evaluate(prog) is sc


def test_si_factor_of_the_units_pass_is_used_and_declared_units_apply_to_bare_numbers():
    lit = num(5, unit(("mm", 1)))
    lit.ann["si_factor"] = 1e-3
    weird = num(3, unit(("furlong", 1)))
    weird.ann["si_factor"] = 201.168  # a unit the fallback table does not know
    prog = ir.Program(decls=(
        ir.UnitDef(name="lj_sigma", value=num(3.4e-10, unit(("m", 1)))),
        param("a", lit),
        param("b", weird),
        param("c", num(60), unit(("mm", 1))),  # a bare number in the declared unit
        param("s", num(2, unit(("lj_sigma", 1)))),  # user unit, by the fallback
        param("d", mul(num(2), name("c")), unit(("mm", 1))),  # not bare: c is already SI
    ))
    sc = scene.evaluate(prog)
    assert sc.params["a"] == pytest.approx(5e-3)
    assert sc.params["b"] == pytest.approx(603.504)
    assert sc.params["c"] == pytest.approx(0.06)
    assert sc.params["s"] == pytest.approx(6.8e-10)
    assert sc.params["d"] == pytest.approx(0.12)


# --------------------------------------------------------------------------- layouts


def _enumerate_box(lo, hi, s):
    """Brute force: points lo + k·s ≤ hi per axis, with a tolerance of 1e-9·s."""
    n = 1
    for a, b in zip(lo, hi):
        k = 0
        while a + (k + 1) * s <= b + 1e-9 * s:
            k += 1
        n *= k + 1
    return n


def test_box_layouts_count_as_direct_enumeration_for_the_dem_walls():
    R = 0.06
    s = mul(num(2), name("R"))
    m = unit(("m", 1))

    def box(lo, hi):
        reg = ir.Region(axes=tuple(ir.Interval(lo=num(a), hi=num(b)) for a, b in zip(lo, hi)), unit=m)
        return ir.Layout(kind="box", args=(s,), region=reg)

    regions = {
        "grains": [((0.12, 0.06, 0.12), (4.32, 2.94, 1.32))],
        "walls": [((0, 0.06, 0), (8.4, 2.94, 0)), ((0, 0.06, 0.12), (0, 2.94, 3.12)),
                  ((8.4, 0.06, 0.12), (8.4, 2.94, 3.12))],
    }
    prog = ir.Program(decls=(
        param("R", num(R), m),
        box_domain("box", 8.4, 3.0, 3.18, u=m, boundaries=("open", "periodic", "open")),
        *[pset(n, [box(lo, hi) for lo, hi in regs], "box") for n, regs in regions.items()],
    ))
    sc = scene.evaluate(prog)
    for n, regs in regions.items():
        want = sum(_enumerate_box(lo, hi, 2 * R) for lo, hi in regs)
        assert sc.sets[n].count == want
        assert sc.sets[n].h == pytest.approx(0.12)
    assert sc.sets["grains"].count == 36 * 25 * 11  # DESIGN.md: about 9,900 grains
    assert sc.domains["box"].periodic_axes == (1,)
    assert sc.domains["box"].extents == pytest.approx((8.4, 3.0, 3.18))


def test_grid_and_lattice_layouts():
    a = op("^", op("/", num(4), name("ρ")), op("/", num(1), num(3)))
    prog = ir.Program(decls=(
        param("ρ", num(0.8442)),
        param("a", a),
        box_domain("sq", 2.5, 2.5, u=unit(("m", 1))),
        box_domain("cube", *(mul(num(20), name("a")) for _ in range(3))),
        box_domain("slab", 4.0, 1.0),
        pset("c", [ir.Layout(kind="grid", args=(num(256), num(256)))], "sq"),
        pset("atoms", [ir.Layout(kind="lattice", lattice="fcc", args=(name("a"),))], "cube"),
        pset("aniso", [ir.Layout(kind="grid", args=(num(40), num(20)))], "slab"),
    ))
    sc = scene.evaluate(prog)
    c = sc.sets["c"]
    assert c.count == 65536 and c.h == 2.5 / 256 and c.dim == 2
    atoms = sc.sets["atoms"]
    assert atoms.count == 32000  # the LAMMPS in.lj box: 4 · 20³
    lat = atoms.layouts[0]
    assert lat.spacing[0] == pytest.approx((4 / 0.8442) ** (1 / 3))
    assert lat.nearest == pytest.approx(lat.spacing[0] / math.sqrt(2))
    assert sc.sets["aniso"].spacing == (0.1, 0.05) and sc.sets["aniso"].h == 0.05


# --------------------------------------------------------------------------- ranges


def _gray_scott_init():
    """``init: foreach p in c: if ...: p.U = 0.5 + 0.01 (random() - 0.5) ...``"""
    def noisy(base):
        return op("+", num(base), mul(num(0.01), op("-", call("random"), num(0.5))))

    p = name("p")
    body = (ir.If(cond=op("<", call("abs", op("-", ir.Attr(value=ir.Attr(value=p, attr="pos"), attr="x"),
                                                 num(1.25))), num(0.1)),
                  body=(ir.Assign(target=ir.Attr(value=p, attr="U"), value=noisy(0.5)),
                        ir.Assign(target=ir.Attr(value=p, attr="V"), value=noisy(0.25)))),)
    return ir.Init(body=(ir.Foreach(var="p", set="c", body=body),))


def test_property_ranges_from_initial_values_and_the_init_block():
    prog = ir.Program(decls=(
        box_domain("box", 2.5, 2.5, boundaries=("periodic", "periodic")),
        pset("c", [ir.Layout(kind="grid", args=(num(256), num(256)))], "box",
             [prop("U", num(1)), prop("V", num(0)), prop("W", num(3)), prop("v", num(0), "vector")]),
        _gray_scott_init(),
        ir.Init(body=(ir.Foreach(var="q", set="c", body=(
            ir.Assign(target=ir.Attr(value=name("q"), attr="W"), op="*=", value=num(2)),)),)),
    ))
    sc = scene.evaluate(prog)
    r = sc.ranges("c")
    assert (r["U"].lo, r["U"].hi) == pytest.approx((0.495, 1.0))
    assert (r["V"].lo, r["V"].hi) == pytest.approx((0.0, 0.255))
    assert r["c.W"] == Range(6, 6)  # unconditional: replaced, not widened
    assert r["v"] == Range(0, 0)
    assert sc.sets["c"].props["v"].range == (Range(0, 0), Range(0, 0))
    assert r["pos"] == Range(0, 2.5)


def test_reduction_ranges_and_unbounded_gauss():
    p = name("p")
    prog = ir.Program(decls=(
        box_domain("box", 1.0, 1.0, 1.0),
        pset("a", [ir.Layout(kind="grid", args=(num(2), num(2), num(2)))], "box",
             [prop("e", num(0)), prop("v", num(0), "vector")]),
        ir.Init(body=(
            ir.Foreach(var="p", set="a", body=(
                ir.Assign(target=ir.Attr(value=p, attr="e"), value=call("random")),
                ir.Assign(target=ir.Attr(value=p, attr="v"),
                          value=call("vec", call("gauss"), num(0), num(0))),)),
            ir.Let(name="s", value=ir.Reduction(op="sum", expr=ir.Attr(value=p, attr="e"), var="p", set="a")),
            ir.Let(name="n", value=ir.Reduction(op="count", var="p", set="a")),
            ir.Foreach(var="p", set="a", body=(
                ir.Assign(target=ir.Attr(value=p, attr="e"), op="+=", value=op("/", name("s"), name("n"))),)),
        )),
    ))
    sc = scene.evaluate(prog)
    e = sc.ranges("a")["e"]
    # e ∈ [0, 1] plus the mean of 8 values in [0, 1]
    assert (e.lo, e.hi) == pytest.approx((0.0, 2.0))
    v = sc.sets["a"].props["v"].range
    assert v[0] == Range(-math.inf, math.inf) and v[1] == Range(0, 0)


def test_timeloop_values_and_value_api():
    prog = ir.Program(decls=(
        param("dt", num(0.25), unit(("s", 1))),
        ir.Timeloop(dt=name("dt"), until=num(10, unit(("s", 1)))),
    ))
    sc = scene.evaluate(prog)
    assert (sc.dt, sc.steps, sc.until) == (0.25, 40, 10.0)
    assert sc.dimensional
    assert sc.value(mul(num(2), name("dt"))) == 0.5
    assert sc.value(op("·", name("x"), name("x")), {"x": (3.0, 4.0)}) == 25.0
    with pytest.raises(SceneError):
        sc.value(name("nowhere"))
    assert sc.interval(mul(name("dt"), call("random"))) == Range(0, 0.25)
    reduced = scene.evaluate(ir.Program(decls=(param("dt", num(0.005), unit()),
                                               ir.Timeloop(dt=name("dt"), steps=num(1800)))))
    assert not reduced.dimensional and reduced.steps == 1800


# --------------------------------------------------------------------------- the example scenes


def _scene_of(name_or_src: str, stop_after="units"):
    from ppme_analysis import pipeline

    src = name_or_src if "\n" in name_or_src else (EXAMPLES / f"{name_or_src}.ppme").read_text(encoding="utf-8")
    ctx = pipeline.check(src, stop_after=stop_after)
    return ctx, scene.evaluate(ctx)


def test_gray_scott_scene():
    _, sc = _scene_of("gray_scott")
    assert sc.params == {"Du": 2e-5, "Dv": 1e-5, "F": 0.04, "k": 0.06, "rate": 1.0, "dt": 1.0}
    c = sc.sets["c"]
    assert (c.count, c.dim, c.spacing) == (256 * 256, 2, (2.5 / 256, 2.5 / 256))
    assert (sc.dt, sc.steps, sc.dimensional, sc.dim) == (1.0, 5000, True, 2)
    assert sc.domains["box"].boundaries == ("periodic", "periodic")
    r = sc.ranges("c")
    # U = 1 except Pearson's square: 0.5 ± 0.005; V = 0 except 0.25 ± 0.005
    assert (r["U"].lo, r["U"].hi) == pytest.approx((0.495, 1.0))
    assert (r["V"].lo, r["V"].hi) == pytest.approx((0.0, 0.255))


def test_lennard_jones_scene():
    _, sc = _scene_of("lennard_jones")
    a = (4 / 0.8442) ** (1 / 3)
    assert sc.params["a"] == pytest.approx(a, rel=1e-15)
    assert sc.params["ecut"] == pytest.approx(4 * (2.5**-12 - 2.5**-6), rel=1e-14)
    atoms = sc.sets["atoms"]
    assert atoms.count == 32000 and atoms.h == pytest.approx(a)
    assert sc.domains["box"].extents == pytest.approx((20 * a,) * 3)
    assert sc.domains["box"].periodic_axes == (0, 1, 2)
    nb = sc.neighbours["nb"]
    assert (nb.cutoff, nb.skin, nb.sets) == (2.5, pytest.approx(0.3), ("atoms",))
    assert not sc.dimensional and (sc.dt, sc.steps) == (0.005, 1800)
    assert sc.ranges("atoms")["v"] == Range(-math.inf, math.inf)  # gauss() is unbounded


def test_dem_scene():
    _, sc = _scene_of("dem_avalanche")
    g = sc.params["g"]
    assert g == pytest.approx((9.81 * math.sin(math.pi / 6), 0.0, -9.81 * math.cos(math.pi / 6)), rel=1e-12)
    assert sc.params["γt"] == pytest.approx(3.401 / 2) and sc.params["meff"] == pytest.approx(0.0005)
    assert sc.params["I"] == pytest.approx(0.4 * 0.001 * 0.06**2)
    want_walls = (_enumerate_box((0, 0.06, 0), (8.4, 2.94, 0), 0.12)
                  + 2 * _enumerate_box((0, 0.06, 0.12), (0, 2.94, 3.12), 0.12))
    assert sc.sets["grains"].count == 9900 and sc.sets["walls"].count == want_walls
    assert sc.sets["walls"].immobile and not sc.sets["grains"].immobile
    assert sc.domains["box"].boundaries == ("open", "periodic", "open")
    nb = sc.neighbours["nb"]
    assert (nb.cutoff, nb.skin) == pytest.approx((0.12, 0.024))
    assert (sc.dt, sc.steps) == (1e-4, 20000)


def test_local_ranges_of_pair_loops():
    ctx, sc = _scene_of("dem_avalanche")
    loop = next(n for n in ctx.program.walk() if isinstance(n, ir.Foreach) and n.neighbours_of)
    r = sc.local_ranges(loop)
    reach = 0.12 + 0.024
    assert r["r"] == Range(0, pytest.approx(reach))
    assert r["δ"] == Range(0, pytest.approx(0.12))  # narrowed by `if δ > 0`: (0, 2R]
    assert r["hertz"] == Range(0, pytest.approx(1.0))  # sqrt(δ/(2R))
    assert all(c == Range(-1, 1) for c in r["n"])
    # brute force: random pairs within reach give values inside the ranges
    rng = random.Random(1)
    for _ in range(2000):
        d = [rng.uniform(-reach, reach) for _ in range(3)]
        dist = math.sqrt(sum(x * x for x in d))
        if dist > reach or dist == 0:
            continue
        delta = 0.12 - dist
        assert r["r"].contains(dist)
        if delta > 0:
            assert r["δ"].contains(delta) and r["hertz"].contains(math.sqrt(delta / 0.12))
            assert all(c.contains(x / dist) for c, x in zip(r["n"], d))

    ctx, sc = _scene_of("lennard_jones")
    loop = next(n for n in ctx.program.walk() if isinstance(n, ir.Foreach) and n.neighbours_of)
    r = sc.local_ranges(loop)
    assert r["r2"] == Range(0, 6.25)  # narrowed by `if r2 < rc²`
    assert r["sr6"].lo == pytest.approx((1 / 6.25) ** 3) and r["sr6"].hi == math.inf


def test_squares_and_norms_are_never_negative_intervals():
    sc = scene.evaluate(ir.Program(decls=()))
    env = {"x": Range(-1, 2), "v": (Range(-1, 2), Range(-3, 1))}
    assert sc.interval(mul(name("x"), name("x")), env) == Range(0, 4)
    assert sc.interval(op("·", name("v"), name("v")), env) == Range(0, 13)
    assert sc.interval(call("dot", name("v"), name("v")), env) == Range(0, 13)
    assert sc.interval(call("norm", name("v")), env) == Range(0, math.sqrt(13))
    cube = sc.interval(mul(name("x"), name("x"), name("x")), env)  # (x x) x ⊇ x³ = [-1, 8]
    assert cube.lo <= -1 and cube.hi == 8
    assert sc.interval(call("normalize", name("v")), env) == (Range(-1, 1), Range(-1, 1))


def test_counts_agree_with_the_runtime_layouts():
    """The runtime places the particles (ppme_runtime.layouts); the scene only counts them."""
    from ppme_runtime import layouts
    _, dem = _scene_of("dem_avalanche")
    assert dem.sets["grains"].count == len(layouts.box((0.12, 0.06, 0.12), (4.32, 2.94, 1.32), 0.12))
    walls = sum(len(layouts.box(lo, hi, 0.12)) for lo, hi in (
        ((0, 0.06, 0), (8.4, 2.94, 0)), ((0, 0.06, 0.12), (0, 2.94, 3.12)),
        ((8.4, 0.06, 0.12), (8.4, 2.94, 3.12))))
    assert dem.sets["walls"].count == walls
    _, lj = _scene_of("lennard_jones")
    d = lj.domains["box"]
    assert lj.sets["atoms"].count == len(layouts.lattice(d.lo, d.hi, "fcc", lj.params["a"]))
    _, gs = _scene_of("gray_scott")
    pts, h = layouts.grid((0, 0), (2.5, 2.5), (256, 256))
    assert gs.sets["c"].count == len(pts) and gs.sets["c"].spacing == pytest.approx(h)
