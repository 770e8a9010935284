"""The liveness pass: unused declarations (L001-L005, L008), values never used (L006),
reads before any write (L007), and the facts the code generator uses (allocated, ghosted,
dropped, dead statements), on real programs through the lint pipeline."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

from ppme_analysis.passes.liveness import LivenessFacts
from ppme_analysis.pipeline import check

from . import support
from .support import apply_fix, line_of, lint

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def found(ctx, family="L"):
    return support.found(ctx, family)


def scene(name):
    return (EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8")


# --------------------------------------------------------------------------- the scenes


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_example_scenes_have_no_liveness_findings(name):
    ctx = check(scene(name))
    assert found(ctx) == []
    assert isinstance(ctx.facts["liveness"], LivenessFacts)
    assert ctx.facts["liveness"].dead == []


def test_dem_ghosts_exactly_pos_v_and_omega_of_grains_and_walls():
    src = scene("dem_avalanche")
    facts = check(src).facts["liveness"]
    assert set(facts.sets) == {"grains", "walls"}
    # an independent count: what the neighbour variable q reads in the source
    across = set(re.findall(r"\bq\.(\w+)", src))
    assert across == {"pos", "v", "ω"}
    for s in ("grains", "walls"):
        assert set(facts.sets[s].ghosted) == across
    g, w = facts.sets["grains"], facts.sets["walls"]
    assert g.allocated == ("pos", "v", "ω", "F", "T") and g.dropped == ()
    assert w.allocated == ("pos", "v", "ω") and w.dropped == ()
    assert set(g.written) == {"pos", "v", "ω", "F", "T"} and w.written == ()
    assert facts.nlists_used == ("nb",) and facts.contacts_used == ("ut",)
    assert g.ghost_written == ()  # only p is written in the neighbour loop


def test_gray_scott_ghosts_the_laplacian_operands_only():
    facts = check(scene("gray_scott")).facts["liveness"]
    c = facts.sets["c"]
    assert c.allocated == ("pos", "U", "V")
    # ∇²U, ∇²V read U and V at the neighbours; on a regular grid no positions are needed
    assert c.ghosted == ("U", "V")
    assert facts.nlists_used == () and facts.contacts_used == ()


def test_lennard_jones_ghosts_positions_and_allocates_the_energy():
    facts = check(scene("lennard_jones")).facts["liveness"]
    atoms = facts.sets["atoms"]
    assert atoms.allocated == ("pos", "v", "f", "epot")
    assert atoms.ghosted == ("pos",)
    assert facts.params_used == ("ρ", "a", "ε", "σ", "m", "T0", "rc", "dt", "ecut")


def test_operator_on_scattered_particles_ghosts_positions_too():
    src = """\
    module scattered
    param D: [m^2/s] = 1e-5
    param dt: [s] = 1
    domain box = [0, 1] x [0, 1] [m] periodic
    particles c on box([0.05, 0.95] x [0.05, 0.95] [m], 0.05 [m]) in box:
        U: scalar [1] = 1
    timeloop step dt for 10:
        euler c:
            ∂U/∂t = D ∇²U
        every 5 steps:
            print c (U) to "s"
    """
    c = lint(src).facts["liveness"].sets["c"]
    assert set(c.ghosted) == {"pos", "U"}  # DC-PSE weights need the neighbours' positions


# --------------------------------------------------------------------------- L001

RD = """\
module rd
param Du: [m^2/s] = 2e-5
param k: [1/s] = 0.06
param dt: [s] = 1
domain box = [0, 2.5] x [0, 2.5] [m] periodic
particles c on grid(64, 64) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
    W: scalar [1] = 0
{init}
timeloop step dt for 10:
{body}
    every 5 steps:
        print c (U) to "rd"
"""


def rd(body: str, init: str = "") -> str:
    init_block = "init:\n" + textwrap.indent(textwrap.dedent(init), "    ") if init else ""
    return RD.format(body=textwrap.indent(textwrap.dedent(body), "    "), init=init_block)


def test_unused_property_is_reported_with_a_fix_deleting_its_line():
    src = rd("""\
        euler c:
            ∂U/∂t = Du ∇²U
            ∂V/∂t = k V
        """)
    ctx = lint(src)
    # V is advanced but never printed: written, never read; W is never touched at all
    assert found(ctx) == [(line_of(src, "V: scalar"), "L006"), (line_of(src, "W: scalar"), "L001")]
    (d,) = [d for d in ctx.diagnostics if d.code == "L001"]
    assert "'W' of 'c'" in d.message and d.fixes and d.fixes[0].safe
    fixed = apply_fix(src, d.fixes[0])
    assert fixed.split("\n") == [x for x in src.split("\n") if "W: scalar" not in x]
    assert (line_of(fixed, "V: scalar"), "L006") in found(lint(fixed))
    assert not any(d.code == "L001" for d in lint(fixed).diagnostics)
    c = ctx.facts["liveness"].sets["c"]
    # V's equation reads V, so V stays allocated (unless the equation is skipped as dead)
    assert c.allocated == ("pos", "U", "V") and c.dropped == ("W",)
    assert c.needed == ("pos", "U") and c.written == ("U", "V") and c.read == ("U", "V")
    # the code generator skips the equation that only feeds V
    dead = ctx.facts["liveness"].dead
    assert [type(s).__name__ for s in dead] == ["Equation"] and dead[0].target == "V"
    assert dead[0].ann["dead"] is True


def test_property_only_read_by_unused_values():
    src = rd("""\
        foreach p in c:
            p.V = p.W k dt
        euler c:
            ∂U/∂t = Du ∇²U
        """)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "V: scalar"), "L006"), (line_of(src, "W: scalar"), "L001")]
    w = next(d for d in ctx.diagnostics if d.code == "L001")
    assert "only read" in w.message and w.fixes == ()  # deleting it would break p.W
    c = ctx.facts["liveness"].sets["c"]
    assert c.dropped == ("V",) and "W" in c.allocated and "W" not in c.needed
    # the statement and its loop are both skipped
    assert {type(s).__name__ for s in ctx.facts["liveness"].dead} == {"Assign", "Foreach"}


def test_value_chains_into_an_output_are_live():
    src = rd("""\
        foreach p in c:
            let a = p.W k
            p.V = a dt
        euler c:
            ∂U/∂t = Du ∇²U - k V
        """)
    ctx = lint(src)
    assert found(ctx) == []
    assert ctx.facts["liveness"].sets["c"].allocated == ("pos", "U", "V", "W")


def test_a_condition_keeps_what_it_reads_alive():
    src = rd("""\
        foreach p in c:
            if p.W > 0.5:
                p.U = 0
        euler c:
            ∂U/∂t = Du ∇²U
        """)
    ctx = lint(src)
    assert (line_of(src, "W: scalar"), "L001") not in found(ctx)
    assert "W" in ctx.facts["liveness"].sets["c"].allocated


# --------------------------------------------------------------------------- L002


def test_unused_param_with_fix_and_params_used_by_params():
    src = """\
    module p
    param Du: [m^2/s] = 2e-5
    param Dv: [m^2/s] = Du / 2
    param Dw: [m^2/s] = 1e-5
    param dt: [s] = 1
    domain box = [0, 2.5] x [0, 2.5] [m] periodic
    particles c on grid(64, 64) in box:
        U: scalar [1] = 1
    timeloop step dt for 10:
        euler c:
            ∂U/∂t = Dv ∇²U
        every 5 steps:
            print c (U) to "p"
    """
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "param Dw"), "L002")]
    (d,) = ctx.diagnostics
    fixed = apply_fix(textwrap.dedent(src), d.fixes[0])
    assert "Dw" not in fixed and found(lint(fixed)) == []


# --------------------------------------------------------------------------- L003 / L004

GRAINS = """\
module g
param kn: [N/m] = 7.849
param R: [m] = 0.06
param m: [kg] = 0.001
param dt: [s] = 1e-4
domain box = [0, 1.2] x [0, 1.2] x [0, 1.2] [m] periodic
particles grains on box([0.12, 1.08] x [0.12, 1.08] x [0.12, 1.08] [m], 2 R) in box:
    v: vector [m/s] = 0
    F: vector [N] = 0
{props}
neighbours nb of grains cutoff 2 R skin 0.4 R
{decls}
timeloop step dt for 10:
    foreach p in grains:
        p.F = 0
        foreach q in neighbours(p, nb):
            let rij = p.pos - q.pos
            let r = norm(rij)
{inner}
    leapfrog grains:
        ∂v/∂t = F / m
        ∂pos/∂t = v
    every 5 steps:
        output "energy":
            kinetic = sum(0.5 m p.v · p.v for p in grains)
{out}
"""


def grains(inner: str, decls: str = "", out: str = "", props: str = "") -> str:
    return GRAINS.format(inner=textwrap.indent(textwrap.dedent(inner), " " * 12), decls=decls,
                         out=textwrap.indent(out, " " * 12), props=textwrap.indent(props, "    "))


FAR = "neighbours far of grains cutoff 4 R skin 0.4 R\n"
E = "e: scalar [J]"


FORCE = """\
if r < 2 R:
    p.F += kn (2 R - r) rij / r
"""


def test_unused_neighbour_list_and_contact():
    src = grains(FORCE, decls=FAR + "contact ut: vector [m] = 0 on nb\ncontact s: scalar [m] = 0 on far")
    ctx = lint(src)
    assert found(ctx) == [
        (line_of(src, "neighbours far"), "L003"),
        (line_of(src, "contact ut"), "L004"),
        (line_of(src, "contact s"), "L004"),
    ]
    by = {d.message: d for d in ctx.diagnostics if d.code.startswith("L")}
    far = next(d for d in by.values() if d.code == "L003")
    assert far.fixes == ()  # the contact `s` is declared on it: deleting it would break s
    for d in by.values():
        if d.code == "L004":
            assert d.fixes and d.fixes[0].safe
    facts = ctx.facts["liveness"]
    assert facts.nlists_used == ("nb",) and facts.contacts_used == ()


def test_unused_neighbour_list_without_contacts_has_a_fix():
    src = grains(FORCE, decls=FAR)
    ctx = lint(src)
    (d,) = [d for d in ctx.diagnostics if d.code == "L003"]
    fixed = apply_fix(src, d.fixes[0])
    assert "neighbours far" not in fixed and found(lint(fixed)) == []


def test_contact_written_but_never_read():
    src = grains(FORCE + "ut += (p.v - q.v) dt\n", decls="contact ut: vector [m] = 0 on nb")
    ctx = lint(src)
    assert (line_of(src, "contact ut"), "L006") in found(ctx)


# --------------------------------------------------------------------------- L005


def test_unused_local_fix_and_exemptions():
    src = grains("""\
        let vij = p.v - q.v
        let _spare = p.v - q.v
        let noise = norm(rij) + r
        if r < 2 R:
            let unused = r
            p.F += kn (2 R - r) rij / r
        """)
    ctx = lint(src)
    l5 = [d for d in ctx.diagnostics if d.code == "L005"]
    assert [(d.span.line, d.data["local"]) for d in l5] == [
        (line_of(src, "let vij"), "vij"),
        (line_of(src, "let noise"), "noise"),
        (line_of(src, "let unused"), "unused"),
    ]
    assert all(d.fixes for d in l5)
    fixed = apply_fix(src, l5[0].fixes[0])
    assert "vij" not in fixed


def test_unused_local_as_the_only_statement_of_a_block_has_no_fix():
    src = grains("""\
        if r < 2 R:
            p.F += kn (2 R - r) rij / r
        else:
            let gap = r - 2 R
        """)
    (d,) = [d for d in lint(src).diagnostics if d.code == "L005"]
    assert d.fixes == ()


# --------------------------------------------------------------------------- L006


def test_energy_computed_and_never_output():
    inner = FORCE + "    p.e += 0.5 kn (2 R - r)²\n"
    src = grains(inner, props=E)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "e: scalar"), "L006")]
    assert "e" in ctx.facts["liveness"].sets["grains"].dropped
    # output it, and it is live (and then it is set before read? no: += reads it first)
    src2 = grains("p.e = 0\n" + inner, out="energy = sum(p.e for p in grains)", props=E)
    ctx2 = lint(src2)
    assert not any(d.code == "L006" for d in ctx2.diagnostics)
    assert "e" in ctx2.facts["liveness"].sets["grains"].allocated


# --------------------------------------------------------------------------- L007


def test_read_before_any_write():
    inner = FORCE + "    p.e += 0.5 kn (2 R - r)²\n"
    src = grains(inner, out="energy = sum(p.e for p in grains)", props=E)
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "p.e += "), "L007")]
    assert "'e' of 'grains'" in ctx.diagnostics[0].message


def test_written_in_init_for_every_particle_is_not_read_before_write():
    src = grains(FORCE + "    p.e += 0.5 kn (2 R - r)²\n", out="energy = sum(p.e for p in grains)", props=E)
    src = src.replace("timeloop", "init:\n    foreach p in grains:\n        p.e = 0\ntimeloop")
    assert found(lint(src)) == []


def test_written_in_one_branch_only_is_still_unset():
    init = "init:\n    foreach p in grains:\n        if p.pos.x > 0.5 [m]:\n            p.e = 0\n"
    src = grains(FORCE + "    p.e += 0.5 kn (2 R - r)²\n", out="energy = sum(p.e for p in grains)", props=E)
    src = src.replace("timeloop", init + "timeloop")
    assert found(lint(src)) == [(line_of(src, "p.e += "), "L007")]
    both = init + "        else:\n            p.e = 1 [J]\n"
    src2 = src.replace(init, both)
    assert found(lint(src2)) == []


def test_integrator_reads_the_value_it_advances():
    src = """\
    module i
    param k: [1/s] = 0.1
    param dt: [s] = 1
    domain box = [0, 2.5] x [0, 2.5] [m] periodic
    particles c on grid(8, 8) in box:
        U: scalar [1]
    timeloop step dt for 10:
        euler c:
            ∂U/∂t = -k
        every 5 steps:
            print c (U) to "i"
    """
    assert found(lint(src)) == [(line_of(src, "∂U/∂t"), "L007")]


# --------------------------------------------------------------------------- L008


def test_unused_extern():
    src = """\
    module e
    param Du: [m^2/s] = 2e-5
    param dt: [s] = 1
    extern src(u: scalar [1]) -> scalar [1/s] from "mylib.sources"
    extern used(u: scalar [1]) -> scalar [1/s] from "mylib.sources"
    domain box = [0, 2.5] x [0, 2.5] [m] periodic
    particles c on grid(8, 8) in box:
        U: scalar [1] = 1
    timeloop step dt for 10:
        euler c:
            ∂U/∂t = Du ∇²U + used(U)
        every 5 steps:
            print c (U) to "e"
    """
    ctx = lint(src)
    assert found(ctx) == [(line_of(src, "extern src"), "L008")]
    assert ctx.facts["liveness"].externs_used == ("used",)


# --------------------------------------------------------------------------- ghosts


def test_writes_through_the_neighbour_are_recorded_for_reverse_ghosts():
    src = grains("""\
        if r < 2 R:
            p.F += kn (2 R - r) rij / r
            q.F -= kn (2 R - r) rij / r
        """)
    g = lint(src).facts["liveness"].sets["grains"]
    assert g.ghost_written == ("F",)
    assert g.ghosted == ("pos",)  # q.F is written, not read


def test_two_sets_in_one_list_ghost_both():
    src = scene("dem_avalanche").replace("(p.ω + q.ω)", "(p.ω + p.ω)")
    facts = check(src).facts["liveness"]
    for s in ("grains", "walls"):
        assert facts.sets[s].ghosted == ("pos", "v")


# --------------------------------------------------------------------------- report


def test_explain_scene_report():
    # imported here, not at collection: test_lint_cli checks the CLI without this module
    from ppme_analysis.scene_report import explain

    text = explain(check(scene("dem_avalanche"), path="dem.ppme"))
    assert "grains  allocated pos, v, ω, F, T" in text
    assert "ghosted   pos (q.pos at 42:31), v (q.v at 47:33), ω (q.ω at 49:46)" in text
    assert "neighbour lists used: nb" in text and "contacts used: ut" in text
    gs = explain(check(scene("gray_scott"), path="gs.ppme"))
    assert "rk4 c (line 25, computed at each of the 4 stages of a step): " \
           "lap_U = ∇²U, lap_V = ∇²V" in gs
    lj = explain(check(scene("lennard_jones"), path="lj.ppme"))
    assert "31:16 sqrt(T0 / t) out of 'foreach p in atoms' (line 30)" in lj
    assert explain(check("module", path="x.ppme")).startswith("scene")


def test_bad_examples_report_their_l_codes():
    for path in sorted((EXAMPLES / "bad").glob("L*.ppme")):
        text = path.read_text(encoding="utf-8")
        expected = set()
        for i, line in enumerate(text.split("\n"), 1):
            m = re.search(r"#\s*expect:\s*(.*)$", line)
            if m:
                expected |= {(i, c.strip()) for c in m.group(1).split(",")}
        ctx = check(text, path=str(path))
        got = {(d.span.line, d.code) for d in ctx.diagnostics if d.severity != "info"}
        assert got == expected, path.name


def test_hostile_inputs_do_not_raise():
    for src in ["(" * 5000, "param x = " + "1+" * 20000 + "1\n", "timeloop step 1 for 1:\n" +
                "".join("    " * i + "    if 1 > 0:\n" for i in range(60)), "\x00", ""]:
        ctx = check(src)
        assert all(d.code for d in ctx.diagnostics)
    dem = scene("dem_avalanche")
    for cut in range(7, len(dem), len(dem) // 40):
        check(dem[:cut])


def test_a_name_error_does_not_cascade_into_unused_findings():
    src = """\
    module typo
    param D: [m^2/s] = 1e-5
    param k: [1/s] = 0.05
    param dt: [s] = 0.1
    domain box = [0, 1] x [0, 1] [m] periodic
    particles c on grid(32, 32) in box:
        U: scalar [1] = 1
    timeloop step dt for 10:
        euler c:
            ∂U/∂t = D ∇²U - kk U
        every 5 steps:
            print c (U) to "t"
    """
    ctx = lint(src)
    assert [d.code for d in ctx.diagnostics if d.severity != "info"] == ["N001"]
    # the facts are still there for tools that want them
    assert ctx.facts["liveness"].params_used == ("D", "dt")
    fixed = lint(src.replace("kk U", "k U"))
    assert found(fixed) == [] and fixed.facts["liveness"].params_used == ("D", "k", "dt")


def test_params_used_only_in_declarations_are_used():
    src = """\
    module decls
    param L: [m] = 1
    param h: [m] = 0.1
    param n0: [1] = 4
    param rc: [m] = 0.25
    param U0: [1] = 2
    param dt: [s] = 1
    domain box = [0, L] x [0, L] [m] periodic
    particles c on box([0, 0.5 L] x [0, 0.5 L] [m], h) + grid(n0, n0) in box:
        U: scalar [1] = U0 + 0 pos.x / (1 [m])
    neighbours nb of c cutoff rc skin 0.1 rc
    timeloop step dt for 10:
        foreach p in c:
            foreach q in neighbours(p, nb):
                p.U += 0 q.U
        every 5 steps:
            print c (U) to "d"
    """
    ctx = lint(src)
    assert found(ctx) == []
    assert ctx.facts["liveness"].params_used == ("L", "h", "n0", "rc", "U0", "dt")


# --------------------------------------------------------------------------- a second method

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_PROPS = ("a", "b", "c", "d")


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(("p", "q")), st.sampled_from(_PROPS)), max_size=6))
def test_ghosts_and_unused_properties_match_the_reads(reads):
    terms = " + ".join(f"{v}.{x}" for v, x in reads) or "0 [1/s]"
    props = "s: scalar [1/s] = 0\n" + "".join(f"{x}: scalar [1/s] = 1 [1/s]\n" for x in _PROPS)
    src = grains(FORCE + f"p.s += 0.5 ({terms})\n", props=props,
                 out="spin = sum(p.s for p in grains)")
    ctx = lint(src)
    g = ctx.facts["liveness"].sets["grains"]
    # by hand: q.x ghosts x; pos is ghosted for the neighbour search; p.x ghosts nothing
    assert set(g.ghosted) == {"pos"} | {x for v, x in reads if v == "q"}
    read = {x for _, x in reads}
    assert set(g.allocated) == {"pos", "v", "F", "s"} | read
    assert set(g.dropped) == set(_PROPS) - read
    expected = sorted((line_of(src, f"{x}: scalar"), "L001") for x in set(_PROPS) - read)
    assert found(ctx) == expected


# --------------------------------------------------------------------------- the model's caches

_REBINDING = """\
param k: [1/s] = 0.5
param dt: [s] = 0.01
domain box = [0, 1] x [0, 1] [m] periodic
particles c on grid(4, 4) in box:
    U: scalar [1] = 1
    V: scalar [1] = 0
neighbours nb of c cutoff 0.3 [m]
timeloop step dt for 10:
    foreach p in c:
        let a = p.U + p.V
        let b = a * p.U
        if b > 0:
            let a = b + p.V
            p.V = a k dt
        foreach q in neighbours(p, nb):
            let b = q.U + a p.U
            let p = b
            p.V += p.U + p + a k dt
        let p = 2
        let a = p + b
        p.U = a + p.U
    print c (U, V) to "out"
"""


class _Forgetful(dict):
    """A cache that never keeps anything: every look-up misses."""

    def __setitem__(self, key, value):
        pass

    def setdefault(self, key, default=None):
        return default


def _model_dump(model):
    order = {id(n): i for i, n in enumerate(model.program.walk())}

    def ids(d):  # id(node) -> value, in walk order (ids are not stable across builds)
        return sorted((order[k], v) for k, v in d.items())

    return (
        [(b.uid, b.kind, b.name, b.level, b.sets, b.nlist, b.outer) for b in model.bindings],
        ids(model.sym),
        ids({k: (sorted(reads), [order[id(x)] for x in events], flags)
             for k, (reads, events, flags) in model.expr_info.items()}),
        ids(model.op_info), ids(model.writes),
        ids({k: sorted(v) for k, v in model.frame_writes.items()}),
        [i for i, _ in ids(dict.fromkeys(model.pvar_base, 0))],
    )


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche", "rebinding"])
def test_scene_model_caches_change_nothing(name, monkeypatch):
    # The model builder remembers what a name or p.U means in a block (_Env.plain and
    # _Env.props, filled ahead for a let's own name): built without those memories, by
    # looking every name up, the model must be the same, also when a name is bound again
    # in the block (`let p` inside `foreach p`, a duplicate resolve reports).
    from ppme_analysis.passes import liveness as L

    src = _REBINDING if name == "rebinding" else scene(name)
    ctx = check(src, stop_after="units")
    cached = _model_dump(L._ModelBuilder(ctx.program).build())
    plain_init = L._Env.__init__

    def forgetful_init(self, *args, **kw):
        plain_init(self, *args, **kw)
        self.plain = _Forgetful()
        self.props = _Forgetful()

    monkeypatch.setattr(L._Env, "__init__", forgetful_init)
    looked_up = _model_dump(L._ModelBuilder(ctx.program).build())
    assert cached == looked_up
    assert cached[1]  # (names were resolved at all)


def test_let_bindings_are_whole_bindings():
    # _ModelBuilder._let fills a local's Binding field by field (without the call of the
    # class): each must equal the Binding the class itself makes, every field set
    from ppme_analysis.passes.liveness import Binding, scene_model

    ctx = check(scene("lennard_jones"), stop_after="units")
    model = scene_model(ctx)
    locals_ = [b for b in model.bindings if b.kind == "local"]
    assert locals_
    for b in locals_:
        assert b == Binding(b.uid, "local", b.name, b.node, b.level)
