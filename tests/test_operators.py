"""The operators pass: derived fields, redundant applications (O001/O002), hoisted loop
invariants (O003), on real programs through the lint pipeline."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

from ppme_analysis import ir
from ppme_analysis.passes.operators import HOIST_MIN_COST, OperatorFacts
from ppme_analysis.pipeline import check

from . import support
from .support import line_of, lint

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def found(ctx, family="O"):
    return support.found(ctx, family)


# A small reaction-diffusion scene; BODY is the integrator block's content.
RD = """\
module rd
param Du: [m^2/s] = 2e-5
param Dv: [m^2/s] = 1e-5
param k: [1/s] = 0.06
param dt: [s] = 1
domain box = [0, 2.5] x [0, 2.5] [m] periodic
particles c on grid(64, 64) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
    W: scalar [1/s] = 0
timeloop step dt for 10:
{body}
    every 5 steps:
        print c (U, V, W) to "rd"
"""


def rd(body: str) -> str:
    return RD.format(body=textwrap.indent(textwrap.dedent(body), "    "))


# --------------------------------------------------------------------------- the scenes


def test_gray_scott_derives_lap_u_and_lap_v_per_rk4_stage():
    ctx = check((EXAMPLES / "gray_scott.ppme").read_text(encoding="utf-8"))
    facts = ctx.facts["operators"]
    assert isinstance(facts, OperatorFacts)
    blocks = [b for b in facts.derived if b.fields]
    assert len(blocks) == 1
    (b,) = blocks
    assert isinstance(b.block, ir.Integrate) and b.block.method == "rk4" and b.set == "c"
    assert b.stages == 4  # rk4 recomputes the fields at every stage
    assert [name for name, _ in b.pairs] == ["lap_U", "lap_V"]
    assert [node for _, node in b.pairs] == [
        ir.Diff(op="lap", operand=ir.Name(id="U")),
        ir.Diff(op="lap", operand=ir.Name(id="V")),
    ]
    # the nodes are the program's own, on the equations' lines, annotated with their field
    for (name, node), line in zip(b.pairs, (26, 27)):
        assert node.span.line == line and node.ann["derived"] == name
    assert facts.redundant == [] and facts.hoisted == []
    assert found(ctx) == []


@pytest.mark.parametrize("scene", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_example_scenes_have_no_operator_warnings(scene):
    ctx = check((EXAMPLES / f"{scene}.ppme").read_text(encoding="utf-8"))
    assert [d for d in ctx.diagnostics if d.code[0] == "O" and d.severity != "info"] == []


def test_lennard_jones_hoists_the_velocity_scale_out_of_the_init_loop():
    src = (EXAMPLES / "lennard_jones.ppme").read_text(encoding="utf-8")
    ctx = check(src)
    line = next(i for i, t in enumerate(src.split("\n"), 1) if "sqrt(T0 / t)" in t)
    assert found(ctx) == []  # init runs once: recorded, not reported
    (h,) = ctx.facts["operators"].hoisted
    assert h.node == ir.Call(func="sqrt", args=(ir.BinOp("/", ir.Name(id="T0"), ir.Name(id="t")),))
    assert isinstance(h.level, ir.Foreach) and h.level.set == "atoms"
    assert h.level.span.line == line - 1 and h.node.ann["hoist"] is h
    assert not h.conditional


# --------------------------------------------------------------------------- O001


def test_repeated_laplacian_across_rk4_equations_is_redundant():
    src = rd("""\
        rk4 c:
            ∂U/∂t = Du ∇²U - k U
            ∂V/∂t = Dv ∇²V + Du ∇²U - k V
        """)
    ctx = lint(src)
    second = line_of(src, "∂V/∂t")
    assert found(ctx) == [(second, "O001")]
    (d,) = [d for d in ctx.diagnostics if d.code == "O001"]
    first = line_of(src, "∂U/∂t")
    assert f"first at line {first}, column" in d.message and "lap_U" in d.message
    facts = ctx.facts["operators"]
    (g,) = facts.redundant
    assert g.kind == "operator" and g.name == "lap_U" and g.first.span.line == first
    assert [r.span.line for r in g.repeats] == [second]
    (b,) = [b for b in facts.derived if b.fields]
    assert [n for n, _ in b.pairs] == ["lap_U", "lap_V"]
    assert [len(f.uses) for f in b.fields] == [2, 1]
    assert all(u.ann["derived"] == "lap_U" for u in b.fields[0].uses)


def test_leapfrog_writes_between_equations_give_a_new_field():
    # leapfrog applies the equations in order: the second ∇²U sees the updated U
    src = rd("""\
        leapfrog c:
            ∂V/∂t = Du ∇²U
            ∂U/∂t = k V
            ∂W/∂t = Du ∇²U k
        """)
    ctx = lint(src)
    assert found(ctx) == []
    (b,) = [b for b in ctx.facts["operators"].derived if b.fields]
    assert [n for n, _ in b.pairs] == ["lap_U", "lap_U_2"]
    assert b.stages == 1


def test_same_program_with_euler_shares_the_field():
    src = rd("""\
        euler c:
            ∂V/∂t = Du ∇²U
            ∂U/∂t = k V
            ∂W/∂t = Du ∇²U k
        """)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "∂W/∂t"), "O001")]
    (b,) = [b for b in ctx.facts["operators"].derived if b.fields]
    assert [n for n, _ in b.pairs] == ["lap_U"]


def test_write_in_a_loop_between_applications_is_not_redundant():
    src = rd("""\
        foreach p in c:
            p.W = Du ∇²p.U
            p.U = 0.5 p.U
            p.W += Du ∇²p.U
        rk4 c:
            ∂U/∂t = Du ∇²U
        """)
    ctx = lint(src)
    assert found(ctx) == []
    blocks = {b.region: b for b in ctx.facts["operators"].derived}
    # the loop (outside integrators) and the rk4 block each have their own fields; the
    # names are unique in the scene
    assert [n for n, _ in blocks["timeloop"].pairs] == ["lap_U", "lap_U_2"]
    assert [n for n, _ in blocks["rk4 c"].pairs] == ["lap_U_3"]


def test_property_access_and_bare_name_are_one_field():
    src = rd("""\
        rk4 c:
            foreach p in c:
                p.W = Du ∇²p.U
            ∂U/∂t = Du ∇²U + W
        """)
    ctx = lint(src)
    assert found(ctx) == []  # p.U and U are different values (one per particle) ...
    (b,) = [b for b in ctx.facts["operators"].derived if b.fields]
    (f,) = b.fields  # ... of one field
    assert f.name == "lap_U" and f.set == "c" and f.props == ("U",) and len(f.uses) == 2


def test_application_in_one_branch_does_not_make_a_later_one_redundant():
    src = rd("""\
        foreach p in c:
            if p.U > 0.5:
                p.W = Du ∇²p.U
            else:
                p.W = Du ∇²p.U k
            p.W += Du ∇²p.V
            if p.V > 0.5:
                p.W -= Du ∇²p.V
        """)
    ctx = lint(src)
    # ∇²p.U: once in each branch (no path evaluates it twice); ∇²p.V: before the if
    assert found(ctx) == [(line_of(src, "p.W -= Du ∇²p.V"), "O001")]


def test_several_differential_operators_are_named_by_kind():
    src = """\
    module ops
    param D: [m^2/s] = 1e-5
    param dt: [s] = 1
    domain box = [0, 2.5] x [0, 2.5] [m] periodic
    particles c on grid(64, 64) in box:
        U: scalar [1] = 1
        G: vector [1/m] = 0
        S: scalar [1/m] = 0
    timeloop step dt for 10:
        foreach p in c:
            p.G = ∇p.U
            p.S = ∂p.U/∂x
        euler c:
            ∂U/∂t = D ∇·G
        every 5 steps:
            print c (U, G, S) to "ops"
    """
    ctx = lint(src)
    assert found(ctx) == []
    names = {n: node.op for b in ctx.facts["operators"].derived for n, node in b.pairs}
    assert names == {"grad_U": "grad", "dU_dx": "partial", "div_G": "div"}


# --------------------------------------------------------------------------- O002

NB = """\
module nb
param ε: [1] = 1
param σ: [1] = 1
param m: [1] = 1
param rc: [1] = 2.5 σ
param dt: [1] = 0.005
param a: [1] = 1.6796
domain box = [0, 10 a] x [0, 10 a] x [0, 10 a] periodic
particles atoms on lattice(fcc, a) in box:
    v: vector [1] = 0
    f: vector [1] = 0
    e: scalar [1] = 0
neighbours nb of atoms cutoff rc skin 0.3 σ
timeloop step dt for 10:
    foreach p in atoms:
        p.f = 0
        foreach q in neighbours(p, nb):
            let rij = p.pos - q.pos
{inner}
    verlet atoms:
        ∂pos/∂t = v
        ∂v/∂t = f / m
    every 5 steps:
        output "thermo":
            kinetic = sum(0.5 m p.v · p.v for p in atoms)
            potential = sum(p.e for p in atoms)
"""


def nb(inner: str) -> str:
    return NB.format(inner=textwrap.indent(textwrap.dedent(inner), " " * 12))


def test_norm_twice_in_one_pair_is_redundant():
    src = nb("""\
        let r = norm(rij)
        p.f += (σ / norm(rij))^6 rij
        """)
    ctx = lint(src)
    line = line_of(src, "(σ / norm(rij))")
    assert found(ctx) == [(line, "O002")]
    (g,) = ctx.facts["operators"].redundant
    assert g.kind == "call" and g.first.span.line == line - 1
    assert g.first.ann["derived"] == g.name == g.repeats[0].ann["derived"] == "norm_1"


def test_a_write_to_the_argument_in_between_is_not_redundant():
    src = nb("""\
        let r = norm(rij)
        rij = 2 rij
        p.f += (σ / norm(rij))^6 rij
        """)
    assert found(lint(src)) == []


def test_the_inner_call_of_a_repeat_is_not_reported_again():
    src = nb("""\
        p.e += sqrt(norm(rij))
        p.e += sqrt(norm(rij)) + norm(rij)
        """)
    ctx = lint(src)
    line = line_of(src, "sqrt(norm(rij)) + norm(rij)")
    # sqrt(norm(rij)) again (its norm with it), then the bare norm(rij) again
    assert found(ctx) == [(line, "O002"), (line, "O002")]
    assert sorted(g.name for g in ctx.facts["operators"].redundant) == ["norm_1", "sqrt_1"]


def test_random_extern_and_literal_calls_are_never_merged():
    src = """\
    module rnd
    param dt: [s] = 1
    domain box = [0, 2.5] x [0, 2.5] [m] periodic
    particles c on grid(8, 8) in box:
        U: scalar [1] = 1
    init:
        foreach p in c:
            p.U = random() + random() + sqrt(2) + sqrt(2)
    timeloop step dt for 10:
        every 5 steps:
            print c (U) to "rnd"
    """
    assert found(lint(src)) == []


def test_a_value_computed_before_the_neighbour_loop_is_available_inside():
    src = nb("""\
        p.e += norm(p.v) + norm(p.v)
        """)
    ctx = lint(src)
    assert (line_of(src, "norm(p.v) + norm(p.v)"), "O002") in found(ctx)


# --------------------------------------------------------------------------- O003

DEM = """\
module dem
param kn: [N/m] = 7.849
param γn: [1/s] = 3.401
param R: [m] = 0.06
param m: [kg] = 0.001
param dt: [s] = 1e-4
domain box = [0, 1.2] x [0, 1.2] x [0, 1.2] [m] periodic
particles grains on box([0.12, 1.08] x [0.12, 1.08] x [0.12, 1.08] [m], 2 R) in box:
    v: vector [m/s] = 0
    F: vector [N] = 0
    s: scalar [1/s] = 0
neighbours nb of grains cutoff 2 R skin 0.4 R
timeloop step dt for 10:
    foreach p in grains:
        p.F = 0
        foreach q in neighbours(p, nb):
            let rij = p.pos - q.pos
            let r = norm(rij)
            let δ = 2 R - r
{inner}
    leapfrog grains:
        ∂v/∂t = F / m
        ∂pos/∂t = v
    every 5 steps:
        output "energy":
            kinetic = sum(0.5 m p.v · p.v for p in grains)
            spin = sum(p.s for p in grains)
"""


def dem(inner: str) -> str:
    return DEM.format(inner=textwrap.indent(textwrap.dedent(inner), " " * 12))


def hoists(ctx):
    return [(h.node.span.line, h.level) for h in ctx.facts["operators"].hoisted]


def test_param_only_expression_is_hoisted_out_of_both_loops():
    src = dem("""\
        if δ > 0:
            p.F += kn δ rij / r - γn m m / (m + m) (p.v - q.v)
        """)
    ctx = lint(src)
    line = line_of(src, "(m + m)")
    assert found(ctx) == [(line, "O003")]
    (h,) = ctx.facts["operators"].hoisted
    # the largest invariant part: γn m m / (m + m) (left-associative juxtaposition)
    assert h.node == ir.BinOp("/", ir.BinOp("*", ir.BinOp("*", ir.Name(id="γn"), ir.Name(id="m")),
                                            ir.Name(id="m")),
                              ir.BinOp("+", ir.Name(id="m"), ir.Name(id="m")))
    assert isinstance(h.level, ir.Foreach) and h.level.set == "grains"  # out of the outer loop
    assert isinstance(h.inner, ir.Foreach) and h.inner.neighbours_of == "p"
    assert h.conditional  # it sits under `if δ > 0`
    assert h.cost >= HOIST_MIN_COST


def test_cheap_invariants_stay():
    # 2 R, R² and (1/2) m are one operation (or folded): below the threshold
    src = dem("""\
        if δ > 0:
            p.F += kn (2 R - r) rij / r - 1/2 m (p.v - q.v) γn R² / R²
        """)
    ctx = lint(src)
    assert found(ctx) == []
    assert ctx.facts["operators"].hoisted == []


def test_outer_particle_property_is_hoisted_out_of_the_neighbour_loop_only():
    src = dem("""\
        p.s += norm(p.v) / R
        """)
    ctx = lint(src)
    line = line_of(src, "norm(p.v) / R")
    assert found(ctx) == [(line, "O003")]
    (h,) = ctx.facts["operators"].hoisted
    assert isinstance(h.level, ir.Foreach) and h.level.neighbours_of == "p"


def test_written_inside_the_loop_is_not_invariant():
    src = dem("""\
        p.s += norm(p.v) / R
        p.v = 0.9 p.v
        """)
    ctx = lint(src)
    assert ctx.facts["operators"].hoisted == [] and found(ctx) == []


def test_reduction_inside_a_particle_loop_is_hoisted():
    src = rd("""\
        foreach p in c:
            p.W = (p.U - mean(q.U for q in c)) k
        rk4 c:
            ∂U/∂t = Du ∇²U
        """)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "mean(q.U"), "O003")]
    (h,) = ctx.facts["operators"].hoisted
    assert isinstance(h.node, ir.Reduction) and isinstance(h.level, ir.Foreach)


def test_reduction_over_a_property_the_loop_writes_is_not_hoisted():
    src = rd("""\
        foreach p in c:
            p.U = p.U - mean(q.U for q in c)
        rk4 c:
            ∂U/∂t = Du ∇²U
        """)
    ctx = lint(src)
    assert ctx.facts["operators"].hoisted == []


def test_invariant_inside_an_integrator_block_is_hoisted_out_of_it():
    src = rd("""\
        rk4 c:
            ∂U/∂t = Du ∇²U - sqrt(k k + k) U
        """)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "sqrt(k k + k)"), "O003")]
    (h,) = ctx.facts["operators"].hoisted
    assert isinstance(h.level, ir.Integrate)


# --------------------------------------------------------------------------- robustness


def test_deep_expression_inside_a_loop():
    n = 3000
    src = rd(f"""\
        foreach p in c:
            p.W = k ({" + ".join(["p.U"] * n)})
        """)
    ctx = lint(src)  # no RecursionError
    assert "operators" in ctx.facts


def test_bad_examples_report_their_o_codes():
    for path in sorted((EXAMPLES / "bad").glob("O*.ppme")):
        text = path.read_text(encoding="utf-8")
        expected = set()
        for i, line in enumerate(text.split("\n"), 1):
            m = re.search(r"#\s*expect:\s*(.*)$", line)
            if m:
                expected |= {(i, c.strip()) for c in m.group(1).split(",")}
        ctx = check(text, path=str(path))
        got = {(d.span.line, d.code) for d in ctx.diagnostics
               if d.severity != "info" or d.code in {c for _, c in expected}}
        assert got == expected, path.name


def test_an_unresolved_name_is_never_hoisted():
    src = rd("""\
        foreach p in c:
            p.W = p.U sqrt(kk k + k)
        """)
    ctx = lint(src)
    assert ctx.facts["operators"].hoisted == [] and found(ctx) == []
    assert "N001" in {d.code for d in ctx.diagnostics}


# --------------------------------------------------------------------------- a second method

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_N_X = 3
_STMT = st.one_of(
    st.tuples(st.just("sqrt"), st.integers(0, _N_X - 1)),  # let a = sqrt(xJ)
    st.tuples(st.just("write"), st.integers(0, _N_X - 1)),  # xJ = xJ + 1
    st.tuples(st.just("if"), st.integers(0, _N_X - 1)),  # if r > R: let a = sqrt(xJ)
)


def _straight_line_redundancy(stmts):
    """Brute force: which statements repeat sqrt(xJ) with no write to xJ since an earlier
    application on every path (applications inside an `if` count only inside it)."""
    available = set()
    redundant = []
    for k, (kind, j) in enumerate(stmts):
        if kind == "write":
            available.discard(j)
        elif kind == "sqrt":
            if j in available:
                redundant.append(k)
            available.add(j)
        elif kind == "if" and j in available:
            redundant.append(k)
    return redundant


@settings(max_examples=25, deadline=None)
@given(st.lists(_STMT, min_size=1, max_size=10))
def test_redundant_calls_match_a_brute_force_reference(stmts):
    lines = [f"let x{j} = r / R" for j in range(_N_X)]
    first = len(lines)
    used = []
    for k, (kind, j) in enumerate(stmts):
        if kind == "sqrt":
            lines.append(f"let a{k} = sqrt(x{j})")
            used.append(f"a{k}")
        elif kind == "write":
            lines.append(f"x{j} = x{j} + 1")
        else:
            lines.append(f"if r > R:\n    p.s += sqrt(x{j}) / dt")
    total = " + ".join(used + [f"x{j}" for j in range(_N_X)])
    lines.append(f"p.F += kn ({total}) rij")
    src = dem("\n".join(lines) + "\n")
    ctx = lint(src)
    # the inner loop's body starts after `let δ`; each generated statement is one line
    # except `if` (two lines), so count lines to find each statement's first line
    body_start = line_of(src, "let δ = 2 R - r") + 1
    starts, ln = [], body_start + first
    for kind, _ in stmts:
        starts.append(ln)
        ln += 2 if kind == "if" else 1
    expected = [starts[k] + (1 if stmts[k][0] == "if" else 0) for k in _straight_line_redundancy(stmts)]
    assert [line for line, code in found(ctx) if code == "O002"] == expected
    assert [d for d in ctx.diagnostics if d.severity == "error"] == []


TWO_SETS = """\
module two "two sets with the same property name"
param dt: [s] = 1
domain box = [0, 1] [m] periodic
particles a on box([0.1, 0.9] [m], 0.2 [m]) in box:
    v: vector [m/s] = 0
particles b on box([0.1, 0.9] [m], 0.2 [m]) in box:
    v: vector [m/s] = 0
timeloop step dt for 10:
    leapfrog a:
        ∂pos/∂t = v
    leapfrog b:
        ∂pos/∂t = v
    every 5 steps:
        output "speeds":
            sa = sum(norm(p.v) for p in a)
            sb = sum(norm(p.v) for p in {other})
"""


def test_same_text_over_different_sets_is_not_redundant():
    # `p.v` of a reduction over a and of one over b are different values
    assert found(lint(TWO_SETS.format(other="b"))) == []
    # within one reduction the second norm really is the first one again
    src = TWO_SETS.format(other="b").replace("sum(norm(p.v) for p in a)",
                                             "sum(norm(p.v) + norm(p.v) for p in a)")
    assert found(lint(src)) == [(line_of(src, "sa = "), "O002")]


# --------------------------------------------------------------------------- two methods


def _operator_outcome(src: str, summarised: bool):
    """Diagnostics and facts of the operators and liveness passes, computed from the scene
    model's one-walk summaries or (``summarised=False``) by walking every expression."""
    from ppme_analysis import passes
    from ppme_analysis.passes.liveness import scene_model

    ctx = check(src, stop_after="units")
    model = scene_model(ctx)
    if not summarised:
        model.expr_info.clear()  # every expression looks unsummarised: the passes walk it
    for name in ("operators", "liveness"):
        ctx.current_pass = name
        passes.get_pass(name)().apply(ctx)

    def where(n):
        return (type(n).__name__, n.span.line, n.span.col, n.span.end_col)

    ops, live = ctx.facts["operators"], ctx.facts["liveness"]
    return (
        [(d.code, d.span, d.message, d.fixes) for d in ctx.diagnostics],
        [(where(h.node), where(h.level), where(h.inner), h.cost, h.conditional)
         for h in ops.hoisted],
        [(g.kind, g.name, where(g.first), [where(r) for r in g.repeats]) for g in ops.redundant],
        [(b.region, [(f.name, where(f.node), f.props, [where(u) for u in f.uses])
                     for f in b.fields]) for b in ops.derived],
        {k: (v.allocated, v.ghosted, v.ghost_reasons, v.dropped) for k, v in live.sets.items()},
        [where(s) for s in live.dead],
    )


@pytest.mark.parametrize("name", ["dem_avalanche", "gray_scott", "lennard_jones"])
def test_summaries_give_what_walking_every_expression_gives(name):
    src = (EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8")
    # and with repeats, invariants and reductions inside loops and integrators added
    lines = src.split("\n")
    for i in range(len(lines) - 1, 0, -1):
        if lines[i].lstrip().startswith(("let ", "∂")) and len(lines[i]) < 90:
            lines.insert(i + 1, lines[i].replace("let ", "let _again_", 1))
    for variant in (src, "\n".join(lines)):
        assert _operator_outcome(variant, True) == _operator_outcome(variant, False)


def test_summaries_of_reductions_and_invariants_match_the_walk():
    src = TWO_SETS.format(other="b").replace(
        "∂pos/∂t = v\n    leapfrog b:",
        "∂pos/∂t = v + sum(p.v for p in b) / sqrt(dt dt + dt)\n    leapfrog b:")
    summarised = _operator_outcome(src, True)
    assert summarised == _operator_outcome(src, False)
    # the whole right side is hoisted out of `leapfrog a`: reduction 20, sqrt 8, and one
    # each for the division, the product and the sum inside the root
    (hoist,) = summarised[1]
    assert hoist[0][0] == "BinOp" and hoist[1][0] == "Integrate" and hoist[3] == 20 + 8 + 3


# --------------------------------------------------------------------------- number literals


def test_a_number_written_two_ways_is_one_operand():
    # 2 and 2.0 are one number: sqrt(p.U / 2) is computed again as sqrt(p.U / 2.0); 3 is
    # another number, so sqrt(p.U / 3) is a new value
    src = rd("""\
        foreach p in c:
            let a = sqrt(p.U / 2) + sqrt(p.V^2 + 1)
            let b = sqrt(p.U / 2.0) + sqrt(p.V^2.0 + 1)
            let d = sqrt(p.U / 3)
            p.W = (a + b + d) k
    """)
    ctx = lint(src)
    line_b = line_of(src, "let b")
    assert found(ctx) == [(line_b, "O002"), (line_b, "O002")]
    first = [d for d in ctx.diagnostics if d.code == "O002"]
    assert [d.span.col for d in first] == [17, 35]
