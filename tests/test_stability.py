"""The stability pass (S family), through real programs.

Every limit is checked against an independent computation: the eigenvalues of the
discrete Laplacian (numpy) and the amplification polynomial of the method; a direct
integration of the head-on collision; the analytic curvature of the Lennard-Jones well.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from ppme_analysis import pipeline
from ppme_analysis.passes.stability import HERTZ_DURATION

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
GRAY_SCOTT = (EXAMPLES / "gray_scott.ppme").read_text(encoding="utf-8")
LJ = (EXAMPLES / "lennard_jones.ppme").read_text(encoding="utf-8")
DEM = (EXAMPLES / "dem_avalanche.ppme").read_text(encoding="utf-8")


def check(src: str):
    ctx = pipeline.check(src, stop_after="stability")
    assert "stability" in ctx.done, ctx.diagnostics
    stab = [d for d in ctx.diagnostics if d.code.startswith("S")]
    return ctx, stab, ctx.facts["stability"]["limits"]


def edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def limits_of(limits, kind):
    return [lim for lim in limits if lim["check"] == kind]


# --------------------------------------------------------------------------- diffusion


def _laplacian_max_eigenvalue(nx, ny, hx, hy):
    """The largest |eigenvalue| of the periodic 5-point Laplacian, from the matrix."""
    n = nx * ny
    A = np.zeros((n, n))
    for i in range(nx):
        for j in range(ny):
            k = i * ny + j
            A[k, k] = -2 / hx**2 - 2 / hy**2
            A[k, ((i + 1) % nx) * ny + j] += 1 / hx**2
            A[k, ((i - 1) % nx) * ny + j] += 1 / hx**2
            A[k, i * ny + (j + 1) % ny] += 1 / hy**2
            A[k, i * ny + (j - 1) % ny] += 1 / hy**2
    return float(-np.linalg.eigvalsh(A).min())


def _amplification(method, z):
    if method == "euler":
        return abs(1 + z)
    return abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


@pytest.mark.parametrize("dt, flagged", [("1", False), ("1.5", False), ("2", True)])
def test_gray_scott_rk4_limit(dt, flagged):
    src = edit(GRAY_SCOTT, "param dt: [s] = 1\n", f"param dt: [s] = {dt}\n")
    _, diags, limits = check(src)
    h = 2.5 / 256
    want = 2.785 / 2 * h**2 / (2 * 2 * 2e-5)  # DESIGN.md: ≈ 1.66 s
    u = [lim for lim in limits_of(limits, "diffusion") if lim["equation"] == "U"][0]
    assert u["method"] == "rk4" and u["limit"] == pytest.approx(want, rel=1e-12)
    assert u["values"] == {"h": h, "d": 2, "Du": 2e-5}
    v = [lim for lim in limits_of(limits, "diffusion") if lim["equation"] == "V"][0]
    assert v["limit"] == pytest.approx(2 * want, rel=1e-12)
    assert [d.code for d in diags] == (["S001"] if flagged else [])
    if flagged:
        msg = diags[0].message
        assert msg.startswith(f"dt = {dt} s exceeds the rk4 diffusion limit 1.66 s")
        for part in ("2.785/2 · h²/(2·d·Du)", "h = 0.00977 m", "d = 2", "Du = 2e-05 m²/s"):
            assert part in msg
        assert diags[0].span.line == 26 and diags[0].severity == "error"


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_diffusion_limit_is_the_edge_of_the_methods_stability_region(method):
    """On a small anisotropic grid: at the computed limit the fastest Laplacian mode sits
    on the edge of the method's real stability interval (numpy eigenvalues)."""
    nx, ny, Lx, Ly, D = 8, 6, 1.0, 1.5, 3e-3
    src = f"""module diff "pure diffusion"
param D: [m^2/s] = {D}
param dt: [s] = 1
domain box = [0, {Lx}] x [0, {Ly}] [m] periodic
particles c on grid({nx}, {ny}) in box:
    U: scalar [1] = 1
timeloop step dt for 10:
    {method} c:
        ∂U/∂t = 0.5 D ∇²U
"""
    _, diags, limits = check(src)
    (lim,) = limits_of(limits, "diffusion")
    lam = 0.5 * D * _laplacian_max_eigenvalue(nx, ny, Lx / nx, Ly / ny)
    z = -lam * lim["limit"]
    assert _amplification(method, z * 0.999) <= 1.0
    assert _amplification(method, z * 1.01) > 1.0
    # dt = 1 s against the limit: flagged exactly when it is above
    assert [d.code for d in diags] == ([] if lim["limit"] >= 1 else ["S001"])


def test_euler_variant_and_integrator_not_for_diffusion():
    src = edit(GRAY_SCOTT, "    rk4 c:\n", "    euler c:\n")
    src = edit(src, "param dt: [s] = 1\n", "param dt: [s] = 1.5\n")
    _, diags, limits = check(src)
    h = 2.5 / 256
    assert [d.code for d in diags] == ["S001"]
    assert limits_of(limits, "diffusion")[0]["limit"] == pytest.approx(h**2 / (2 * 2 * 2e-5), rel=1e-12)
    assert "euler diffusion limit 1.19 s = h²/(2·d·Du)" in diags[0].message

    _, diags, limits = check(edit(GRAY_SCOTT, "    rk4 c:\n", "    leapfrog c:\n"))
    assert [d.code for d in diags] == ["S002", "S002"]
    assert "leapfrog is not suited" in diags[0].message and "1.19 s" in diags[0].message


def test_negative_diffusion_and_non_positive_dt():
    _, diags, _ = check(edit(GRAY_SCOTT, "param Du: [m^2/s] = 2e-5", "param Du: [m^2/s] = -2e-5"))
    assert [d.code for d in diags] == ["S008"]
    _, diags, limits = check(edit(GRAY_SCOTT, "param dt: [s] = 1\n", "param dt: [s] = -1\n"))
    assert [d.code for d in diags] == ["S009"] and limits == []


def test_state_dependent_coefficient_is_not_a_diffusion_constant():
    # `U ∇²U` has no scene value: no limit is claimed for it
    src = edit(GRAY_SCOTT, "∂U/∂t = Du ∇²U", "∂U/∂t = Du U ∇²U")
    _, diags, limits = check(src)
    assert [lim["equation"] for lim in limits_of(limits, "diffusion")] == ["V"]
    assert diags == []


# --------------------------------------------------------------------------- DEM


def _collision_time(K, alpha, m_eff, v0, steps=20000):
    """Direct integration (rk4) of m δ'' = -K δ^α from δ = 0, δ' = v0 until δ = 0 again."""
    def acc(d):
        return -K * max(d, 0.0) ** alpha / m_eff

    t_guess = 4 * (m_eff * v0 ** (1 - alpha) / K) ** (1 / (alpha + 1)) + 1e-12
    dt = t_guess * 2 / steps
    d, v, t = 0.0, v0, 0.0
    while True:
        k1d, k1v = v, acc(d)
        k2d, k2v = v + dt / 2 * k1v, acc(d + dt / 2 * k1d)
        k3d, k3v = v + dt / 2 * k2v, acc(d + dt / 2 * k2d)
        k4d, k4v = v + dt * k3v, acc(d + dt * k3d)
        nd = d + dt / 6 * (k1d + 2 * k2d + 2 * k3d + k4d)
        nv = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if t > 0 and nd < 0:
            return t + dt * d / (d - nd)  # linear interpolation of the crossing
        d, v, t = nd, nv, t + dt


def test_dem_example_hertz_collision_time():
    _, diags, limits = check(DEM)
    assert diags == []
    (lim,) = limits_of(limits, "collision")
    kn, R, meff = 7.849, 0.06, 0.001 / 2
    v = math.sqrt(2 * 9.81 * 3.18)  # free fall over the domain height (z)
    K = kn / math.sqrt(2 * R)
    # the analytic Hertz duration: 2 ∫₀^δmax dδ/sqrt(v² - 4K δ^(5/2)/(5 m)) = 2.943 δmax/v
    delta_max = (5 * meff * v**2 / (4 * K)) ** 0.4
    analytic = 2 * math.sqrt(math.pi) * math.gamma(1.4) / math.gamma(0.9) * delta_max / v
    assert HERTZ_DURATION == pytest.approx(2.9432, abs=1e-4)
    assert lim["method"] == "hertz"
    assert lim["t_c"] == pytest.approx(analytic, rel=1e-12)
    assert lim["t_c"] == pytest.approx(_collision_time(K, 1.5, meff, v), rel=1e-4)
    assert lim["limit"] == pytest.approx(analytic / 50, rel=1e-12)
    assert 0.03 > lim["t_c"] > 0.028  # DESIGN.md: contacts last 0.03-0.07 s here
    assert lim["values"]["v"] == pytest.approx(v) and lim["values"]["H"] == 3.18


def test_dem_large_step_is_flagged_with_the_largest_safe_dt():
    _, diags, limits = check(edit(DEM, "param dt: [s] = 1e-4", "param dt: [s] = 5e-3"))
    assert [d.code for d in diags] == ["S003"]
    msg = diags[0].message
    t_c = limits_of(limits, "collision")[0]["t_c"]
    assert f"the largest safe dt is {t_c / 50:.3g} s" in msg
    for part in ("dt = 0.005 s", "kn = 7.85 N/m", "meff = 0.0005 kg", "v = sqrt(2·|g|·H) = 7.9 m/s",
                 "H = 3.18 m"):
        assert part in msg
    assert diags[0].span.line == 53 and diags[0].severity == "warning"


def test_dem_linear_spring_and_mass_from_the_integrator():
    # no Hertz factor in the normal force: t_c = π/sqrt(kn/m_eff)
    src = edit(DEM, "let Fn = hertz (kn δ n - γn meff vn)", "let Fn = kn δ n - γn meff vn")
    _, _, limits = check(src)
    (lim,) = limits_of(limits, "collision")
    assert lim["method"] == "linear"
    assert lim["t_c"] == pytest.approx(math.pi * math.sqrt(0.0005 / 7.849), rel=1e-12)
    assert lim["t_c"] == pytest.approx(_collision_time(7.849, 1.0, 0.0005, 1.0), rel=1e-4)

    # without a meff param the pass takes m/2 from ∂v/∂t = F / m (m = 0.004 here)
    src = src.replace("meff", "mpair").replace("param m: [kg] = 0.001", "param m: [kg] = 0.004")
    src = edit(src, "let Fn = kn δ n - γn mpair vn", "let Fn = kn δ n")
    _, diags, limits = check(src)
    (lim,) = limits_of(limits, "collision")
    assert lim["values"]["m_eff"] == pytest.approx(0.002)
    assert lim["t_c"] == pytest.approx(math.pi * math.sqrt(0.002 / 7.849), rel=1e-12)
    src = src.replace("param dt: [s] = 1e-4", "param dt: [s] = 2e-3")
    _, diags, _ = check(src)
    assert [d.code for d in diags] == ["S003"]
    assert "m_eff = m/2 = 0.002 kg (two equal grains, m = 0.004 kg)" in diags[0].message


# --------------------------------------------------------------------------- pair potentials


def test_lj_example_period_at_the_potential_minimum():
    _, diags, limits = check(LJ)
    assert diags == []
    (lim,) = limits_of(limits, "pair")
    k = 72 * 2 ** (-1 / 3)  # V'' at r_min = 2^(1/6) σ: 57.15 ε/σ²
    assert lim["values"]["r_min"] == pytest.approx(2 ** (1 / 6), rel=1e-9)
    assert lim["values"]["k"] == pytest.approx(k, rel=1e-6)
    assert lim["period"] == pytest.approx(2 * math.pi * math.sqrt(1 / k), rel=1e-6)
    assert lim["limit"] == pytest.approx(lim["period"] / 20)


@pytest.mark.parametrize("factor, flagged", [(0.95, False), (1.05, True)])
def test_lj_period_scales_with_sigma_epsilon_and_mass(factor, flagged):
    eps, sigma, m = 0.8, 1.1, 2.0
    period = 2 * math.pi * math.sqrt(m / (72 * 2 ** (-1 / 3) * eps / sigma**2))
    dt = factor * period / 20
    src = edit(LJ, "param ε: [1] = 1", f"param ε: [1] = {eps}")
    src = edit(src, "param σ: [1] = 1", f"param σ: [1] = {sigma}")
    src = edit(src, "param m: [1] = 1", f"param m: [1] = {m}")
    src = edit(src, "param dt: [1] = 0.005", f"param dt: [1] = {dt!r}")
    _, diags, limits = check(src)
    (lim,) = limits_of(limits, "pair")
    assert lim["period"] == pytest.approx(period, rel=1e-6)
    assert lim["values"]["r_min"] == pytest.approx(2 ** (1 / 6) * sigma, rel=1e-9)
    assert [d.code for d in diags] == (["S004"] if flagged else [])
    if flagged:
        assert f"period/20 = {period / 20:.3g}" in diags[0].message
        assert "(" in diags[0].message and "σ = 1.1" in diags[0].message


# --------------------------------------------------------------------------- neighbour lists


def test_zero_and_missing_skin():
    _, diags, _ = check(edit(LJ, "cutoff rc skin 0.3 σ", "cutoff rc skin 0"))
    assert [d.code for d in diags] == ["S006"]
    assert "must be rebuilt every step" in diags[0].message and "skin of zero" in diags[0].message
    _, diags, _ = check(edit(LJ, "cutoff rc skin 0.3 σ", "cutoff rc"))
    assert [d.code for d in diags] == ["S006"] and "no skin" in diags[0].message


def test_cutoff_below_the_interaction_range():
    _, diags, limits = check(edit(LJ, "cutoff rc skin 0.3 σ", "cutoff 2.2 σ skin 0.3 σ"))
    assert [d.code for d in diags] == ["S005"]
    assert "interacts up to 2.5 (`r2 < rc²`)" in diags[0].message and "cut-off of nb is 2.2" in diags[0].message
    assert diags[0].span.line == 41
    # the DEM overlap test δ > 0 with δ = 2R - r gives the range 2R = 0.12
    _, diags, limits = check(edit(DEM, "cutoff 2 R skin 0.4 R", "cutoff 1.8 R skin 0.4 R"))
    assert [d.code for d in diags] == ["S005"]
    assert limits_of(limits, "cutoff")[0]["values"]["range"] == pytest.approx(0.12)


@pytest.mark.parametrize("cells, flagged", [(3, True), (4, False)])
def test_ghost_width_against_half_the_periodic_box(cells, flagged):
    a = (4 / 0.8442) ** (1 / 3)
    src = edit(LJ, "[0, 20 a] x [0, 20 a] x [0, 20 a]", f"[0, {cells} a] x [0, {cells} a] x [0, {cells} a]")
    _, diags, limits = check(src)
    (lim,) = limits_of(limits, "ghost")
    assert lim["limit"] == pytest.approx(cells * a / 2) and lim["width"] == pytest.approx(2.8)
    assert [d.code for d in diags if d.code == "S007"] == (["S007"] if flagged else [])
    # the DEM box is periodic in y only (3.0 m): half is 1.5 m
    _, _, limits = check(DEM)
    assert limits_of(limits, "ghost")[0]["limit"] == pytest.approx(1.5)


# --------------------------------------------------------------------------- examples


def test_example_scenes_are_clean_and_their_limits_recorded():
    want = {"gray_scott": ("diffusion", 1.66), "dem_avalanche": ("collision", 5.84e-4),
            "lennard_jones": ("pair", 0.0416)}
    for name, (kind, value) in want.items():
        _, diags, limits = check((EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8"))
        assert diags == [], (name, diags)
        assert min(lim["limit"] for lim in limits_of(limits, kind)) == pytest.approx(value, rel=2e-3)
        assert all(lim["ok"] for lim in limits)
        assert all(lim["text"] and "≤" in lim["text"] for lim in limits)  # what `ppme run` shows


def _expected(src: str) -> set[tuple[int, str]]:
    out = set()
    for i, line in enumerate(src.splitlines(), 1):
        m = re.search(r"#\s*expect:\s*(.*)$", line)
        if m:
            out |= {(i, c.strip()) for c in m.group(1).split(",") if c.strip()}
    return out


BAD = sorted((EXAMPLES / "bad").glob("S*.ppme"))


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_examples_report_exactly_their_expected_lines(path):
    src = path.read_text(encoding="utf-8")
    _, diags, _ = check(src)
    assert {(d.span.line, d.code) for d in diags} == {x for x in _expected(src) if x[1].startswith("S")}
    assert path.stem.split("_")[0] in {d.code for d in diags}


def test_every_s_rule_has_a_bad_example_and_docs():
    from ppme_analysis.diagnostics import RULES

    codes = {c for c in RULES if c.startswith("S")}
    assert codes == {p.stem.split("_")[0] for p in BAD}
    for c in codes:
        r = RULES[c]
        assert r.name and "Bad" in r.doc and "Fixed" in r.doc
        assert any(p.stem == f"{c}_{r.name}" for p in BAD)


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_every_prefix_of_an_example_checks_without_an_exception(name):
    lines = (EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8").splitlines(keepends=True)
    for n in range(len(lines) + 1):
        ctx = pipeline.check("".join(lines[:n]), stop_after="stability")
        assert isinstance(ctx.facts.get("stability", {"limits": []})["limits"], list)


TWO_SPRINGS = """module two_springs "two linear springs on one contact, written inline"
param k1: [N/m] = 100
param k2: [N/m] = 300
param R: [m] = 0.01
param m: [kg] = 0.002
param dt: [s] = DT
domain box = [0, 1] x [0, 1] x [0, 1] [m]
particles grains on box([0.1, 0.9] x [0.5, 0.5] x [0.5, 0.5] [m], 2 R) in box:
    v: vector [m/s] = 0
    F: vector [N] = 0
neighbours nb of grains cutoff 2 R skin 0.2 R
timeloop step dt for 100:
    foreach p in grains:
        p.F = 0
        foreach q in neighbours(p, nb):
            let rij = p.pos - q.pos
            let r = norm(rij)
            if r < 2 R:
                p.F += k1 (2 R - r) rij / r
                p.F += k2 (2 R - r) normalize(rij)
    leapfrog grains:
        ∂v/∂t = F / m
        ∂pos/∂t = v
"""


def test_springs_written_inline_add_up():
    _, diags, limits = check(TWO_SPRINGS.replace("DT", "5e-5"))
    (lim,) = limits_of(limits, "collision")
    # parallel springs: k = k1 + k2; m_eff = m/2 from ∂v/∂t = F / m
    want = math.pi * math.sqrt(0.001 / 400)
    assert lim["method"] == "linear" and lim["t_c"] == pytest.approx(want, rel=1e-12)
    assert lim["values"]["k1 + k2"] == 400
    assert diags == []
    _, diags, _ = check(TWO_SPRINGS.replace("DT", "1e-2"))
    assert [d.code for d in diags] == ["S003"] and diags[0].span.line == 19
    assert "t_c = π/sqrt((k1 + k2)/m_eff) = 0.00497 s with k1 + k2 = 400 N/m" in diags[0].message


def test_hertz_factor_written_as_sqrt_of_the_overlap():
    # F = kn sqrt(δ) δ: K = kn (c = 1), from the free fall over the 1 m domain height
    src = TWO_SPRINGS.replace("DT", "1e-4").replace(
        "                p.F += k1 (2 R - r) rij / r\n                p.F += k2 (2 R - r) normalize(rij)\n",
        "                let δ = 2 R - r\n                p.F += sqrt(δ) k1 δ rij / r\n                p.F += m g\n")
    src = src.replace("param dt:", "param g: vector [m/s^2] = vec(0, 0, -9.81)\nparam dt:")
    _, _, limits = check(src)
    (lim,) = limits_of(limits, "collision")
    v = math.sqrt(2 * 9.81 * 1.0)
    assert lim["method"] == "hertz" and lim["values"]["H"] == 1.0
    assert lim["t_c"] == pytest.approx(_collision_time(100.0, 1.5, 0.001, v), rel=1e-4)


@pytest.mark.parametrize("dt_ms, flagged", [(1500, False), (1700, True)])
def test_values_are_si_whatever_the_written_units(dt_ms, flagged):
    # dt in ms, the domain in mm, D in mm²/s: the same scene, the same 1.66 s limit
    src = edit(GRAY_SCOTT, "param dt: [s] = 1\n", f"param dt: [ms] = {dt_ms}\n")
    src = edit(src, "[0, 2.5] x [0, 2.5] [m]", "[0, 2500] x [0, 2500] [mm]")
    src = edit(src, "param Du: [m^2/s] = 2e-5", "param Du: [mm^2/s] = 20")
    src = edit(src, "abs(p.pos.x - 1.25 [m]) < 0.1 [m] and abs(p.pos.y - 1.25 [m]) < 0.1 [m]",
               "abs(p.pos.x - 1250 [mm]) < 100 [mm] and abs(p.pos.y - 1250 [mm]) < 100 [mm]")
    ctx, diags, limits = check(src)
    assert not [d for d in ctx.diagnostics if d.severity == "error" and not d.code.startswith("S")]
    u = [lim for lim in limits_of(limits, "diffusion") if lim["equation"] == "U"][0]
    assert u["limit"] == pytest.approx(2.785 / 2 * (2.5 / 256) ** 2 / (2 * 2 * 2e-5), rel=1e-9)
    assert u["dt"] == pytest.approx(dt_ms / 1000)
    assert [d.code for d in diags] == (["S001"] if flagged else [])


@pytest.mark.parametrize("name", ["gray_scott", "lennard_jones", "dem_avalanche"])
def test_random_cuts_and_edits_never_raise(name):
    import random

    text = (EXAMPLES / f"{name}.ppme").read_text(encoding="utf-8")
    rng = random.Random(name)
    for _ in range(40):
        cut = rng.randrange(len(text))
        ctx = pipeline.check(text[:cut], stop_after="stability")
        assert all(d.code for d in ctx.diagnostics)
    # values that make the formulas degenerate: zero and negative spacings, masses, cut-offs
    for old, new in (("grid(256, 256)", "grid(0, 256)"), ("param m: [kg] = 0.001", "param m: [kg] = 0"),
                     ("param kn: [N/m] = 7.849", "param kn: [N/m] = -7.849"),
                     ("cutoff rc skin 0.3 σ", "cutoff -rc skin -0.3 σ"), ("param σ: [1] = 1", "param σ: [1] = 0"),
                     ("param R: [m] = 0.06", "param R: [m] = 0")):
        if old in text:
            ctx = pipeline.check(text.replace(old, new), stop_after="stability")
            assert "stability" in ctx.done


def _apply(src: str, edit_) -> str:
    lines = src.split("\n")
    sp = edit_.span
    line = lines[sp.line - 1]
    lines[sp.line - 1] = line[: sp.col - 1] + edit_.new_text + line[sp.end_col - 1:]
    return "\n".join(lines)


@pytest.mark.parametrize("stem", ["S001_diffusion-step-too-large", "S003_collision-step-too-large",
                                  "S004_pair-step-too-large"])
def test_time_step_fix_lands_below_the_limit(stem):
    src = (EXAMPLES / "bad" / f"{stem}.ppme").read_text(encoding="utf-8")
    _, diags, _ = check(src)
    (fix,) = diags[0].fixes
    assert not fix.safe  # it changes the physics: offered, never applied by --fix
    fixed = _apply(src, fix.edits[0])
    _, after, limits = check(fixed)
    assert after == []
    dt = limits[0]["dt"]
    lim = min(x["limit"] for x in limits if x["limit"] is not None and x["dt"] is not None)
    assert 0.9 * lim <= dt <= lim  # two significant figures, rounded down


def test_time_step_fix_keeps_the_literal_unit():
    src = edit(GRAY_SCOTT, "param dt: [s] = 1\n", "param dt: [s] = 1\n").replace(
        "timeloop step dt for 5000:", "timeloop step 2000 [ms] for 5000:")
    _, diags, _ = check(src)
    (fix,) = diags[0].fixes
    assert fix.edits[0].new_text == "1600 [ms]"


ARGON = """module argon "Lennard-Jones argon in SI units"
unit angstrom_ = 1e-10 [m]
param σ: [m] = 3.4 [angstrom_]
param ε: [J] = 1.65e-21
param m: [kg] = 6.63e-26
param rc: [m] = 2.5 σ
param dt: [s] = 2 [fs]
param a: [m] = 5.26 [angstrom_]
domain box = [0, 10 a] x [0, 10 a] x [0, 10 a] periodic
particles atoms on lattice(fcc, a) in box:
    v: vector [m/s] = 0
    f: vector [N] = 0
neighbours nb of atoms cutoff rc skin 0.3 σ
timeloop step dt for 100:
    verlet atoms:
        foreach p in atoms:
            p.f = 0
            foreach q in neighbours(p, nb):
                let rij = p.pos - q.pos
                let r2 = rij · rij
                if r2 < rc²:
                    let sr6 = (σ² / r2)³
                    p.f += 24 ε (2 sr6² - sr6) / r2 rij
        ∂pos/∂t = v
        ∂v/∂t = f / m
"""


def test_lj_in_si_units_with_a_user_unit():
    _, diags, limits = check(ARGON)
    assert diags == []
    (lim,) = limits_of(limits, "pair")
    sigma, eps, m = 3.4e-10, 1.65e-21, 6.63e-26
    period = 2 * math.pi * math.sqrt(m * sigma**2 / (72 * 2 ** (-1 / 3) * eps))  # ≈ 1.79 ps
    assert lim["period"] == pytest.approx(period, rel=1e-6)
    assert lim["values"]["r_min"] == pytest.approx(2 ** (1 / 6) * sigma, rel=1e-9)
    _, diags, _ = check(ARGON.replace("param dt: [s] = 2 [fs]", "param dt: [s] = 100 [fs]"))
    assert [d.code for d in diags] == ["S004"]
    assert "period/20 = 8.96e-14 s" in diags[0].message and "k = -dF/dr = 0.816 N/m" in diags[0].message
