"""Units and dimensions: ppme_analysis.dims, ppme_analysis.unitdb and the units pass.

Expected dimensions are written out from the definitions of the units (N = kg m/s², ...),
not taken from pint or from the pass; the pass is driven through ``pipeline.check`` on
source text, pyflakes style: ``assert codes(src) == [("U001", line)]``.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppme_analysis import ir, unitdb
from ppme_analysis.dims import DIMENSIONLESS, LENGTH, MASS, TIME, Dim
from ppme_analysis.fixes import apply_edits
from ppme_analysis.pipeline import check

from .support import line_of as line

ROOT = Path(__file__).resolve().parent.parent
SCENES = sorted((ROOT / "examples").glob("*.ppme"))

NEWTON = Dim({"kg": 1, "m": 1, "s": -2})
JOULE = Dim({"kg": 1, "m": 2, "s": -2})
PASCAL = Dim({"kg": 1, "m": -1, "s": -2})
PER_SECOND = Dim({"s": -1})


# --------------------------------------------------------------------------- helpers


def lint(src: str):
    ctx = check(textwrap.dedent(src), stop_after="units")
    early = [d for d in ctx.diagnostics if d.code[0] in "PN"]
    assert not early, [f"{d.span.line}: {d.code} {d.message}" for d in early]
    return ctx


def units_diags(src: str, info: bool = False):
    return [d for d in lint(src).diagnostics if d.code.startswith("U") and (info or d.severity != "info")]


def codes(src: str, info: bool = False):
    return [(d.code, d.span.line) for d in units_diags(src, info)]




HEAD = """\
module t
param dt: [s] = 1e-3
param R: [m] = 0.06
param m: [kg] = 0.001
param k: [N/m] = 7.849
domain box = [0, 1] x [0, 1] x [0, 1] [m] periodic
particles c on grid(4, 4, 4) in box:
    v: vector [m/s] = 0
    F: vector [N] = 0
    E: scalar [J] = 0
    s: scalar [1] = 1
neighbours nb of c cutoff 2 R skin 0.4 R
"""


def scene(*body: str, head: str = HEAD, decls: str = "") -> str:
    """HEAD, extra declarations, then a timeloop whose body is ``body`` (one line each,
    relative indentation with 4 spaces)."""
    lines = "\n".join("    " + b for b in body)
    return head + decls + "timeloop step dt for 10:\n" + lines + "\n"


def loop(*stmts: str, decls: str = "") -> str:
    """Statements inside ``foreach p in c:``."""
    return scene("foreach p in c:", *["    " + s for s in stmts], decls=decls)


def dim_of_local(ctx, name: str) -> Dim | None:
    for (n, _line, _col), d in ctx.facts["units"]["locals"].items():
        if n == name:
            return d
    raise KeyError(name)


# --------------------------------------------------------------------------- dims


def test_dim_printing():
    assert str(NEWTON) == "[kg m/s^2]"
    assert str(JOULE) == "[kg m^2/s^2]"
    assert str(Dim({"m": 1, "s": -2})) == "[m/s^2]"
    assert str(PASCAL) == "[kg/(m s^2)]"
    assert str(DIMENSIONLESS) == "[1]"
    assert str(PER_SECOND) == "[1/s]"
    assert str(Dim({"m": Fraction(1, 2)})) == "[m^(1/2)]"
    assert str(Dim({"m": 1}, 0.001)) == "[0.001 m]"
    assert str(Dim({"K": -1, "mol": -1, "kg": 1, "m": 2, "s": -2})) == "[kg m^2/(s^2 K mol)]"


def test_dim_arithmetic_is_exact_and_interned():
    area = LENGTH * LENGTH
    assert area is Dim({"m": 2})
    assert area ** Fraction(1, 2) is LENGTH
    assert (LENGTH ** Fraction(1, 3)).exponent("m") == Fraction(1, 3)
    assert ((LENGTH ** Fraction(1, 3)) ** 3) is LENGTH
    assert NEWTON / MASS is Dim({"m": 1, "s": -2})
    assert JOULE / NEWTON is LENGTH
    assert (TIME * PER_SECOND).dimensionless
    assert PER_SECOND.inverse() is TIME
    # scales multiply: 1 mm² = 1e-6 m²
    mm = Dim({"m": 1}, 1e-3)
    assert (mm * mm).scale == pytest.approx(1e-6)
    assert (mm * mm).base is area
    assert mm.same_dimension(LENGTH) and mm != LENGTH


@settings(max_examples=60, deadline=None)
@given(st.lists(st.fractions(min_value=-4, max_value=4, max_denominator=6), min_size=7, max_size=7))
def test_printed_dims_parse_back(exps):
    d = Dim(tuple(exps))
    assert unitdb.parse_unit_text(str(d)[1:-1]) is d


# --------------------------------------------------------------------------- unit database


@pytest.fixture
def fresh_db(tmp_path):
    return unitdb.UnitDB(path=str(tmp_path / "units.json"))


def test_derived_units_resolve(fresh_db):
    assert fresh_db.lookup("N") is NEWTON
    assert fresh_db.lookup("J") is JOULE
    assert fresh_db.lookup("Pa") is PASCAL
    deg = fresh_db.lookup("deg")
    assert deg.dimensionless and deg.scale == pytest.approx(math.pi / 180, rel=1e-15)
    mm = fresh_db.lookup("mm")
    assert mm.base is LENGTH and mm.scale == pytest.approx(1e-3)
    kn = fresh_db.lookup("kN")
    assert kn.base is NEWTON and kn.scale == pytest.approx(1e3)
    h = fresh_db.lookup("h")
    assert h.base is TIME and h.scale == pytest.approx(3600)


def test_bad_unit_names(fresh_db):
    with pytest.raises(unitdb.UnitError, match="unknown unit 'zorkmid'"):
        fresh_db.lookup("zorkmid")
    with pytest.raises(unitdb.UnitError, match="offset unit"):
        fresh_db.lookup("degC")
    with pytest.raises(unitdb.UnitError):
        fresh_db.lookup("m*s")  # not a name: never handed to pint's expression parser


def test_pint_version_without_importing_pint():
    import importlib.metadata

    assert unitdb.pint_version() == importlib.metadata.version("pint")


def test_cache_is_keyed_by_pint_version(tmp_path):
    path = tmp_path / "units.json"
    planted = {"zorkmid": [2.0, ["1", "0", "0", "0", "0", "0", "0"]]}
    mine = unitdb.pint_version()
    path.write_text(json.dumps({"format": unitdb.CACHE_FORMAT, "versions": {mine: planted}}))
    db = unitdb.UnitDB(path=str(path))
    assert db.lookup("zorkmid") is Dim({"m": 1}, 2.0)  # read from the cache
    path.write_text(json.dumps({"format": unitdb.CACHE_FORMAT, "versions": {"0.0-other": planted}}))
    db = unitdb.UnitDB(path=str(path))
    with pytest.raises(unitdb.UnitError):
        db.lookup("zorkmid")  # another pint's answers are not used
    db.save()  # ... nor lost: each version keeps its own
    versions = json.loads(path.read_text())["versions"]
    assert versions["0.0-other"] == planted and "zorkmid" in versions[mine] and "N" in versions[mine]


def test_damaged_cache_is_not_fatal(tmp_path):
    path = tmp_path / "units.json"
    path.write_text(json.dumps({"format": unitdb.CACHE_FORMAT,
                                "versions": {unitdb.pint_version(): {"N": ["x", None], "J": 7}}}))
    db = unitdb.UnitDB(path=str(path))
    assert db.lookup("N") is NEWTON and db.lookup("J") is JOULE
    path.write_text("{not json")
    assert unitdb.UnitDB(path=str(path)).lookup("Pa") is PASCAL


def test_cache_is_written_and_merged(tmp_path):
    path = tmp_path / "sub" / "units.json"
    a = unitdb.UnitDB(path=str(path))
    a.lookup("N")
    a.save()
    b = unitdb.UnitDB(path=str(path))
    b._entries["furlong_test"] = [201.168, ["1", "0", "0", "0", "0", "0", "0"]]
    b._new["furlong_test"] = b._entries["furlong_test"]
    b.save()
    units = json.loads(path.read_text())["versions"][unitdb.pint_version()]
    assert "N" in units and "furlong_test" in units
    assert "J" in units  # the common units are stored while pint is loaded


_WARM_RUN = """
import sys, json
from ppme_analysis.pipeline import check
src = open(sys.argv[1], encoding="utf-8").read()
ctx = check(src, stop_after="units")
print(json.dumps({"pint": "pint" in sys.modules,
                  "codes": [d.code for d in ctx.diagnostics],
                  "g": str(ctx.facts["units"]["params"]["g"])}))
"""


def test_warm_lint_does_not_import_pint(tmp_path):
    env = dict(os.environ, PPME_UNITS_CACHE=str(tmp_path / "units.json"))
    scene_file = str(ROOT / "examples" / "dem_avalanche.ppme")
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _WARM_RUN, scene_file], env=env,
                             capture_output=True, text=True, timeout=120, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    cold, warm = runs
    assert cold["pint"] is True  # an empty cache: pint answers (N, deg)
    assert warm["pint"] is False  # everything from the cache
    assert warm["codes"] == cold["codes"] == []
    assert warm["g"] == cold["g"] == "[m/s^2]"


def test_parse_unit_text():
    assert unitdb.parse_unit_text("kg m^2/s^2") is JOULE
    assert unitdb.parse_unit_text("J/(kg K)") is Dim({"m": 2, "s": -2, "K": -1})
    assert unitdb.parse_unit_text("N·m") is JOULE
    assert unitdb.parse_unit_text("m²/s") is Dim({"m": 2, "s": -1})
    assert unitdb.parse_unit_text("m^-1") is LENGTH.inverse()
    assert unitdb.parse_unit_text("1") is DIMENSIONLESS
    assert unitdb.parse_unit_text("1e-3 m").scale == pytest.approx(1e-3)
    with pytest.raises(unitdb.UnitError):
        unitdb.parse_unit_text("m/(s")


# --------------------------------------------------------------------------- the scenes


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_example_scenes_have_no_unit_findings(path):
    ctx = check(path.read_text(encoding="utf-8"), str(path), stop_after="units")
    assert [(d.code, d.span.line, d.message) for d in ctx.diagnostics if d.code.startswith("U")] == []


def test_dem_scene_dimensions():
    ctx = check((ROOT / "examples" / "dem_avalanche.ppme").read_text(encoding="utf-8"), stop_after="units")
    u = ctx.facts["units"]
    assert u["params"]["kn"] is NEWTON / LENGTH
    assert u["params"]["γn"] is PER_SECOND
    assert u["params"]["γt"] is PER_SECOND
    assert u["params"]["I"] is MASS * LENGTH * LENGTH
    assert u["params"]["g"] is Dim({"m": 1, "s": -2})
    assert u["properties"]["grains"]["T"] is JOULE  # N m
    assert u["properties"]["walls"]["pos"] is LENGTH
    assert u["contacts"]["ut"] is LENGTH
    assert u["time"] is TIME
    assert dim_of_local(ctx, "δ") is LENGTH
    assert dim_of_local(ctx, "hertz") is DIMENSIONLESS
    assert dim_of_local(ctx, "Fn") is NEWTON
    assert dim_of_local(ctx, "vt") is LENGTH / TIME
    assert u["outputs"]["observables"] == {"kinetic": JOULE, "com": LENGTH, "lost": DIMENSIONLESS}
    # every quantity has a dimension: all that lacks one is a loop variable or a set name
    for n in ctx.program.walk():
        if isinstance(n, ir.Expr) and "dim" not in n.ann:
            assert isinstance(n, ir.Name) and n.id in ("p", "q", "grains"), n
    # the angle literals: 30 [deg] is π/6
    degs = [n for n in ctx.program.walk() if isinstance(n, ir.Num) and n.unit is not None and n.unit.terms == (("deg", 1),)]
    assert len(degs) == 2
    assert all(n.value * n.ann["si_factor"] == pytest.approx(math.pi / 6) for n in degs)


def test_lennard_jones_is_in_reduced_units():
    ctx = check((ROOT / "examples" / "lennard_jones.ppme").read_text(encoding="utf-8"), stop_after="units")
    u = ctx.facts["units"]
    assert u["time"] is DIMENSIONLESS
    assert u["domains"]["box"] is DIMENSIONLESS
    assert u["properties"]["atoms"]["pos"] is DIMENSIONLESS


def _silbert(replace: dict[str, str]) -> str:
    src = (ROOT / "examples" / "dem_avalanche.ppme").read_text(encoding="utf-8")
    for a, b in replace.items():
        assert a in src
        src = src.replace(a, b)
    return src


def test_silbert_infers_gamma_n_from_the_force():
    # γn not annotated and γt independent of it: only `kn δ n - γn meff vn` says what it is
    src = _silbert({
        'param γn: [1/s] = 3.401': 'param γn = 3.401',
        'param γt: [1/s] = γn / 2': 'param γt: [1/s] = 1.7',
    })
    ctx = lint(src)
    found = [d for d in ctx.diagnostics if d.code.startswith("U")]
    assert [(d.code, d.severity, d.span.line) for d in found] == [("U014", "info", line(src, "param γn"))]
    assert "[1/s]" in found[0].message
    assert ctx.facts["units"]["params"]["γn"] is PER_SECOND
    fixed = apply_edits(src, found[0].fixes[0].edits)
    assert "param γn: [1/s] = 3.401" in fixed
    assert [d.code for d in lint(fixed).diagnostics if d.code.startswith("U")] == []


def test_silbert_gamma_n_wrong_unit():
    src = _silbert({'param γn: [1/s] = 3.401': 'param γn: [kg/s] = 3.401',
                    'param γt: [1/s] = γn / 2': 'param γt: [1/s] = 1.7'})
    diags = units_diags(src)
    assert [(d.code, d.span.line) for d in diags] == [("U001", line(src, "let Fn ="))]
    assert diags[0].message == "γn meff vn is [kg^2 m/s^2] but kn δ n is [kg m/s^2]; divide by m or meff?"


def test_gray_scott_missing_rate_names_the_factor():
    src = (ROOT / "examples" / "gray_scott.ppme").read_text(encoding="utf-8")
    src = src.replace("∂U/∂t = Du ∇²U - rate U V²", "∂U/∂t = Du ∇²U - U V²")
    diags = units_diags(src)
    assert [(d.code, d.span.line) for d in diags] == [("U003", line(src, "∂U/∂t"))]
    assert diags[0].message == "U V² is [1] but ∂U/∂t is [1/s]; multiply by rate?"


# --------------------------------------------------------------------------- rules, one by one


def test_u001_sums_comparisons_and_functions():
    src = loop("let a = R + dt", "if norm(p.v) > R:", "    p.s = 1", "let b = min(R, m)",
               "let w = R if p.s > 0 else dt", "let z = vec(R, 0, m)")
    assert codes(src) == [("U001", line(src, "R + dt")), ("U001", line(src, "norm(p.v) > R")),
                          ("U001", line(src, "min(R, m)")), ("U001", line(src, "R if p.s")),
                          ("U001", line(src, "vec(R, 0, m)"))]


def test_u001_majority_decides_which_term_is_wrong():
    src = loop("let a = 2 R + dt + R")
    diags = units_diags(src)
    assert [(d.code, d.message) for d in diags] == [("U001", "dt is [s] but 2 R is [m]")]


def test_zero_fits_any_unit_and_literals_initialise_in_the_declared_unit():
    src = loop("p.F = 0", "p.E += 0", "if p.E > 0:", "    p.v = 0 p.v", "let x = 0", "x += R", "p.E = k x x")
    assert codes(src) == []


def test_u002_assignments_lets_and_initial_values():
    src = loop("p.F = m p.v", "let x: [m] = dt", "p.E += k R", decls="param L: [m] = 2 dt\n")
    assert codes(src) == [("U002", line(src, "param L")), ("U002", line(src, "p.F = m p.v")),
                          ("U002", line(src, "let x: [m]")), ("U002", line(src, "p.E += k R"))]
    d = units_diags(src)[1]
    assert d.message == "m p.v is [kg m/s] but p.F is [kg m/s^2]; divide by dt?"


def test_u003_equations():
    src = scene("leapfrog c:", "    ∂v/∂t = F / m", "    ∂pos/∂t = v dt")
    assert codes(src) == [("U003", line(src, "∂pos/∂t"))]
    assert units_diags(src)[0].message == "v dt is [m] but ∂pos/∂t is [m/s]; divide by dt?"


def test_u004_transcendental_functions_need_dimensionless_arguments():
    src = loop("let a = exp(R)", "let b = log(R / R)", "let c2 = sin(30 [deg]) + cos(p.s)", "let d = atan2(R, R)",
               "p.s = a b c2 d")
    assert codes(src) == [("U004", line(src, "exp(R)"))]
    assert units_diags(src)[0].message == "exp needs a dimensionless argument, but R is [m]"


def test_powers_roots_and_constant_exponents():
    src = loop("let a = sqrt(R) sqrt(R) + R", "let b = (R R R)^(1/3) - R", "let c3 = R^n", "let d = cbrt(c3)",
               "let e = R^-2 R² + 1", "let f = (m / m)^p.s",
               decls="param n = 3\n")
    ctx = lint(src)
    assert [d.code for d in ctx.diagnostics if d.code.startswith("U") and d.severity != "info"] == []
    assert dim_of_local(ctx, "a") is LENGTH
    assert dim_of_local(ctx, "c3") is Dim({"m": 3})
    assert dim_of_local(ctx, "d") is LENGTH
    assert dim_of_local(ctx, "e") is DIMENSIONLESS
    roots = [n for n in ctx.program.walk() if isinstance(n, ir.Call) and n.func == "sqrt"]
    assert roots[0].ann["dim"] is Dim({"m": Fraction(1, 2)})


def test_u005_and_u006_exponents():
    src = loop("let a = p.s^(2 [m])", "let b = R^(p.s)")
    assert codes(src) == [("U005", line(src, "2 [m]")), ("U006", line(src, "R^(p.s)"))]


def test_u007_extern_arguments_and_result():
    decls = 'extern drag(u: vector [m/s], c2: scalar) -> vector [N] from "mylib.forces"\n'
    src = loop("p.F = drag(p.v, 2)", "p.F += drag(p.pos, R)", decls=decls)
    assert codes(src) == [("U007", line(src, "drag(p.pos")), ("U007", line(src, "drag(p.pos"))]
    msgs = [d.message for d in units_diags(src)]
    assert msgs[0].startswith("p.pos is [m] but drag declares u as [m/s]")
    assert msgs[1] == "R is [m] but drag declares c2 as [1]; divide by R?"


def test_u008_output_columns():
    src = scene("every 5 steps:", '    output "o":', "        zero = 0", "        ke = sum(0.5 m p.v · p.v for p in c)")
    ctx = lint(src)
    assert [(d.code, d.span.line) for d in ctx.diagnostics if d.code.startswith("U")] == [("U008", line(src, "zero = 0"))]
    assert ctx.facts["units"]["outputs"]["o"]["ke"] is JOULE


def test_u009_lengths():
    head = HEAD.replace("cutoff 2 R skin 0.4 R", "cutoff 2 m skin dt").replace(
        "particles c on grid(4, 4, 4)", "particles c on box([0, 1] x [0, 1] x [0, 1] [s], 2 k)")
    src = scene("let a = 1", head=head)
    assert codes(src) == [("U009", line(src, "particles c")), ("U009", line(src, "particles c")),
                          ("U009", line(src, "neighbours")), ("U009", line(src, "neighbours"))]


def test_u010_times():
    src = HEAD + "timeloop step 2 R until 1 [s]:\n    let a = 1\n"
    assert codes(src) == [("U010", line(src, "timeloop"))]
    src = HEAD + "timeloop step dt until 3 [m]:\n    let a = 1\n"
    assert codes(src) == [("U010", line(src, "timeloop"))]


def test_u011_counts_and_scaling_factors():
    src = loop("p.v *= R", decls="") .replace("timeloop step dt for 10:", "timeloop step dt for 10 dt:")
    src = src + "    every R steps:\n        print c (v) to \"x\"\n"
    assert codes(src) == [("U011", line(src, "timeloop")), ("U011", line(src, "p.v *= R")),
                          ("U011", line(src, "every R steps"))]


def test_u012_unknown_offset_and_circular_units():
    src = loop("let a = 1 [zorkmid]", "let b = 1 [degC]", decls="unit foo = 2 [foo]\n")
    assert codes(src) == [("U012", line(src, "unit foo")), ("U012", line(src, "zorkmid")), ("U012", line(src, "degC"))]
    assert "offset unit" in units_diags(src)[2].message


def test_user_units():
    src = loop("let x = 2 [lj_sigma]", "let y = 3 [nm2]", "p.E = k x y",
               decls="unit lj_sigma = 3.4e-10 [m]\nunit nm2 = 1e3 [lj_sigma]\n")
    ctx = lint(src)
    assert [d for d in ctx.diagnostics if d.code.startswith("U")] == []
    nums = {n.value: n for n in ctx.program.walk() if isinstance(n, ir.Num) and n.unit is not None}
    assert nums[2].ann["si_factor"] == pytest.approx(3.4e-10)
    assert nums[3].ann["si_factor"] == pytest.approx(3.4e-7)


def test_si_factors_of_declared_units():
    src = loop("let x = p.pos.x", "p.E = k x x", decls="param L: [mm] = 60\nparam w: vector [km/h] = vec(36, 0, 0)\n")
    ctx = lint(src)
    u = ctx.facts["units"]
    assert u["si_factors"]["params"]["L"] == pytest.approx(1e-3)
    assert u["si_factors"]["params"]["w"] == pytest.approx(1 / 3.6)
    assert u["params"]["L"] is LENGTH and u["params"]["w"] is LENGTH / TIME
    params = {p.name: p for p in ctx.program.of(ir.Param)}
    assert params["L"].type.unit.ann["si_factor"] == pytest.approx(1e-3)
    # the bare literal is in the declared unit; it carries no factor of its own
    assert "si_factor" not in params["L"].value.ann
    assert params["L"].value.ann["dim"] is LENGTH
    # what the scene makes of it: 60 mm = 0.06 m, 36 km/h = 10 m/s
    from ppme_analysis import scene

    sc = scene.evaluate(ctx)
    assert sc.params["L"] == pytest.approx(0.06)
    assert sc.params["w"][0] == pytest.approx(10.0)


def test_u013_undetermined_and_u014_inferred():
    src = scene("every 5 steps:", '    output "o":', "        a = amp", "        b = w",
                decls="param amp = 0.1\nparam w = 2\nparam unused = 3\n")
    # w is only output: undetermined too; unused params are left to the liveness pass
    src = src.replace("        b = w", "        b = w R")
    src = src.replace("    every 5 steps:", "    foreach p in c:\n        p.v = w p.v\n    every 5 steps:")
    assert codes(src, info=True) == [("U013", line(src, "param amp")), ("U014", line(src, "param w"))]


def test_inference_solves_chains_to_a_fixpoint():
    src = loop("p.v = a b", "p.E = a R", decls="param a = 1\nparam b = 1\n")
    ctx = lint(src)
    assert ctx.facts["units"]["params"]["a"] is NEWTON
    assert ctx.facts["units"]["params"]["b"] is Dim({"s": 1, "kg": -1})
    info = [d for d in ctx.diagnostics if d.code == "U014"]
    assert [d.span.line for d in info] == [line(src, "param a"), line(src, "param b")]
    fixed = apply_edits(textwrap.dedent(src), [e for d in info for e in d.fixes[0].edits])
    assert "param a: [kg m/s^2] = 1" in fixed and "param b: [s/kg] = 1" in fixed
    assert [d.code for d in lint(fixed).diagnostics if d.code.startswith("U")] == []


def test_unannotated_property_is_inferred():
    head = HEAD.replace("    s: scalar [1] = 1\n", "    s: scalar [1] = 1\n    P: vector = 0\n")
    src = scene("foreach p in c:", "    p.P = m p.v", head=head)
    diags = units_diags(src, info=True)
    assert [(d.code, d.span.line) for d in diags] == [("U014", line(src, "P: vector"))]
    fixed = apply_edits(textwrap.dedent(src), diags[0].fixes[0].edits)
    assert "    P: vector [kg m/s] = 0\n" in fixed


def test_domain_unit_from_its_bounds_and_differential_operators():
    head = """\
param L: [m] = 2.5
param D: [m^2/s] = 1e-5
param dt: [s] = 1
domain box = [0, L] x [0, L] periodic
particles c on grid(8, 8) in box:
    U: scalar [1] = 1
"""
    src = scene("euler c:", "    ∂U/∂t = D ∇²U + D ∂U/∂x / L", head=head)
    ctx = lint(src)
    assert [d for d in ctx.diagnostics if d.code.startswith("U")] == []
    assert ctx.facts["units"]["domains"]["box"] is LENGTH
    diffs = {n.op: n for n in ctx.program.walk() if isinstance(n, ir.Diff)}
    assert diffs["lap"].ann["dim"] is Dim({"m": -2})
    assert diffs["partial"].ann["dim"] is Dim({"m": -1})


def test_time_and_dt_builtins():
    src = loop("let t0 = time", "p.E = k R R t0 / dt")
    ctx = lint(src)
    assert [d for d in ctx.diagnostics if d.code.startswith("U")] == []
    assert dim_of_local(ctx, "t0") is TIME


def test_no_cascade_after_an_undefined_name():
    src = loop("let a = nope + R", "p.E = a")
    ctx = check(textwrap.dedent(src), stop_after="units")
    assert [d.code for d in ctx.diagnostics if d.code.startswith("U")] == []
    assert any(d.code.startswith("N") for d in ctx.diagnostics)


def test_deeply_nested_sum_does_not_crash():
    src = "param x = " + "1+" * 3000 + "1\n"
    ctx = check(src, stop_after="units")
    assert "units" in ctx.done


def test_fix_for_a_param_with_a_kind_but_no_unit():
    src = loop("p.v += a dt", decls="param a: vector = vec(0, 0, -9.81)\n")
    diags = units_diags(src, info=True)
    assert [(d.code, d.span.line) for d in diags] == [("U014", line(src, "param a"))]
    assert diags[0].span.col == len("param ") + 1 and diags[0].span.end_col == len("param a") + 1
    fixed = apply_edits(textwrap.dedent(src), diags[0].fixes[0].edits)
    assert "param a: vector [m/s^2] = vec(0, 0, -9.81)\n" in fixed
    assert [d.code for d in lint(fixed).diagnostics if d.code.startswith("U")] == []


def test_integer_and_unused_unannotated_quantities_stay_quiet():
    head = HEAD.replace("    s: scalar [1] = 1\n", "    s: scalar [1] = 1\n    hits: integer = 0\n")
    src = scene("foreach p in c:", "    p.hits += 1", head=head, decls="param spare = 4\n")
    ctx = lint(src)
    assert [d.code for d in ctx.diagnostics if d.code.startswith("U")] == []
    assert ctx.facts["units"]["properties"]["c"]["hits"] is DIMENSIONLESS


def test_undetermined_property_is_a_warning():
    head = HEAD.replace("    s: scalar [1] = 1\n", "    s: scalar [1] = 1\n    w: scalar = 0\n")
    src = scene("every 5 steps:", '    print c (w) to "o"', head=head)
    assert codes(src, info=True) == [("U013", line(src, "    w: scalar"))]


def test_hint_lists_every_candidate_when_nothing_prefers_one():
    src = loop("p.E = k R", decls="param L1: [m] = 1\n")
    diags = units_diags(src)
    assert [d.code for d in diags] == ["U002"]
    assert diags[0].message == "k R is [kg m/s^2] but p.E is [kg m^2/s^2]; multiply by R or L1?"


def test_ann_dim_on_zero_literals_takes_the_other_side():
    src = loop("if p.E > 0:", "    p.F = vec(0, 0, 1) k R", "let e = k R R + 0")
    ctx = lint(src)
    zeros = [n for n in ctx.program.walk() if isinstance(n, ir.Num) and n.value == 0 and n.span.line >= line(src, "p.E > 0")]
    assert [z.ann.get("dim") for z in zeros] == [JOULE, DIMENSIONLESS, DIMENSIONLESS, JOULE]


def test_units_without_the_resolve_pass():
    # the pass's own scoping gives the same answers when resolve has not run
    src = (ROOT / "examples" / "dem_avalanche.ppme").read_text(encoding="utf-8")
    a = check(src, stop_after="units")
    b = check(src, stop_after="units", skip=("resolve", "types"))
    assert [d.code for d in b.diagnostics] == []
    assert a.facts["units"]["locals"] == b.facts["units"]["locals"]
    assert a.facts["units"]["params"] == b.facts["units"]["params"]


def test_systems_with_several_unknowns_per_equation():
    # no equation has a single unknown: p.v = a b and p.F = a / b give a² = [kg m²/s³]
    src = loop("p.v = a b", "p.F = a / b", decls="param a = 1\nparam b = 1\n")
    ctx = lint(src)
    u = ctx.facts["units"]["params"]
    assert u["a"] is Dim({"kg": Fraction(1, 2), "m": 1, "s": Fraction(-3, 2)})
    assert u["b"] is Dim({"kg": Fraction(-1, 2), "s": Fraction(1, 2)})
    assert u["a"] * u["b"] is LENGTH / TIME and u["a"] / u["b"] is NEWTON
    assert [d.code for d in ctx.diagnostics if d.code.startswith("U")] == ["U014", "U014"]
    # one equation, two unknowns: underdetermined, so both are reported
    src = loop("p.v = a b", decls="param a = 1\nparam b = 1\n")
    assert codes(src) == [("U013", line(src, "param a")), ("U013", line(src, "param b"))]


def test_unannotated_contact_is_inferred_from_its_updates():
    decls = "contact ut: vector = 0 on nb\n"
    src = scene("foreach p in c:", "    foreach q in neighbours(p, nb):", "        ut += (p.v - q.v) dt",
                "        p.F -= k ut", decls=decls)
    diags = units_diags(src, info=True)
    assert [(d.code, d.span.line) for d in diags] == [("U014", line(src, "contact ut"))]
    assert "[m]" in diags[0].message
    fixed = apply_edits(textwrap.dedent(src), diags[0].fixes[0].edits)
    assert "contact ut: vector [m] = 0 on nb" in fixed


def test_unknown_unit_in_an_extern_signature_is_reported_once():
    decls = 'extern f(x: scalar [furlongs_]) -> scalar [m] from "mylib"\n'
    src = loop("p.E = k f(R) R", decls=decls)
    assert codes(src) == [("U012", line(src, "extern f"))]


def test_parse_quantity_for_command_lines():
    assert unitdb.parse_quantity("5e-5s") == (pytest.approx(5e-5), TIME)
    assert unitdb.parse_quantity("5e-5 [s]") == (pytest.approx(5e-5), TIME)
    v, d = unitdb.parse_quantity("36 km/h")
    assert v == pytest.approx(10.0) and d is LENGTH / TIME
    assert unitdb.parse_quantity("3") == (3.0, DIMENSIONLESS)
    v, d = unitdb.parse_quantity("30 [deg]")
    assert v == pytest.approx(math.pi / 6) and d is DIMENSIONLESS
    with pytest.raises(unitdb.UnitError):
        unitdb.parse_quantity("fast")
    with pytest.raises(unitdb.UnitError):
        unitdb.parse_quantity("2 zorkmids")


@pytest.mark.parametrize("path", SCENES + sorted((ROOT / "examples" / "bad").glob("U*.ppme")),
                         ids=lambda p: p.name)
def test_iterative_walk_gives_what_the_recursive_one_gives(path, monkeypatch):
    """Subtrees deeper than the parser makes are evaluated by the iterative walk; forced
    onto every subtree it must give the same dims, diagnostics and facts."""
    from ppme_analysis.passes import units as U

    def run():
        ctx = check(path.read_bytes(), str(path), stop_after="units")
        dims = [(type(n).__name__, n.span, n.ann.get("dim")) for n in ctx.program.walk()]
        diags = [(d.code, d.span, d.message) for d in ctx.diagnostics]
        return dims, diags, repr(ctx.facts["units"])

    recursive = run()
    monkeypatch.setattr(U, "_MAX_RECURSION", -1)
    assert run() == recursive


# --------------------------------------------------------------------------- powers and terms


def test_integer_powers_have_the_unit_of_the_repeated_product():
    # x², x^3 take a shortcut in the walk (an integer literal exponent); the unit must be
    # what the product or the general rule gives: m^2 for r·r, m^3 for r·r·r, 1 for r^0
    ctx = lint("""\
        param dt: [s] = 0.1
        domain box = [0, 1] x [0, 1] [m] periodic
        particles c on grid(4, 4) in box:
            r: scalar [m] = 1 [m]
            w: scalar [1] = 0
        timeloop step dt for 2:
            foreach p in c:
                let a = p.r^2
                let b = p.r p.r
                let c3 = p.r^3
                let d = p.r p.r p.r
                let e = p.r^(1 + 1)
                let f = pow(p.r, 2)
                let g = p.r^0
                let h = p.r^-2
                p.w = (a + b + e + f) / b + (c3 + d) / d + g + h b
        """)
    lets = {n.name: n for n in ctx.program.walk() if isinstance(n, ir.Let)}
    m = LENGTH
    want = {"a": m * m, "b": m * m, "c3": m * m * m, "d": m * m * m, "e": m * m, "f": m * m,
            "g": DIMENSIONLESS, "h": DIMENSIONLESS / (m * m)}
    assert {k: lets[k].ann["dim"] for k in want} == want
    assert {k: lets[k].value.ann["dim"] for k in want} == want
    assert [d for d in ctx.diagnostics if d.code.startswith("U")] == []


def test_nested_mismatches_are_each_reported():
    # The walk records a sum or an if-expression only when its check can fail (after its
    # terms are known, in the place it would have had): nested ones that both fail must
    # both be reported, each against its own majority (the first term on a tie).
    src = loop("let w = (R if p.E > 0 [J] else dt) if p.E > 1 [J] else m",
               "let s = R + sqrt(dt + m) + dt")
    diags = units_diags(src)
    w, s = line(src, "let w"), line(src, "let s")
    assert [(d.code, d.span.line, d.span.col, d.message) for d in diags] == [
        ("U001", w, 40, "dt is [s] but R is [m]"),  # the inner if
        ("U001", w, 64, "m is [kg] but (R if p.E > 0 [J] else dt) is [m]"),
        ("U001", s, 21, "sqrt(dt + m) is [s^(1/2)] but R is [m]"),  # the outer sum
        ("U001", s, 31, "m is [kg] but dt is [s]"),  # the sum inside sqrt
        ("U001", s, 36, "dt is [s] but R is [m]"),
    ]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.fractions(min_value=-3, max_value=3, max_denominator=4), min_size=7, max_size=7),
       st.sampled_from([1.0, 4.0, 1e-3]), st.integers(min_value=-3, max_value=3))
def test_int_powers_and_roots_are_the_fraction_powers(exps, scale, n):
    # Dim keeps its own memo of int powers and of roots; each must be the interned Dim
    # that the general Fraction power gives (exponents times n, scale to the power n)
    d = Dim(tuple(exps), scale)
    assert d ** n is d ** Fraction(n)
    assert d ** n is Dim(tuple(e * n for e in exps), scale ** n if scale != 1.0 else 1.0)
    assert d.root(2) is d ** Fraction(1, 2) and d.root(3) is d ** Fraction(1, 3)
    assert d.root(2).exps == tuple(e / 2 for e in exps)


def test_lookup_keeps_answers_but_not_errors(fresh_db):
    assert fresh_db.lookup("mm") is fresh_db.lookup("mm") is Dim({"m": 1}, 1e-3)
    for _ in range(2):  # an unusable name raises on every look-up, not only the first
        with pytest.raises(unitdb.UnitError, match="unknown unit 'zorkmid'"):
            fresh_db.lookup("zorkmid")


_PROPERTY_READS = """\
module m
param dt: [s] = 1
domain box = [0, 1] x [0, 1] [m] periodic
particles c on grid(4, 4) in box:
    U: scalar [1] = 1
    V: scalar [m] = 0
let q = 2
timeloop step dt for 1:
    foreach p in c:
        let p2 = p
        let a = p.U + q.U + c.U + p2.U + time.U + p.pos.U + p.V
        p.U = a
"""


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parent.parent / "examples").rglob("*.ppme"))
                         + [None], ids=lambda p: p.name if p else "odd-property-reads")
def test_a_property_symbol_sits_on_p_dot_name_of_a_particle_variable(path):
    # units' inline p.U path trusts this of resolve: an Attr gets a property's symbol only
    # when its base is a Name resolved to a particle variable and the Attr names that
    # property (other reads, as in the odd program, take units' full checks)
    from ppme_analysis import ir
    from ppme_analysis.pipeline import check

    text = path.read_text(encoding="utf-8", errors="replace") if path else _PROPERTY_READS
    ctx = check(text, stop_after="resolve")
    reads = 0
    for node in ctx.program.walk() if ctx.program else ():
        sym = node.ann.get("symbol") if type(node) is ir.Attr else None
        if sym is not None and sym.kind == "property":
            reads += 1
            base = node.value
            assert type(base) is ir.Name and node.attr == sym.name, node
            assert base.ann["symbol"].kind == "particle-var", node
    if path is None or path.parent.name == "examples":
        assert reads >= 1
